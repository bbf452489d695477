//! Estimating a subject's sensor offsets from a calibration recording with known
//! body parameters per frame (the paper's setting, Sec. 5.2): for every frame
//! where a sensor is present, its measured pose in the skin frame of its vertex,
//! `t = R~^T (p - p~)` and `R = R~^T R_measured`; then per sensor the mean and
//! covariance of t and the chordal mean of R.

use empose_body::{BodyModel, Mat3, Pose, Vec3};

use crate::rig::{RigState, SensorRig};
use crate::subject::{Subject, SubjectSensor};
use crate::SensorReading;

fn nearest_rotation(m: &Mat3) -> Mat3 {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap_or_else(Mat3::identity), svd.v_t.unwrap_or_else(Mat3::identity));
    let d = (u * vt).determinant().signum();
    u * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, d)) * vt
}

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
