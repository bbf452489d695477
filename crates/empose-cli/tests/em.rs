//! `empose simulate`, `calibrate` and `accuracy`: the `--json` contract, offsets
//! recovered by calibration, the EM-POSE real-data layout read by every command
//! that takes a recording, and bad arguments named.

use std::path::Path;

use empose_body::BodyModel;

mod common;
use common::{empose, json, DEMO_CLIP, TINY};

#[test]
fn simulate_and_accuracy_json() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim.npz");
    // Six EM sensors worn by a random subject, seed 3.
    let simulate = |out: &Path| {
        let args = ["simulate", "--motion", DEMO_CLIP, "--sensors", "6", "--subject", "random", "--em", "--seed", "3"];
        json(&[&args[..], &["--out", out.to_str().unwrap(), "--json"]].concat())
    };
    let v = simulate(&out);
    let sensors = v["sensors"].as_array().unwrap();
    assert_eq!(sensors.len(), 6);
    for s in sensors {
        let (p, a, d) = (
            s["median_pos_mm"].as_f64().unwrap(),
            s["median_ang_deg"].as_f64().unwrap(),
            s["dropped_frac"].as_f64().unwrap(),
        );
        assert!(p > 0.1 && p < 15.0 && a > 0.1 && a < 4.0 && d < 0.2, "{s}");
    }
    let rec = empose_sensors::Recording::read(&out).unwrap();
    assert!(rec.truth.is_some() && rec.clean.is_some() && rec.flags.is_some() && rec.offsets.is_some());
    assert!(rec.readings.iter().all(|r| r.position.iter().all(|x| x.is_finite())));
    let acc = json(&["accuracy", "--a", out.to_str().unwrap(), "--json"]);
    assert_eq!(acc["sensors"].as_array().unwrap().len(), 6);
    assert!(acc["sensors"][0]["median_pos_mm"].as_f64().unwrap() < 15.0);
    // Ideal virtual sensors: zero error, nothing dropped; the same seed gives the same file.
    let ideal = dir.path().join("ideal.npz");
    let v = json(&["simulate", "--motion", DEMO_CLIP, "--out", ideal.to_str().unwrap(), "--json"]);
    assert!(v["sensors"].as_array().unwrap().iter().all(|s| s["median_pos_mm"] == 0.0 && s["dropped_frac"] == 0.0));
    let again = dir.path().join("sim2.npz");
    simulate(&again);
    assert_eq!(empose_sensors::Recording::read(&again).unwrap(), rec, "deterministic for a fixed seed");
}

