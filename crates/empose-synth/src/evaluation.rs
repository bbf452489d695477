//! Sequences to score an estimator on, from recordings on disk or simulated
//! from motion by [`Synthesis::recording`](crate::Synthesis::recording): the
//! two are one type, read one way, estimated one way and scored by the one
//! EM-POSE protocol of empose-eval ([`evaluate`]), which `eval`, the demo and
//! validation during training all run.

use std::borrow::Cow;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{bail, Context, Result};

use empose_body::{BodyModel, Pose};
use empose_eval::{JointSets, ScoredSequence, Scores};
use empose_fit::Fitter;
use empose_model::{Estimator, OneEuro, PoseSmoother};
use empose_sensors::{Recording, SensorOffset, SensorReading};

/// One sequence to score: readings in an estimator's sensor order, presence,
/// the calibrated offsets to take out, the truth, and the frame rate.
#[derive(Debug, Clone)]
pub struct EvalSequence {
    /// frames x sensors, in the estimator's order.
    pub readings: Vec<SensorReading>,
    /// Presence, frames x sensors.
    pub mask: Vec<bool>,
    /// The calibrated offset of each sensor (empty: sensors on the skin).
    pub offsets: Vec<SensorOffset>,
    /// True poses on the estimator's body model.
    pub truth: Vec<Pose>,
    /// Frames per second.
    pub fps: f64,
    /// Score every n-th frame only (n > 1: the sequence was upsampled to the
    /// estimator's rate, and these are the recorded frames).
    pub score_every: usize,
    /// The sensors worn, in the estimator's order (empty: all of them). A sensor
    /// not worn is missing in every frame and does not count against a frame in
    /// the paper's protocol (frames with every sensor present).
    pub worn: Vec<bool>,
}

impl EvalSequence {
    /// The sensors `names` of `rec` (each must be recorded unless `any_subset`,
    /// see [`sensor_inputs`]), its calibrated offsets and its ground truth on
    /// `model`, at `fps`.
    pub fn from_recording(
        rec: &Recording,
        names: &[String],
        model: &BodyModel,
        fps: f64,
        any_subset: bool,
    ) -> Result<Self> {
        let truth = rec.truth.as_ref().context("no ground truth to evaluate against")?;
        let truth = truth.poses_on(model)?;
        let SensorInputs { readings, mask, worn } = sensor_inputs(rec, names, any_subset)?;
        let offsets = calibrated_offsets(rec, names);
        Ok(Self { readings, mask, offsets, truth, fps, score_every: 1, worn })
    }

    /// The sequence with only the sensors `kept` worn (flags in the estimator's
    /// order): the others missing in every frame.
    pub fn wearing(mut self, mut kept: Vec<bool>) -> Self {
        crate::subsets::wear(&kept, &mut self.readings, &mut self.mask);
        // A sensor the recording lacks stays not worn.
        kept.iter_mut().zip(&self.worn).for_each(|(k, w)| *k &= w);
        self.worn = kept;
        self
    }

    /// Presence as the paper's protocol counts it: a sensor not worn is not missing.
    pub fn scoring_mask(&self) -> Cow<'_, [bool]> {
        if self.worn.is_empty() {
            return Cow::Borrowed(&self.mask);
        }
        let s = self.worn.len();
        Cow::Owned(self.mask.iter().enumerate().map(|(k, &m)| m || !self.worn[k % s]).collect())
    }

    /// The sequence scored on every `n`-th frame only (its recorded frames, when
    /// it was upsampled `n` times to the estimator's rate).
    pub fn scored_every(self, n: usize) -> Self {
        Self { score_every: n.max(1), ..self }
    }
}

/// A recording's readings in an estimator's sensor order.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorInputs {
    /// frames x sensors.
    pub readings: Vec<SensorReading>,
    /// Presence, frames x sensors.
    pub mask: Vec<bool>,
    /// Which sensors the recording has (empty: all of them).
    pub worn: Vec<bool>,
}

