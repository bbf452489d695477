//! The optimisation baselines: the prior's and the objective's gradients
//! against finite differences, the prior file's round trip, and fits that
//! recover known poses from ideal sensors (and fail without orientations
//! where positions cannot decide).

use empose_body::{rotation, BodyModel, Pose, Vec3};
use empose_fit::{
    fitter::predict, prior::prior_joints, Anchor, FitMethod, FitSettings, Fitter, PosePrior, PriorSettings, Refit,
};
use empose_sensors::{Placement, RigState, SensorOffset, SensorReading, SensorRig};
use rand::{Rng, SeedableRng};

fn model() -> BodyModel {
    BodyModel::open_default()
}

fn rig(model: &BodyModel, preset: &str) -> SensorRig {
    SensorRig::new(model, &Placement::preset(preset, model).unwrap()).unwrap()
}

/// Poses whose body joints scatter around a bent-elbow, bent-knee stance, in two clusters.
fn stance_poses(model: &BodyModel, n: usize, spread: f64, seed: u64) -> Vec<Vec<Vec3>> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let joints = prior_joints(model);
    (0..n)
        .map(|i| {
            let mut r = vec![Vec3::zeros(); model.num_joints()];
            let centre = if i % 2 == 0 { 0.3 } else { -0.2 };
            for &j in &joints {
                r[j] = Vec3::new(
                    centre + spread * rng.random_range(-1.0..1.0),
                    spread * rng.random_range(-1.0..1.0),
                    0.5 * centre + spread * rng.random_range(-1.0..1.0),
                );
            }
            r
        })
        .collect()
}

fn prior(model: &BodyModel) -> PosePrior {
    let settings = PriorSettings { components: 2, ..PriorSettings::default() };
    PosePrior::learn(model, &stance_poses(model, 400, 0.4, 1), settings).unwrap().for_model(model).unwrap()
}

/// A pose of these articulated-joint rotations, its fixed joints where motion data holds them
/// (`Pose::base`): a fit can only move the articulated ones.
fn pose_from(model: &BodyModel, rotations: &[Vec3]) -> Pose {
    let mut p = Pose::base(model);
    for (j, r) in rotations.iter().enumerate().filter(|&(j, _)| model.articulated[j]) {
        p.rotations[j] = *r;
    }
    p
}

#[test]
fn prior_energy_gradient_matches_finite_differences() {
    let m = model();
    let pr = prior(&m);
    let pose = pose_from(&m, &stance_poses(&m, 1, 0.5, 9)[0]);
    let mut grad = vec![Vec3::zeros(); m.num_joints()];
    let e = pr.energy(&pose, 1.0, &mut grad);
    assert!(e.is_finite());
    let h = 1e-6;
    let mut checked = 0;
    for &j in &prior_joints(&m) {
        for (a, analytic) in grad[j].iter().enumerate() {
            let (mut plus, mut minus) = (pose.clone(), pose.clone());
            plus.rotations[j][a] += h;
            minus.rotations[j][a] -= h;
            let mut sink = vec![Vec3::zeros(); m.num_joints()];
            let fd = (pr.energy(&plus, 1.0, &mut sink) - pr.energy(&minus, 1.0, &mut sink)) / (2.0 * h);
            assert!((fd - analytic).abs() <= 1e-5 * (1.0 + fd.abs()), "joint {j} axis {a}: {fd} vs {analytic}");
            checked += 1;
        }
    }
    assert_eq!(checked, 3 * prior_joints(&m).len());
}

