//! `empose demo`, `eval`, `infer`, `bench` and `train`: the `--json` contract,
//! eval and infer on recordings and motion, refusals of what cannot be scored.

use std::path::Path;

mod common;
use common::{empose, json, simulated_recording, DEMO_CLIP, TINY};

#[test]
fn demo_json() {
    let v = json(&["demo", "--json"]);
    let r = v["results"].as_array().unwrap();
    assert_eq!(r.len(), 2);
    for (row, sensors) in r.iter().zip([12, 6]) {
        assert_eq!(row["sensors"], sensors);
        assert_eq!(row["causal"], true);
        let mpjpe = row["mpjpe_mm"].as_f64().unwrap();
        // A trained model, not noise: well under the ~200 mm of an untrained one.
        assert!(mpjpe > 1.0 && mpjpe < 100.0, "{sensors} sensors: MPJPE {mpjpe}");
        assert!(row["pa_mpjpe_mm"].as_f64().unwrap() <= mpjpe);
        assert!(row["mpjae_deg"].as_f64().unwrap() < 30.0);
        assert!(row["fps"].as_f64().unwrap() > 0.0);
    }
    assert!(v["frames"].as_u64().unwrap() > 100);
}

#[test]
fn eval_draws_several_wearers_per_clip_and_scores_each_clip() {
    let one = json(&["eval", "--checkpoint", TINY, "--data", DEMO_CLIP, "--em", "--json"]);
    let three = json(&["eval", "--checkpoint", TINY, "--data", DEMO_CLIP, "--em", "--wearers", "3", "--json"]);
    let f = |v: &serde_json::Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    assert_eq!((one["sequences"].as_u64(), three["sequences"].as_u64()), (Some(1), Some(3)));
    assert_eq!(three["wearers"], 3);
    let all = |v: &serde_json::Value| f(&v["all_frames"], "frames");
    assert_eq!(all(&three), 3.0 * all(&one), "every wearer scores the whole clip");
    // Each wearer is a subject of its own: were they one, the score would not move.
    assert_ne!(f(&three, "mpjpe_mm"), f(&one, "mpjpe_mm"));
    // One clip: its score over its wearers is the whole evaluation's.
    let clips = three["clips"].as_array().unwrap();
    assert_eq!(clips.len(), 1, "{three}");
    assert_eq!(clips[0]["name"], "demo-walk.npz");
    assert_eq!(clips[0]["sequences"], 3);
    assert!((f(&clips[0], "mpjpe_mm") - f(&three, "mpjpe_mm")).abs() < 1e-9, "{three}");
    assert_eq!(one["clips"][0]["mpjpe_mm"], one["mpjpe_mm"]);
    // The same file name given twice is two clips, not one clip of both.
    let twice = json(&["eval", "--checkpoint", TINY, "--data", DEMO_CLIP, DEMO_CLIP, "--wearers", "2", "--json"]);
    let clips = twice["clips"].as_array().unwrap();
    assert_eq!(clips.len(), 2, "{twice}");
    assert!(clips.iter().all(|c| c["name"] == "demo-walk.npz" && c["sequences"] == 2), "{twice}");
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", DEMO_CLIP, "--wearers", "0"]);
    assert!(!ok && err.contains("--wearers"), "{err}");
}

#[test]
fn eval_runs_the_asked_learned_steps_backtracks_and_pools_the_shape_unless_told_not_to() {
    let run = |extra: &[&str]| {
        let mut args = vec!["eval", "--checkpoint", TINY, "--data", DEMO_CLIP, "--em", "--causal", "--json"];
        args.extend_from_slice(extra);
        json(&args)["mpjpe_mm"].as_f64().unwrap()
    };
    let (pooled, own) = (run(&[]), run(&["--per-frame-shape"]));
    assert!(pooled.is_finite() && own.is_finite() && pooled != own, "{pooled} {own}");
    // No learned step at all is the RNN's initial estimate: another score.
    assert_ne!(run(&["--lgd-steps", "0"]), pooled);
    // Every step in full, as trained, instead of backtracking on L_r: another score.
    assert_ne!(run(&["--no-backtrack"]), pooled);
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", DEMO_CLIP, "--lgd-steps", "65"]);
    assert!(!ok && err.contains("--lgd-steps"), "{err}");
}

