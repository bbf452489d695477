//! Running the `empose` binary from integration tests, and the inputs they share.
// Each test file uses its own part of this module.
#![allow(dead_code)]

use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// Runs `empose args`: success, stdout, stderr.
pub fn empose(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_empose")).args(args).output().expect("run empose");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// Runs `empose args`, which must succeed and print one JSON object.
pub fn json(args: &[&str]) -> Value {
    let (ok, stdout, stderr) = empose(args);
    assert!(ok, "empose {args:?} failed: {stderr}");
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("stdout of {args:?} is not one JSON object ({e}): {stdout}"))
}

/// The tiny LGD-RNN checkpoint of empose-model's tests.
pub const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../empose-model/tests/data/tiny-lgd-rnn");
/// The committed demo walk.
pub const DEMO_CLIP: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/motion/demo-walk.npz");

/// The demo walk worn by a random subject with 12 EM sensors, as `dir/rec.npz`.
pub fn simulated_recording(dir: &Path) -> std::path::PathBuf {
    let rec = dir.join("rec.npz");
    let args = ["simulate", "--motion", DEMO_CLIP, "--sensors", "12", "--subject", "random", "--em", "--out"];
    json(&[&args[..], &[rec.to_str().unwrap(), "--json"]].concat());
    rec
}