/// The readings and presence of a recording's sensors `names`, in that order.
/// Each must be recorded, unless `any_subset` (an estimator trained on sensor
/// subsets): then a sensor the recording lacks is missing in every frame, and
/// only the anchor (`back`) must be there.
pub fn sensor_inputs(rec: &Recording, names: &[String], any_subset: bool) -> Result<SensorInputs> {
    let idx: Vec<Option<usize>> = names.iter().map(|n| rec.sensor_names.iter().position(|s| s == n)).collect();
    let lacking: Vec<&String> = names.iter().zip(&idx).filter(|(_, i)| i.is_none()).map(|(n, _)| n).collect();
    if let Some(&n) = lacking.first() {
        if !any_subset {
            bail!(
                "no sensor '{n}' (has {:?}); only a checkpoint trained with --subsets takes a recording that lacks some of its sensors",
                rec.sensor_names
            );
        }
        if lacking.iter().any(|&n| n == crate::subsets::ANCHOR) {
            bail!(
                "no sensor '{}', the anchor every estimate is made relative to (has {:?})",
                crate::subsets::ANCHOR,
                rec.sensor_names
            );
        }
    }
    let s = rec.sensors();
    let mut readings = Vec::with_capacity(rec.frames() * names.len());
    let mut mask = Vec::with_capacity(rec.frames() * names.len());
    for f in 0..rec.frames() {
        for i in &idx {
            match i {
                Some(i) => {
                    readings.push(rec.readings[f * s + i]);
                    mask.push(rec.mask[f * s + i]);
                }
                None => {
                    readings.push(SensorReading::absent());
                    mask.push(false);
                }
            }
        }
    }
    let worn = if lacking.is_empty() { Vec::new() } else { idx.iter().map(Option::is_some).collect() };
    Ok(SensorInputs { readings, mask, worn })
}

/// `est` calibrated with `offsets`: a copy that holds them, or `est` itself
/// when there are none (its own offsets, none for a loaded checkpoint).
fn calibrated<'a>(est: &'a Estimator, offsets: &[SensorOffset]) -> Result<Cow<'a, Estimator>> {
    if offsets.is_empty() {
        return Ok(Cow::Borrowed(est));
    }
    Ok(Cow::Owned(est.clone().with_offsets(offsets.to_vec())?))
}

/// What turns sensor readings into poses: a trained estimator or an
/// optimisation baseline. Both are estimated and scored by [`evaluate`].
pub trait PoseMethod {
    /// The body model the poses are on.
    fn body_model(&self) -> &BodyModel;
    /// Sensors per frame, in the method's input order.
    fn sensor_count(&self) -> usize;
    /// Poses from readings in the method's sensor order, with the calibrated
    /// `offsets` (empty: none): offline, or causally frame by frame.
    fn poses(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        causal: bool,
    ) -> Result<Vec<Pose>>;
}

impl PoseMethod for Estimator {
    fn body_model(&self) -> &BodyModel {
        &self.model
    }
    fn sensor_count(&self) -> usize {
        self.rig.len()
    }
    fn poses(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        causal: bool,
    ) -> Result<Vec<Pose>> {
        estimate(self, readings, mask, offsets, causal)
    }
}

impl PoseMethod for Fitter<'_> {
    fn body_model(&self) -> &BodyModel {
        self.model
    }
    fn sensor_count(&self) -> usize {
        self.rig.len()
    }
    /// Always causal: every frame is fitted from the previous one's solution.
    fn poses(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        _causal: bool,
    ) -> Result<Vec<Pose>> {
        Ok(self.fit(readings, mask, offsets)?)
    }
}

/// A fit started at every frame from a learned estimator's estimate (causal
/// where asked): the estimator's pose refined against the sensors, causally.
pub struct Refined<'a> {
    /// The estimator whose poses start each frame.
    pub estimator: &'a Estimator,
    /// The fit that refines them.
    pub fitter: Fitter<'a>,
    /// Frames refined so far and how many of them were fitted (a refit gate fits some only).
    counts: Mutex<(usize, usize)>,
}

impl<'a> Refined<'a> {
    /// `fitter` refining `estimator`'s estimates.
    pub fn new(estimator: &'a Estimator, fitter: Fitter<'a>) -> Self {
        Self { estimator, fitter, counts: Mutex::new((0, 0)) }
    }

    /// The share of the frames refined so far that were fitted (0 before any).
    pub fn fitted_share(&self) -> f64 {
        let (frames, fitted) = *self.counts.lock().unwrap_or_else(|e| e.into_inner());
        fitted as f64 / frames.max(1) as f64
    }
}

impl PoseMethod for Refined<'_> {
    fn body_model(&self) -> &BodyModel {
        self.fitter.model
    }
    fn sensor_count(&self) -> usize {
        self.fitter.rig.len()
    }
    fn poses(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
        offsets: &[SensorOffset],
        causal: bool,
    ) -> Result<Vec<Pose>> {
        let starts = estimate(self.estimator, readings, mask, offsets, causal)?;
        let (poses, fitted) = self.fitter.refine_marked(&starts, readings, mask, offsets)?;
        let mut c = self.counts.lock().unwrap_or_else(|e| e.into_inner());
        *c = (c.0 + fitted.len(), c.1 + fitted.iter().filter(|&&f| f).count());
        Ok(poses)
    }
}

/// Poses from readings in `est`'s sensor order with `offsets` (calibrated)
/// taken out: offline, or causally with the state carried frame to frame.
pub fn estimate(
    est: &Estimator,
    readings: &[SensorReading],
    mask: &[bool],
    offsets: &[SensorOffset],
    causal: bool,
) -> Result<Vec<Pose>> {
    run(&*calibrated(est, offsets)?, readings, mask, causal)
}