#[test]
fn eval_and_infer_contract() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulated_recording(dir.path());
    let rec_s = rec.to_str().unwrap();
    // The 6-sensor checkpoint picks its sensors out of a 12-sensor recording.
    let v = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--json"]);
    for key in ["mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter"] {
        assert!(v[key].as_f64().unwrap().is_finite(), "{key}: {v}");
    }
    assert_eq!(v["sensors"], 6);
    assert_eq!(v["causal"], true);
    assert!(v["frames"].as_u64().unwrap() > 0);
    assert!(v["all_frames"]["frames"].as_u64().unwrap() >= v["frames"].as_u64().unwrap());
    // A recording's sensors were worn once: more wearers of it is an error, not one wearer scored.
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", rec_s, "--wearers", "3"]);
    assert!(!ok && err.contains("--wearers 3") && err.contains(rec_s), "{err}");
    // Causal streaming scores as the offline pass: exactly with --bit-exact, up
    // to rounding in blocks of frames (on this untrained checkpoint rounding
    // grows with each LGD step; tests/offline.rs of empose-synth bounds it on
    // the shipped models).
    let c = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--causal", "--json"]);
    let b = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--bit-exact", "--json"]);
    let mpjpe = |x: &serde_json::Value| x["mpjpe_mm"].as_f64().unwrap();
    assert_eq!(mpjpe(&b), mpjpe(&c));
    assert!((mpjpe(&c) - mpjpe(&v)).abs() < 0.5, "causal {} against offline {}", mpjpe(&c), mpjpe(&v));
    // A motion clip is simulated on the fly.
    let m = json(&["eval", "--checkpoint", TINY, "--data", DEMO_CLIP, "--em", "--json"]);
    assert!(m["frames"].as_u64().unwrap() > 100);
    // ... and scores exactly as the recording `simulate` writes of it (the first
    // sequence of an evaluation with --seed 0 is drawn from seed 0).
    let six = dir.path().join("six.npz");
    let six_s = six.to_str().unwrap();
    json(&["simulate", "--motion", DEMO_CLIP, "--sensors", "6", "--em", "--seed", "0", "--out", six_s, "--json"]);
    let r = json(&["eval", "--checkpoint", TINY, "--data", six_s, "--json"]);
    for key in ["frames", "mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter"] {
        assert_eq!(r[key], m[key], "{key}: recording {r}, clip {m}");
    }
    // A recording a whole factor faster than the checkpoint's rate runs on every
    // k-th frame (said on stderr); at any other rate it is refused, naming both rates.
    let at = |fps: &str| {
        let path = dir.path().join(format!("at{fps}.npz"));
        let args = ["simulate", "--motion", DEMO_CLIP, "--sensors", "12", "--fps", fps, "--out"];
        let (ok, _, err) = empose(&[&args[..], &[path.to_str().unwrap()]].concat());
        assert!(ok, "{err}");
        path
    };
    let fast = at("120");
    let frames = empose_sensors::Recording::read(&fast).unwrap().frames();
    let (ok, out, err) = empose(&["eval", "--checkpoint", TINY, "--data", fast.to_str().unwrap(), "--json"]);
    assert!(ok && err.contains("recorded at 120.00 frames/s, run at 60") && err.contains("one frame in 2"), "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["all_frames"]["frames"].as_u64().unwrap() as usize, frames.div_ceil(2), "{v}");
    let odd = at("90");
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", odd.to_str().unwrap()]);
    assert!(!ok && err.contains("at90.npz") && err.contains("90.00 frames/s") && err.contains("runs at 60"), "{err}");
    // --model reaches the estimator: a checkpoint of the open model refuses another body.
    let smpl = concat!(env!("CARGO_MANIFEST_DIR"), "/../empose-body/tests/data/smpl_tiny.npz");
    let never = dir.path().join("never.npz");
    for args in [
        vec!["eval", "--checkpoint", TINY, "--model", smpl, "--data", rec_s],
        vec!["infer", "--checkpoint", TINY, "--model", smpl, "--input", rec_s, "--out", never.to_str().unwrap()],
    ] {
        let (ok, _, err) = empose(&args);
        assert!(!ok && err.contains("empose-open-cmu_mb") && !never.exists(), "{args:?}: {err}");
    }
    // A sensor never present: the paper's protocol has nothing to score and says so,
    // and every frame is still scored.
    let mut r = empose_sensors::Recording::read(Path::new(rec_s)).unwrap();
    let s = r.sensors();
    let back = r.sensor_names.iter().position(|n| n == "back").unwrap();
    (0..r.frames()).for_each(|f| r.mask[f * s + back] = false);
    let masked = dir.path().join("masked.npz");
    r.write(&masked).unwrap();
    let (ok, out, err) = empose(&["eval", "--checkpoint", TINY, "--data", masked.to_str().unwrap()]);
    assert!(ok && err.contains("no frame has every sensor present") && out.contains("all frames"), "{err}");
    assert!(!out.contains("paper"), "{out}");
    let v = json(&["eval", "--checkpoint", TINY, "--data", masked.to_str().unwrap(), "--json"]);
    assert!(v["mpjpe_mm"].is_null() && v["frames"] == 0, "{v}");
    assert!(v["all_frames"]["mpjpe_mm"].as_f64().unwrap() > 0.0 && v["all_frames"]["frames"].as_u64() > Some(0), "{v}");
    // The back is one sensor in six, never there; EM drops add to it.
    assert!(v["missing_samples_frac"].as_f64().unwrap() >= 1.0 / s as f64, "{v}");
    // Ground truth on another skeleton (30 joints): an error naming both, not a panic.
    let mut r = empose_sensors::Recording::read(Path::new(rec_s)).unwrap();
    let gt = r.truth.as_mut().unwrap();
    gt.poses = gt.poses.chunks(gt.joints).flat_map(|f| f[..30].to_vec()).collect();
    gt.joints = 30;
    let other = dir.path().join("other.npz");
    r.write(&other).unwrap();
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", other.to_str().unwrap()]);
    assert!(!ok && err.contains("other.npz: the ground truth has 30 joints") && !err.contains("panicked"), "{err}");
    // Every frame of the clip once, none repeated.
    let clip = empose_motion::MotionClip::read(Path::new(DEMO_CLIP)).unwrap();
    assert_eq!(m["all_frames"]["frames"].as_u64(), Some(clip.frames() as u64), "{m}");
    // Per joint under the model's names: the 20 MPJPE joints.
    let names: Vec<&str> = m["per_joint_mm"].as_array().unwrap().iter().map(|j| j["joint"].as_str().unwrap()).collect();
    assert!(names.len() == 20 && names.contains(&"RightUpLeg") && !names.contains(&"LHipJoint"), "{names:?}");

    let out = dir.path().join("est.npz");
    let out_s = out.to_str().unwrap();
    let i = json(&["infer", "--checkpoint", TINY, "--input", rec_s, "--out", out_s, "--json"]);
    assert!(i["frames"].as_u64().unwrap() > 100);
    let info = json(&["motion", "info", out_s, "--json"]);
    assert_eq!(info["joints"], 31);
    // Nothing is overwritten unasked.
    let (ok, _, err) = empose(&["infer", "--checkpoint", TINY, "--input", rec_s, "--out", out_s]);
    assert!(!ok && err.contains("--force"), "{err}");
    let (ok, _, err) = empose(&["eval", "--checkpoint", "/nonexistent", "--data", rec_s]);
    assert!(!ok && err.contains("/nonexistent/config.json"), "{err}");
}

