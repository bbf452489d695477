//! The metrics themselves, on posed joints and global joint rotations, scored
//! over sequences: each frame of estimate and truth is posed once, each metric
//! computed once per frame and pooled into the paper protocol and the
//! all-frames variant; jitter is taken within each sequence, never across the
//! boundary between two.

use empose_body::{BodyModel, Kinematics, Mat3, Pose, Vec3};
use empose_math::{procrustes::procrustes, rotation};

use crate::joints::JointSets;

/// Results of one evaluation: means and per-frame standard deviations.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Mean per-joint position error, mm (translation removed).
    pub mpjpe_mm: f64,
    /// MPJPE after per-frame similarity Procrustes, mm.
    pub pa_mpjpe_mm: f64,
    /// Mean per-joint angle error of global orientations (root = identity), degrees.
    pub mpjae_deg: f64,
    /// Standard deviation over frames of the per-frame MPJPE, mm.
    pub mpjpe_std_mm: f64,
    /// Standard deviation over frames of the per-frame PA-MPJPE, mm.
    pub pa_mpjpe_std_mm: f64,
    /// Standard deviation over frames of the per-frame MPJAE, degrees.
    pub mpjae_std_deg: f64,
    /// Mean jitter of the predicted joints over all frames, m/s^3 (third finite
    /// difference x fps^3, within each sequence).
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

/// One sequence to score: estimates and truth frame by frame, which frames the
/// paper protocol scores, and the frame rate (for jitter).
#[derive(Debug, Clone)]
pub struct ScoredSequence<'a> {
    /// Estimated poses.
    pub pred: &'a [Pose],
    /// True poses, one per estimate.
    pub truth: &'a [Pose],
    /// Per frame: every sensor present (see [`every_sensor_present`]).
    pub complete: Vec<bool>,
    /// Frames per second.
    pub fps: f64,
}

impl<'a> ScoredSequence<'a> {
    /// A sequence whose sensor presence is `mask` (frames x `sensors`, frame-major).
    pub fn new(pred: &'a [Pose], truth: &'a [Pose], mask: &[bool], sensors: usize, fps: f64) -> Self {
        Self { pred, truth, complete: every_sensor_present(mask, sensors), fps }
    }
}

/// Both protocols over a set of sequences.
#[derive(Debug, Clone, PartialEq)]
pub struct Scores {
    /// The paper's protocol: frames with every sensor present; `None` when no
    /// frame has them all.
    pub paper: Option<Evaluation>,
    /// Every frame.
    pub all: Evaluation,
    /// Jitter of the ground truth itself, for scale, m/s^3.
    pub truth_jitter: f64,
}

/// Sequences that cannot be scored.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ScoreError {
    /// No frames at all.
    #[error("nothing to evaluate: the inputs hold no frames")]
    NoFrames,
    /// Estimates and truth of different lengths.
    #[error("sequence {sequence}: {pred} estimated poses for {truth} true ones")]
    Length { sequence: usize, pred: usize, truth: usize },
    /// A presence mask not one flag per frame.
    #[error("sequence {sequence}: presence for {complete} frames, {frames} frames")]
    Mask { sequence: usize, complete: usize, frames: usize },
    /// A frame rate that is not a positive number.
    #[error("sequence {sequence}: frame rate {fps} is not positive")]
    Fps { sequence: usize, fps: f64 },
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

/// Sum and count of the third-difference norms of each joint's trajectory, x fps^3.
fn jitter_sum(tracks: &[Vec<Vec3>], fps: f64) -> (f64, usize) {
    let (mut sum, mut n) = (0.0, 0usize);
    for w in tracks.windows(4) {
        for (((a, b), c), d) in w[0].iter().zip(&w[1]).zip(&w[2]).zip(&w[3]) {
            sum += (d - c * 3.0 + b * 3.0 - a).norm() * fps.powi(3);
            n += 1;
        }
    }
    (sum, n)
}