#[test]
fn em_finds_the_two_stances_the_poses_scatter_around() {
    let m = model();
    let PosePrior::Mixture(pr) = prior(&m) else { panic!("learn makes a mixture") };
    let d = 3 * prior_joints(&m).len();
    let mut found: Vec<(f64, f64)> = (0..pr.components()).map(|k| (pr.component(k).1[0], pr.component(k).0)).collect();
    found.sort_by(|a, b| a.0.total_cmp(&b.0));
    // Uniform scatter of +-0.4 about 0.3 and -0.2 on every joint's first axis, half the poses each.
    assert!((found[0].0 + 0.2).abs() < 0.05 && (found[1].0 - 0.3).abs() < 0.05, "{found:?}");
    assert!((found[0].1 - 0.5).abs() < 0.05, "{found:?}");
    let means: Vec<&[f64]> = (0..2).map(|k| pr.component(k).1).collect();
    let z_mean = |k: usize| (0..d).filter(|i| i % 3 == 2).map(|i| means[k][i]).sum::<f64>() / (d / 3) as f64;
    let (lo, hi) = if means[0][0] < means[1][0] { (0, 1) } else { (1, 0) };
    assert!((z_mean(lo) + 0.1).abs() < 0.03 && (z_mean(hi) - 0.15).abs() < 0.03, "{} {}", z_mean(lo), z_mean(hi));
}

#[test]
fn prior_prefers_the_poses_it_learned() {
    let m = model();
    let pr = prior(&m);
    let mut sink = vec![Vec3::zeros(); m.num_joints()];
    let learned = pose_from(&m, &stance_poses(&m, 1, 0.0, 3)[0]);
    let mut odd = learned.clone();
    for j in prior_joints(&m) {
        odd.rotations[j] = Vec3::new(-1.5, 1.2, 0.9);
    }
    assert!(pr.energy(&learned, 1.0, &mut sink) + 50.0 < pr.energy(&odd, 1.0, &mut sink));
}

#[test]
fn prior_file_round_trips_and_bad_files_are_named() {
    let m = model();
    let pr = prior(&m);
    let bytes = pr.to_bytes();
    let back = PosePrior::from_bytes("p.safetensors", &bytes).unwrap().for_model(&m).unwrap();
    let pose = pose_from(&m, &stance_poses(&m, 1, 0.5, 4)[0]);
    let (mut g1, mut g2) = (vec![Vec3::zeros(); m.num_joints()], vec![Vec3::zeros(); m.num_joints()]);
    let (e1, e2) = (pr.energy(&pose, 1.0, &mut g1), back.energy(&pose, 1.0, &mut g2));
    assert!((e1 - e2).abs() < 1e-9 * e1.abs().max(1.0), "{e1} vs {e2}");
    assert_eq!(back.joints(), pr.joints());
    let err = PosePrior::from_bytes("p.safetensors", b"not a file").unwrap_err().to_string();
    assert!(err.contains("p.safetensors"), "{err}");
    let PosePrior::Mixture(mut renamed) = back.clone() else { panic!("a mixture") };
    renamed.joints[0] = "Tail".into();
    let err = renamed.for_model(&m).unwrap_err().to_string();
    assert!(err.contains("'Tail'"), "{err}");
    let few = PosePrior::learn(&m, &stance_poses(&m, 5, 0.1, 1), PriorSettings::default()).unwrap_err().to_string();
    assert!(few.contains("too few"), "{few}");
}

/// The ideal readings of `pose`.
fn read(model: &BodyModel, rig: &SensorRig, pose: &Pose, offsets: &[SensorOffset]) -> Vec<SensorReading> {
    let mut state = RigState::default();
    rig.read(model, pose, offsets, &mut state);
    state.readings.clone()
}

fn truth(model: &BodyModel) -> Pose {
    let mut p = pose_from(model, &stance_poses(model, 1, 0.15, 5)[0]);
    p.trans = Vec3::new(0.3, -0.2, 0.1);
    p.rotations[0] = Vec3::new(0.1, 2.1, -0.05);
    p.betas[0] = 0.8;
    p.betas[2] = -0.5;
    p
}

fn offsets(n: usize) -> Vec<SensorOffset> {
    (0..n)
        .map(|i| SensorOffset {
            translation: Vec3::new(0.01, -0.005 * i as f64 / n as f64, 0.02),
            rotation: rotation::exp(&Vec3::new(0.1, -0.05, 0.2 * i as f64 / n as f64)),
        })
        .collect()
}