#[test]
fn bench_infer_json() {
    let v = json(&["bench", "infer", "--checkpoint", TINY, "--frames", "100", "--json"]);
    assert!(v["offline_frames_per_s"].as_f64().unwrap() > 0.0);
    let l = &v["causal_latency_ms"];
    assert!(l["median"].as_f64().unwrap() > 0.0 && l["p99"].as_f64().unwrap() >= l["median"].as_f64().unwrap());
    assert!(v["offline_bit_exact_frames_per_s"].as_f64().unwrap() > 0.0);
    assert!(v["offline_all_threads"]["frames_per_s"].as_f64().unwrap() > 0.0);
    assert_eq!(v["weights"], "f32");
    assert!(v.get("int8").is_none() && v["streams"].as_array().unwrap().is_empty());
    // Many streams at once, and the int8 copy beside the weights as stored.
    let v = json(&["bench", "infer", "--checkpoint", TINY, "--frames", "100", "--streams", "1,3", "--int8", "--json"]);
    for rows in [&v, &v["int8"], &v["as_trained"]] {
        let streams = rows["streams"].as_array().unwrap();
        assert_eq!(streams.iter().map(|r| r["count"].as_u64().unwrap()).collect::<Vec<_>>(), vec![1, 3]);
        for r in streams {
            assert!(r["frames_per_s"].as_f64().unwrap() > 0.0, "{r}");
            assert!(r["step_ms"]["p99"].as_f64().unwrap() >= r["step_ms"]["median"].as_f64().unwrap(), "{r}");
        }
        assert!(rows["causal_latency_ms"]["median"].as_f64().unwrap() > 0.0);
    }
    // A checkpoint run with more steps than it was trained with is timed as run and, beside it, as trained.
    let dir = tempfile::tempdir().unwrap();
    let tiny = std::path::Path::new(TINY);
    std::fs::copy(tiny.join("weights.safetensors"), dir.path().join("weights.safetensors")).unwrap();
    let mut config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tiny.join("config.json")).unwrap()).unwrap();
    let trained = config["sizes"]["iterations"].as_u64().unwrap();
    config["inference_iterations"] = serde_json::json!(trained + 1);
    config["complete_iterations"] = serde_json::json!(trained + 2);
    std::fs::write(dir.path().join("config.json"), config.to_string()).unwrap();
    let v = json(&["bench", "infer", "--checkpoint", dir.path().to_str().unwrap(), "--frames", "30", "--json"]);
    assert_eq!((v["lgd_steps"].as_u64(), v["complete_steps"].as_u64()), (Some(trained + 1), Some(trained + 2)), "{v}");
    let t = &v["as_trained"];
    assert_eq!((t["lgd_steps"].as_u64(), t["complete_steps"].as_u64()), (Some(trained), Some(trained)), "{t}");
    let (ok, _, err) = empose(&["bench", "infer", "--checkpoint", TINY, "--frames", "100", "--streams", "0"]);
    assert!(!ok && err.contains("--streams 0") && !err.contains("panicked"), "{err}");
    for few in ["0", "9"] {
        let (ok, _, err) = empose(&["bench", "infer", "--checkpoint", TINY, "--frames", few]);
        assert!(!ok && err.contains(&format!("--frames {few}")) && !err.contains("panicked"), "{err}");
    }
}

