//! Retargeting and clips: exact recovery through BVH on the target's own
//! skeleton, bone-direction agreement, BVH export and clip round trips.

use std::collections::BTreeMap;

use empose_math::{rotation, Mat3, Vec3};
use empose_motion::{
    bvh_from_clip, Bvh, JointMap, MotionClip, ReferenceKind, ReferencePose, Retargeter, TargetSkeleton,
};

/// A small humanoid: pelvis, spine, head, two arms, two legs.
fn skeleton() -> TargetSkeleton {
    let names = [
        "Hips",
        "Spine",
        "Head",
        "LeftArm",
        "LeftForeArm",
        "RightArm",
        "RightForeArm",
        "LeftUpLeg",
        "LeftLeg",
        "RightUpLeg",
        "RightLeg",
    ];
    let parents = vec![None, Some(0), Some(1), Some(1), Some(3), Some(1), Some(5), Some(0), Some(7), Some(0), Some(9)];
    let rest = vec![
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 1.4, 0.0),
        Vec3::new(0.0, 1.7, 0.0),
        Vec3::new(0.2, 1.5, 0.0),
        Vec3::new(0.4, 1.3, 0.0), // A-pose arms
        Vec3::new(-0.2, 1.5, 0.0),
        Vec3::new(-0.4, 1.3, 0.0),
        Vec3::new(0.1, 0.95, 0.0),
        Vec3::new(0.1, 0.5, 0.0),
        Vec3::new(-0.1, 0.95, 0.0),
        Vec3::new(-0.1, 0.5, 0.0),
    ];
    let mut reference = vec![Mat3::identity(); names.len()];
    reference[3] = rotation::exp(&Vec3::new(0.0, 0.0, 0.785));
    reference[5] = rotation::exp(&Vec3::new(0.0, 0.0, -0.785));
    TargetSkeleton {
        names: names.iter().map(|s| s.to_string()).collect(),
        parents,
        rest_joints: rest,
        reference,
        up_axis: 1,
    }
}

fn random_clip(t: &TargetSkeleton, frames: usize) -> MotionClip {
    let n = t.names.len();
    let mut poses = Vec::new();
    let mut trans = Vec::new();
    for f in 0..frames {
        for j in 0..n {
            let s = (f * 7 + j * 3) as f64;
            poses.push(if f == 0 {
                rotation::log(&t.reference[j])
            } else {
                Vec3::new((s * 0.37).sin(), (s * 0.23).cos(), (s * 0.11).sin()) * 0.6
            });
        }
        trans.push(Vec3::new(0.01 * f as f64, 0.02, -0.03 * f as f64));
    }
    MotionClip {
        joint_names: t.names.clone(),
        poses,
        trans,
        betas: vec![],
        fps: 60.0,
        source: "test".into(),
        retarget_deg: None,
        retarget_check: None,
    }
}

fn identity_map(t: &TargetSkeleton, reference: ReferencePose) -> JointMap {
    JointMap {
        name: "identity".into(),
        units: 1.0,
        up: "y".into(),
        reference,
        joints: t.names.iter().map(|n| (n.clone(), n.clone())).collect::<BTreeMap<_, _>>(),
        optional_joints: BTreeMap::new(),
    }
}

fn reference(pose: ReferenceKind, frame: Option<usize>) -> ReferencePose {
    ReferencePose { pose, frame, order: None, rotations: BTreeMap::new() }
}

fn assert_same_motion(a: &MotionClip, b: &MotionClip, tol: f64) {
    for f in 0..a.frames() {
        for (j, (x, y)) in a.frame(f).iter().zip(b.frame(f)).enumerate() {
            let d = rotation::log(&(rotation::exp(x).transpose() * rotation::exp(y))).norm();
            assert!(d < tol, "frame {f} joint {j}: {d} rad apart");
        }
        assert!((a.trans[f] - b.trans[f]).norm() < 1e-5);
    }
}

