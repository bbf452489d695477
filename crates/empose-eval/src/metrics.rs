//! The metrics themselves, on posed joints and global joint rotations.

use empose_body::{BodyModel, Kinematics, Mat3, Pose, Vec3};
use empose_math::{procrustes::procrustes, rotation};

use crate::joints::JointSets;

/// Results of one evaluation.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Mean per-joint position error, mm (translation removed).
    pub mpjpe_mm: f64,
    /// MPJPE after per-frame similarity Procrustes, mm.
    pub pa_mpjpe_mm: f64,
    /// Mean per-joint angle error of global orientations (root = identity), degrees.
    pub mpjae_deg: f64,
    /// Mean jitter of the predicted joints, m/s^3 (third finite difference x fps^3).
    pub jitter: f64,
    /// Frames evaluated.
    pub frames: usize,
    /// MPJPE per joint of the MPJPE set, in the set's order.
    pub per_joint: Vec<JointError>,
}

/// One joint's MPJPE.
#[derive(Debug, Clone, PartialEq)]
pub struct JointError {
    /// The body model's name of the joint.
    pub joint: String,
    /// Its SMPL name (the protocol's).
    pub smpl: &'static str,
    /// Mean position error, mm.
    pub mpjpe_mm: f64,
}

/// Joints posed with zero translation (the protocol removes it) and the global
/// rotations relative to the root.
fn posed(model: &BodyModel, pose: &Pose) -> (Vec<Vec3>, Vec<Mat3>) {
    let p = Pose { trans: Vec3::zeros(), ..pose.clone() };
    let kin = Kinematics::new(model, &p);
    let root = model.order[0];
    let rel: Vec<Mat3> = kin.global.iter().map(|g| kin.global[root].transpose() * g).collect();
    (kin.positions, rel)
}

/// Mean norm of the third finite difference of each joint's trajectory, x fps^3.
pub fn jitter(tracks: &[Vec<Vec3>], fps: f64) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for w in tracks.windows(4) {
        for (((a, b), c), d) in w[0].iter().zip(&w[1]).zip(&w[2]).zip(&w[3]) {
            sum += (d - c * 3.0 + b * 3.0 - a).norm() * fps.powi(3);
            n += 1;
        }
    }
    if n == 0 {
        0.0
    } else {
        sum / n as f64
    }
}

/// The frames the paper protocol scores: those with every sensor present
/// (`mask` frame-major, `sensors` per frame).
pub fn every_sensor_present(mask: &[bool], sensors: usize) -> Vec<bool> {
    mask.chunks(sensors.max(1)).map(|m| m.iter().all(|&p| p)).collect()
}

/// Evaluates predicted against true poses over the frames where `valid` holds
/// (the paper protocol passes "all sensors present"; the all-frames variant all
/// true). Averages pool all evaluated frames.
pub fn evaluate(
    model: &BodyModel,
    sets: &JointSets,
    pred: &[Pose],
    truth: &[Pose],
    valid: &[bool],
    fps: f64,
) -> Evaluation {
    let mut per_joint = vec![0.0; model.num_joints()];
    let (mut pa_sum, mut ang_sum, mut frames) = (0.0, 0.0, 0usize);
    let mut pred_tracks = Vec::new();
    for (f, (p, t)) in pred.iter().zip(truth).enumerate() {
        let (pp, pr) = posed(model, p);
        pred_tracks.push(sets.mpjpe.iter().map(|&j| pp[j]).collect::<Vec<_>>());
        if !valid.get(f).copied().unwrap_or(true) {
            continue;
        }
        let (tp, tr) = posed(model, t);
        for &j in &sets.mpjpe {
            per_joint[j] += (pp[j] - tp[j]).norm();
        }
        let a: Vec<Vec3> = sets.body.iter().map(|&j| pp[j]).collect();
        let b: Vec<Vec3> = sets.body.iter().map(|&j| tp[j]).collect();
        let fit = procrustes(&a, &b, true);
        pa_sum += sets.mpjpe.iter().map(|&j| (fit.apply(&pp[j]) - tp[j]).norm()).sum::<f64>() / sets.mpjpe.len() as f64;
        ang_sum +=
            sets.mpjae.iter().map(|&j| rotation::log(&(tr[j].transpose() * pr[j])).norm().to_degrees()).sum::<f64>()
                / sets.mpjae.len() as f64;
        frames += 1;
    }
    let n = frames.max(1) as f64;
    let per_joint_mm = sets
        .body
        .iter()
        .zip(&sets.names)
        .filter(|(j, _)| sets.mpjpe.contains(j))
        .map(|(&j, &smpl)| JointError {
            joint: model.joint_names[j].clone(),
            smpl,
            mpjpe_mm: per_joint[j] / n * 1000.0,
        })
        .collect();
    let mpjpe_mm = sets.mpjpe.iter().map(|&j| per_joint[j] / n).sum::<f64>() / sets.mpjpe.len() as f64 * 1000.0;
    Evaluation {
        mpjpe_mm,
        pa_mpjpe_mm: pa_sum / n * 1000.0,
        mpjae_deg: ang_sum / n,
        jitter: jitter(&pred_tracks, fps),
        frames,
        per_joint: per_joint_mm,
    }
}
