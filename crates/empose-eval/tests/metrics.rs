//! Metric cases with known answers.

use empose_body::{rotation, BodyModel, Pose, Vec3};
use empose_eval::{jitter, score, Evaluation, JointSets, ScoreError, ScoredSequence};

/// The paper-protocol evaluation of one sequence; `complete` per frame.
fn evaluate(m: &BodyModel, s: &JointSets, pred: &[Pose], truth: &[Pose], complete: &[bool], fps: f64) -> Evaluation {
    let seq = ScoredSequence::new(pred, truth, complete, 1, fps);
    score(m, s, &[seq]).unwrap().paper.unwrap()
}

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

#[test]
fn standard_deviation_is_over_frames() {
    // Frame errors 0 and e: mean e/2, standard deviation e/2.
    let m = model();
    let s = JointSets::for_model(&m).unwrap();
    let truth = Pose::rest(&m);
    let mut bent = truth.clone();
    bent.rotations[m.joint("LeftForeArm").unwrap()] = Vec3::new(0.0, 0.0, 0.5);
    let e = evaluate(&m, &s, &[bent.clone(), truth.clone()], &[truth.clone(), truth.clone()], &[true, true], 60.0);
    let one = evaluate(&m, &s, &[bent], std::slice::from_ref(&truth), &[true], 60.0);
    assert!(one.mpjpe_mm > 1.0 && one.mpjpe_std_mm == 0.0);
    for (mean, std, single) in [
        (e.mpjpe_mm, e.mpjpe_std_mm, one.mpjpe_mm),
        (e.pa_mpjpe_mm, e.pa_mpjpe_std_mm, one.pa_mpjpe_mm),
        (e.mpjae_deg, e.mpjae_std_deg, one.mpjae_deg),
    ] {
        assert!((mean - single / 2.0).abs() < 1e-9 && (std - single / 2.0).abs() < 1e-9, "{mean} {std} {single}");
    }
}

#[test]
fn jitter_never_crosses_a_sequence_boundary() {
    // Two still sequences far apart: as one sequence the jump is jitter, as two it is not.
    let m = model();
    let s = JointSets::for_model(&m).unwrap();
    let a = vec![Pose::rest(&m); 6];
    let mut moved = Pose::rest(&m);
    moved.rotations[0] = Vec3::new(0.0, 0.0, 1.0);
    let b = vec![moved; 6];
    let present = vec![true; 6];
    let two = [ScoredSequence::new(&a, &a, &present, 1, 60.0), ScoredSequence::new(&b, &b, &present, 1, 60.0)];
    let sc = score(&m, &s, &two).unwrap();
    assert!(sc.all.jitter < 1e-6 && sc.truth_jitter < 1e-6, "{sc:?}");
    let joined: Vec<Pose> = a.iter().chain(&b).cloned().collect();
    let one = score(&m, &s, &[ScoredSequence::new(&joined, &joined, &[true; 12], 1, 60.0)]).unwrap();
    assert!(one.all.jitter > 1.0 && one.truth_jitter == one.all.jitter);
    // The paper protocol and every frame are one pass: same frames, same numbers here.
    assert_eq!(sc.paper.as_ref().unwrap(), &sc.all);
}

#[test]
fn sequences_that_cannot_be_scored_are_refused() {
    let m = model();
    let s = JointSets::for_model(&m).unwrap();
    let p = vec![Pose::rest(&m); 3];
    assert_eq!(score(&m, &s, &[]).unwrap_err(), ScoreError::NoFrames);
    let short = ScoredSequence::new(&p[..2], &p, &[true; 3], 1, 60.0);
    assert!(matches!(score(&m, &s, &[short]).unwrap_err(), ScoreError::Length { sequence: 0, pred: 2, truth: 3 }));
    let mask = ScoredSequence::new(&p, &p, &[true; 2], 1, 60.0);
    assert!(matches!(score(&m, &s, &[mask]).unwrap_err(), ScoreError::Mask { .. }));
    let fps = ScoredSequence::new(&p, &p, &[true; 3], 1, f64::NAN);
    assert!(matches!(score(&m, &s, &[fps]).unwrap_err(), ScoreError::Fps { .. }));
    // No complete frame: no paper protocol, every frame still scored.
    let none = score(&m, &s, &[ScoredSequence::new(&p, &p, &[false; 3], 1, 60.0)]).unwrap();
    assert!(none.paper.is_none() && none.all.frames == 3);
}