#[test]
fn bench_json_reports_both_paths_and_thread_counts() {
    let v = json(&["bench", "body", "--frames", "500", "--json"]);
    for path in ["full", "estimator"] {
        let f = &v[path]["figures"];
        assert!(f["single_thread_frames_per_s"].as_f64().unwrap() > 0.0, "{v}");
        assert!(f["all_threads_frames_per_s"].as_f64().unwrap() > 0.0, "{v}");
    }
}

#[cfg(not(feature = "train"))]
#[test]
fn train_in_a_build_without_training_says_how_to_build_it() {
    for args in [&["train", "--arch", "lgd-rnn", "--steps", "3"][..], &["train", "--help"]] {
        let (ok, _, err) = empose(args);
        assert!(!ok && err.contains("--features train") && err.contains("install-libtorch.sh"), "{err}");
    }
}

#[test]
fn eval_wears_the_sensor_subsets_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulated_recording(dir.path());
    let rec_s = rec.to_str().unwrap();
    let full = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--json"]);
    let three = "back,head,right_lower_arm";
    let v = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--sensors-worn", three, "--json"]);
    assert_eq!((v["sensors"].as_u64(), v["sensors_worn"].as_u64()), (Some(6), Some(3)), "{v}");
    // Sensors left off do not count as missing: the paper's protocol still scores.
    assert!(v["frames"].as_u64() >= full["frames"].as_u64() && full["frames"].as_u64() > Some(0), "{v}");
    assert!((0.0..0.1).contains(&v["missing_samples_frac"].as_f64().unwrap()), "what the tracker dropped: {v}");
    assert!((v["mpjpe_mm"].as_f64().unwrap() - full["mpjpe_mm"].as_f64().unwrap()).abs() > 1e-3, "{v}");
    // The same as a recording whose other sensors are never present.
    let mut r = empose_sensors::Recording::read(Path::new(rec_s)).unwrap();
    let s = r.sensors();
    for (k, m) in r.mask.iter_mut().enumerate() {
        *m &= three.split(',').any(|n| n == r.sensor_names[k % s]);
    }
    let masked = dir.path().join("three.npz");
    r.write(&masked).unwrap();
    let m = json(&["eval", "--checkpoint", TINY, "--data", masked.to_str().unwrap(), "--json"]);
    assert!(m["mpjpe_mm"].is_null(), "{m}");
    assert_eq!(m["all_frames"]["mpjpe_mm"], v["all_frames"]["mpjpe_mm"], "{m} {v}");
    // Random subsets: the size asked, the same for the same seed, other for another.
    let random = |seed: &str| {
        json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--random-sensors", "4", "--seed", seed, "--json"])
    };
    let (a, b) = (random("0"), random("0"));
    assert_eq!(a["sensors_worn"], 4);
    assert_eq!(a["mpjpe_mm"], b["mpjpe_mm"]);
    assert!((1..6).map(|k| random(&k.to_string())["mpjpe_mm"].clone()).any(|m| m != a["mpjpe_mm"]));
    for (flag, value, says) in [
        ("--sensors-worn", "back,tail", "'tail'"),
        ("--sensors-worn", "head,left_lower_arm", "'back'"),
        ("--random-sensors", "9", "9 sensors out of 6"),
    ] {
        let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", rec_s, flag, value]);
        assert!(!ok && err.contains(flag) && err.contains(says) && !err.contains("panicked"), "{err}");
    }
}