#[test]
fn retarget_onto_the_same_skeleton_recovers_the_motion() {
    let t = skeleton();
    let clip = random_clip(&t, 12);
    let bvh = Bvh::parse(&bvh_from_clip(&clip, &t.parents, &t.rest_joints).to_text()).unwrap();
    // Frame 0 is the T-pose; the model's own T-pose is the same pose declared.
    for r in [reference(ReferenceKind::Frame, Some(0)), reference(ReferenceKind::ModelTpose, None)] {
        let map = identity_map(&t, r);
        let ret = Retargeter::new(&bvh, &map, &t).unwrap();
        let (out, q) = ret.run(&bvh, "x", None);
        assert!(q.mean_deg < 1e-3 && q.max_deg < 1e-2, "{q:?}");
        assert!(q.reference.max_deg < 1e-3, "{:?}", q.reference);
        assert_same_motion(&clip, &out, 1e-5);
    }
}

/// The clip's skeleton rigged the way Bandai's and Character Creator's are: every
/// joint's local frame turned by a constant rotation `q[j]` (joint orient), so the
/// same motion has other local rotations and offsets, and the zero pose is no pose.
fn rerig(clip: &MotionClip, t: &TargetSkeleton, q: &[Mat3]) -> Bvh {
    let mut bvh = bvh_from_clip(clip, &t.parents, &t.rest_joints);
    for (j, joint) in bvh.joints.iter_mut().enumerate() {
        if let Some(p) = t.parents[j] {
            joint.offset = q[p].transpose() * joint.offset;
        }
    }
    let c = bvh.channel_count();
    for f in 0..clip.frames() {
        for (j, r) in clip.frame(f).iter().enumerate() {
            let parent = t.parents[j].map_or_else(Mat3::identity, |p| q[p]);
            let local = parent.transpose() * rotation::exp(r) * q[j];
            let (z, x, y) = rotation::to_euler_zxy(&local);
            let k = if j == 0 { 3 } else { 6 + 3 * (j - 1) };
            bvh.values[f * c + k..f * c + k + 3].copy_from_slice(&[z.to_degrees(), x.to_degrees(), y.to_degrees()]);
        }
    }
    bvh
}

fn joint_orients(n: usize) -> Vec<Mat3> {
    (0..n)
        .map(|j| rotation::exp(&(Vec3::new(0.9, -1.7, 0.4 + 0.3 * j as f64).normalize() * (1.2 + 0.1 * j as f64))))
        .collect()
}

/// The T-pose in the local rotations of a skeleton rerigged with joint orients
/// `q` (see [`rerig`]), each joint's frame turned further by `extra(j)`.
fn declared_tpose(t: &TargetSkeleton, q: &[Mat3], extra: impl Fn(usize) -> Mat3) -> ReferencePose {
    let rotations = (0..t.names.len())
        .map(|j| {
            let parent = t.parents[j].map_or_else(Mat3::identity, |p| q[p]);
            let (z, x, y) = rotation::to_euler_zxy(&(parent.transpose() * t.reference[j] * q[j] * extra(j)));
            (t.names[j].clone(), [z.to_degrees(), x.to_degrees(), y.to_degrees()])
        })
        .collect();
    ReferencePose { pose: ReferenceKind::Rotations, frame: None, order: Some("ZXY".into()), rotations }
}

#[test]
fn declared_rotations_carry_twist_and_the_rest_pose_does_not() {
    let t = skeleton();
    let clip = random_clip(&t, 10);
    let q = joint_orients(t.names.len());
    let bvh = rerig(&clip, &t, &q);
    let declared = declared_tpose(&t, &q, |_| Mat3::identity());
    let good = Retargeter::new(&bvh, &identity_map(&t, declared), &t).unwrap();
    let (out, q_good) = good.run(&bvh, "x", None);
    assert!(q_good.reference.max_deg < 1e-3, "{:?}", q_good.reference);
    assert_same_motion(&clip, &out, 1e-6);

    // Calibrating on the degenerate zero pose lays the bones (the direction figure
    // stays small) but twists them; the reference check sees it.
    let bad = Retargeter::new(&bvh, &identity_map(&t, reference(ReferenceKind::Rest, None)), &t).unwrap();
    let (wrong, q_bad) = bad.run(&bvh, "x", None);
    assert!(q_bad.mean_deg < 5.0, "{q_bad:?}");
    assert!(q_bad.reference.max_deg > 30.0, "{:?}", q_bad.reference);
    let worst = (0..clip.frames())
        .flat_map(|f| {
            clip.frame(f)
                .iter()
                .zip(wrong.frame(f))
                .map(|(a, b)| rotation::log(&(rotation::exp(a).transpose() * rotation::exp(b))).norm())
                .collect::<Vec<_>>()
        })
        .fold(0.0, f64::max);
    assert!(worst > 0.5, "the rest-pose calibration should twist joints, worst {worst} rad");
}

