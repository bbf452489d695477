//! Running the `empose` binary from integration tests.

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