#[test]
fn a_checkpoint_trained_on_subsets_takes_a_recording_that_lacks_sensors() {
    let dir = tempfile::tempdir().unwrap();
    // Four of the checkpoint's six sensors, from the built-in placement table.
    let table = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/sensors/empose-open.toml"));
    let table = table.unwrap();
    let mut blocks = table.split("[[sensor]]");
    let mut four = blocks.next().unwrap().to_string();
    for b in blocks.filter(|b| {
        ["back", "head", "right_lower_arm", "left_lower_leg"].iter().any(|n| b.contains(&format!("\"{n}\"")))
    }) {
        four += "[[sensor]]";
        four += b;
    }
    let placement = dir.path().join("four.toml");
    std::fs::write(&placement, four).unwrap();
    let rec = dir.path().join("four.npz");
    let args = ["simulate", "--motion", DEMO_CLIP, "--sensors", placement.to_str().unwrap(), "--em", "--out"];
    json(&[&args[..], &[rec.to_str().unwrap(), "--json"]].concat());
    let rec_s = rec.to_str().unwrap();
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", rec_s]);
    assert!(!ok && err.contains("no sensor 'right_lower_leg'") && err.contains("--subsets"), "{err}");
    // The same weights, marked as trained on subsets.
    let ckpt = dir.path().join("any");
    std::fs::create_dir(&ckpt).unwrap();
    std::fs::copy(Path::new(TINY).join("weights.safetensors"), ckpt.join("weights.safetensors")).unwrap();
    let mut config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(Path::new(TINY).join("config.json")).unwrap()).unwrap();
    config["training"]["augment"] = serde_json::json!({"subsets": 3});
    std::fs::write(ckpt.join("config.json"), config.to_string()).unwrap();
    let ckpt_s = ckpt.to_str().unwrap();
    let v = json(&["eval", "--checkpoint", ckpt_s, "--data", rec_s, "--json"]);
    assert!(v["mpjpe_mm"].as_f64().unwrap().is_finite() && v["frames"].as_u64() > Some(0), "{v}");
    assert_eq!((v["sensors"].as_u64(), v["sensors_worn"].as_u64()), (Some(6), Some(4)), "{v}");
    let out = dir.path().join("est.npz");
    let i = json(&["infer", "--checkpoint", ckpt_s, "--input", rec_s, "--out", out.to_str().unwrap(), "--json"]);
    assert!(i["frames"].as_u64() > Some(100), "{i}");
}
