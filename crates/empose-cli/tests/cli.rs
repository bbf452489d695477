//! The command contract: `--json` output of each command, the OBJ export round
//! trip, and clear errors for bad arguments.

use std::path::Path;

use empose_body::mesh::parse_obj;
use empose_body::{pose_body, BodyModel, Pose, Vec3};
mod common;
use common::{empose, json};

#[test]
fn body_info_json() {
    let v = json(&["body", "info", "--json"]);
    assert_eq!(v["vertices"], 13348);
    assert_eq!(v["faces"], 26692);
    assert_eq!(v["shape_dims"], 10);
    assert_eq!(v["up_axis"], "y");
    let joints = v["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 31);
    assert_eq!(joints[0]["name"], "Hips");
    assert!(joints[0]["parent"].is_null());
    assert_eq!(joints[2]["parent"], "LHipJoint");
    let h = v["height_m"].as_f64().unwrap();
    assert!((1.5..2.0).contains(&h));
}

#[test]
fn sensors_show_json() {
    for (preset, n) in [("12", 12), ("6", 6)] {
        let v = json(&["sensors", "show", "--preset", preset, "--json"]);
        let s = v["sensors"].as_array().unwrap();
        assert_eq!(s.len(), n);
        assert_eq!(s[0]["name"], "back");
        let r = &s[1]["rotation"];
        // Columns are orthonormal.
        let col = |c: usize| Vec3::new(r[0][c].as_f64().unwrap(), r[1][c].as_f64().unwrap(), r[2][c].as_f64().unwrap());
        assert!((col(0).norm() - 1.0).abs() < 1e-9 && col(0).dot(&col(2)).abs() < 1e-9);
        assert_eq!(s[0]["position"].as_array().unwrap().len(), 3);
    }
    let (ok, _, err) = empose(&["sensors", "show", "--preset", "/nonexistent.toml"]);
    assert!(!ok && err.contains("/nonexistent.toml") && err.contains("expected 6, 12"), "{err}");
}

#[test]
fn obj_export_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("posed.obj");
    let out_s = out.to_str().unwrap();
    let (ok, _, err) = empose(&[
        "body",
        "export",
        "--out",
        out_s,
        "--shape",
        "1.0,-0.5",
        "--pose",
        "LeftForeArm=-1.2,0,0",
        "--pose",
        "Hips=0,0.5,0",
    ]);
    assert!(ok, "{err}");
    let mesh = parse_obj(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let model = BodyModel::open_default();
    let mut pose = Pose::rest(&model);
    pose.betas[0] = 1.0;
    pose.betas[1] = -0.5;
    pose.rotations[model.joint("LeftForeArm").unwrap()] = Vec3::new(-1.2, 0.0, 0.0);
    pose.rotations[0] = Vec3::new(0.0, 0.5, 0.0);
    let posed = pose_body(&model, &pose);
    assert_eq!(mesh.objects.len(), 13);
    assert_eq!(mesh.objects[0], ("body".to_string(), 0, model.num_vertices()));
    assert!(mesh.objects[1].0.starts_with("sensor_back"));
    for (a, b) in posed.vertices.iter().zip(&mesh.vertices) {
        assert!((a - b).norm() < 2e-6);
    }
    assert_eq!(&mesh.faces[..model.faces.len()], &model.faces[..]);
    // Existing files are not overwritten without --force.
    let (ok, _, err) = empose(&["body", "export", "--out", out_s]);
    assert!(!ok && err.contains("--force"), "{err}");
    let (ok, _, _) = empose(&["body", "export", "--out", out_s, "--force", "--tpose", "--sensors", "none"]);
    assert!(ok);
    assert_eq!(parse_obj(&std::fs::read_to_string(&out).unwrap()).unwrap().objects.len(), 1);
}

#[test]
fn bad_arguments_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.obj");
    let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--pose", "Elbow=1,2,3"]);
    assert!(!ok && err.contains("no joint 'Elbow'"), "{err}");
    let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--shape", "1,x"]);
    assert!(!ok && err.contains("'x'"), "{err}");
    let (ok, _, err) = empose(&["body", "info", "--model", "/nonexistent/model.npz"]);
    assert!(!ok && err.contains("/nonexistent/model.npz"), "{err}");
    for bad in ["1,nan", "inf"] {
        let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--shape", bad]);
        assert!(!ok && err.contains("--shape") && err.contains("not a finite number"), "{err}");
    }
    let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--pose", "LeftArm=0,nan,0"]);
    assert!(!ok && err.contains("--pose") && err.contains("'nan'"), "{err}");
    assert!(!out.exists());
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

const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../empose-model/tests/data/tiny-lgd-rnn");
const DEMO_CLIP: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/motion/demo-walk.npz");

/// The demo walk worn by a random subject with 12 EM sensors, as `dir/rec.npz`.
fn simulated_recording(dir: &Path) -> std::path::PathBuf {
    let rec = dir.join("rec.npz");
    let args = ["simulate", "--motion", DEMO_CLIP, "--sensors", "12", "--subject", "random", "--em", "--out"];
    json(&[&args[..], &[rec.to_str().unwrap(), "--json"]].concat());
    rec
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
    // Causal streaming scores the same as the offline pass.
    let c = json(&["eval", "--checkpoint", TINY, "--data", rec_s, "--causal", "--json"]);
    assert!((c["mpjpe_mm"].as_f64().unwrap() - v["mpjpe_mm"].as_f64().unwrap()).abs() < 1e-6);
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
    // A recording at another rate than the checkpoint's is refused, naming both.
    let fast = dir.path().join("fast.npz");
    let (ok, _, err) = empose(&[
        "simulate",
        "--motion",
        DEMO_CLIP,
        "--sensors",
        "12",
        "--fps",
        "120",
        "--out",
        fast.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", fast.to_str().unwrap()]);
    assert!(!ok && err.contains("fast.npz") && err.contains("120.00 frames/s") && err.contains("runs at 60"), "{err}");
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
    // A sensor never present: the paper's protocol has nothing to score, and says so.
    let mut r = empose_sensors::Recording::read(Path::new(rec_s)).unwrap();
    let s = r.sensors();
    let back = r.sensor_names.iter().position(|n| n == "back").unwrap();
    (0..r.frames()).for_each(|f| r.mask[f * s + back] = false);
    let masked = dir.path().join("masked.npz");
    r.write(&masked).unwrap();
    let (ok, _, err) = empose(&["eval", "--checkpoint", TINY, "--data", masked.to_str().unwrap()]);
    assert!(!ok && err.contains("no frame has every sensor present"), "{err}");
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

fn bandai(name: &str) -> Option<std::path::PathBuf> {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/bandai-namco/dataset-2/data")
        .join(name);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: needs ../shared/data/bandai-namco ({name} not present)");
        None
    }
}

#[test]
fn bandai_walk_imports_with_natural_bodies_and_round_trips_through_bvh() {
    let Some(src) = bandai("dataset-2_walk_feminine_002.bvh.gz") else { return };
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("walk.npz");
    let v = json(&["motion", "import", src.to_str().unwrap(), "--out", clip.to_str().unwrap(), "--json"]);
    let item = &v["imported"][0];
    assert_eq!(item["frames_in"], 255);
    assert_eq!(item["frames_out"], 509, "30 -> 60 fps");
    // Limbs follow the source's bones; the trunk and feet keep natural frames, so
    // their bones point where this rig puts its joints (10.1° mean over Bandai).
    let mean = item["retarget_mean_deg"].as_f64().unwrap();
    assert!(mean <= 12.0, "retarget mean {mean} deg");
    let info = json(&["motion", "info", clip.to_str().unwrap(), "--json"]);
    assert_eq!(
        (info["frames"].as_u64(), info["fps"].as_f64(), info["joints"].as_u64()),
        (Some(509), Some(60.0), Some(31))
    );
    assert!((info["duration_s"].as_f64().unwrap() - 509.0 / 60.0).abs() < 1e-9);

    // Natural bodies: the reference pose is a T-pose, the motion inside the anatomical limits.
    assert!(item["reference_max_deg"].as_f64().unwrap() <= 10.0, "{item}");
    assert!(item["outside_limits_frac"].as_f64().unwrap() < 0.01, "{item}");

    // Export as BVH on the model's skeleton and re-import it with the automatic
    // map (the model's own skeleton, referenced to its T-pose): the clip comes back.
    let bvh = dir.path().join("walk.bvh");
    let (ok, _, err) = empose(&["motion", "export", clip.to_str().unwrap(), "--out", bvh.to_str().unwrap()]);
    assert!(ok, "{err}");
    let model = BodyModel::open_default();
    let back = dir.path().join("back.npz");
    let v = json(&["motion", "import", bvh.to_str().unwrap(), "--out", back.to_str().unwrap(), "--json"]);
    assert_eq!(v["imported"][0]["map"], "empose-open", "{v}");
    assert!(v["imported"][0]["retarget_max_deg"].as_f64().unwrap() < 0.01, "{v}");
    let a = empose_motion::MotionClip::read(&clip).unwrap();
    let b = empose_motion::MotionClip::read(&back).unwrap();
    assert_eq!(a.frames(), b.frames());
    for f in (0..a.frames()).step_by(25) {
        let pose = |c: &empose_motion::MotionClip| {
            let mut p = Pose::rest(&model);
            p.rotations.copy_from_slice(c.frame(f));
            p.trans = c.trans[f];
            pose_body(&model, &p).joints
        };
        let (ja, jb) = (pose(&a), pose(&b));
        let worst = ja.iter().zip(&jb).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
        assert!(worst < 1e-4, "frame {f}: joints differ by {worst} m");
        for (j, (x, y)) in a.frame(f).iter().zip(b.frame(f)).enumerate() {
            let d = empose_body::rotation::log(
                &(empose_body::rotation::exp(x).transpose() * empose_body::rotation::exp(y)),
            )
            .norm();
            assert!(d < 1e-4, "frame {f} joint {j}: rotations {d} rad apart");
        }
    }
}

#[test]
fn motion_errors_are_clear() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.bvh");
    std::fs::write(&bad, "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\nMOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3\n").unwrap();
    let (ok, _, err) =
        empose(&["motion", "import", bad.to_str().unwrap(), "--out", dir.path().join("o").to_str().unwrap()]);
    assert!(!ok && err.contains("bad.bvh") && err.contains("declares 2 frames"), "{err}");
    let (ok, _, err) = empose(&["motion", "info", "/nonexistent/clip.npz"]);
    assert!(!ok && err.contains("/nonexistent/clip.npz"), "{err}");
    // Each cause once; a folder where a file is expected says so.
    let (ok, _, err) = empose(&["motion", "info", "/nonexistent/clip.npz"]);
    assert!(!ok && err.matches("No such file").count() == 1, "{err}");
    let (ok, _, err) = empose(&["motion", "info", dir.path().to_str().unwrap()]);
    assert!(!ok && err.contains("is a folder, not an .npz file") && !err.contains("os error 22"), "{err}");
    let (ok, _, err) =
        empose(&["motion", "import", bad.to_str().unwrap(), "--out", dir.path().join("o2").to_str().unwrap()]);
    assert!(!ok && err.matches("declares 2 frames").count() == 1, "{err}");
    // Two inputs into one .npz: refused, and no folder named o.npz appears.
    let out = dir.path().join("o.npz");
    let (ok, _, err) =
        empose(&["motion", "import", bad.to_str().unwrap(), bad.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(!ok && err.contains("pass an output folder") && !out.exists(), "{err}");
    let (ok, _, err) = empose(&["simulate", "--motion", DEMO_CLIP, "--sensors", "7", "--out", "x.npz"]);
    assert!(!ok && err.contains("sensors '7'") && !err.contains("--preset"), "{err}");
}

#[test]
fn built_in_joint_maps_name_real_model_joints() {
    let model = BodyModel::open_default();
    for (name, text) in empose_motion::retarget::BUILTIN_MAPS {
        let map = empose_motion::JointMap::parse(text, name).unwrap();
        for target in map.joints.values() {
            assert!(model.joint(target).is_some(), "map {name}: target joint '{target}' is not in the open model");
        }
        assert!(map.joints.values().any(|t| t == "Hips"), "map {name} drives the root");
    }
}

#[test]
fn z_up_sources_in_other_units_land_upright() {
    // The open model's own T-pose motion written Z-up in centimetres: after
    // retargeting, the model stands upright at the same place.
    let model = BodyModel::open_default();
    let target = {
        let reference = model.tpose.as_ref().unwrap().iter().map(empose_body::rotation::exp).collect();
        empose_motion::TargetSkeleton {
            names: model.joint_names.clone(),
            parents: model.parents.clone(),
            rest_joints: model.shaped_joints(&[0.0; 10]),
            reference,
            up_axis: 1,
        }
    };
    let frames = 3;
    let tpose = model.tpose.clone().unwrap();
    let clip = empose_motion::MotionClip {
        joint_names: model.joint_names.clone(),
        poses: (0..frames).flat_map(|_| tpose.clone()).collect(),
        trans: (0..frames).map(|f| Vec3::new(0.1 * f as f64, 0.9, 0.0)).collect(),
        betas: vec![],
        fps: 30.0,
        source: "t".into(),
        retarget_deg: None,
        retarget_check: None,
    };
    // Y-up metres -> Z-up centimetres: (x, y, z) -> 100 (x, -z, y).
    let to_z = empose_body::Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0);
    let mut bvh = empose_motion::bvh_from_clip(&clip, &target.parents, &target.rest_joints);
    for j in &mut bvh.joints {
        j.offset = to_z * j.offset * 100.0;
    }
    let c = bvh.channel_count();
    for f in 0..frames {
        // Root position channels, and every rotation in the new basis: R -> C R C^T.
        let row = &mut bvh.values[f * c..(f + 1) * c];
        let p = to_z * Vec3::new(row[0], row[1], row[2]) * 100.0;
        row[..3].copy_from_slice(&[p.x, p.y, p.z]);
        for (j, r) in clip.frame(f).iter().enumerate() {
            let k = if j == 0 { 3 } else { 6 + 3 * (j - 1) };
            let m = to_z * empose_body::rotation::exp(r) * to_z.transpose();
            let (z, x, y) = empose_body::rotation::to_euler_zxy(&m);
            row[k..k + 3].copy_from_slice(&[z.to_degrees(), x.to_degrees(), y.to_degrees()]);
        }
    }
    let map = empose_motion::JointMap::parse(
        &format!(
            "name = \"z\"\nunits = 0.01\nup = \"z\"\n[reference]\npose = \"frame\"\nframe = 0\n[joints]\n{}",
            model.joint_names.iter().map(|n| format!("{n} = \"{n}\"\n")).collect::<String>()
        ),
        "z",
    )
    .unwrap();
    let r = empose_motion::Retargeter::new(&bvh, &map, &target).unwrap();
    let (out, q) = r.run(&bvh, "z", None);
    assert!(q.max_deg < 1e-3, "{q:?}");
    for f in 0..frames {
        assert!((out.trans[f] - clip.trans[f]).norm() < 1e-6, "frame {f}: {:?} vs {:?}", out.trans[f], clip.trans[f]);
        for (a, b) in out.frame(f).iter().zip(clip.frame(f)) {
            assert!((empose_body::rotation::exp(a) - empose_body::rotation::exp(b)).norm() < 1e-6);
        }
    }
}

#[test]
fn simulate_and_accuracy_json() {
    let dir = tempfile::tempdir().unwrap();
    let clip = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    let out = dir.path().join("sim.npz");
    let v = json(&[
        "simulate",
        "--motion",
        clip.to_str().unwrap(),
        "--sensors",
        "6",
        "--subject",
        "random",
        "--em",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--json",
    ]);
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
    let v = json(&["simulate", "--motion", clip.to_str().unwrap(), "--out", ideal.to_str().unwrap(), "--json"]);
    assert!(v["sensors"].as_array().unwrap().iter().all(|s| s["median_pos_mm"] == 0.0 && s["dropped_frac"] == 0.0));
    let again = dir.path().join("sim2.npz");
    json(&[
        "simulate",
        "--motion",
        clip.to_str().unwrap(),
        "--sensors",
        "6",
        "--subject",
        "random",
        "--em",
        "--seed",
        "3",
        "--out",
        again.to_str().unwrap(),
        "--json",
    ]);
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
    use empose_body::rotation;
    let m = BodyModel::open_default();
    let t = m.tpose.clone().unwrap();
    let (mut poses, mut trans) = (Vec::new(), Vec::new());
    for f in 0..300 {
        let time = f as f64 / 60.0;
        let a = if time < 0.5 { 0.0 } else { ((time - 0.5) * 1.5).sin() };
        let mut p = t.clone();
        let mut set = |n: &str, v: Vec3| {
            let j = m.joint(n).unwrap();
            p[j] = rotation::log(&(rotation::exp(&p[j]) * rotation::exp(&v)));
        };
        set("LeftArm", Vec3::new(0.0, 0.6 * a, 0.8 * a));
        set("RightArm", Vec3::new(0.0, -0.6 * a, -0.8 * a));
        set("LeftForeArm", Vec3::new(0.0, 0.9 * a.abs(), 0.0));
        set("RightForeArm", Vec3::new(0.0, -0.9 * a.abs(), 0.0));
        set("LeftUpLeg", Vec3::new(-0.7 * a.max(0.0), 0.0, 0.2 * a));
        set("RightUpLeg", Vec3::new(0.7 * a.min(0.0), 0.0, -0.2 * a));
        set("LeftLeg", Vec3::new(0.9 * a.max(0.0), 0.0, 0.0));
        set("RightLeg", Vec3::new(-0.9 * a.min(0.0), 0.0, 0.0));
        set("Spine", Vec3::new(0.2 * a, 0.3 * a, 0.0));
        set("Neck", Vec3::new(0.3 * a, 0.4 * a, 0.0));
        poses.extend(p);
        trans.push(Vec3::new(0.0, 0.9, 0.0));
    }
    let clip = empose_motion::MotionClip {
        joint_names: m.joint_names.clone(),
        poses,
        trans,
        betas: vec![],
        fps: 60.0,
        source: "ROM".into(),
        retarget_deg: None,
        retarget_check: None,
    };
    let dir = tempfile::tempdir().unwrap();
    let clip_path = dir.path().join("rom.npz");
    clip.write(&clip_path).unwrap();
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
    let rec = simulated_recording(dir.path());
    let r = empose_sensors::Recording::read(&rec).unwrap();
    let clean = as_empose_files(&r, dir.path());
    let back = empose_sensors::Recording::open(&clean).unwrap();
    assert_eq!((back.frames(), back.sensor_names.len()), (r.frames(), 12));
    assert!(back.offsets.is_some(), "the offsets file beside it is read");
    // The same readings and offsets: the same estimate as from the original file.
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
    }
    let (pa, pb) = (empose_motion::MotionClip::read(&a).unwrap(), empose_motion::MotionClip::read(&b).unwrap());
    let worst = pa.poses.iter().zip(&pb.poses).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!(worst < 1e-6, "{worst}");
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