#[test]
fn objective_gradient_matches_finite_differences() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let off = offsets(r.len());
    let measured = read(&m, &r, &truth(&m), &off);
    let mask = vec![true; r.len()];
    let mut at = truth(&m);
    at.rotations[3] += Vec3::new(0.1, -0.2, 0.05);
    at.trans += Vec3::new(0.02, 0.0, -0.01);
    at.betas[1] = 0.4;
    // The prediction term's gradient too: an anchored fit about a pose away from `at`.
    let mut predicted = truth(&m);
    predicted.rotations[7] += Vec3::new(-0.2, 0.1, 0.3);
    predicted.trans += Vec3::new(0.0, 0.03, 0.0);
    predicted.betas[3] = -0.6;
    let anchor = Some(Anchor { rotation_sigma_rad: 0.05, translation_sigma_m: 0.01, memory: 1.0 });
    let cases = [(FitMethod::PosOri, None), (FitMethod::PosOnly, None), (FitMethod::PosOri, anchor)];
    for (method, anchor) in cases {
        let settings = FitSettings { anchor, ..FitSettings::default() };
        let f = Fitter { model: &m, rig: &r, prior: &pr, method, settings };
        let (_, g) = f.objective(&at, &measured, &mask, &off, Some(&predicted));
        let value = |p: &Pose| f.objective(p, &measured, &mask, &off, Some(&predicted)).0;
        if anchor.is_some() {
            let plain = Fitter { settings: FitSettings::default(), ..f.clone() };
            let free = plain.objective(&at, &measured, &mask, &off, Some(&predicted)).0;
            assert!(value(&at) > free + 100.0, "the term must weigh in to test its gradient");
        }
        let h = 1e-6;
        let tol = |fd: f64| 1e-4 * (1.0 + fd.abs());
        for j in (0..m.num_joints()).filter(|&j| m.articulated[j]) {
            for a in 0..3 {
                let (mut plus, mut minus) = (at.clone(), at.clone());
                plus.rotations[j][a] += h;
                minus.rotations[j][a] -= h;
                let fd = (value(&plus) - value(&minus)) / (2.0 * h);
                assert!(
                    (fd - g.rotations[j][a]).abs() < tol(fd),
                    "{method:?} joint {j}/{a}: {fd} vs {}",
                    g.rotations[j][a]
                );
            }
        }
        for a in 0..3 {
            let (mut plus, mut minus) = (at.clone(), at.clone());
            plus.trans[a] += h;
            minus.trans[a] -= h;
            let fd = (value(&plus) - value(&minus)) / (2.0 * h);
            assert!((fd - g.trans[a]).abs() < tol(fd), "{method:?} trans {a}: {fd} vs {}", g.trans[a]);
        }
        for b in 0..m.shape_dims {
            let (mut plus, mut minus) = (at.clone(), at.clone());
            plus.betas[b] += h;
            minus.betas[b] -= h;
            let fd = (value(&plus) - value(&minus)) / (2.0 * h);
            assert!((fd - g.betas[b]).abs() < tol(fd), "{method:?} beta {b}: {fd} vs {}", g.betas[b]);
        }
    }
}

/// Mean distance of the model joints, metres.
fn joint_error(model: &BodyModel, a: &Pose, b: &Pose) -> f64 {
    let ka = empose_body::Kinematics::new(model, a);
    let kb = empose_body::Kinematics::new(model, b);
    ka.positions.iter().zip(&kb.positions).map(|(x, y)| (x - y).norm()).sum::<f64>() / ka.positions.len() as f64
}

