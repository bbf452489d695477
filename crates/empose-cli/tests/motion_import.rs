//! Retargeting that gets twist right, checked where it can fail: the anatomical
//! limits see a twisted neck and a backwards knee; the old Bandai map (calibrated
//! in Bandai's degenerate zero pose) fails the checks and the shipped one passes;
//! the CMU clips on the Character Creator rig import through their map; a folder
//! with a broken file still gets its manifest.

use std::path::{Path, PathBuf};

use empose_body::{pose_body, rotation, BodyModel, Mat3, Pose, Vec3};
use empose_motion::{JointLimits, TargetSkeleton};
use serde_json::Value;

mod common;
use common::{empose, json};

fn shared(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data").join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: needs ../shared/data/{rel}");
        None
    }
}

fn open_target() -> (BodyModel, TargetSkeleton) {
    let m = BodyModel::open_default();
    let reference = m.tpose.as_ref().unwrap().iter().map(rotation::exp).collect();
    let t = TargetSkeleton {
        names: m.joint_names.clone(),
        parents: m.parents.clone(),
        rest_joints: m.shaped_joints(&[0.0; 10]),
        reference,
        up_axis: 1,
    };
    (m, t)
}

#[test]
fn the_limits_pass_the_t_pose_and_catch_a_twisted_neck_and_a_backwards_knee() {
    let (_, t) = open_target();
    let limits = JointLimits::open_model(&t).unwrap();
    assert!(limits.len() >= 20, "both sides of every limb, the spine and the neck");
    assert!(limits.violations(&t.reference).is_empty(), "the T-pose is inside every limit");
    let with = |joint: &str, world_turn: Mat3| {
        // Turn `joint` by `world_turn` (T-pose world axes) with its parent held.
        let j = t.index(joint).unwrap();
        let (world, _) = t.pose(&t.reference, Vec3::zeros());
        let parent = world[t.parents[j].unwrap()];
        let mut local = t.reference.clone();
        local[j] = parent.transpose() * world_turn * parent * t.reference[j];
        limits.violations(&local).into_iter().map(|k| t.names[k].clone()).collect::<Vec<_>>()
    };
    let deg = |d: f64| d.to_radians();
    // The head turned sideways, as the old Bandai import had it (Neck +110°).
    assert_eq!(with("Neck", rotation::exp(&(Vec3::y() * deg(110.0)))), ["Neck"]);
    // A 60° look over the shoulder is a neck's range.
    assert!(with("Neck", rotation::exp(&(Vec3::y() * deg(60.0)))).is_empty());
    // Knee: 90° flexion is fine, 40° hyperextension is not; a thigh wrung by 160° is not.
    assert!(with("LeftLeg", rotation::exp(&(Vec3::x() * deg(90.0)))).is_empty());
    assert_eq!(with("LeftLeg", rotation::exp(&(Vec3::x() * deg(-40.0)))), ["LeftLeg"]);
    assert_eq!(with("RightLeg", rotation::exp(&(Vec3::x() * deg(-40.0)))), ["RightLeg"]);
    assert_eq!(with("RightUpLeg", rotation::exp(&(Vec3::y() * deg(160.0)))), ["RightUpLeg"]);
    // Elbow: flexes forward (palms down in the T-pose), never backwards.
    assert!(with("LeftForeArm", rotation::exp(&(Vec3::y() * deg(-100.0)))).is_empty());
    assert!(with("RightForeArm", rotation::exp(&(Vec3::y() * deg(100.0)))).is_empty());
    assert_eq!(with("LeftForeArm", rotation::exp(&(Vec3::y() * deg(60.0)))), ["LeftForeArm"]);
}