#[test]
fn a_standing_frame_gives_the_reference_rotations() {
    // The test skeleton's rest is an A-pose, its T-pose the arms swung up about
    // the forward axis: deriving the reference from a standing (rest) frame of
    // the rerigged skeleton gives back the T-pose, so the motion comes back.
    let t = skeleton();
    let mut clip = random_clip(&t, 6);
    let n = t.names.len();
    clip.poses[..n].fill(Vec3::zeros());
    let q = joint_orients(n);
    let bvh = rerig(&clip, &t, &q);
    let map = identity_map(&t, reference(ReferenceKind::Rest, None));
    let locals = empose_motion::standing_rotations(&bvh, &map, &t, 0).unwrap();
    let derived = identity_map(&t, empose_motion::reference_of(&empose_motion::mean_rotations(&[locals])));
    let text = toml::to_string(&derived.reference.rotations).unwrap();
    assert!(!text.is_empty());
    let r = Retargeter::new(&bvh, &derived, &t).unwrap();
    let (out, quality) = r.run(&bvh, "x", None);
    // Euler angles are rounded to 0.01 degrees in the map.
    assert!(quality.reference.max_deg < 0.1, "{:?}", quality.reference);
    assert_same_motion(&clip, &out, 3e-3);
    assert_eq!(empose_motion::standing_frame(&bvh, &map, &t).unwrap().0, 0, "the rest frame is the most at-ease one");
}

#[test]
fn deriving_a_reference_for_a_skeleton_without_the_named_limbs_is_an_error() {
    let mut t = skeleton();
    let clip = random_clip(&t, 2);
    let bvh = bvh_from_clip(&clip, &t.parents, &t.rest_joints);
    // The map itself is fine (it names the renamed joint): only the derivation's limbs are missing.
    let mut map = identity_map(&t, reference(ReferenceKind::Rest, None));
    map.joints.insert("LeftArm".into(), "L_Shoulder".into());
    t.names[3] = "L_Shoulder".into();
    assert!(Retargeter::new(&bvh, &map, &t).is_ok());
    let err = empose_motion::standing_rotations(&bvh, &map, &t, 0).err().unwrap().to_string();
    assert!(err.contains("reference derivation") && err.contains("'LeftArm'"), "{err}");
}

#[test]
fn a_reference_frame_past_the_end_is_an_error() {
    let t = skeleton();
    let clip = random_clip(&t, 4);
    let bvh = bvh_from_clip(&clip, &t.parents, &t.rest_joints);
    let err = Retargeter::new(&bvh, &identity_map(&t, reference(ReferenceKind::Frame, Some(4))), &t).err().unwrap();
    assert!(err.to_string().contains("reference frame 4 is past the end of the file (4 frames)"), "{err}");
}