#[test]
fn pos_ori_recovers_a_turned_and_moved_body_from_ideal_sensors() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let off = offsets(r.len());
    let t = truth(&m);
    let measured = read(&m, &r, &t, &off);
    let mask = vec![true; r.len()];
    // The prior is weak against exact sensors: the fit must land on the truth, heading 120 deg away from rest.
    let settings = FitSettings { prior_weight: 0.01, ..FitSettings::default() };
    let f = Fitter { model: &m, rig: &r, prior: &pr, method: FitMethod::PosOri, settings };
    let fitted = f.fit(&measured, &mask, &off).unwrap();
    let err = joint_error(&m, &fitted[0], &t);
    assert!(err < 0.01, "first frame: {:.1} mm", err * 1e3);
    // A second frame, moved a little, from the first one's solution.
    let mut t2 = t.clone();
    t2.rotations[16] += Vec3::new(0.3, 0.0, 0.1);
    t2.trans += Vec3::new(0.05, 0.0, 0.0);
    let both: Vec<SensorReading> = measured.iter().copied().chain(read(&m, &r, &t2, &off)).collect();
    let fitted = f.fit(&both, &[mask.clone(), mask.clone()].concat(), &off).unwrap();
    let err2 = joint_error(&m, &fitted[1], &t2);
    assert!(err2 < 0.01, "second frame: {:.1} mm", err2 * 1e3);
}

#[test]
fn missing_and_nan_sensors_are_data() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let t = truth(&m);
    let mut measured = read(&m, &r, &t, &[]);
    measured[3].position[0] = f64::NAN;
    let mut mask = vec![true; r.len()];
    mask[5] = false;
    let settings = FitSettings { prior_weight: 0.01, ..FitSettings::default() };
    let f = Fitter { model: &m, rig: &r, prior: &pr, method: FitMethod::PosOri, settings };
    let nothing = vec![false; r.len()];
    let frames: Vec<SensorReading> = measured.iter().copied().chain(measured.iter().copied()).collect();
    let fitted = f.fit(&frames, &[mask.clone(), nothing].concat(), &[]).unwrap();
    assert!(joint_error(&m, &fitted[0], &t) < 0.02);
    assert_eq!(fitted[1], fitted[0], "a frame without sensors keeps the previous pose");
    let err = f.fit(&frames[..5], &mask[..5], &[]).unwrap_err().to_string();
    assert!(err.contains("5 readings"), "{err}");
}

#[test]
fn with_six_sensors_positions_alone_leave_what_orientations_pin_down() {
    let m = model();
    let r = rig(&m, "6");
    let pr = prior(&m);
    let t = truth(&m);
    let measured = read(&m, &r, &t, &[]);
    let mask = vec![true; r.len()];
    let settings = FitSettings { prior_weight: 0.01, ..FitSettings::default() };
    let err = |method| {
        let f = Fitter { model: &m, rig: &r, prior: &pr, method, settings };
        joint_error(&m, &f.fit(&measured, &mask, &[]).unwrap()[0], &t)
    };
    let (ori, pos) = (err(FitMethod::PosOri), err(FitMethod::PosOnly));
    assert!(ori < 0.02, "pos+ori with 6 sensors: {:.1} mm", ori * 1e3);
    assert!(pos > ori, "pos-only {:.1} mm, pos+ori {:.1} mm", pos * 1e3, ori * 1e3);
}

/// Frame readings of `poses`, one after another.
fn read_all(model: &BodyModel, rig: &SensorRig, poses: &[Pose], offsets: &[SensorOffset]) -> Vec<SensorReading> {
    poses.iter().flat_map(|p| read(model, rig, p, offsets)).collect()
}

