//! `empose fit`, `eval --method` and `empose prior`: the optimisation baselines
//! on a recording, scored by the same code as a checkpoint, and the prior they
//! learn from a motion directory.

use std::path::Path;

mod common;
use common::{empose, json, simulated_recording, DEMO_CLIP, TINY};

#[test]
fn fit_writes_a_clip_and_scores_as_eval_does() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulated_recording(dir.path());
    let rec_s = rec.to_str().unwrap();
    let out = dir.path().join("fitted.npz");
    let out_s = out.to_str().unwrap();
    let f = json(&["fit", "--input", rec_s, "--method", "pos-ori", "--out", out_s, "--json"]);
    let mpjpe = f["mpjpe_mm"].as_f64().unwrap();
    // A body fitted to 12 EM sensors of a walk: centimetres, not the ~200 mm of a rest pose.
    assert!(mpjpe > 1.0 && mpjpe < 50.0, "pos-ori MPJPE {mpjpe}: {f}");
    assert!(f["frames_per_s"].as_f64().unwrap() > 0.0);
    let info = json(&["motion", "info", out_s, "--json"]);
    assert_eq!(info["frames"], f["frames"], "{info}");
    // The same recording through `eval --method`: the same poses, the same scores.
    let e = json(&["eval", "--method", "pos-ori", "--data", rec_s, "--json"]);
    assert!((e["mpjpe_mm"].as_f64().unwrap() - mpjpe).abs() < 1e-9, "{e} vs {f}");
    assert_eq!(e["arch"], "pos-ori");
    assert_eq!(e["causal"], true);
    // Positions alone do worse than positions and orientations on the same sensors.
    let p = json(&["eval", "--method", "pos-only", "--data", rec_s, "--json"]);
    assert!(p["mpjpe_mm"].as_f64().unwrap() > mpjpe, "pos-only {p} vs pos-ori {mpjpe}");
    // Every frame refined from a checkpoint's causal estimate (the tiny 6-sensor one).
    let r = json(&["eval", "--method", "pos-ori", "--sensors", "6", "--init", TINY, "--data", rec_s, "--json"]);
    assert_eq!(r["arch"], "lgd-rnn+pos-ori");
    let tiny = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--json"]);
    let (refined, start) = (r["mpjpe_mm"].as_f64().unwrap(), tiny["mpjpe_mm"].as_f64().unwrap());
    assert!(refined < start, "the fit improves its start: {refined} vs the tiny checkpoint's {start}");
    // An existing output is kept unless asked.
    let (ok, _, err) = empose(&["fit", "--input", rec_s, "--method", "pos-ori", "--out", out_s]);
    assert!(!ok && err.contains("fitted.npz"), "{err}");
}

#[test]
fn bad_methods_settings_and_priors_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulated_recording(dir.path());
    let rec_s = rec.to_str().unwrap();
    let (ok, _, err) = empose(&["fit", "--input", rec_s, "--method", "lbfgs"]);
    assert!(!ok && err.contains("'lbfgs'") && err.contains("pos-ori or pos-only"), "{err}");
    let (ok, _, err) = empose(&["fit", "--input", rec_s, "--method", "pos-ori", "--position-sigma", "0"]);
    assert!(!ok && err.contains("--position-sigma"), "{err}");
    let not_prior = dir.path().join("prior.safetensors");
    std::fs::write(&not_prior, b"no tensors here").unwrap();
    let (ok, _, err) =
        empose(&["fit", "--input", rec_s, "--method", "pos-ori", "--prior", not_prior.to_str().unwrap()]);
    assert!(!ok && err.contains("prior.safetensors"), "{err}");
    let (ok, _, err) = empose(&["fit", "--input", rec_s, "--method", "pos-ori", "--sensors", "12", "--init", TINY]);
    assert!(!ok && err.contains("--init") && err.contains("not the fitted ones"), "{err}");
    let (ok, _, err) = empose(&["eval", "--data", rec_s]);
    assert!(!ok && err.contains("--checkpoint") && err.contains("--method"), "{err}");
    // A fit option with a checkpoint would be ignored: refused by name instead.
    for option in [["--sensors", "6"], ["--prior-weight", "0.5"], ["--init", TINY]] {
        let (ok, _, err) = empose(&[&["eval", "--checkpoint", TINY, "--data", rec_s][..], &option[..]].concat());
        assert!(!ok && err.contains(option[0]) && err.contains("--method"), "{option:?}: {err}");
    }
}