#[test]
fn optional_joints_map_where_present_and_maps_choose_by_coverage() {
    let t = skeleton();
    let clip = random_clip(&t, 3);
    let bvh = bvh_from_clip(&clip, &t.parents, &t.rest_joints);
    let text = |extra: &str| {
        format!(
            "name = \"m\"\nunits = 1.0\nup = \"y\"\n[reference]\npose = \"rest\"\n[joints]\n{}[optional_joints]\n{extra}",
            t.names.iter().map(|n| format!("{n} = \"{n}\"\n")).collect::<String>()
        )
    };
    let with_missing = JointMap::parse(&text(""), "a").unwrap();
    let mut other = JointMap::parse(&text(""), "b").unwrap();
    other.name = "other".into();
    other.joints.insert("NotThere".into(), "Head".into());
    // `other` needs a joint the file lacks: the first map covers the file.
    let maps = [other, with_missing];
    assert_eq!(JointMap::choose(&maps, &bvh).unwrap().name, "m");
    let mut opt = JointMap::parse(&text(""), "c").unwrap();
    opt.joints.remove("Head");
    opt.optional_joints.insert("Head".into(), "Head".into());
    opt.optional_joints.insert("Tail".into(), "Head".into());
    assert!(Retargeter::new(&bvh, &opt, &t).is_ok(), "an absent optional joint is skipped");
    // Two source joints for one target joint would both set it: a map error.
    let err = JointMap::parse(&text("Tail = \"Head\"\n"), "two.toml").unwrap_err().to_string();
    assert!(err.contains("two.toml") && err.contains("'Head' and 'Tail' are both mapped to 'Head'"), "{err}");
}

#[test]
fn bvh_export_reproduces_the_skeleton_pose() {
    let t = skeleton();
    let clip = random_clip(&t, 5);
    let bvh = Bvh::parse(&bvh_from_clip(&clip, &t.parents, &t.rest_joints).to_text()).unwrap();
    assert_eq!(bvh.frames(), 5);
    for f in 0..5 {
        let local: Vec<Mat3> = clip.frame(f).iter().map(rotation::exp).collect();
        let (_, expected) = t.pose(&local, t.rest_joints[0] + clip.trans[f]);
        let (_, got) = bvh.world(f);
        for (a, b) in expected.iter().zip(&got) {
            assert!((a - b).norm() < 1e-5, "frame {f}: {a:?} vs {b:?}");
        }
    }
}