#[test]
fn a_joint_clamped_into_its_limits_lands_on_the_bound_it_crossed_and_keeps_the_rest() {
    let (_, t) = open_target();
    let limits = JointLimits::open_model(&t).unwrap();
    let (world, _) = t.pose(&t.reference, Vec3::zeros());
    // `joint` turned by `world_turn` (T-pose world axes) with its parent held.
    let local_of = |j: usize, world_turn: Mat3| {
        let parent = world[t.parents[j].unwrap()];
        parent.transpose() * world_turn * parent * t.reference[j]
    };
    let deg = |d: f64| d.to_radians();
    let foot = t.index("LeftFoot").unwrap();
    // The CMU conversion's foot: dorsiflexed 80° (the limit is 45°), with 10° of inversion.
    let folded = local_of(foot, rotation::exp(&(Vec3::x() * deg(-80.0))) * rotation::exp(&(Vec3::z() * deg(10.0))));
    assert!(limits.excess_deg(foot, &folded, 0.0).unwrap() > 30.0);
    let clamped = limits.clamp(foot, &folded).expect("outside, so moved");
    assert_eq!(limits.excess_deg(foot, &clamped, 0.0), Some(0.0));
    let mut pose = t.reference.clone();
    pose[foot] = clamped;
    assert!(limits.violations(&pose).is_empty());
    // Only as far as the bound: the dorsiflexion (swing about -X) ends at 45°, less the 0.01° margin.
    let swing_x = |m: &Mat3| {
        let mut pose = t.reference.clone();
        pose[foot] = *m;
        let r = limits.readings(&pose).find(|r| r.joint == foot).unwrap();
        r.st.swing.x.to_degrees()
    };
    assert!(swing_x(&folded) < -75.0, "{}", swing_x(&folded));
    assert!((swing_x(&clamped) + 45.0).abs() < 0.5, "{}", swing_x(&clamped));
    // Inside stays untouched; a twist past its range comes back to its end, the swing kept.
    assert!(limits.clamp(foot, &local_of(foot, rotation::exp(&(Vec3::x() * deg(-20.0))))).is_none());
    let arm = t.index("LeftArm").unwrap();
    let bone = (t.rest_joints[t.index("LeftForeArm").unwrap()] - t.rest_joints[arm]).normalize();
    let wrung = local_of(arm, rotation::exp(&(Vec3::z() * deg(-40.0))) * rotation::exp(&(bone * deg(170.0))));
    let back = limits.clamp(arm, &wrung).expect("a 170° twist is outside");
    let mut pose = t.reference.clone();
    pose[arm] = back;
    assert!(limits.violations(&pose).is_empty());
    let angle = |m: &Mat3| rotation::log(&(m * wrung.transpose())).norm().to_degrees();
    assert!(angle(&back) > 30.0, "the twist moved back into its range");
    // No joint without limits, and none that is not there.
    assert!(limits.clamp(t.index("Hips").unwrap(), &folded).is_none());
    assert!(limits.clamp(10_000, &folded).is_none());
}