#[test]
fn the_prediction_carries_the_previous_correction_onto_the_new_estimate() {
    let m = model();
    let before = truth(&m);
    let mut now = before.clone();
    now.rotations[4] += Vec3::new(0.2, -0.1, 0.05);
    now.trans += Vec3::new(0.01, 0.0, 0.02);
    now.betas[1] += 0.1;
    let mut refined = before.clone();
    refined.rotations[4] += Vec3::new(-0.1, 0.3, 0.0);
    refined.rotations[0] += Vec3::new(0.0, 0.2, 0.0);
    refined.trans += Vec3::new(0.0, -0.03, 0.0);
    refined.betas[2] += 0.4;
    let close = |a: &Pose, b: &Pose| {
        a.rotations.iter().zip(&b.rotations).all(|(x, y)| {
            (rotation::exp(x).transpose() * rotation::exp(y) - empose_body::Mat3::identity()).norm() < 1e-9
        }) && (a.trans - b.trans).norm() < 1e-12
            && a.betas.iter().zip(&b.betas).all(|(x, y)| (x - y).abs() < 1e-12)
    };
    // Memory 0 forgets the correction; memory 1 keeps all of it: R_before^T R_refined = R_now^T R_pred.
    assert!(close(&predict(&refined, &before, &now, 0.0), &now));
    let kept = predict(&refined, &before, &now, 1.0);
    for j in 0..m.num_joints() {
        let c_then = rotation::exp(&before.rotations[j]).transpose() * rotation::exp(&refined.rotations[j]);
        let c_now = rotation::exp(&now.rotations[j]).transpose() * rotation::exp(&kept.rotations[j]);
        assert!((c_then - c_now).norm() < 1e-9, "joint {j}");
    }
    assert!((kept.trans - (now.trans + refined.trans - before.trans)).norm() < 1e-12);
    assert!((kept.betas[2] - (now.betas[2] + 0.4)).abs() < 1e-12);
    // An estimate that does not change predicts the refined pose itself.
    assert!(close(&predict(&refined, &before, &before, 1.0), &refined));
    // Half the memory: half the correction's angle.
    let half = predict(&refined, &before, &now, 0.5);
    let angle = |p: &Pose| {
        rotation::log(&(rotation::exp(&now.rotations[4]).transpose() * rotation::exp(&p.rotations[4]))).norm()
    };
    assert!((angle(&half) - 0.5 * angle(&kept)).abs() < 1e-9, "{} vs {}", angle(&half), angle(&kept));
}

/// A walk of 40 frames (a knee swinging, the body moving on) and that knee's index.
fn knee_walk(m: &BodyModel) -> (usize, Vec<Pose>) {
    let knee = m.joint_names.iter().position(|n| n == "LeftLeg").unwrap();
    let frames = (0..40)
        .map(|t| {
            let mut p = truth(m);
            p.rotations[knee] += Vec3::new(0.3 * (t as f64 * 0.1).sin(), 0.0, 0.0);
            p.trans += Vec3::new(0.01 * t as f64, 0.0, 0.0);
            p
        })
        .collect();
    (knee, frames)
}

/// The knee walk, and a learned estimate of it that holds the knee 0.5 rad off on the frames `off` names.
fn knee_failing(m: &BodyModel, off: impl Fn(usize) -> bool) -> (usize, Vec<Pose>, Vec<Pose>) {
    let (knee, frames) = knee_walk(m);
    let learned = frames
        .iter()
        .enumerate()
        .map(|(t, p)| {
            let mut e = p.clone();
            if off(t) {
                e.rotations[knee] += Vec3::new(0.5, 0.0, 0.0);
            }
            e
        })
        .collect();
    (knee, frames, learned)
}

/// A refit gate of `mm` and `deg` that fits at once, on every frame, with no easing.
fn gate(mm: f64, deg: f64) -> Refit {
    Refit {
        position_m: mm / 1000.0,
        orientation_rad: deg.to_radians(),
        complete_frames_only: false,
        persistence: 1,
        easing_frames: None,
    }
}

/// The angle between joint `j`'s rotations in `a` and `b`, radians.
fn joint_angle(a: &Pose, b: &Pose, j: usize) -> f64 {
    rotation::angle_between(&rotation::exp(&a.rotations[j]), &rotation::exp(&b.rotations[j]))
}

