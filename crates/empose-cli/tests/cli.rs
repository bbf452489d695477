//! What holds for every command: outputs never replace links or leave partial
//! sets, and every `--json` flag says what it prints.

mod common;
use common::{empose, DEMO_CLIP};

#[cfg(unix)]
#[test]
fn outputs_never_replace_links_or_leave_partial_sets() {
    let dir = tempfile::tempdir().unwrap();
    let precious = dir.path().join("precious.txt");
    std::fs::write(&precious, "precious").unwrap();
    // A symlink at the output: refused with --force too, and its target untouched.
    let link = dir.path().join("rec.npz");
    std::os::unix::fs::symlink(&precious, &link).unwrap();
    for force in [false, true] {
        let mut args = vec!["simulate", "--motion", DEMO_CLIP, "--sensors", "6", "--out", link.to_str().unwrap()];
        if force {
            args.push("--force");
        }
        let (ok, _, err) = empose(&args);
        assert!(!ok && err.contains("rec.npz") && err.contains("symbolic link"), "{err}");
    }
    // A symlink where a fixed `<out>.tmp` used to go is not followed.
    std::os::unix::fs::symlink(&precious, dir.path().join("walk.bvh.tmp")).unwrap();
    let bvh = dir.path().join("walk.bvh");
    let (ok, _, err) = empose(&["motion", "export", DEMO_CLIP, "--out", bvh.to_str().unwrap()]);
    assert!(ok && bvh.exists(), "{err}");
    assert_eq!(std::fs::read_to_string(&precious).unwrap(), "precious");
    // One OBJ frame already there: without --force nothing is written at all.
    let objs = dir.path().join("objs");
    std::fs::create_dir(&objs).unwrap();
    std::fs::write(objs.join("frame_00100.obj"), "mine").unwrap();
    let (ok, _, err) = empose(&["motion", "export", DEMO_CLIP, "--obj-every", "50", "--out", objs.to_str().unwrap()]);
    assert!(!ok && err.contains("frame_00100.obj") && err.contains("--force"), "{err}");
    assert_eq!(std::fs::read_dir(&objs).unwrap().count(), 1, "no partial output");
    assert_eq!(std::fs::read_to_string(objs.join("frame_00100.obj")).unwrap(), "mine");
}

#[test]
fn every_json_flag_says_what_it_prints() {
    let commands: [&[&str]; 15] = [
        &["demo"],
        &["eval"],
        &["infer"],
        &["simulate"],
        &["calibrate"],
        &["accuracy"],
        &["body", "info"],
        &["sensors", "show"],
        &["motion", "info"],
        &["motion", "import"],
        &["bench"],
        &["bench", "body"],
        &["bench", "em"],
        &["bench", "infer"],
        &["body", "export"],
    ];
    for cmd in commands {
        let (ok, out, err) = empose(&[cmd, &["--help"]].concat());
        assert!(ok, "{cmd:?}: {err}");
        let Some(at) = out.find("--json") else {
            assert_eq!(cmd, ["body", "export"], "{cmd:?} has no --json");
            continue;
        };
        let help: String = out[at + 6..].split_whitespace().take(4).collect::<Vec<_>>().join(" ");
        assert_eq!(help, "Print one JSON object", "{cmd:?}");
    }
}
