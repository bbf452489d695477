//! Running a recording at the estimator's frame rate, which its temporal parts
//! (LSTM, gate, smoothed rotation reference) learned. A recording a whole factor
//! slower is upsampled (`Recording::upsampled`: every recorded frame kept), so
//! that estimates and scores can be taken at its recorded frames; one a whole
//! factor faster is decimated; any other rate is refused.

use std::borrow::Cow;

use anyhow::{bail, Result};
use empose_sensors::Recording;

/// How a recording's rate is brought to the estimator's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RateChange {
    /// Already at the estimator's rate.
    Same,
    /// `k` times as many frames (the recorded frames are every `k`-th).
    Upsampled(usize),
    /// Every `k`-th frame.
    Decimated(usize),
}

/// A recording's rate against the estimator's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AtRate {
    /// The change made.
    pub change: RateChange,
    /// Frames per second as recorded.
    pub recorded_fps: f64,
    /// Frames per second it runs at.
    pub fps: f64,
}

/// The frame rate of `rec` from its timestamps (`None` for fewer than two frames).
pub fn recorded_fps(rec: &Recording) -> Result<Option<f64>> {
    let t = &rec.timestamps;
    match t.len() {
        0 | 1 => Ok(None),
        n => {
            let span = t[n - 1] - t[0];
            if !(span.is_finite() && span > 0.0) {
                bail!("timestamps run from {} to {} s; they must increase", t[0], t[n - 1]);
            }
            Ok(Some((n - 1) as f64 / span))
        }
    }
}

/// The rate change that runs `rec` at `want` frames per second.
pub fn at_rate(rec: &Recording, want: f64) -> Result<AtRate> {
    let Some(recorded_fps) = recorded_fps(rec)? else {
        return Ok(AtRate { change: RateChange::Same, recorded_fps: want, fps: want });
    };
    let whole = |x: f64| ((x - x.round()).abs() < 0.01 * x.round().max(1.0)).then(|| x.round() as usize);
    let change = match (whole(want / recorded_fps), whole(recorded_fps / want)) {
        (Some(1), _) => return Ok(AtRate { change: RateChange::Same, recorded_fps, fps: recorded_fps }),
        (Some(k), _) if k > 1 => RateChange::Upsampled(k),
        (_, Some(k)) if k > 1 => RateChange::Decimated(k),
        _ => bail!(
            "recorded at {recorded_fps:.2} frames/s, but the checkpoint runs at {want} frames/s (its training rate), and that is no whole factor faster or slower; resample the recording to {want} frames/s"
        ),
    };
    Ok(AtRate { change, recorded_fps, fps: want })
}

impl AtRate {
    /// The recording to run.
    pub fn apply<'r>(&self, rec: &'r Recording) -> Cow<'r, Recording> {
        match self.change {
            RateChange::Same => Cow::Borrowed(rec),
            RateChange::Upsampled(k) => Cow::Owned(rec.upsampled(k)),
            RateChange::Decimated(k) => Cow::Owned(rec.decimated(k)),
        }
    }

    /// Every how many frames of the run recording is a recorded frame (1 unless upsampled).
    pub fn step(&self) -> usize {
        match self.change {
            RateChange::Upsampled(k) => k,
            _ => 1,
        }
    }
}