#[test]
fn an_anchored_refinement_takes_out_a_constant_error_and_moves_less_with_noise() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let off = offsets(r.len());
    // A walk of 40 frames; the learned estimate holds a knee 0.4 rad off throughout.
    let (knee, frames) = knee_walk(&m);
    let learned: Vec<Pose> = frames
        .iter()
        .map(|p| {
            let mut e = p.clone();
            e.rotations[knee] += Vec3::new(0.4, 0.0, 0.0);
            e
        })
        .collect();
    let mask = vec![true; r.len() * frames.len()];
    let anchor = Anchor { rotation_sigma_rad: 0.05, translation_sigma_m: 0.01, memory: 1.0 };
    let anchored = FitSettings { prior_weight: 0.01, anchor: Some(anchor), ..FitSettings::default() };
    let f = Fitter { model: &m, rig: &r, prior: &pr, method: FitMethod::PosOri, settings: anchored };
    let knee_error = |p: &Pose, t: usize| joint_angle(&frames[t], p, knee);
    // Ideal sensors: the first frame moves part of the way, the error then shrinks to nothing.
    let ideal = read_all(&m, &r, &frames, &off);
    let out = f.refine(&learned, &ideal, &mask, &off).unwrap();
    assert!(knee_error(&out[0], 0) > 0.02, "one frame must not take it all out: {}", knee_error(&out[0], 0));
    assert!(knee_error(&out[0], 0) < 0.35, "the first frame moves towards the sensors: {}", knee_error(&out[0], 0));
    let errors: Vec<f64> = out.iter().enumerate().map(|(t, p)| knee_error(p, t)).collect();
    assert!(errors.windows(2).all(|w| w[1] < w[0]), "the error shrinks frame by frame: {errors:?}");
    assert!(errors[39] < 0.02, "after 40 frames: {} rad", errors[39]);
    // Noisy sensors on a still body: the anchored refinement moves less frame to frame than the free one.
    let still: Vec<Pose> = vec![frames[0].clone(); 30];
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let mut noisy = read_all(&m, &r, &still, &off);
    let mut jitter = |scale: f64| {
        Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * scale
    };
    for s in &mut noisy {
        s.position += jitter(0.005);
        s.rotation *= rotation::exp(&jitter(0.02));
    }
    let starts: Vec<Pose> = vec![frames[0].clone(); 30];
    let free = Fitter { settings: FitSettings { prior_weight: 0.01, ..FitSettings::default() }, ..f.clone() };
    let steps = |poses: &[Pose]| {
        let ks: Vec<_> = poses.iter().map(|p| empose_body::Kinematics::new(&m, p).positions).collect();
        ks.windows(2).map(|w| w[0].iter().zip(&w[1]).map(|(a, b)| (a - b).norm()).sum::<f64>()).sum::<f64>()
    };
    let (held, loose) = (
        steps(&f.refine(&starts, &noisy, &mask[..noisy.len()], &off).unwrap()),
        steps(&free.refine(&starts, &noisy, &mask[..noisy.len()], &off).unwrap()),
    );
    assert!(held < 0.7 * loose, "anchored {held:.4} m against free {loose:.4} m of frame-to-frame motion");
}

#[test]
fn the_refit_gate_sees_a_sensor_off_by_more_than_its_bounds() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let off = offsets(r.len());
    let pose = truth(&m);
    let ideal = read_all(&m, &r, std::slice::from_ref(&pose), &off);
    let mask = vec![true; r.len()];
    let f = Fitter { model: &m, rig: &r, prior: &pr, method: FitMethod::PosOri, settings: FitSettings::default() };
    assert!(
        f.agrees(&pose, &ideal, &mask, &off, &gate(1e-3, 1e-3), &mut RigState::default()),
        "a body agrees with its own sensors"
    );
    // One sensor 50 mm away: outside a 40 mm gate, inside a 60 mm one.
    let mut moved = ideal.clone();
    moved[3].position += Vec3::new(0.0, 0.05, 0.0);
    assert!(!f.agrees(&pose, &moved, &mask, &off, &gate(40.0, 20.0), &mut RigState::default()));
    assert!(f.agrees(&pose, &moved, &mask, &off, &gate(60.0, 20.0), &mut RigState::default()));
    // A missing sensor is not read.
    let mut absent = mask.clone();
    absent[3] = false;
    assert!(f.agrees(&pose, &moved, &absent, &off, &gate(40.0, 20.0), &mut RigState::default()));
    // One sensor turned 25 degrees: outside a 20 degree gate, and not read by pos-only.
    let mut turned = ideal.clone();
    turned[5].rotation *= rotation::exp(&Vec3::new(0.0, 0.0, 25f64.to_radians()));
    assert!(!f.agrees(&pose, &turned, &mask, &off, &gate(40.0, 20.0), &mut RigState::default()));
    assert!(f.agrees(&pose, &turned, &mask, &off, &gate(40.0, 30.0), &mut RigState::default()));
    let pos_only = Fitter { method: FitMethod::PosOnly, ..f.clone() };
    assert!(pos_only.agrees(&pose, &turned, &mask, &off, &gate(40.0, 20.0), &mut RigState::default()));
}

