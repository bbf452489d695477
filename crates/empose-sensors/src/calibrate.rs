//! Estimating a subject's sensor offsets from a calibration recording with known
//! body parameters per frame (the paper's setting, Sec. 5.2): for every frame
//! where a sensor is present, its measured pose in the skin frame of its vertex,
//! `t = R~^T (p - p~)` and `R = R~^T R_measured`; then per sensor the mean and
//! covariance of t and the chordal mean of R.

use empose_body::rotation::nearest_rotation;
use empose_body::{BodyModel, Mat3, Pose, Vec3};

use crate::rig::{RigState, SensorRig};
use crate::subject::{Subject, SubjectSensor};
use crate::SensorReading;

/// Per-sensor offsets from `readings` / `mask` (frame-major, `frames x sensors`)
/// and the body pose of each frame. Sensors never present get zero offsets.
pub fn calibrate_with_reference(
    model: &BodyModel,
    rig: &SensorRig,
    readings: &[SensorReading],
    mask: &[bool],
    poses: &[Pose],
    name: &str,
) -> Subject {
    let s = rig.len();
    let mut ts: Vec<Vec<Vec3>> = vec![Vec::new(); s];
    let mut rs = vec![Mat3::zeros(); s];
    let mut st = RigState::default();
    for (f, pose) in poses.iter().enumerate() {
        rig.read(model, pose, &[], &mut st);
        for k in 0..s {
            let i = f * s + k;
            if !mask.get(i).copied().unwrap_or(false) || !crate::loss::usable(&readings[i], true) {
                continue;
            }
            let skin = &st.raw[k];
            ts[k].push(skin.rotation.transpose() * (readings[i].position - skin.position));
            rs[k] += skin.rotation.transpose() * readings[i].rotation;
        }
    }
    let sensors = (0..s)
        .map(|k| {
            let n = ts[k].len().max(1) as f64;
            let mean = ts[k].iter().sum::<Vec3>() / n;
            let cov =
                ts[k].iter().fold(Mat3::zeros(), |c, t| c + (t - mean) * (t - mean).transpose()) / (n - 1.0).max(1.0);
            let rot = if ts[k].is_empty() { Mat3::identity() } else { nearest_rotation(&rs[k]) };
            let r = empose_body::rotation::log(&rot);
            SubjectSensor {
                name: rig.names[k].clone(),
                translation_mean: [mean.x, mean.y, mean.z],
                translation_cov: [
                    [cov[(0, 0)], cov[(0, 1)], cov[(0, 2)]],
                    [cov[(1, 0)], cov[(1, 1)], cov[(1, 2)]],
                    [cov[(2, 0)], cov[(2, 1)], cov[(2, 2)]],
                ],
                rotation: [r.x, r.y, r.z],
            }
        })
        .collect();
    Subject { name: name.into(), sensors }
}

/// Result of calibrating without reference poses.
#[derive(Debug, Clone)]
pub struct BlindCalibration {
    /// The estimated subject.
    pub subject: Subject,
    /// The fitted body pose of every frame.
    pub poses: Vec<Pose>,
    /// Mean L_r per present sensor after each round.
    pub loss_per_round: Vec<f64>,
}

/// Fits one frame's pose to its readings by gradient descent (Adam) on L_r (Eq. 6),
/// starting from `start`; shape and the non-articulated joints are held.
fn fit_pose(
    objective: &crate::Objective<'_>,
    start: &Pose,
    readings: &[SensorReading],
    mask: &[bool],
    steps: usize,
) -> (Pose, f64) {
    let model = objective.model;
    let mut pose = start.clone();
    let mut st = RigState::default();
    let mut grad = empose_body::PoseGradient::zeros(model);
    let nj = model.num_joints();
    let (mut m1, mut m2) = (vec![0.0; 3 * nj + 3], vec![0.0; 3 * nj + 3]);
    let (lr, b1, b2) = (0.01, 0.9, 0.999);
    let mut loss = f64::INFINITY;
    for it in 1..=steps {
        loss = objective.loss_and_gradient(&pose, readings, mask, &mut st, &mut grad);
        let mut k = 0;
        let mut step = |x: &mut f64, g: f64, k: usize| {
            m1[k] = b1 * m1[k] + (1.0 - b1) * g;
            m2[k] = b2 * m2[k] + (1.0 - b2) * g * g;
            let mh = m1[k] / (1.0 - b1.powi(it as i32));
            let vh = m2[k] / (1.0 - b2.powi(it as i32));
            *x -= lr * mh / (vh.sqrt() + 1e-12);
        };
        for j in 0..nj {
            if model.articulated[j] {
                for d in 0..3 {
                    step(&mut pose.rotations[j][d], grad.rotations[j][d], k);
                    k += 1;
                }
            } else {
                k += 3;
            }
        }
        for d in 0..3 {
            step(&mut pose.trans[d], grad.trans[d], 3 * nj + d);
        }
    }
    (pose, loss)
}

/// Calibration without reference poses, from a sequence that starts in the model's
/// T-pose: offsets from the first frame taken as the T-pose (placed where the
/// sensors are), then `rounds` of (fit every frame's pose with the current
/// offsets, re-estimate the offsets from those poses).
pub fn calibrate_blind(
    model: &BodyModel,
    rig: &SensorRig,
    readings: &[SensorReading],
    mask: &[bool],
    frames: usize,
    rounds: usize,
    name: &str,
) -> Option<BlindCalibration> {
    let s = rig.len();
    let mut tpose = Pose::rest(model);
    tpose.rotations = model.tpose.clone()?;
    // Place the T-pose: translate it so its sensors' centroid meets the measured one.
    let first_present: Vec<usize> = (0..s).filter(|&k| mask[k]).collect();
    if first_present.is_empty() {
        return None;
    }
    let mut st = RigState::default();
    rig.read(model, &tpose, &[], &mut st);
    let centroid = |ps: &mut dyn Iterator<Item = Vec3>| {
        let v: Vec<Vec3> = ps.collect();
        v.iter().sum::<Vec3>() / v.len() as f64
    };
    let measured = centroid(&mut first_present.iter().map(|&k| readings[k].position));
    let model_c = centroid(&mut first_present.iter().map(|&k| st.raw[k].position));
    tpose.trans += measured - model_c;
    // Yaw of the subject: align the horizontal sensor layout (Procrustes about the up axis would be
    // better; the T-pose start makes the root orientation the identity up to heading).
    let mut subject =
        calibrate_with_reference(model, rig, &readings[..s], &mask[..s], std::slice::from_ref(&tpose), name);
    let mut poses = vec![tpose.clone(); frames];
    let mut loss_per_round = Vec::new();
    for _ in 0..rounds {
        let offsets = subject.mean_offsets(&rig.names).ok()?;
        let objective = crate::Objective { model, rig, offsets: &offsets, config: crate::LossConfig::default() };
        let mut start = tpose.clone();
        let mut total = 0.0;
        for (f, pose) in poses.iter_mut().enumerate() {
            let (p, l) = fit_pose(
                &objective,
                &start,
                &readings[f * s..(f + 1) * s],
                &mask[f * s..(f + 1) * s],
                if f == 0 { 300 } else { 60 },
            );
            total += l;
            start = p.clone();
            *pose = p;
        }
        let present = mask.iter().filter(|m| **m).count().max(1);
        loss_per_round.push(total / present as f64);
        subject = calibrate_with_reference(model, rig, readings, mask, &poses, name);
    }
    Some(BlindCalibration { subject, poses, loss_per_round })
}