#[test]
fn prior_learns_from_a_motion_directory_and_fit_uses_it() {
    let dir = tempfile::tempdir().unwrap();
    let bvh = dir.path().join("bvh");
    std::fs::create_dir_all(&bvh).unwrap();
    // Four copies of the demo walk: whatever the split by name, some are training clips.
    for name in ["walk_a", "walk_b", "walk_c", "walk_d"] {
        let out = bvh.join(format!("{name}.bvh"));
        let (ok, _, err) = empose(&["motion", "export", DEMO_CLIP, "--out", out.to_str().unwrap()]);
        assert!(ok, "{err}");
    }
    let motion = dir.path().join("motion");
    let (ok, _, err) = empose(&["motion", "import", bvh.to_str().unwrap(), "--out", motion.to_str().unwrap()]);
    assert!(ok, "{err}");
    let prior = dir.path().join("p.safetensors");
    let prior_s = prior.to_str().unwrap();
    let motion_s = motion.to_str().unwrap();
    let v = json(&["prior", "--data", motion_s, "--out", prior_s, "--components", "2", "--frames", "400", "--json"]);
    assert!(v["poses"].as_u64().unwrap() >= 100, "{v}");
    assert!(Path::new(prior_s).exists());
    let (ok, _, err) = empose(&["prior", "--data", motion_s, "--out", prior_s, "--components", "2"]);
    assert!(!ok && err.contains("p.safetensors"), "an existing prior is kept: {err}");
    let rec = simulated_recording(dir.path());
    let f = json(&["fit", "--input", rec.to_str().unwrap(), "--method", "pos-ori", "--prior", prior_s, "--json"]);
    assert!(f["mpjpe_mm"].as_f64().unwrap() < 50.0, "{f}");
}

