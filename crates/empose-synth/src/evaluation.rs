//! Sequences to score an estimator on, from recordings on disk or simulated
//! from motion by [`Synthesis::recording`](crate::Synthesis::recording): the
//! two are one type, read one way.

use anyhow::{bail, Context, Result};

use empose_body::{BodyModel, Pose};
use empose_model::Estimator;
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
}

impl EvalSequence {
    /// The sensors `names` of `rec` (each must be recorded), its calibrated
    /// offsets and its ground truth on `model`, at `fps`.
    pub fn from_recording(rec: &Recording, names: &[String], model: &BodyModel, fps: f64) -> Result<Self> {
        let truth = rec.truth.as_ref().context("no ground truth to evaluate against")?;
        let truth = truth.poses_on(model).map_err(anyhow::Error::msg)?;
        let (readings, mask) = sensor_inputs(rec, names)?;
        Ok(Self { readings, mask, offsets: calibrated_offsets(rec, names), truth, fps })
    }

    /// Estimates of this sequence by `est`, offline or causally (frame by frame).
    pub fn estimate(&self, est: &Estimator, causal: bool) -> Result<Vec<Pose>> {
        estimate(est, &self.readings, &self.mask, &self.offsets, causal)
    }
}

/// The readings and presence of a recording's sensors `names`, in that order;
/// each must be recorded.
pub fn sensor_inputs(rec: &Recording, names: &[String]) -> Result<(Vec<SensorReading>, Vec<bool>)> {
    let idx: Vec<usize> = names
        .iter()
        .map(|n| {
            rec.sensor_names
                .iter()
                .position(|s| s == n)
                .with_context(|| format!("no sensor '{n}' (has {:?})", rec.sensor_names))
        })
        .collect::<Result<_>>()?;
    let s = rec.sensors();
    let at = |f: usize| idx.iter().map(move |&i| f * s + i);
    let readings = (0..rec.frames()).flat_map(at).map(|k| rec.readings[k]).collect();
    let mask = (0..rec.frames()).flat_map(at).map(|k| rec.mask[k]).collect();
    Ok((readings, mask))
}

/// Poses from readings in `est`'s sensor order with `offsets` (calibrated)
/// taken out: offline, or causally with the state carried frame to frame. With
/// no offsets `est` runs as it is (its own offsets, none for a loaded
/// checkpoint); with some, on a copy that holds them.
pub fn estimate(
    est: &Estimator,
    readings: &[SensorReading],
    mask: &[bool],
    offsets: &[SensorOffset],
    causal: bool,
) -> Result<Vec<Pose>> {
    let calibrated;
    let est = if offsets.is_empty() {
        est
    } else {
        calibrated = est.clone().with_offsets(offsets.to_vec())?;
        &calibrated
    };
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