#[test]
fn a_refit_gate_fits_where_the_estimate_fails_and_keeps_it_elsewhere() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let off = offsets(r.len());
    // A walk of 40 frames; the learned estimate is right until frame 10, then holds a knee 0.5 rad off.
    let (knee, frames, learned) = knee_failing(&m, |t| t >= 10);
    let ideal = read_all(&m, &r, &frames, &off);
    let mask = vec![true; r.len() * frames.len()];
    let knee_error = |p: &Pose, t: usize| joint_angle(&frames[t], p, knee);
    let gated = |mm: f64, deg: f64| {
        let settings = FitSettings { prior_weight: 0.01, refit: Some(gate(mm, deg)), ..FitSettings::default() };
        Fitter { model: &m, rig: &r, prior: &pr, method: FitMethod::PosOri, settings }
    };
    let (out, fitted) = gated(40.0, 20.0).refine_marked(&learned, &ideal, &mask, &off).unwrap();
    // Where the estimate agrees with its sensors it is the output (to the rounding of carrying no correction).
    assert!(fitted[..10].iter().all(|&f| !f), "{fitted:?}");
    let same = |a: &Pose, b: &Pose| {
        a.rotations.iter().zip(&b.rotations).all(|(x, y)| (x - y).norm() < 1e-9) && (a.trans - b.trans).norm() < 1e-12
    };
    assert!(out[..10].iter().zip(&learned).all(|(o, l)| same(o, l)));
    // The first frame that fails is fitted; its correction is carried, so few frames after it are.
    assert!(fitted[10], "{fitted:?}");
    let count = fitted.iter().filter(|&&f| f).count();
    assert!(count <= 5, "{count} frames fitted: {fitted:?}");
    let worst = (10..40).map(|t| knee_error(&out[t], t)).fold(0.0, f64::max);
    assert!(worst < 0.05, "the knee after the failure: {worst} rad at worst");
    // A gate wider than the failure fits nothing and leaves the error in.
    let (wide, none) = gated(1000.0, 90.0).refine_marked(&learned, &ideal, &mask, &off).unwrap();
    assert!(none.iter().all(|&f| !f));
    let left = knee_error(&wide[20], 20);
    assert!(left > 0.3 && (left - knee_error(&learned[20], 20)).abs() < 1e-9, "{left} rad");
    // Complete frames only: a frame that lacks a sensor keeps its prediction, and the first complete one is fitted.
    let mut lossy = mask.clone();
    (10..15).for_each(|t| lossy[t * r.len() + 2] = false);
    let complete = Refit { complete_frames_only: true, ..gate(40.0, 20.0) };
    let f =
        Fitter { settings: FitSettings { refit: Some(complete), ..gated(40.0, 20.0).settings }, ..gated(40.0, 20.0) };
    let (held, marks) = f.refine_marked(&learned, &ideal, &lossy, &off).unwrap();
    assert!(marks[..15].iter().all(|&f| !f) && marks[15], "{marks:?}");
    assert!((knee_error(&held[12], 12) - knee_error(&learned[12], 12)).abs() < 1e-9);
    assert!(knee_error(&held[30], 30) < 0.05);
}

