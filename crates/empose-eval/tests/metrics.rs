//! Metric cases with known answers.

use empose_body::{rotation, BodyModel, Pose, Vec3};
use empose_eval::{evaluate, jitter, JointSets};

fn model() -> BodyModel {
    BodyModel::open_default()
}

#[test]
fn joint_sets_have_the_papers_sizes() {
    let m = model();
    let s = JointSets::for_model(&m).unwrap();
    assert_eq!((s.body.len(), s.mpjpe.len(), s.mpjae.len()), (22, 20, 15));
    assert_eq!(m.joint_names[s.root], "Hips");
    assert!(!s.mpjpe.contains(&m.joint("LeftToeBase").unwrap()), "feet are out of MPJPE");
    assert!(s.mpjae.contains(&m.joint("LeftForeArm").unwrap()) && !s.mpjae.contains(&m.joint("LeftHand").unwrap()));
}

#[test]
fn identical_poses_score_zero_and_translation_is_ignored() {
    let m = model();
    let s = JointSets::for_model(&m).unwrap();
    let mut p = Pose::rest(&m);
    p.rotations[m.joint("LeftArm").unwrap()] = Vec3::new(0.3, 0.2, -0.5);
    let mut q = p.clone();
    q.trans = Vec3::new(5.0, 1.0, -2.0);
    let e = evaluate(&m, &s, &[p.clone(), p.clone()], &[q.clone(), q], &[true, true], 60.0);
    assert!(e.mpjpe_mm < 1e-9 && e.pa_mpjpe_mm < 1e-9 && e.mpjae_deg < 1e-9);
    assert_eq!(e.frames, 2);
}

#[test]
fn known_errors() {
    let m = model();
    let s = JointSets::for_model(&m).unwrap();
    let truth = Pose::rest(&m);
    // A global yaw of 90 degrees: MPJAE is 0 (root set to identity, the rest follows
    // it rigidly), PA-MPJPE is 0 (a rotation), MPJPE is the mean chord of the turn.
    let mut yaw = truth.clone();
    yaw.rotations[0] = Vec3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0);
    let e = evaluate(&m, &s, std::slice::from_ref(&yaw), std::slice::from_ref(&truth), &[true], 60.0);
    assert!(e.mpjae_deg < 1e-9 && e.pa_mpjpe_mm < 1e-6, "{e:?}");
    let r = rotation::exp(&yaw.rotations[0]);
    let joints = m.shaped_joints(&[0.0; 10]);
    let root = joints[s.root];
    let expected: f64 =
        s.mpjpe.iter().map(|&j| ((r * (joints[j] - root) + root) - joints[j]).norm()).sum::<f64>() / 20.0 * 1000.0;
    assert!((e.mpjpe_mm - expected).abs() < 1e-6, "{} vs {expected}", e.mpjpe_mm);
    // Bending one elbow by 30 degrees: MPJAE = 30 deg on the elbow only -> 30/15 = 2 deg;
    // only the wrist moves among the MPJPE joints.
    let mut bent = truth.clone();
    let elbow = m.joint("LeftForeArm").unwrap();
    bent.rotations[elbow] = Vec3::new(0.0, 0.0, 30f64.to_radians());
    let e = evaluate(&m, &s, &[bent], std::slice::from_ref(&truth), &[true], 60.0);
    assert!((e.mpjae_deg - 2.0).abs() < 1e-9, "{}", e.mpjae_deg);
    // The wrist turns about the elbow's z axis: its chord uses the part of the forearm across that axis.
    let v = joints[m.joint("LeftHand").unwrap()] - joints[elbow];
    let across = Vec3::new(v.x, v.y, 0.0).norm();
    let chord = 2.0 * across * (15f64.to_radians()).sin();
    assert!((e.mpjpe_mm - chord / 20.0 * 1000.0).abs() < 1e-6);
    // Per joint, under the model's names: the error is the left wrist's, and
    // the list is the 20 MPJPE joints (no fixed joints, both thighs and arms).
    let names: Vec<&str> = e.per_joint.iter().map(|j| j.joint.as_str()).collect();
    assert_eq!(names.len(), 20);
    for present in ["RightUpLeg", "LeftArm", "LeftHand", "Head"] {
        assert!(names.contains(&present), "{present} in {names:?}");
    }
    for absent in ["LHipJoint", "LThumb", "Neck1", "LeftToeBase", "RightToeBase"] {
        assert!(!names.contains(&absent), "{absent} in {names:?}");
    }
    for j in &e.per_joint {
        let expected = if j.joint == "LeftHand" { chord * 1000.0 } else { 0.0 };
        assert!((j.mpjpe_mm - expected).abs() < 1e-6, "{j:?}");
    }
    let wrist = e.per_joint.iter().find(|j| j.joint == "LeftHand").unwrap();
    assert_eq!(wrist.smpl, "left_wrist");
    // Excluded frames do not count.
    let e = evaluate(&m, &s, &[yaw, truth.clone()], &[truth.clone(), truth], &[false, true], 60.0);
    assert_eq!(e.frames, 1);
    assert!(e.mpjpe_mm < 1e-9);
}

#[test]
fn jitter_of_known_motions() {
    // Constant velocity: no jitter; x = t^3: third difference 6 dt^3, times fps^3 = 6.
    let fps = 60.0;
    let linear: Vec<Vec<Vec3>> = (0..10).map(|f| vec![Vec3::new(0.1 * f as f64, 0.0, 0.0)]).collect();
    assert!(jitter(&linear, fps) < 1e-9);
    let cubic: Vec<Vec<Vec3>> = (0..10).map(|f| vec![Vec3::new((f as f64 / fps).powi(3), 0.0, 0.0)]).collect();
    assert!((jitter(&cubic, fps) - 6.0).abs() < 1e-6);
}

#[test]
fn the_paper_protocol_scores_frames_with_every_sensor_present() {
    let mask = [true, true, true, false, false, false, true, true];
    assert_eq!(empose_eval::every_sensor_present(&mask, 2), [true, false, false, true]);
    assert_eq!(empose_eval::every_sensor_present(&mask, 4), [false, false]);
}