#[test]
fn a_checkpoints_refit_runs_in_eval_and_infer_and_can_be_left_out() {
    let dir = tempfile::tempdir().unwrap();
    let rec = simulated_recording(dir.path());
    let rec_s = rec.to_str().unwrap();
    // The tiny checkpoint with a refit in its sidecar.
    let ck = dir.path().join("tiny-refit");
    std::fs::create_dir(&ck).unwrap();
    let tiny = Path::new(TINY);
    std::fs::copy(tiny.join("weights.safetensors"), ck.join("weights.safetensors")).unwrap();
    let mut config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tiny.join("config.json")).unwrap()).unwrap();
    config["refit"] = serde_json::json!({"position_mm": 60, "orientation_deg": 30, "anchor_deg": 2, "anchor_mm": 4});
    std::fs::write(ck.join("config.json"), config.to_string()).unwrap();
    let ck_s = ck.to_str().unwrap();
    let by_hand = ["--refit-mm", "60", "--refit-deg", "30", "--anchor-deg", "2", "--anchor-mm", "4"];
    let fit_args = [&["--method", "pos-ori", "--sensors", "6", "--init", TINY][..], &by_hand[..]].concat();
    // eval runs the sidecar's refit: the scores of the same refinement asked for by hand.
    let with = json(&["eval", "--checkpoint", ck_s, "--data", rec_s, "--causal", "--json"]);
    let hand = json(&[&["eval", "--data", rec_s, "--json"][..], &fit_args[..]].concat());
    let mpjpe = |v: &serde_json::Value| v["mpjpe_mm"].as_f64().unwrap();
    assert!((mpjpe(&with) - mpjpe(&hand)).abs() < 1e-9, "{with} vs {hand}");
    let fitted = with["fitted_frames_frac"].as_f64().unwrap();
    assert!(fitted > 0.0 && fitted < 1.0 && with["fitted_frames_frac"] == hand["fitted_frames_frac"], "{with}");
    // --no-refit is the learned estimate alone, as without a refit in the sidecar.
    let alone = json(&["eval", "--checkpoint", ck_s, "--data", rec_s, "--causal", "--no-refit", "--json"]);
    let plain = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--causal", "--json"]);
    assert_eq!(mpjpe(&alone), mpjpe(&plain));
    assert!(alone["fitted_frames_frac"].is_null() && mpjpe(&alone) != mpjpe(&with), "{alone}");
    // infer writes the refined poses (those of `fit --init`), and with --no-refit the learned ones.
    let poses = |args: &[&str], name: &str| {
        let out = dir.path().join(name);
        let v = json(&[args, &["--out", out.to_str().unwrap(), "--json"][..]].concat());
        if args[0] == "infer" {
            // infer says whether, and how much, it refitted.
            assert_eq!(v["fitted_frames_frac"].is_null(), args.contains(&"--no-refit") || args.contains(&TINY), "{v}");
        }
        empose_motion::MotionClip::read(&out).unwrap().poses
    };
    let inferred = poses(&["infer", "--checkpoint", ck_s, "--input", rec_s, "--causal"], "inferred.npz");
    let refined = poses(&[&["fit", "--input", rec_s][..], &fit_args[..]].concat(), "refined.npz");
    assert_eq!(inferred, refined);
    let learned = poses(&["infer", "--checkpoint", ck_s, "--input", rec_s, "--causal", "--no-refit"], "learned.npz");
    assert_eq!(learned, poses(&["infer", "--checkpoint", TINY, "--input", rec_s, "--causal"], "tiny.npz"));
    assert_ne!(learned, inferred);
    // A refit that is not a positive number is refused, naming the field.
    config["refit"]["anchor_mm"] = serde_json::json!(0);
    std::fs::write(ck.join("config.json"), config.to_string()).unwrap();
    let (ok, _, err) = empose(&["eval", "--checkpoint", ck_s, "--data", rec_s]);
    assert!(!ok && err.contains("config.json") && err.contains("refit.anchor_mm = 0"), "{err}");
    // The sidecar's prior weight, persistence and easing are those of the flags, and they change the refit.
    config["refit"] = serde_json::json!({"position_mm": 60, "orientation_deg": 30, "anchor_deg": 2, "anchor_mm": 4,
        "prior_weight": 0.03, "persistence_frames": 2, "easing_frames": 4});
    std::fs::write(ck.join("config.json"), config.to_string()).unwrap();
    let set = json(&["eval", "--checkpoint", ck_s, "--data", rec_s, "--causal", "--json"]);
    let more = ["--prior-weight", "0.03", "--refit-frames", "2", "--refit-ease-frames", "4"];
    let hand = json(&[&["eval", "--data", rec_s, "--json"][..], &fit_args[..], &more[..]].concat());
    assert!((mpjpe(&set) - mpjpe(&hand)).abs() < 1e-9, "{set} vs {hand}");
    assert!(set["fitted_frames_frac"] == hand["fitted_frames_frac"] && mpjpe(&set) != mpjpe(&with), "{set}");
    let (ok, _, err) = empose(&[&["fit", "--input", rec_s][..], &fit_args[..], &["--refit-frames", "0"][..]].concat());
    assert!(!ok && err.contains("--refit-frames must be 1 to 1000, found 0"), "{err}");
    let bad = ["--refit-ease-frames", "0"];
    let (ok, _, err) = empose(&[&["fit", "--input", rec_s][..], &fit_args[..], &bad[..]].concat());
    assert!(!ok && err.contains("--refit-ease-frames must be a positive number of frames, found 0"), "{err}");
}
