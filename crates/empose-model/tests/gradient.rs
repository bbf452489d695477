//! Finite-difference checks of the analytic derivatives this crate adds: the LGD
//! gradient input at the aligning translation, and the joint loss.

use empose_body::{BodyModel, Vec3};
use empose_model::gradient::{joint_loss, joint_positions, LgdGradient, Scratch};
use empose_model::{rig_for, ParamLayout};
use empose_sensors::{LossConfig, PRESET_12};
use rand::{Rng, SeedableRng};

fn random_params(layout: &ParamLayout, rng: &mut impl Rng, scale: f32) -> Vec<f32> {
    (0..layout.len()).map(|_| scale * (rng.random::<f32>() - 0.5)).collect()
}

#[test]
fn lgd_gradient_matches_finite_differences() {
    let model = BodyModel::open_default();
    let names: Vec<String> = PRESET_12.iter().map(|s| s.to_string()).collect();
    let rig = rig_for(&model, &names).unwrap();
    let layout = ParamLayout::articulated(&model);
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    // Measured: the sensors of another pose, shifted (translation must not matter).
    let truth = random_params(&layout, &mut rng, 0.8);
    let g = LgdGradient::new(&model, &rig, LossConfig::default(), &layout);
    let mut scratch = Scratch::default();
    let pose = layout.to_pose(&model, &truth);
    let mut st = empose_sensors::RigState::default();
    rig.read(&model, &pose, &[], &mut st);
    let shift = Vec3::new(0.3, -1.0, 2.0);
    let measured: Vec<_> = st
        .readings
        .iter()
        .map(|r| empose_sensors::SensorReading { position: r.position + shift, rotation: r.rotation })
        .collect();
    let mut mask = vec![true; 12];
    mask[4] = false;
    // At the truth the loss is 0 whatever the shift.
    let mut out = vec![0.0; layout.len()];
    let (l0, t0) = g.evaluate(&truth, &measured, &[true; 12], &mut scratch, &mut out);
    assert!(l0 < 1e-9 && (t0 - shift).norm() < 1e-6, "{l0} {t0}");
    let params = random_params(&layout, &mut rng, 0.8);
    let (_, _) = g.evaluate(&params, &measured, &mask, &mut scratch, &mut out);
    // Squared L_r at its optimal translation: the gradient is the total derivative.
    let h = 1e-3f32;
    for k in (0..layout.len()).step_by(4) {
        let (mut a, mut b) = (params.clone(), params.clone());
        a[k] += h;
        b[k] -= h;
        let mut tmp = vec![0.0; layout.len()];
        let fa = g.evaluate(&a, &measured, &mask, &mut scratch, &mut tmp).0;
        let fb = g.evaluate(&b, &measured, &mask, &mut scratch, &mut tmp).0;
        let fd = (fa - fb) / (2.0 * h as f64);
        let tol = 2e-3 * (1.0 + fd.abs());
        assert!((fd - out[k] as f64).abs() < tol, "dOmega[{k}]: analytic {} vs FD {fd}", out[k]);
    }
}

#[test]
fn joint_loss_matches_finite_differences() {
    let model = BodyModel::open_default();
    let layout = ParamLayout::articulated(&model);
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let mut scratch = Scratch::default();
    let target_params = random_params(&layout, &mut rng, 1.0);
    let target = joint_positions(&model, &layout, &target_params, &mut scratch);
    let params = random_params(&layout, &mut rng, 1.0);
    // The weighted joint term plus a linear term in the joints (how temporal terms enter).
    let weight = 0.7;
    let extra: Vec<Vec3> =
        (0..layout.joints.len()).map(|k| Vec3::new((k as f64).sin(), 0.5, -(k as f64 * 0.3).cos()) * 0.4).collect();
    let mut grad = vec![0.0; layout.len()];
    let l = joint_loss(&model, &layout, &params, &target, (weight, &extra), &mut scratch, &mut grad);
    assert!(l > 0.0);
    let mut tmp = vec![0.0; layout.len()];
    let mut objective = |p: &[f32], scratch: &mut Scratch| {
        let l = joint_loss(&model, &layout, p, &target, (weight, &[]), scratch, &mut tmp);
        let j = joint_positions(&model, &layout, p, scratch);
        weight * l + j.iter().zip(&extra).map(|(a, e)| a.dot(e)).sum::<f64>()
    };
    let h = 1e-3f32;
    for k in 0..layout.len() {
        let (mut a, mut b) = (params.clone(), params.clone());
        a[k] += h;
        b[k] -= h;
        let fd = (objective(&a, &mut scratch) - objective(&b, &mut scratch)) / (2.0 * h as f64);
        assert!((fd - grad[k] as f64).abs() < 2e-3 * (1.0 + fd.abs()), "dOmega[{k}]: analytic {} vs FD {fd}", grad[k]);
    }
    // Zero at the target.
    assert!(joint_loss(&model, &layout, &target_params, &target, (1.0, &[]), &mut scratch, &mut grad) < 1e-9);
}

#[test]
fn layout_round_trips_a_pose() {
    let model = BodyModel::open_default();
    let layout = ParamLayout::articulated(&model);
    assert_eq!(layout.len(), 23 * 3 + 10);
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let p = random_params(&layout, &mut rng, 2.0);
    assert_eq!(layout.from_pose(&layout.to_pose(&model, &p)), p);
}