/// Poses from readings in `est`'s sensor order, with `est`'s own offsets.
fn run(est: &Estimator, readings: &[SensorReading], mask: &[bool], causal: bool) -> Result<Vec<Pose>> {
    if !causal {
        return Ok(est.estimate(readings, mask)?);
    }
    let s = est.rig.len();
    if !readings.len().is_multiple_of(s) || mask.len() != readings.len() {
        bail!("{} readings and {} presence flags for {s} sensors", readings.len(), mask.len());
    }
    let mut stream = est.stream()?;
    readings.chunks(s).zip(mask.chunks(s)).map(|(r, m)| Ok(stream.push(r, m)?)).collect()
}

/// An estimator's results on a set of sequences.
#[derive(Debug, Clone)]
pub struct Report {
    /// The EM-POSE scores of the estimates.
    pub scores: Scores,
    /// The scores of the estimates through the causal One-Euro filter, if asked.
    pub smoothed: Option<Scores>,
    /// The estimates, per sequence.
    pub poses: Vec<Vec<Pose>>,
    /// Seconds the method ran, taking the calibrated offsets in included (scoring not counted).
    pub seconds: f64,
}

impl Report {
    /// Frames estimated per second.
    pub fn frames_per_s(&self) -> f64 {
        self.poses.iter().map(Vec::len).sum::<usize>() as f64 / self.seconds.max(1e-9)
    }
}

/// Estimates every sequence (offline, or causally frame by frame), times the
/// method, and scores the estimates against the truth by the EM-POSE
/// protocol, optionally also through a causal One-Euro `smooth`ing.
pub fn evaluate<M: PoseMethod + ?Sized>(
    method: &M,
    seqs: &[EvalSequence],
    causal: bool,
    smooth: Option<OneEuro>,
) -> Result<Report> {
    let mut poses = Vec::with_capacity(seqs.len());
    let mut seconds = 0.0;
    for seq in seqs {
        let start = Instant::now();
        poses.push(method.poses(&seq.readings, &seq.mask, &seq.offsets, causal)?);
        seconds += start.elapsed().as_secs_f64();
    }
    let scores = score_poses(method, seqs, &poses)?;
    let smoothed = match smooth {
        Some(filter) => {
            let filtered: Vec<Vec<Pose>> =
                seqs.iter().zip(&poses).map(|(seq, p)| PoseSmoother::smooth(filter, seq.fps, p)).collect();
            Some(score_poses(method, seqs, &filtered)?)
        }
        None => None,
    };
    Ok(Report { scores, smoothed, poses, seconds })
}

/// Estimates, truth and mask at the recorded frames of an upsampled sequence.
type RecordedFrames = (Vec<Pose>, Vec<Pose>, Vec<bool>);

/// The EM-POSE scores of estimates `pred` of `seqs` on `method`'s body model.
pub fn score_poses<M: PoseMethod + ?Sized>(method: &M, seqs: &[EvalSequence], pred: &[Vec<Pose>]) -> Result<Scores> {
    let sets = JointSets::for_model(method.body_model())?;
    let s = method.sensor_count();
    // Upsampled sequences are scored at their recorded frames only; the others as they are.
    let kept: Vec<Option<RecordedFrames>> = seqs
        .iter()
        .zip(pred)
        .map(|(seq, p)| {
            let n = seq.score_every;
            (n > 1).then(|| {
                let mask = seq.scoring_mask().chunks(s.max(1)).step_by(n).flatten().copied().collect();
                (p.iter().step_by(n).cloned().collect(), seq.truth.iter().step_by(n).cloned().collect(), mask)
            })
        })
        .collect();
    let scored: Vec<ScoredSequence> = seqs
        .iter()
        .zip(pred)
        .zip(&kept)
        .map(|((seq, p), kept)| match kept {
            Some((p, truth, mask)) => ScoredSequence::new(p, truth, mask, s, seq.fps / seq.score_every as f64),
            None => ScoredSequence::new(p, &seq.truth, &seq.scoring_mask(), s, seq.fps),
        })
        .collect();
    Ok(empose_eval::score(method.body_model(), &sets, &scored)?)
}

/// The calibrated offsets a recording carries for sensors `names` (identity for
/// a sensor it has none for; empty when it has none at all).
pub fn calibrated_offsets(rec: &Recording, names: &[String]) -> Vec<SensorOffset> {
    let Some(o) = &rec.offsets else { return Vec::new() };
    names
        .iter()
        .map(|n| {
            rec.sensor_names
                .iter()
                .position(|s| s == n)
                .and_then(|i| Some(SensorOffset { translation: *o.means.get(i)?, rotation: *o.rotations.get(i)? }))
                .unwrap_or_default()
        })
        .collect()
}