#[test]
fn calibration_with_reference_poses_recovers_the_offsets() {
    let dir = tempfile::tempdir().unwrap();
    let clip = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    let rec = dir.path().join("cal.npz");
    json(&[
        "simulate",
        "--motion",
        clip.to_str().unwrap(),
        "--subject",
        "random",
        "--em",
        "--seed",
        "9",
        "--out",
        rec.to_str().unwrap(),
        "--json",
    ]);
    let subject = dir.path().join("subject.toml");
    let v = json(&["calibrate", "--recording", rec.to_str().unwrap(), "--out", subject.to_str().unwrap(), "--json"]);
    for s in v["sensors"].as_array().unwrap() {
        let (t, r) = (s["translation_error_mm"].as_f64().unwrap(), s["rotation_error_deg"].as_f64().unwrap());
        assert!(t <= 3.0 && r <= 1.5, "{s}");
    }
    // The subject file is valid input for the next simulation.
    let again = dir.path().join("again.npz");
    json(&[
        "simulate",
        "--motion",
        clip.to_str().unwrap(),
        "--subject",
        subject.to_str().unwrap(),
        "--out",
        again.to_str().unwrap(),
        "--json",
    ]);
    let (ok, _, err) = empose(&["calibrate", "--recording", rec.to_str().unwrap(), "--out", subject.to_str().unwrap()]);
    assert!(!ok && err.contains("--force"), "{err}");

    // Calibrations that cannot be made fail, naming why, and write nothing.
    let never = dir.path().join("never.toml");
    let calibrate = |extra: &[&str]| {
        let mut args = vec!["calibrate", "--out", never.to_str().unwrap()];
        args.extend(extra);
        let (ok, _, err) = empose(&args);
        assert!(!ok && !never.exists(), "{extra:?}: {err}");
        err
    };
    // A sensor that is never present (all masked), or has one frame.
    let mut r = empose_sensors::Recording::read(&rec).unwrap();
    let s = r.sensors();
    let k = r.sensor_names.iter().position(|n| n == "head").unwrap();
    for f in 0..r.frames() {
        r.mask[f * s + k] = f == 7;
    }
    let masked = dir.path().join("masked.npz");
    r.write(&masked).unwrap();
    let err = calibrate(&["--recording", masked.to_str().unwrap()]);
    assert!(err.contains("masked.npz") && err.contains("sensor 'head' has 1 usable frames"), "{err}");
    // A one-frame reference for a recording of hundreds of frames.
    let one = dir.path().join("one.npz");
    let mut c = empose_motion::MotionClip::read(&clip).unwrap();
    c.poses.truncate(c.joint_names.len());
    c.trans.truncate(1);
    c.write(&one).unwrap();
    let err = calibrate(&["--recording", rec.to_str().unwrap(), "--reference", one.to_str().unwrap()]);
    assert!(err.contains("one.npz: the reference covers 0.000 s (1 frames"), "{err}");
    let err = calibrate(&["--recording", rec.to_str().unwrap(), "--blind", "--rounds", "0"]);
    assert!(err.contains("--blind") && err.contains("at least one round"), "{err}");
}

