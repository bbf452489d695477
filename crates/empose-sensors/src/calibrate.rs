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

/// Why a calibration cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// The reference poses do not match the readings frame for frame.
    #[error("the reference has {poses} body poses for {frames} frames of readings; one per frame is needed")]
    PoseCount { poses: usize, frames: usize },
    /// A sensor has too few usable readings for an offset and its covariance.
    #[error("sensor '{name}' has {found} usable frames (present and finite); at least {needed} are needed")]
    TooFewFrames { name: String, found: usize, needed: usize },
    /// Blind calibration starts from the model's T-pose.
    #[error("blind calibration needs the body model's T-pose, and this model has none")]
    NoTpose,
    /// Blind calibration takes the offsets of the first frame.
    #[error("blind calibration needs every sensor in the first frame (the T-pose); missing: {0}")]
    FirstFrame(String),
    /// Blind calibration needs at least one round of fitting.
    #[error("blind calibration needs at least one round")]
    NoRounds,
}

/// Usable frames a sensor needs for [`calibrate_with_reference`]: a mean and a covariance.
pub const MIN_FRAMES: usize = 2;

/// Per-sensor offsets from `readings` / `mask` (frame-major, `frames x sensors`)
/// and the body pose of each frame; every sensor needs [`MIN_FRAMES`] usable readings.
pub fn calibrate_with_reference(
    model: &BodyModel,
    rig: &SensorRig,
    readings: &[SensorReading],
    mask: &[bool],
    poses: &[Pose],
    name: &str,
) -> Result<Subject, CalibrationError> {
    offsets_from(model, rig, readings, mask, poses, name, MIN_FRAMES)
}

fn offsets_from(
    model: &BodyModel,
    rig: &SensorRig,
    readings: &[SensorReading],
    mask: &[bool],
    poses: &[Pose],
    name: &str,
    min_frames: usize,
) -> Result<Subject, CalibrationError> {
    let s = rig.len();
    let frames = readings.len() / s.max(1);
    if poses.len() != frames {
        return Err(CalibrationError::PoseCount { poses: poses.len(), frames });
    }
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
    if let Some(k) = (0..s).find(|&k| ts[k].len() < min_frames) {
        return Err(CalibrationError::TooFewFrames {
            name: rig.names[k].clone(),
            found: ts[k].len(),
            needed: min_frames,
        });
    }
    let sensors = (0..s)
        .map(|k| {
            let n = ts[k].len().max(1) as f64;
            let mean = ts[k].iter().sum::<Vec3>() / n;
            let cov =
                ts[k].iter().fold(Mat3::zeros(), |c, t| c + (t - mean) * (t - mean).transpose()) / (n - 1.0).max(1.0);
            let rot = nearest_rotation(&rs[k]);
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
    Ok(Subject { name: name.into(), sensors })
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
) -> Result<BlindCalibration, CalibrationError> {
    let s = rig.len();
    if rounds == 0 {
        return Err(CalibrationError::NoRounds);
    }
    let mut tpose = Pose::rest(model);
    tpose.rotations = model.tpose.clone().ok_or(CalibrationError::NoTpose)?;
    // Place the T-pose: translate it so its sensors' centroid meets the measured one.
    let first_present: Vec<usize> =
        (0..s).filter(|&k| mask.get(k).copied().unwrap_or(false) && crate::loss::usable(&readings[k], true)).collect();
    if first_present.len() < s {
        let missing: Vec<&str> = (0..s).filter(|k| !first_present.contains(k)).map(|k| rig.names[k].as_str()).collect();
        return Err(CalibrationError::FirstFrame(missing.join(", ")));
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
    let mut subject = offsets_from(model, rig, &readings[..s], &mask[..s], std::slice::from_ref(&tpose), name, 1)?;
    let mut poses = vec![tpose.clone(); frames];
    let mut loss_per_round = Vec::new();
    for _ in 0..rounds {
        let offsets = subject.mean_offsets(&rig.names).expect("the subject has every sensor of the rig");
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
        subject = calibrate_with_reference(model, rig, readings, mask, &poses, name)?;
    }
    Ok(BlindCalibration { subject, poses, loss_per_round })
}
