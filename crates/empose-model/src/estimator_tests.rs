//! The steps of one estimate carry each frame's gradient input from step to
//! step (with backtracking, the accepted trial's); checked against the same
//! steps taken one `lgd_step` call at a time, each computing its gradient
//! afresh: equal bit for bit, with backtracking and without. On the shipped
//! 12-sensor model (4 steps, 8 on frames where every sensor is present) with
//! its temporal gate taken out, so that the estimate's Omega is the last step's.

use std::path::Path;

use empose_body::{BodyModel, Pose, Vec3};

use super::{rig_for, Estimator};
use crate::gradient::Scratch;

#[test]
fn steps_in_one_estimate_equal_steps_taken_one_at_a_time() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/models/lgd-rnn-12");
    let mut est = Estimator::load(&dir, BodyModel::open_default()).unwrap().bit_exact(true);
    est.net.gate = None;
    assert_eq!((est.config.inference_steps(), est.config.complete_steps()), (4, 8));
    let rig = rig_for(&est.model, &est.config.sensors).unwrap();
    let joint = |name: &str| est.model.joint(name).unwrap();
    let mut readings = Vec::new();
    for f in 0..30 {
        let s = f as f64 * 0.2;
        let mut pose = Pose::rest(&est.model);
        pose.rotations[0] = Vec3::new(0.1 * s.sin(), 0.05 * f as f64, 0.0);
        pose.rotations[joint("LeftUpLeg")] = Vec3::new(-0.8 * s.sin(), 0.0, 0.1);
        pose.rotations[joint("RightForeArm")] = Vec3::new(0.0, -s.sin().abs(), 0.0);
        readings.extend(rig.read_batch(&est.model, std::slice::from_ref(&pose), &[]).remove(0));
    }
    // Every third frame lacks a sensor: those take the 4 steps, the others 8.
    let s = est.config.sensors.len();
    let mask: Vec<bool> = (0..readings.len()).map(|i| !(i / s % 3 == 1 && i % s == 5)).collect();
    let (frames, initial) = est.clone().lgd_steps_at_inference(0).unwrap().estimate_params(&readings, &mask).unwrap();
    let mut scratch = Scratch::default();
    for backtracking in [true, false] {
        let est = est.clone().backtracking(backtracking);
        let (_, together) = est.estimate_params(&readings, &mask).unwrap();
        for ((frame, start), end) in frames.iter().zip(&initial).zip(&together) {
            let mut p = start.clone();
            let steps = if frame.mask.iter().all(|&m| m) { 8 } else { 4 };
            for _ in 0..steps {
                est.lgd_step(frame, &mut p, &mut scratch);
            }
            assert_eq!(&p, end, "backtracking {backtracking}, {steps} steps");
            assert_ne!(&p, start);
        }
    }
}