#[test]
fn blind_calibration_from_a_t_pose_and_range_of_motion() {
    let dir = tempfile::tempdir().unwrap();
    let clip_path = dir.path().join("rom.npz");
    let (ok, _, stderr) = empose(&["motion", "calibration", "--out", clip_path.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    let clip = empose_motion::MotionClip::read(&clip_path).unwrap();
    let m = BodyModel::open_default();
    assert_eq!((clip.frames(), clip.fps), (300, 60.0));
    // It starts in the T-pose (what --blind takes the first frame for) and then moves.
    let t = m.tpose.clone().unwrap();
    let j = m.joint_names.len();
    assert!(clip.poses[..j].iter().zip(&t).all(|(a, b)| (a - b).norm() < 1e-5));
    let arm = m.joint("LeftArm").unwrap();
    assert!((clip.poses[60 * j + arm] - t[arm]).norm() > 0.3);
    let rec = dir.path().join("rom_sim.npz");
    json(&[
        "simulate",
        "--motion",
        clip_path.to_str().unwrap(),
        "--subject",
        "random",
        "--em",
        "--seed",
        "4",
        "--out",
        rec.to_str().unwrap(),
        "--json",
    ]);
    let out = dir.path().join("blind.toml");
    let v =
        json(&["calibrate", "--recording", rec.to_str().unwrap(), "--blind", "--out", out.to_str().unwrap(), "--json"]);
    // What calibration without reference poses reaches here (see docs/em.md).
    for s in v["sensors"].as_array().unwrap() {
        let (t, r) = (s["translation_error_mm"].as_f64().unwrap(), s["rotation_error_deg"].as_f64().unwrap());
        assert!(t <= 20.0 && r <= 3.0, "{s}");
    }
}

/// A simulated recording written as the EM-POSE real data is laid out:
/// `NAME_clean.npz` (flat sensor arrays, no names, no timestamps) and
/// `NAME_offsets.npz` beside it.
fn as_empose_files(rec: &empose_sensors::Recording, dir: &Path) -> std::path::PathBuf {
    let order: Vec<usize> =
        empose_sensors::PRESET_12.iter().map(|n| rec.sensor_names.iter().position(|m| m == n).unwrap()).collect();
    let (f, s) = (rec.frames(), order.len());
    let pick = |frame: usize| order.iter().map(move |&k| rec.readings[frame * rec.sensors() + k]);
    let pos: Vec<f64> = (0..f).flat_map(|i| pick(i).flat_map(|r| [r.position.x, r.position.y, r.position.z])).collect();
    let mat = |m: &empose_body::Mat3| (0..9).map(|i| m[(i / 3, i % 3)]).collect::<Vec<f64>>();
    let ori: Vec<f64> = (0..f).flat_map(|i| pick(i).flat_map(|r| mat(&r.rotation))).collect();
    let mask: Vec<bool> = (0..f).flat_map(|i| order.iter().map(move |&k| rec.mask[i * rec.sensors() + k])).collect();
    let clean = dir.join("s1_walk_clean.npz");
    let mut out = empose_npz::NpzOut::new();
    out.f64("sensor_pos", &[f, s * 3], pos).f64("sensor_oris", &[f, s * 9], ori).bool("sensor_masks", &[f, s], mask);
    out.write_atomic(&clean).unwrap();
    let o = rec.offsets.as_ref().unwrap();
    let mut out = empose_npz::NpzOut::new();
    out.f64("means", &[s, 3], order.iter().flat_map(|&k| [o.means[k].x, o.means[k].y, o.means[k].z]).collect())
        .f64("covs", &[s, 3, 3], order.iter().flat_map(|&k| mat(&o.covs[k])).collect())
        .f64("r", &[s, 3, 3], order.iter().flat_map(|&k| mat(&o.rotations[k])).collect());
    out.write_atomic(dir.join("s1_walk_offsets.npz")).unwrap();
    clean
}

#[test]
fn the_empose_real_data_layout_is_read_by_infer_calibrate_and_accuracy() {
    let dir = tempfile::tempdir().unwrap();
    // The EM-POSE files are at 30 frames/s (paper Sec. 4.1), the checkpoints at 60.
    let rec = dir.path().join("rec.npz");
    let args = ["simulate", "--motion", DEMO_CLIP, "--sensors", "12", "--subject", "random", "--em", "--fps", "30"];
    json(&[&args[..], &["--out", rec.to_str().unwrap(), "--json"]].concat());
    let r = empose_sensors::Recording::read(&rec).unwrap();
    let clean = as_empose_files(&r, dir.path());
    let back = empose_sensors::Recording::open(&clean).unwrap();
    assert_eq!((back.frames(), back.sensor_names.len()), (r.frames(), 12));
    assert!((back.timestamps[1] - back.timestamps[0] - 1.0 / 30.0).abs() < 1e-12, "read at 30 frames/s");
    assert!(back.offsets.is_some(), "the offsets file beside it is read");
    // The same readings and offsets: the same estimate as from the original file,
    // run at the checkpoint's 60 frames/s and written at the recording's 30.
    let (a, b) = (dir.path().join("a.npz"), dir.path().join("b.npz"));
    for (input, out) in [(&rec, &a), (&clean, &b)] {
        let (ok, _, err) = empose(&[
            "infer",
            "--checkpoint",
            TINY,
            "--input",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(ok, "{err}");
        assert!(
            err.contains("recorded at 30.00 frames/s, run at 60") && err.contains("1 frames interpolated"),
            "{err}"
        );
    }
    let (pa, pb) = (empose_motion::MotionClip::read(&a).unwrap(), empose_motion::MotionClip::read(&b).unwrap());
    assert_eq!((pb.frames(), pb.fps), (r.frames(), 30.0), "one pose per recorded frame, at its rate");
    let worst = pa.poses.iter().zip(&pb.poses).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "{worst}");
    // Scored on the recorded frames only, not the interpolated ones.
    let v = json(&["eval", "--checkpoint", TINY, "--data", rec.to_str().unwrap(), "--json"]);
    assert_eq!(v["all_frames"]["frames"].as_u64().unwrap() as usize, r.frames(), "{v}");
    // Calibration against the motion, and accuracy against a reference recording.
    let subject = dir.path().join("subject.toml");
    let (ok, _, err) = empose(&[
        "calibrate",
        "--recording",
        clean.to_str().unwrap(),
        "--reference",
        DEMO_CLIP,
        "--out",
        subject.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let v = json(&["accuracy", "--a", clean.to_str().unwrap(), "--b", clean.to_str().unwrap(), "--json"]);
    assert_eq!(v["sensors"].as_array().unwrap().len(), 12);
}

#[test]
fn bad_simulate_arguments_are_named() {
    let dir = tempfile::tempdir().unwrap();
    // Rates that would exhaust memory, non-finite subject offsets: refused, naming them.
    let rec = dir.path().join("rec.npz");
    let (ok, _, err) = empose(&["simulate", "--motion", DEMO_CLIP, "--fps", "1e12", "--out", rec.to_str().unwrap()]);
    assert!(!ok && err.contains("--fps 1000000000000") && err.contains("frames/s"), "{err}");
    let subject = dir.path().join("subject.toml");
    std::fs::write(
        &subject,
        "name = \"s\"\n[[sensor]]\nname = \"back\"\ntranslation_mean = [0.0, nan, 0.0]\n\
         translation_cov = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]\nrotation = [0.0, 0.0, 0.0]\n",
    )
    .unwrap();
    let (ok, _, err) = empose(&[
        "simulate",
        "--motion",
        DEMO_CLIP,
        "--subject",
        subject.to_str().unwrap(),
        "--out",
        rec.to_str().unwrap(),
    ]);
    assert!(!ok && err.contains("subject.toml") && err.contains("NaN is not an offset"), "{err}");
    assert!(!rec.exists());
    // A sensor set that is no preset or table names the sensors, not a flag it does not have.
    let (ok, _, err) = empose(&["simulate", "--motion", DEMO_CLIP, "--sensors", "7", "--out", "x.npz"]);
    assert!(!ok && err.contains("sensors '7'") && !err.contains("--preset"), "{err}");
}

#[test]
fn a_subject_is_drawn_by_seed_and_the_calibration_given_to_eval_is_the_one_used() {
    let dir = tempfile::tempdir().unwrap();
    let path = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let subject = |seed: &str, out: &str| {
        let (ok, _, stderr) = empose(&["sensors", "subject", "--seed", seed, "--out", &path(out)]);
        assert!(ok, "{stderr}");
        std::fs::read_to_string(path(out)).unwrap()
    };
    let (a, again, b) = (subject("5", "a.toml"), subject("5", "a2.toml"), subject("6", "b.toml"));
    assert!(a == again && a != b);
    assert_eq!(empose_sensors::Subject::from_file(Path::new(&path("a.toml"))).unwrap().sensors.len(), 12);
    let (ok, _, stderr) = empose(&["sensors", "subject", "--seed", "5", "--out", &path("a.toml")]);
    assert!(!ok && stderr.contains("a.toml"), "overwrote: {stderr}");
    // The fit takes the offsets it is given: the wearer's own beat another subject's.
    let eval = |calibration: &str| {
        json(&[
            "eval",
            "--method",
            "pos-ori",
            "--sensors",
            "6",
            "--data",
            DEMO_CLIP,
            "--em",
            "--json",
            "--subject",
            &path("a.toml"),
            "--calibration",
            &path(calibration),
        ])["mpjpe_mm"]
            .as_f64()
            .unwrap()
    };
    let (own, other) = (eval("a.toml"), eval("b.toml"));
    assert!(own < 40.0 && other > 2.0 * own, "own calibration {own} mm, another subject's {other} mm");
    let (ok, _, stderr) =
        empose(&["eval", "--method", "pos-ori", "--data", DEMO_CLIP, "--calibration", &path("missing.toml"), "--json"]);
    assert!(!ok && stderr.contains("missing.toml"), "{stderr}");
}