#[test]
fn clip_round_trips_through_npz() {
    let t = skeleton();
    let mut clip = random_clip(&t, 4);
    clip.betas = vec![0.5, -1.0];
    let dir = std::env::temp_dir().join(format!("empose-clip-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("c.npz");
    clip.write(&path).unwrap();
    let back = MotionClip::read(&path).unwrap();
    assert_eq!(back.joint_names, clip.joint_names);
    assert_eq!((back.fps, back.betas.clone(), back.source.clone()), (60.0, clip.betas.clone(), "test".to_string()));
    assert!(back.poses.iter().zip(&clip.poses).all(|(a, b)| (a - b).norm() < 1e-6));
    assert!(back.trans.iter().zip(&clip.trans).all(|(a, b)| (a - b).norm() < 1e-6));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_maps_are_refused() {
    let t = skeleton();
    let bvh = bvh_from_clip(&random_clip(&t, 2), &t.parents, &t.rest_joints);
    let mut m = identity_map(&t, reference(ReferenceKind::Rest, None));
    m.joints.insert("Tail".into(), "Hips".into());
    let e = Retargeter::new(&bvh, &m, &t).err().unwrap().to_string();
    assert!(e.contains("source joint 'Tail'"), "{e}");
    let mut m = identity_map(&t, reference(ReferenceKind::Rest, None));
    m.joints.insert("Head".into(), "Skull".into());
    let e = Retargeter::new(&bvh, &m, &t).err().unwrap().to_string();
    assert!(e.contains("target joint 'Skull'"), "{e}");
    let mut m = identity_map(&t, reference(ReferenceKind::Rest, None));
    m.joints.remove("Hips");
    let e = Retargeter::new(&bvh, &m, &t).err().unwrap().to_string();
    assert!(e.contains("root"), "{e}");
    let rest = "[reference]\npose = \"rest\"\n";
    let e = JointMap::parse(&format!("name = \"x\"\nunits = -1\nup = \"y\"\n{rest}[joints]\n"), "m.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("m.toml") && e.contains("units"), "{e}");
    let e = JointMap::parse(&format!("name = \"x\"\nunits = 1\nup = \"x\"\n{rest}[joints]\n"), "m.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("up"), "{e}");
    // A map must declare its reference pose, and declare it whole.
    let e = JointMap::parse("name = \"x\"\nunits = 1\nup = \"y\"\n[joints]\n", "m.toml").unwrap_err().to_string();
    assert!(e.contains("reference"), "{e}");
    let e = JointMap::parse("name = \"x\"\nunits = 1\nup = \"y\"\n[reference]\npose = \"frame\"\n[joints]\n", "m.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame"), "{e}");
    let e = JointMap::parse(
        "name = \"x\"\nunits = 1\nup = \"y\"\n[reference]\npose = \"rotations\"\norder = \"ZZY\"\n[joints]\n",
        "m.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("order"), "{e}");
    // The old key names what replaced it.
    let e = JointMap::parse("name = \"x\"\nunits = 1\nup = \"y\"\ncalibration_frame = 0\n[joints]\n", "m.toml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("calibration_frame"), "{e}");
}

#[test]
fn resampling_preserves_an_analytic_motion() {
    // A joint turning at constant angular velocity about a fixed axis, the root
    // moving linearly: resampling 30 -> 60 fps must land exactly on the curve.
    let axis = Vec3::new(0.3, -0.5, 0.8).normalize();
    let omega = 2.0; // rad/s
    let (fps, frames) = (30.0, 31);
    let names = vec!["root".to_string(), "a".to_string()];
    let mut poses = Vec::new();
    let mut trans = Vec::new();
    for f in 0..frames {
        let t = f as f64 / fps;
        poses.push(Vec3::zeros());
        poses.push(axis * (omega * t));
        trans.push(Vec3::new(1.5 * t, 0.0, -0.5 * t));
    }
    let clip = MotionClip {
        joint_names: names,
        poses,
        trans,
        betas: vec![],
        fps,
        source: "analytic".into(),
        retarget_deg: None,
        retarget_check: None,
    };
    let up = clip.resample(60.0);
    assert_eq!(up.frames(), 61);
    assert_eq!(up.fps, 60.0);
    for k in 0..up.frames() {
        let t = k as f64 / 60.0;
        let expected = rotation::exp(&(axis * (omega * t)));
        assert!((rotation::exp(&up.frame(k)[1]) - expected).norm() < 1e-9, "frame {k}");
        assert!((up.trans[k] - Vec3::new(1.5 * t, 0.0, -0.5 * t)).norm() < 1e-12);
    }
    // Down again: every other frame of the original.
    let down = up.resample(30.0);
    assert_eq!(down.frames(), frames);
    for f in 0..frames {
        assert!((rotation::exp(&down.frame(f)[1]) - rotation::exp(&clip.frame(f)[1])).norm() < 1e-9);
    }
}

#[test]
fn slerp_takes_the_short_way_across_pi() {
    // Angles just below and past pi about the same axis are 0.2 rad apart, not 2pi - 0.2.
    let axis = Vec3::new(0.0, 0.0, 1.0);
    let mk = |a: f64| vec![axis * a];
    let clip = MotionClip {
        joint_names: vec!["j".into()],
        poses: [mk(std::f64::consts::PI - 0.1), mk(-(std::f64::consts::PI - 0.1))].concat(),
        trans: vec![Vec3::zeros(); 2],
        betas: vec![],
        fps: 1.0,
        source: String::new(),
        retarget_deg: None,
        retarget_check: None,
    };
    let mid = clip.resample(2.0);
    let r = rotation::exp(&mid.frame(1)[0]);
    assert!((r - rotation::exp(&(axis * std::f64::consts::PI))).norm() < 1e-9);
}

#[test]
fn mirroring_swaps_sides_and_reflects() {
    let t = skeleton();
    let clip = random_clip(&t, 3);
    let m = clip.mirrored();
    let la = t.names.iter().position(|n| n == "LeftArm").unwrap();
    let ra = t.names.iter().position(|n| n == "RightArm").unwrap();
    let r = clip.frame(1)[la];
    assert_eq!(m.frame(1)[ra], Vec3::new(r.x, -r.y, -r.z));
    assert_eq!(m.trans[2].x, -clip.trans[2].x);
    assert_eq!(m.mirrored().poses, clip.poses);
    // Posed, the mirrored skeleton is the reflection of the original (symmetric rest).
    let pose = |c: &MotionClip, f: usize| {
        let local: Vec<Mat3> = c.frame(f).iter().map(rotation::exp).collect();
        t.pose(&local, t.rest_joints[0] + c.trans[f]).1
    };
    let (a, b) = (pose(&clip, 2), pose(&m, 2));
    let lh = t.names.iter().position(|n| n == "LeftForeArm").unwrap();
    let rh = t.names.iter().position(|n| n == "RightForeArm").unwrap();
    assert!((Vec3::new(-a[lh].x, a[lh].y, a[lh].z) - b[rh]).norm() < 1e-9);
    assert_eq!(empose_motion::resample::mirror_name("LHipJoint").as_deref(), Some("RHipJoint"));
    assert_eq!(empose_motion::resample::mirror_name("Hand_L").as_deref(), Some("Hand_R"));
    assert_eq!(empose_motion::resample::mirror_name("Head"), None);
}

#[test]
fn split_is_deterministic_stable_and_stratified() {
    use empose_motion::split::{assign, content_of, Split};
    let mut clips: Vec<(String, String)> = Vec::new();
    for content in ["walk", "run", "bow"] {
        for take in 0..12 {
            let name = format!("dataset-2_{content}_normal_{take:03}.bvh.gz");
            clips.push((name.clone(), content_of(&name)));
        }
    }
    assert_eq!(content_of("dataset-2_walk-turn-left_feminine_008.bvh.gz"), "walk-turn-left");
    assert_eq!(content_of("CMU_01_01.bvh"), "all");
    let a = assign(&clips);
    assert_eq!(a, assign(&clips), "deterministic");
    for content in ["walk", "run", "bow"] {
        for want in [Split::Train, Split::Validation, Split::Test] {
            assert!((0..clips.len()).any(|i| clips[i].1 == content && a[i] == want), "{content} has no {want:?} clip");
        }
    }
    // Adding a file of a new content type changes no existing assignment.
    let mut more = clips.clone();
    more.push(("dataset-1_dance_happy_001.bvh.gz".into(), "dance".into()));
    assert_eq!(&assign(&more)[..clips.len()], &a[..]);
    let train = a.iter().filter(|s| **s == Split::Train).count();
    assert!(train >= clips.len() / 2, "most clips train");
    // CMU subject 1's three takes hash to train, validation, validation: the test
    // split takes a validation clip, not the one training clip (which it took before).
    let cmu: Vec<(String, String)> =
        ["001_01.bvh.gz", "001_08.bvh.gz", "001_14.bvh.gz"].map(|n| (n.to_string(), content_of(n))).into();
    assert_eq!(cmu[0].1, "subject-001");
    assert_eq!(assign(&cmu), [Split::Test, Split::Train, Split::Validation]);
    // Every split of a type with three or more clips is filled, however they hash.
    for n in 3..8 {
        for offset in 0..40 {
            let names: Vec<(String, String)> =
                (0..n).map(|i| (format!("{:03}_{:02}.bvh", offset, i), "t".into())).collect();
            let a = assign(&names);
            for want in [Split::Train, Split::Validation, Split::Test] {
                assert!(a.contains(&want), "{n} clips from {offset}: {a:?}");
            }
        }
    }
}

#[test]
fn amass_layout_loads() {
    use empose_npz::NpzOut;
    let dir = std::env::temp_dir().join(format!("empose-amass-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let frames = 5;
    for (width, joints, key) in [(156usize, 52usize, "mocap_framerate"), (72, 24, "mocap_frame_rate")] {
        let path = dir.join(format!("a{width}.npz"));
        let poses: Vec<f64> = (0..frames * width).map(|i| (i as f64 * 0.01).sin()).collect();
        NpzOut::new()
            .f64("poses", &[frames, width], poses.clone())
            .f64("trans", &[frames, 3], vec![0.5; frames * 3])
            .f64("betas", &[16], vec![0.1; 16])
            .f64(key, &[], vec![120.0])
            .write_atomic(&path)
            .unwrap();
        let clip = MotionClip::from_amass(&path).unwrap();
        assert_eq!((clip.frames(), clip.joints(), clip.fps, clip.betas.len()), (frames, joints, 120.0, 16));
        assert_eq!(clip.joint_names[0], "pelvis");
        assert_eq!(clip.frame(2)[1].x, poses[2 * width + 3]);
    }
    let bad = dir.join("bad.npz");
    NpzOut::new()
        .f64("poses", &[2, 70], vec![0.0; 140])
        .f64("trans", &[2, 3], vec![0.0; 6])
        .write_atomic(&bad)
        .unwrap();
    let e = MotionClip::from_amass(&bad).unwrap_err().to_string();
    assert!(e.contains("'poses'") && e.contains("72") && e.contains("156"), "{e}");
    let nofps = dir.join("nofps.npz");
    NpzOut::new()
        .f64("poses", &[2, 72], vec![0.0; 144])
        .f64("trans", &[2, 3], vec![0.0; 6])
        .write_atomic(&nofps)
        .unwrap();
    let e = MotionClip::from_amass(&nofps).unwrap_err().to_string();
    assert!(e.contains("mocap_framerate"), "{e}");
    // Found by the npz_amass fuzz target: a finite pose past float32 was read,
    // then written as -inf and refused by the clip reader.
    let huge = dir.join("huge.npz");
    let mut poses = vec![0.0; 144];
    poses[100] = -1e300;
    NpzOut::new()
        .f64("poses", &[2, 72], poses)
        .f64("trans", &[2, 3], vec![0.0; 6])
        .f64("mocap_framerate", &[], vec![60.0])
        .write_atomic(&huge)
        .unwrap();
    let e = MotionClip::from_amass(&huge).unwrap_err().to_string();
    assert!(e.contains("'poses'") && e.contains("-1e300") && e.contains("flat index 100"), "{e}");
    // ... and a rate so small that frame counts at other rates overflowed.
    let slow = dir.join("slow.npz");
    NpzOut::new()
        .f64("poses", &[2, 72], vec![0.0; 144])
        .f64("trans", &[2, 3], vec![0.0; 6])
        .f64("mocap_framerate", &[], vec![1e-300])
        .write_atomic(&slow)
        .unwrap();
    let e = MotionClip::from_amass(&slow).unwrap_err().to_string();
    assert!(e.contains("'mocap_framerate'") && e.contains("0.0167..=10000"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn empty_clips_do_not_panic() {
    let clip = MotionClip {
        joint_names: vec!["a".into()],
        poses: vec![],
        trans: vec![],
        betas: vec![],
        fps: 30.0,
        source: String::new(),
        retarget_deg: None,
        retarget_check: None,
    };
    assert_eq!(clip.resample(60.0).frames(), 0);
    assert_eq!(clip.sample(1.0).0.len(), 1);
    assert_eq!(clip.mirrored().frames(), 0);
}

#[test]
fn joint_angles_follow_the_source_and_catch_a_bone_laid_off_it() {
    let t = skeleton();
    let clip = random_clip(&t, 40);
    let q = joint_orients(t.names.len());
    let bvh = rerig(&clip, &t, &q);
    let arm = t.index("LeftArm").unwrap();
    let declared =
        |turn: Mat3| identity_map(&t, declared_tpose(&t, &q, |j| if j == arm { turn } else { Mat3::identity() }));
    let (_, good) = Retargeter::new(&bvh, &declared(Mat3::identity()), &t).unwrap().run(&bvh, "x", None);
    assert!(good.joint_angles.max_deg < 1e-3, "{:?}", good.joint_angles);
    // The upper arm's reference tilted by 30° off its bone: the bone-direction
    // figure only grows by a constant, the elbow-side angle drifts frame by frame.
    let fore = t.index("LeftForeArm").unwrap();
    let bone = q[arm].transpose() * (t.rest_joints[fore] - t.rest_joints[arm]);
    let tilt = rotation::exp(&(bone.cross(&Vec3::x()).normalize() * 30f64.to_radians()));
    let (_, bad) = Retargeter::new(&bvh, &declared(tilt), &t).unwrap().run(&bvh, "x", None);
    assert!(bad.joint_angles.max_deg > 10.0, "{:?}", bad.joint_angles);
    assert!(bad.joint_angles.joint.starts_with("Left"), "{:?}", bad.joint_angles);
}

/// A standing pose that is not symmetric: the left arm hangs turned and the right leg stands out.
fn lopsided_stance(t: &TargetSkeleton) -> MotionClip {
    let mut clip = random_clip(t, 2);
    let n = t.names.len();
    for (j, r) in clip.poses[n..].iter_mut().enumerate() {
        *r = match t.names[j].as_str() {
            "LeftArm" => Vec3::new(0.0, 0.35, -0.6),
            "RightArm" => Vec3::new(0.0, 0.0, 0.7),
            "RightUpLeg" => Vec3::new(0.1, 0.3, -0.15),
            _ => Vec3::zeros(),
        };
    }
    clip
}

#[test]
fn a_symmetric_reference_is_its_own_mirror_image() {
    let t = skeleton();
    let clip = lopsided_stance(&t);
    let bvh = bvh_from_clip(&clip, &t.parents, &t.rest_joints);
    let map = identity_map(&t, reference(ReferenceKind::Rest, None));
    let take = empose_motion::standing_rotations(&bvh, &map, &t, 1).unwrap();
    let mirror = empose_motion::RigMirror::new(&bvh, &map, &t).unwrap();
    let mirrored = mirror.mirrored(&bvh, &take);
    let asymmetry = |locals: &BTreeMap<String, Mat3>| {
        [("LeftArm", "RightArm"), ("LeftForeArm", "RightForeArm"), ("LeftUpLeg", "RightUpLeg"), ("LeftLeg", "RightLeg")]
            .iter()
            .map(|(l, r)| {
                let d = mirror.reflect(&locals[*l]).transpose() * locals[*r];
                rotation::log(&d).norm().to_degrees()
            })
            .fold(0.0, f64::max)
    };
    let plain = empose_motion::mean_rotations(std::slice::from_ref(&take));
    assert!(asymmetry(&plain) > 5.0, "the stance should be lopsided: {}", asymmetry(&plain));
    let mut symmetric = empose_motion::mean_rotations(&[take, mirrored]);
    assert!(asymmetry(&symmetric) < 1e-6, "{}", asymmetry(&symmetric));
    // The hinge fit pools both sides, so the twists it sets are mirror images too.
    let motion = [bvh_from_clip(&random_clip(&t, 30), &t.parents, &t.rest_joints)];
    let fits = empose_motion::align_hinges(&mut symmetric, &bvh, &map, &t, &motion, Some(&mirror)).unwrap();
    assert_eq!(fits.len(), 4);
    for pair in fits.chunks(2) {
        assert!((pair[0].twist_deg + pair[1].twist_deg).abs() < 1e-6, "{fits:?}");
        assert!(pair[0].twist_deg.abs() > 0.01, "a fit that turns nothing shows nothing: {fits:?}");
    }
    assert!(asymmetry(&symmetric) < 1e-6, "{}", asymmetry(&symmetric));
}

#[test]
fn a_rig_that_is_not_mirror_symmetric_cannot_be_mirrored() {
    let t = skeleton();
    let clip = lopsided_stance(&t);
    let mut bvh = bvh_from_clip(&clip, &t.parents, &t.rest_joints);
    let map = identity_map(&t, reference(ReferenceKind::Rest, None));
    let right_leg = bvh.joint("RightLeg").unwrap();
    bvh.joints[right_leg].offset += Vec3::new(0.0, 0.0, 0.2);
    let err = empose_motion::RigMirror::new(&bvh, &map, &t).err().unwrap().to_string();
    assert!(err.contains("cannot be mirrored") && err.contains("Leg"), "{err}");
}