#[test]
fn a_lasting_gate_leaves_a_one_frame_glitch_and_takes_out_a_lasting_failure() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let off = offsets(r.len());
    // The learned estimate holds a knee 0.5 rad off on frame 5 alone, and from frame 10 on.
    let (knee, frames, learned) = knee_failing(&m, |t| t == 5 || t >= 10);
    let ideal = read_all(&m, &r, &frames, &off);
    let mask = vec![true; r.len() * frames.len()];
    let knee_error = |p: &Pose, t: usize| joint_angle(&frames[t], p, knee);
    let lasting = |k: usize| {
        let refit = Refit { persistence: k, ..gate(40.0, 20.0) };
        let settings = FitSettings { prior_weight: 0.01, refit: Some(refit), ..FitSettings::default() };
        Fitter { model: &m, rig: &r, prior: &pr, method: FitMethod::PosOri, settings }
    };
    // At once (k = 1) the glitch is fitted, and the correction it carries into frame 6 is wrong there.
    let (_, at_once) = lasting(1).refine_marked(&learned, &ideal, &mask, &off).unwrap();
    assert!(at_once[5] && at_once[6], "{at_once:?}");
    // With k = 3 the glitch is left as the estimate had it, and frames 6-9 are the estimate's own.
    let (out, fitted) = lasting(3).refine_marked(&learned, &ideal, &mask, &off).unwrap();
    assert!(fitted[..12].iter().all(|&f| !f), "{fitted:?}");
    assert!((knee_error(&out[5], 5) - knee_error(&learned[5], 5)).abs() < 1e-9);
    assert!((6..10).all(|t| knee_error(&out[t], t) < 1e-6));
    // The failure that lasts is fitted on its third frame, and taken out.
    assert!(fitted[12], "{fitted:?}");
    let worst = (16..40).map(|t| knee_error(&out[t], t)).fold(0.0, f64::max);
    assert!(worst < 0.05, "the knee after the failure: {worst} rad at worst");
}

#[test]
fn an_eased_refit_takes_out_the_failure_with_far_less_jerk() {
    let m = model();
    let r = rig(&m, "12");
    let pr = prior(&m);
    let off = offsets(r.len());
    let (knee, frames, learned) = knee_failing(&m, |t| t >= 10);
    let ideal = read_all(&m, &r, &frames, &off);
    let mask = vec![true; r.len() * frames.len()];
    let refit = |easing_frames: Option<f64>| {
        let eased = Refit { easing_frames, ..gate(40.0, 20.0) };
        let settings = FitSettings { prior_weight: 0.01, refit: Some(eased), ..FitSettings::default() };
        let f = Fitter { model: &m, rig: &r, prior: &pr, method: FitMethod::PosOri, settings };
        f.refine_marked(&learned, &ideal, &mask, &off).unwrap()
    };
    let (at_once, fitted_at_once) = refit(None);
    let (eased, fitted_eased) = refit(Some(4.0));
    // The gate and the fits see the corrections as fitted: the same frames are fitted.
    assert_eq!(fitted_at_once, fitted_eased);
    // Before the failure the output is the estimate's.
    assert!((0..10).all(|t| joint_angle(&eased[t], &learned[t], knee) < 1e-9));
    // The largest third difference of the correction's angle at the knee: a step at once, a ramp eased.
    let jerk = |out: &[Pose]| {
        let a: Vec<f64> = (0..out.len()).map(|t| joint_angle(&out[t], &learned[t], knee)).collect();
        a.windows(4).map(|w| (w[3] - 3.0 * w[2] + 3.0 * w[1] - w[0]).abs()).fold(0.0, f64::max)
    };
    let (sharp, smooth) = (jerk(&at_once), jerk(&eased));
    assert!(smooth < 0.15 * sharp, "eased {smooth} against at once {sharp}");
    // And the failure is still taken out: within 0.05 rad from 6 tau after it.
    let worst = (34..frames.len()).map(|t| joint_angle(&frames[t], &eased[t], knee)).fold(0.0, f64::max);
    assert!(worst < 0.05, "the knee after the failure: {worst} rad at worst ({} frames)", frames.len());
}