#[test]
fn the_old_bandai_map_fails_the_twist_checks_and_the_shipped_one_passes() {
    let Some(src) = shared("bandai-namco/dataset-2/data/dataset-2_walk_normal_001.bvh.gz") else { return };
    let dir = tempfile::tempdir().unwrap();
    // The map as it was: the same joints, calibrated in Bandai's zero pose.
    let shipped = include_str!("../../../assets/maps/bandai-namco.toml");
    let joints = &shipped[shipped.find("[joints]").unwrap()..];
    let old = dir.path().join("old.toml");
    std::fs::write(&old, format!("name = \"old\"\nunits = 0.01\nup = \"y\"\n[reference]\npose = \"rest\"\n{joints}"))
        .unwrap();
    let import = |map: Option<&Path>, out: &str| {
        let out = dir.path().join(out);
        let mut args = vec!["motion", "import", src.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"];
        if let Some(m) = map {
            args.extend(["--map", m.to_str().unwrap()]);
        }
        json(&args)
    };
    let bad = import(Some(&old), "old.npz");
    let good = import(None, "new.npz");
    let field = |v: &Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    // The old map lays the bones *closer* to the source's directions (it bent
    // the trunk onto them): the direction figure cannot see what is wrong.
    let (bi, gi) = (&bad["imported"][0], &good["imported"][0]);
    assert!(field(bi, "retarget_mean_deg") < field(gi, "retarget_mean_deg"), "{bi} {gi}");
    assert!(field(&bad, "reference_max_deg") > 45.0, "{bad}");
    assert!(field(&bad, "outside_limits_frac") > 0.5, "{bad}");
    assert!(!bad["warnings"].as_array().unwrap().is_empty());
    assert!(field(&good, "reference_max_deg") <= 10.0, "{good}");
    assert!(field(&good, "outside_limits_frac") < 0.01, "{good}");
    assert!(good["warnings"].as_array().unwrap().is_empty(), "{good}");
}

#[test]
fn cmu_clips_on_the_character_creator_rig_import_through_their_map() {
    let Some(src) = shared("cmu-iclone/bvh/006_02.bvh.gz") else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nested/dir/dribble.npz");
    let v = json(&["motion", "import", src.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"]);
    let item = &v["imported"][0];
    assert_eq!(item["map"], "cc-base", "{item}");
    assert!(out.exists(), "--out a/b/x.npz creates a/b");
    assert!(item["reference_max_deg"].as_f64().unwrap() <= 10.0, "{item}");
    assert!(item["outside_limits_frac"].as_f64().unwrap() < 0.01, "{item}");
    // Joint angles follow the source's within what the rigs' geometry allows (measured 2.3° / 12.9°).
    assert!(item["joint_angle_mean_deg"].as_f64().unwrap() < 4.0, "{item}");
    assert!(item["joint_angle_max_deg"].as_f64().unwrap() < 25.0, "{item}");
    // The dribbler stands upright: the head above the hips, feet near the floor.
    let clip = empose_motion::MotionClip::read(&out).unwrap();
    let (m, _) = open_target();
    let pose = empose_body::Pose::from_parts(&m, clip.frame(0), clip.trans[0], &clip.betas);
    let joints = empose_body::pose_body(&m, &pose).joints;
    let (head, hips, foot) = (m.joint("Head").unwrap(), m.joint("Hips").unwrap(), m.joint("LeftFoot").unwrap());
    assert!(joints[head].y > joints[hips].y + 0.4 && joints[foot].y < joints[hips].y - 0.6, "{joints:?}");
}

#[test]
fn a_symmetric_reference_from_lopsided_takes_has_mirror_image_sides() {
    let (Some(a), Some(b)) = (shared("cmu-iclone/bvh/002_05.bvh.gz"), shared("cmu-iclone/bvh/006_05.bvh.gz")) else {
        return;
    };
    let derive = |extra: &[&str]| {
        let mut args = vec!["motion", "reference", a.to_str().unwrap(), b.to_str().unwrap()];
        args.extend(extra);
        let (ok, text, err) = empose(&args);
        assert!(ok, "{err}");
        let rot = |j: &str| -> Vec<f64> {
            let line =
                text.lines().find(|l| l.starts_with(&format!("{j} = ["))).unwrap_or_else(|| panic!("{j}: {text}"));
            let inner = line.split_once('[').unwrap().1.trim_end_matches(']');
            inner.split(',').map(|v| v.trim().parse().unwrap()).collect()
        };
        // The CC rig mirrors through its X: ZXY angles (z, x, y) of one side are (-z, x, -y) of the other.
        ["Foot", "Thigh", "Upperarm", "Hand"]
            .iter()
            .map(|j| {
                let (l, r) = (rot(&format!("CC_Base_L_{j}")), rot(&format!("CC_Base_R_{j}")));
                (l[0] + r[0]).abs().max((l[1] - r[1]).abs()).max((l[2] + r[2]).abs())
            })
            .fold(0.0, f64::max)
    };
    assert!(derive(&[]) > 3.0, "two takes' stances are lopsided as measured: {}", derive(&[]));
    assert!(derive(&["--symmetric"]) <= 0.011, "{}", derive(&["--symmetric"]));
}

#[test]
fn the_converted_ballet_take_loses_its_candy_wrapper_arm_in_the_twist_repair() {
    // CMU 005_11 as converted to the CC rig: the right upper arm held at 150-180°
    // of twist with the hand twisting back, while the arm is nearly straight.
    let Some(src) = shared("cmu-iclone/bvh/005_11.bvh.gz") else { return };
    let dir = tempfile::tempdir().unwrap();
    let run = |extra: &[&str], name: &str| {
        let out = dir.path().join(name);
        let mut args = vec!["motion", "import", src.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"];
        args.extend(extra);
        (json(&args)["imported"][0].clone(), empose_motion::MotionClip::read(&out).unwrap())
    };
    let (kept, raw) = run(&["--no-twist-repair"], "raw.npz");
    let (fixed, repaired) = run(&[], "fixed.npz");
    let field = |v: &Value, k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    assert_eq!(kept["worst_limit_joint"], "RightArm", "{kept}");
    assert!(field(&kept, "outside_limits_frac") > 0.7, "{kept}");
    assert!(kept["outside_limits_frac_repaired"].is_null(), "{kept}");
    // The retarget check is the same; the written clip is inside but for the feet.
    assert_eq!(field(&fixed, "outside_limits_frac"), field(&kept, "outside_limits_frac"));
    assert!(field(&fixed, "outside_limits_frac_repaired") < 0.25, "{fixed}");
    assert!(field(&fixed, "twist_repair_frac") > 0.5, "{fixed}");
    assert_eq!(fixed["worst_limit_joint_repaired"], "RightFoot", "{fixed}");
    // Same joint positions, frame for frame, to the rounding of the files and of
    // this skeleton against the import's (the repair in memory moves no joint by
    // more than 1e-9 m: `the_twist_repair_is_a_steady_function_of_its_input`).
    let (_, t) = open_target();
    let n = raw.joint_names.len();
    let (a, b) = (joint_positions(&t, &raw.poses, n), joint_positions(&t, &repaired.poses, n));
    let moved = a.iter().zip(&b).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!(moved < 5e-5, "a joint moved {moved} m");
}

#[test]
fn a_broken_file_does_not_withhold_the_manifest_of_the_others() {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in");
    std::fs::create_dir_all(&input).unwrap();
    // One good file (the demo walk exported on the model's skeleton), one broken.
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    let (ok, _, err) =
        empose(&["motion", "export", demo.to_str().unwrap(), "--out", input.join("walk.bvh").to_str().unwrap()]);
    assert!(ok, "{err}");
    std::fs::write(input.join("broken.bvh"), "HIERARCHY\nROOT a\n{\nOFFSET 0 0\n").unwrap();
    let out = dir.path().join("out");
    let (ok, _, err) = empose(&["motion", "import", input.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(!ok && err.contains("broken.bvh") && err.contains("1 of 2 inputs failed"), "{err}");
    let manifest: Value = serde_json::from_str(&std::fs::read_to_string(out.join("manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["clips"].as_array().unwrap().len(), 1);
    assert_eq!(manifest["clips"][0]["map"], "empose-open");
    assert_eq!(manifest["clips"][0]["dataset"], "in");
    let failed = manifest["failed"].as_array().unwrap();
    assert!(failed.len() == 1 && failed[0]["input"].as_str().unwrap().ends_with("broken.bvh"), "{manifest}");
    // A resumed import clears what a killed one left mid-write, and keeps the clip.
    let stale = out.join(".walk.npz.Ab12Cd.tmp");
    std::fs::write(&stale, "half a clip").unwrap();
    let (ok, _, err) =
        empose(&["motion", "import", input.to_str().unwrap(), "--out", out.to_str().unwrap(), "--resume"]);
    assert!(
        !ok && err.contains("removed 1 temporary files") && !stale.exists() && out.join("walk.npz").exists(),
        "{err}"
    );
}

#[test]
fn render_draws_a_body_and_an_estimate_next_to_its_truth() {
    let dir = tempfile::tempdir().unwrap();
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    let png = dir.path().join("sheet.png");
    let (ok, _, err) = empose(&[
        "render",
        "--motion",
        demo.to_str().unwrap(),
        "--frames",
        "0:90",
        "--every",
        "30",
        "--size",
        "80x120",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let img = image::open(&png).unwrap().to_rgb8();
    // Three frames in a row, front and side below each other, 2 px gaps.
    assert_eq!((img.width(), img.height()), (3 * 84, 2 * 120 + 4));
    let grey = img.pixels().filter(|p| p[0] < 220 && p[0].abs_diff(p[2]) < 30).count();
    assert!(grey > 1000, "a body is drawn ({grey} grey pixels)");
    // The same clip as its own "estimate": every joint error is zero, so the estimate is all green.
    let gif = dir.path().join("compare.gif");
    let (ok, _, err) = empose(&[
        "render",
        "--motion",
        demo.to_str().unwrap(),
        "--truth",
        demo.to_str().unwrap(),
        "--frames",
        "0:4",
        "--size",
        "64x96",
        "--out",
        gif.to_str().unwrap(),
    ]);
    assert!(ok, "{err}");
    let frames =
        image::codecs::gif::GifDecoder::new(std::io::BufReader::new(std::fs::File::open(&gif).unwrap())).unwrap();
    let frames = image::AnimationDecoder::into_frames(frames).collect_frames().unwrap();
    assert_eq!(frames.len(), 2, "frames 0 and 2 (every 2nd by default)");
    let f = frames[0].buffer();
    assert_eq!((f.width(), f.height()), (2 * 64, 2 * 96));
    // Truth (left half of each row) grey; estimate (right half) green; red only on the sensors of both.
    let count = |left: bool, pred: &dyn Fn(&image::Rgba<u8>) -> bool| {
        f.enumerate_pixels().filter(|(x, _, p)| (*x < 64) == left && pred(p)).count()
    };
    let is_green = |p: &image::Rgba<u8>| p[1] as i32 > p[0] as i32 + 40 && p[1] as i32 > p[2] as i32 + 40;
    let is_red = |p: &image::Rgba<u8>| p[0] as i32 > p[1] as i32 + 80;
    assert!(count(false, &is_green) > 300, "the estimate is coloured by its (zero) error");
    assert_eq!(count(true, &is_green), 0, "the truth is grey");
    let (red_truth, red_estimate) = (count(true, &is_red), count(false, &is_red));
    assert!(red_truth > 0 && red_truth.abs_diff(red_estimate) < 60, "red: truth {red_truth}, estimate {red_estimate}");
    // Refusals name what is wrong.
    let (ok, _, err) = empose(&["render", "--motion", demo.to_str().unwrap(), "--out", png.to_str().unwrap()]);
    assert!(!ok && err.contains("exists"), "{err}");
    let (ok, _, err) =
        empose(&["render", "--motion", demo.to_str().unwrap(), "--out", dir.path().join("x.jpg").to_str().unwrap()]);
    assert!(!ok && err.contains(".png") && err.contains(".gif"), "{err}");
}

/// The demo walk with a candy wrapper: LeftArm turned `twist(f)` degrees about its
/// bone and the turn taken back along the forearm and in the hand, so that every
/// world rotation but the two bones' own, and every joint position, is unchanged.
fn candy_wrapper(t: &TargetSkeleton, twist: impl Fn(usize) -> f64) -> (Vec<Vec3>, Vec<Vec3>, usize) {
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    let clip = empose_motion::MotionClip::read(&demo).unwrap();
    let n = clip.joint_names.len();
    let (arm, fore, hand) =
        (t.index("LeftArm").unwrap(), t.index("LeftForeArm").unwrap(), t.index("LeftHand").unwrap());
    let bone = |a: usize, b: usize| (t.rest_joints[b] - t.rest_joints[a]).normalize();
    let (b_arm, b_fore) = (bone(arm, fore), bone(fore, hand));
    let mut wrapped = clip.poses.clone();
    for (f, frame) in wrapped.chunks_exact_mut(n).enumerate() {
        let d = twist(f).to_radians();
        let turn = |b: Vec3, a: f64| rotation::exp(&(b * a));
        let l = |j: usize| rotation::exp(&frame[j]);
        let (la, lf, lh) = (l(arm), l(fore), l(hand));
        frame[arm] = rotation::log(&(la * turn(b_arm, d)));
        frame[fore] = rotation::log(&(turn(b_arm, -d) * lf * turn(b_fore, d)));
        frame[hand] = rotation::log(&(turn(b_fore, -d) * lh));
    }
    (clip.poses, wrapped, n)
}

#[test]
fn the_twist_repair_is_a_steady_function_of_its_input() {
    // CMU 001_14 (climbing) as retargeted: the right forearm and hand twist near
    // half a turn, where a search that follows the clip frame by frame settled on
    // another branch for input perturbed by 6e-9 rad and turned the hand by 122°.
    let Some(src) = shared("cmu-iclone/bvh/001_14.bvh.gz") else { return };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("raw.npz");
    let args = ["motion", "import", src.to_str().unwrap(), "--out", out.to_str().unwrap(), "--no-twist-repair"];
    let (ok, _, stderr) = empose(&args);
    assert!(ok, "{stderr}");
    let raw = empose_motion::MotionClip::read(&out).unwrap();
    let (_, t) = open_target();
    let limits = JointLimits::open_model(&t).unwrap();
    let repair = empose_motion::TwistRepair::new(&limits, &t);
    let n = raw.joint_names.len();
    let repaired = |scale: f64| {
        let mut p: Vec<Vec3> = raw
            .poses
            .iter()
            .enumerate()
            .map(|(i, v)| v + Vec3::new((i as f64 * 1.7).sin(), (i as f64 * 2.3).cos(), (i as f64 * 0.9).sin()) * scale)
            .collect();
        repair.repair_poses(&mut p, n);
        p
    };
    let (a, b) = (repaired(0.0), repaired(6e-9));
    let (c, d) = (repaired(6e-7), repaired(1e-5));
    // Largest difference of any joint's local rotation, degrees, and frames over 1°.
    let differ = |x: &[Vec3], y: &[Vec3]| {
        let per_frame: Vec<f64> = x
            .chunks_exact(n)
            .zip(y.chunks_exact(n))
            .map(|(f, g)| {
                f.iter()
                    .zip(g)
                    .map(|(p, q)| rotation::log(&(rotation::exp(p).transpose() * rotation::exp(q))).norm().to_degrees())
                    .fold(0.0, f64::max)
            })
            .collect();
        (per_frame.iter().copied().fold(0.0, f64::max), per_frame.iter().filter(|e| **e > 1.0).count())
    };
    for (name, other) in [("6e-9", &b), ("6e-7", &c), ("1e-5", &d)] {
        let (worst, frames) = differ(&a, other);
        eprintln!("perturbed by {name} rad: up to {worst:.4}°, {frames} frames over 1°");
        // The finest grid is 0.1°: a perturbation may move a turn by a step of it.
        assert!(worst < 0.25 && frames == 0, "perturbed by {name} rad: up to {worst:.2}°, {frames} frames over 1°");
    }
    // And it still repairs: the raw take is outside on most frames, the repaired one
    // only where the source's joint positions put it (11.8%; the beam search of
    // 2026-12 left 15.8%).
    let (before, after) = (limits.report_poses(&raw.poses, n), limits.report_poses(&a, n));
    eprintln!("outside the limits: {:.4} as retargeted, {:.4} repaired", before.outside_frac, after.outside_frac);
    assert!(before.outside_frac > 0.5 && after.outside_frac < 0.13, "{before:?} -> {after:?}");
    let (p0, p1) = (joint_positions(&t, &raw.poses, n), joint_positions(&t, &a, n));
    let moved = p0.iter().zip(&p1).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!(moved < 1e-9, "a joint moved {moved} m");
}

fn joint_positions(t: &TargetSkeleton, poses: &[Vec3], n: usize) -> Vec<Vec3> {
    poses
        .chunks_exact(n)
        .flat_map(|f| t.pose(&f.iter().map(rotation::exp).collect::<Vec<_>>(), Vec3::zeros()).1)
        .collect()
}

#[test]
fn twist_repair_unwraps_a_candy_wrapper_arm_without_moving_a_joint() {
    let (_, t) = open_target();
    let limits = JointLimits::open_model(&t).unwrap();
    let repair = empose_motion::TwistRepair::new(&limits, &t);
    // A natural walk is inside the limits and is left exactly as it is.
    let (natural, wrapped, n) = candy_wrapper(&t, |_| 170.0);
    let mut kept = natural.clone();
    let report = repair.repair_poses(&mut kept, n);
    assert_eq!((report.frames_changed, kept == natural), (0, true), "{report:?}");
    assert_eq!(limits.report_poses(&natural, n).outside_frac, 0.0);
    // The wrapped arm: the check sees it, positions cannot.
    let before = limits.report_poses(&wrapped, n);
    assert!(before.outside_frac > 0.9, "{before:?}");
    let (p0, p1) = (joint_positions(&t, &natural, n), joint_positions(&t, &wrapped, n));
    assert!(p0.iter().zip(&p1).all(|(a, b)| (a - b).norm() < 1e-9));
    let mut fixed = wrapped.clone();
    let report = repair.repair_poses(&mut fixed, n);
    assert!(report.changed_frac() > 0.9, "{report:?}");
    let after = limits.report_poses(&fixed, n);
    assert_eq!(after.outside_frac, 0.0, "{after:?}");
    let p2 = joint_positions(&t, &fixed, n);
    let moved = p0.iter().zip(&p2).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
    assert!(moved < 1e-9, "no joint moves ({moved} m)");
    // Only the wrapped chain changed.
    let chain = ["LeftArm", "LeftForeArm", "LeftHand"].map(|j| t.index(j).unwrap());
    for (j, (a, b)) in wrapped.iter().zip(&fixed).enumerate() {
        if !chain.contains(&(j % n)) {
            assert_eq!(a, b, "joint {} changed", t.names[j % n]);
        }
    }
}

#[test]
fn twist_repair_stays_continuous_when_the_twist_passes_half_a_turn() {
    let (_, t) = open_target();
    let limits = JointLimits::open_model(&t).unwrap();
    let repair = empose_motion::TwistRepair::new(&limits, &t);
    // As a solver loses track: the wrapped twist grows from 0 through half a turn to
    // 220° (-140°) and back over the clip.
    let (natural, mut poses, n) = candy_wrapper(&t, |f| 220.0 * (1.0 - (f as f64 / 266.0 - 1.0).abs()));
    repair.repair_poses(&mut poses, n);
    assert_eq!(limits.report_poses(&poses, n).outside_frac, 0.0);
    let arm = t.index("LeftArm").unwrap();
    // Largest frame-to-frame turn of the arm's local rotation, before wrapping and after repair.
    let step = |p: &[Vec3]| {
        p.chunks_exact(n)
            .collect::<Vec<_>>()
            .windows(2)
            .map(|w| rotation::log(&(rotation::exp(&w[0][arm]).transpose() * rotation::exp(&w[1][arm]))).norm())
            .fold(0.0, f64::max)
            .to_degrees()
    };
    let (natural_step, repaired_step) = (step(&natural), step(&poses));
    assert!(repaired_step < natural_step + 3.0, "a jump: {repaired_step:.1}° per frame against {natural_step:.1}°");
}

#[test]
fn a_twist_chain_that_skips_a_joint_is_an_error_naming_it() {
    let (_, t) = open_target();
    let table = empose_motion::anatomy::OPEN_MODEL_LIMITS
        .replace(r#"["LeftArm", "LeftForeArm", "LeftHand"]"#, r#"["LeftArm", "LeftHand"]"#);
    let err = JointLimits::parse(&table, "limits.toml", &t).unwrap_err().to_string();
    assert!(err.starts_with("limits.toml: twist chain") && err.contains("LeftHand"), "{err}");
    assert!(err.contains("each the child of the one before"), "{err}");
    let table = empose_motion::anatomy::OPEN_MODEL_LIMITS.replace(r#""LeftToeBase"]"#, r#""Nose"]"#);
    let err = JointLimits::parse(&table, "limits.toml", &t).unwrap_err().to_string();
    assert!(err.contains("Nose") && err.contains("every joint must be limited"), "{err}");
}

/// A stand-in SMPL body (not SMPL's data): SMPL's 24 joint names and tree, one
/// vertex at each joint of a plausible adult T-pose (Y up, +Z forward, +X the
/// body's left, as SMPL), rigidly bound.
fn synthetic_smpl(path: &Path) {
    let parents: [i64; 24] = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21];
    #[rustfmt::skip]
    let joints: [[f64; 3]; 24] = [
        [0.0, 0.93, 0.0], [0.09, 0.84, 0.0], [-0.09, 0.84, 0.0], [0.0, 1.03, -0.01],
        [0.1, 0.47, 0.0], [-0.1, 0.47, 0.0], [0.0, 1.16, 0.0], [0.1, 0.07, -0.03],
        [-0.1, 0.07, -0.03], [0.0, 1.22, 0.01], [0.11, 0.0, 0.1], [-0.11, 0.0, 0.1],
        [0.0, 1.44, 0.0], [0.07, 1.36, 0.0], [-0.07, 1.36, 0.0], [0.0, 1.55, 0.03],
        [0.18, 1.39, 0.0], [-0.18, 1.39, 0.0], [0.44, 1.39, 0.0], [-0.44, 1.39, 0.0],
        [0.69, 1.39, 0.0], [-0.69, 1.39, 0.0], [0.77, 1.39, 0.0], [-0.77, 1.39, 0.0],
    ];
    let n = 24;
    let eye: Vec<f64> = (0..n * n).map(|i| f64::from(u8::from(i / n == i % n))).collect();
    let kintree: Vec<i64> = parents.iter().copied().chain(0..n as i64).collect();
    let faces: Vec<i64> = (0..n as i64 - 2).flat_map(|i| [i, i + 1, i + 2]).collect();
    let mut out = empose_npz::NpzOut::new();
    out.f64("v_template", &[n, 3], joints.iter().flatten().copied().collect())
        .f64("shapedirs", &[n, 3, 1], vec![0.0; n * 3])
        .f64("J_regressor", &[n, n], eye.clone())
        .f64("weights", &[n, n], eye)
        .i64("kintree_table", &[2, n], kintree)
        .i64("f", &[n - 2, 3], faces);
    out.write_atomic(path).unwrap();
}

#[test]
fn amass_files_import_onto_smpl_as_they_are_and_onto_the_open_model_through_a_map() {
    let dir = tempfile::tempdir().unwrap();
    let smpl = dir.path().join("smpl.npz");
    synthetic_smpl(&smpl);
    // Standing (AMASS is Z-up: the root turned +90° about X), then the left knee bent 60°.
    let frames = 4;
    let mut poses = vec![0.0; frames * 72];
    for f in 0..frames {
        poses[f * 72] = std::f64::consts::FRAC_PI_2;
        if f > 0 {
            poses[f * 72 + 4 * 3] = 60f64.to_radians();
        }
    }
    let amass = dir.path().join("walk_poses.npz");
    let mut out = empose_npz::NpzOut::new();
    out.f64("poses", &[frames, 72], poses.clone())
        .f64("trans", &[frames, 3], (0..frames).flat_map(|_| [0.0, 0.0, 0.93]).collect())
        .f64("betas", &[10], vec![0.0; 10])
        .f64("mocap_framerate", &[], vec![60.0]);
    out.write_atomic(&amass).unwrap();
    let import = |extra: &[&str], name: &str| {
        let out = dir.path().join(name);
        let mut args = vec!["motion", "import", amass.to_str().unwrap(), "--out", out.to_str().unwrap(), "--json"];
        args.extend(extra);
        let (ok, stdout, err) = empose(&args);
        (ok, if ok { serde_json::from_str::<Value>(&stdout).unwrap() } else { Value::Null }, err, out)
    };
    // Onto the open model, the source skeleton is needed and its absence said.
    let (ok, _, err, _) = import(&[], "open.npz");
    assert!(!ok && err.contains("walk_poses.npz") && err.contains("--source-model"), "{err}");
    let (ok, v, err, out) = import(&["--source-model", smpl.to_str().unwrap()], "open.npz");
    assert!(ok, "{err}");
    let item = &v["imported"][0];
    assert_eq!(item["map"], "amass-smpl", "{item}");
    assert!(item["reference_max_deg"].as_f64().unwrap() <= 10.0, "{item}");
    assert_eq!(item["outside_limits_frac"].as_f64(), Some(0.0), "{item}");
    let clip = empose_motion::MotionClip::read(&out).unwrap();
    let (_, t) = open_target();
    let local = |f: usize| clip.frame(f).iter().map(rotation::exp).collect::<Vec<_>>();
    let (_, p) = t.pose(&local(0), Vec3::zeros());
    let (head, hips, toe) = (t.index("Head").unwrap(), t.index("Hips").unwrap(), t.index("LeftToeBase").unwrap());
    assert!(p[head].y > p[hips].y + 0.4, "upright in the model's Y-up world: {:?} {:?}", p[head], p[hips]);
    assert!(p[toe].z > p[hips].z, "the feet point forward");
    // The knee bends 60° forward (the open model's knee flexion, swing about +X).
    let limits = JointLimits::open_model(&t).unwrap();
    let knee = t.index("LeftLeg").unwrap();
    let r = limits.readings(&local(2)).find(|r| r.joint == knee).unwrap();
    assert!((r.st.swing.x.to_degrees() - 60.0).abs() < 3.0 && r.st.twist.abs() < 0.05, "{r:?}");
    let right = limits.readings(&local(2)).find(|r| r.joint == t.index("RightLeg").unwrap()).unwrap();
    assert!(right.st.swing.norm() < 0.05, "{right:?}");
    // Onto the SMPL model itself: no retarget, every rotation as it was.
    let (ok, v, err, out) = import(&["--model", smpl.to_str().unwrap()], "smpl_clip.npz");
    assert!(ok, "{err}");
    assert_eq!(v["imported"][0]["map"], "as-is");
    let clip = empose_motion::MotionClip::read(&out).unwrap();
    let flat: Vec<f64> = clip.poses.iter().flat_map(|r| [r.x, r.y, r.z]).collect();
    let worst = flat.iter().zip(&poses).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    assert!(flat.len() == poses.len() && worst < 1e-6, "{} values, {worst}", flat.len());
    // A folder search takes the AMASS files only (not the body model or the clips
    // imported above); --mirror writes the mirror image on this path too.
    let folder_out = dir.path().join("folder");
    let (ok, stdout, err) = empose(&[
        "motion",
        "import",
        dir.path().to_str().unwrap(),
        "--model",
        smpl.to_str().unwrap(),
        "--mirror",
        "--out",
        folder_out.to_str().unwrap(),
        "--json",
    ]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["imported"].as_array().unwrap().len(), 1, "{v}");
    let written: Vec<_> = std::fs::read_dir(&folder_out).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert!(
        folder_out.join("walk_poses.npz").exists() && folder_out.join("walk_poses_mirror.npz").exists(),
        "{written:?}"
    );
    // A clip of this project is no AMASS file, and says so.
    let demo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    let (ok, _, err) =
        empose(&["motion", "import", demo.to_str().unwrap(), "--out", dir.path().join("x.npz").to_str().unwrap()]);
    assert!(!ok && err.contains("neither a BVH file nor an AMASS .npz"), "{err}");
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
fn the_manifest_names_the_frames_outside_the_limits_that_training_leaves_out() {
    // The converted ballet take keeps feet outside the limits after the twist
    // repair: the manifest lists exactly those frames, as the limits read the
    // clip as written, at its own rate: the source's (60), and twice it.
    let Some(src) = shared("cmu-iclone/bvh/005_11.bvh.gz") else { return };
    for fps in ["60", "120"] {
        frames_outside_as_written(&src, fps);
    }
}

fn frames_outside_as_written(src: &Path, fps: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("motion");
    let args = ["motion", "import", src.to_str().unwrap(), "--out", out.to_str().unwrap(), "--fps", fps, "--json"];
    let report = json(&args);
    let manifest = empose_motion::Manifest::read(&out).unwrap();
    let entry = &manifest.clips[0];
    let ranges = entry.outside_frames.clone().expect("the import records the frames");
    let clip = empose_motion::MotionClip::read(&out.join(&entry.file)).unwrap();
    let (_, t) = open_target();
    let limits = JointLimits::open_model(&t).unwrap();
    let n = clip.joint_names.len();
    let outside: Vec<bool> = clip
        .poses
        .chunks_exact(n)
        .map(|f| !limits.violations(&f.iter().map(rotation::exp).collect::<Vec<_>>()).is_empty())
        .collect();
    let listed: Vec<bool> = (0..clip.frames()).map(|f| ranges.iter().any(|&[a, b]| a <= f && f < b)).collect();
    assert_eq!(listed, outside, "{ranges:?}");
    let item = &report["imported"][0];
    assert_eq!(item["frames_out"].as_u64().unwrap() as usize, clip.frames());
    let factor = if fps == "120" { 2 } else { 1 };
    assert!(clip.frames() > factor * item["frames_in"].as_u64().unwrap() as usize - 3, "written at {fps} fps");
    // The source's frames outside give about the same share.
    let frac = item["outside_limits_frac_repaired"].as_f64().unwrap();
    let count = outside.iter().filter(|o| **o).count();
    assert!(count > 0 && (count as f64 / clip.frames() as f64 - frac).abs() < 0.03, "{count} vs {frac}");
    // Quarantined (over 5%) and still trained on, but for those frames.
    assert!(entry.quarantined);
    let rule = empose_motion::manifest::Quarantine::Frames;
    assert_eq!(entry.left_out(rule), Some(&ranges[..]));
}
