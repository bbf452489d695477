//! `body export --gltf` and `motion export --gltf` pass the Khronos glTF
//! validator (its npm package, installed by `.ci/run` into
//! `tools/gltf-validator`): no errors, no warnings. A copy with a wrong asset
//! version must fail it, so that the check can fail. Needs Node.js and the
//! package: skipped with a message without them, unless `EMPOSE_REQUIRE_NODE=1`.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{empose, DEMO_CLIP};

fn validator() -> Option<PathBuf> {
    let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tools/gltf-validator"));
    let ready =
        dir.join("node_modules/gltf-validator").is_dir() && Command::new("node").arg("--version").output().is_ok();
    if !ready {
        assert!(
            std::env::var("EMPOSE_REQUIRE_NODE").as_deref() != Ok("1"),
            "EMPOSE_REQUIRE_NODE=1 but no Node.js or no tools/gltf-validator/node_modules (npm ci --prefix tools/gltf-validator)"
        );
        eprintln!("SKIPPED glTF validation: needs Node.js and `npm ci --prefix tools/gltf-validator`");
        return None;
    }
    Some(dir.join("validate.mjs"))
}

/// The validator's report of each file (one JSON line each) and whether all passed.
fn validate(script: &Path, files: &[&Path]) -> (bool, Vec<serde_json::Value>) {
    let out = Command::new("node").arg(script).args(files).output().unwrap();
    let reports = String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    (out.status.success(), reports)
}

#[test]
fn exports_pass_the_khronos_validator() {
    let Some(script) = validator() else { return };
    let dir = tempfile::tempdir().unwrap();
    let body = dir.path().join("body.glb");
    let (ok, _, err) = empose(&[
        "body",
        "export",
        "--gltf",
        "--out",
        body.to_str().unwrap(),
        "--shape",
        "1.0,-0.5",
        "--pose",
        "LeftArm=0,0,-0.8",
    ]);
    assert!(ok, "{err}");
    let clip = dir.path().join("walk.glb");
    let (ok, _, err) = empose(&["motion", "export", DEMO_CLIP, "--gltf", "--out", clip.to_str().unwrap()]);
    assert!(ok, "{err}");
    let (passed, reports) = validate(&script, &[&body, &clip]);
    assert!(passed, "{reports:#?}");
    for r in &reports {
        assert_eq!((r["numErrors"].as_u64(), r["numWarnings"].as_u64()), (Some(0), Some(0)), "{r}");
    }
    // The validator does fail a broken file: the same bytes but a glTF 3.0 asset.
    let bytes = std::fs::read(&body).unwrap();
    let at = bytes.windows(15).position(|w| w == b"\"version\":\"2.0\"").expect("the asset version");
    let mut broken = bytes.clone();
    broken[at + 11] = b'3';
    let bad = dir.path().join("broken.glb");
    std::fs::write(&bad, &broken).unwrap();
    let (passed, reports) = validate(&script, &[&bad]);
    assert!(!passed && reports[0]["numErrors"].as_u64() > Some(0), "{reports:?}");
    // Exports refuse to overwrite without --force.
    let (ok, _, err) = empose(&["body", "export", "--gltf", "--out", body.to_str().unwrap()]);
    assert!(!ok && err.contains("exists"), "{err}");
}