/// Mean norm of the third finite difference of each joint's trajectory, x fps^3
/// (0 for fewer than four frames).
pub fn jitter(tracks: &[Vec<Vec3>], fps: f64) -> f64 {
    let (sum, n) = jitter_sum(tracks, fps);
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

/// The three per-frame errors of one estimate against its truth, with each
/// MPJPE joint's error.
struct FrameErrors {
    joint_m: Vec<f64>,
    pa_m: f64,
    angle_deg: f64,
}

fn frame_errors(sets: &JointSets, (pp, pr): &(Vec<Vec3>, Vec<Mat3>), (tp, tr): &(Vec<Vec3>, Vec<Mat3>)) -> FrameErrors {
    let joint_m = sets.mpjpe.iter().map(|&j| (pp[j] - tp[j]).norm()).collect();
    let a: Vec<Vec3> = sets.body.iter().map(|&j| pp[j]).collect();
    let b: Vec<Vec3> = sets.body.iter().map(|&j| tp[j]).collect();
    let fit = procrustes(&a, &b, true);
    let pa_m = sets.mpjpe.iter().map(|&j| (fit.apply(&pp[j]) - tp[j]).norm()).sum::<f64>() / sets.mpjpe.len() as f64;
    let angle_deg = sets.mpjae.iter().map(|&j| rotation::angle_between(&tr[j], &pr[j]).to_degrees()).sum::<f64>()
        / sets.mpjae.len() as f64;
    FrameErrors { joint_m, pa_m, angle_deg }
}

/// Running sums of one protocol.
#[derive(Default)]
struct Pool {
    frames: usize,
    joint_m: Vec<f64>,
    /// (sum, sum of squares) of the per-frame MPJPE, PA-MPJPE and MPJAE.
    mpjpe: (f64, f64),
    pa: (f64, f64),
    angle: (f64, f64),
}

impl Pool {
    fn add(&mut self, e: &FrameErrors) {
        if self.joint_m.is_empty() {
            self.joint_m = vec![0.0; e.joint_m.len()];
        }
        for (s, v) in self.joint_m.iter_mut().zip(&e.joint_m) {
            *s += v;
        }
        let mean = e.joint_m.iter().sum::<f64>() / e.joint_m.len() as f64;
        for (acc, v) in [(&mut self.mpjpe, mean), (&mut self.pa, e.pa_m), (&mut self.angle, e.angle_deg)] {
            acc.0 += v;
            acc.1 += v * v;
        }
        self.frames += 1;
    }

    fn finish(self, model: &BodyModel, sets: &JointSets, jitter: f64) -> Evaluation {
        let n = self.frames as f64;
        let mean_std = |(s, q): (f64, f64)| {
            let mean = s / n;
            (mean, (q / n - mean * mean).max(0.0).sqrt())
        };
        let (mpjpe, mpjpe_std) = mean_std(self.mpjpe);
        let (pa, pa_std) = mean_std(self.pa);
        let (angle, angle_std) = mean_std(self.angle);
        let smpl = sets.body.iter().zip(&sets.names);
        let per_joint = sets
            .mpjpe
            .iter()
            .zip(&self.joint_m)
            .map(|(&j, sum)| JointError {
                joint: model.joint_names[j].clone(),
                smpl: smpl.clone().find(|(&b, _)| b == j).map_or("", |(_, &s)| s),
                mpjpe_mm: sum / n * 1000.0,
            })
            .collect();
        Evaluation {
            mpjpe_mm: mpjpe * 1000.0,
            pa_mpjpe_mm: pa * 1000.0,
            mpjae_deg: angle,
            mpjpe_std_mm: mpjpe_std * 1000.0,
            pa_mpjpe_std_mm: pa_std * 1000.0,
            mpjae_std_deg: angle_std,
            jitter,
            frames: self.frames,
            per_joint,
        }
    }
}

/// Scores estimates against truth over `seqs` (the EM-POSE protocol): MPJPE,
/// PA-MPJPE and MPJAE pooled over the frames with every sensor present (the
/// paper's) and over every frame, each with its per-frame standard deviation;
/// jitter of estimate and truth within each sequence, pooled over every third
/// difference.
pub fn score(model: &BodyModel, sets: &JointSets, seqs: &[ScoredSequence]) -> Result<Scores, ScoreError> {
    let (mut paper, mut all) = (Pool::default(), Pool::default());
    let (mut jitter_pred, mut jitter_truth) = ((0.0, 0usize), (0.0, 0usize));
    for (i, seq) in seqs.iter().enumerate() {
        let frames = seq.truth.len();
        if seq.pred.len() != frames {
            return Err(ScoreError::Length { sequence: i, pred: seq.pred.len(), truth: frames });
        }
        if seq.complete.len() != frames {
            return Err(ScoreError::Mask { sequence: i, complete: seq.complete.len(), frames });
        }
        if !(seq.fps.is_finite() && seq.fps > 0.0) {
            return Err(ScoreError::Fps { sequence: i, fps: seq.fps });
        }
        let (mut pred_tracks, mut truth_tracks) = (Vec::with_capacity(frames), Vec::with_capacity(frames));
        for ((p, t), &complete) in seq.pred.iter().zip(seq.truth).zip(&seq.complete) {
            let (p, t) = (posed(model, p), posed(model, t));
            let e = frame_errors(sets, &p, &t);
            all.add(&e);
            if complete {
                paper.add(&e);
            }
            pred_tracks.push(sets.mpjpe.iter().map(|&j| p.0[j]).collect::<Vec<_>>());
            truth_tracks.push(sets.mpjpe.iter().map(|&j| t.0[j]).collect::<Vec<_>>());
        }
        for (acc, tracks) in [(&mut jitter_pred, &pred_tracks), (&mut jitter_truth, &truth_tracks)] {
            let (s, n) = jitter_sum(tracks, seq.fps);
            acc.0 += s;
            acc.1 += n;
        }
    }
    if all.frames == 0 {
        return Err(ScoreError::NoFrames);
    }
    let mean = |(s, n): (f64, usize)| if n == 0 { 0.0 } else { s / n as f64 };
    let jitter = mean(jitter_pred);
    Ok(Scores {
        paper: (paper.frames > 0).then(|| paper.finish(model, sets, jitter)),
        all: all.finish(model, sets, jitter),
        truth_jitter: mean(jitter_truth),
    })
}
