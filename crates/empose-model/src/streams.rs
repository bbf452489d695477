//! Many causal streams at once: a server tracking several people, or a batch job
//! over many recordings. Each stream keeps its own state (normaliser, LSTM, gate),
//! but a frame of all of them goes through every layer together: the streams are
//! the rows of one matrix product, so the weights are read once per step rather
//! than once per stream. Streams are split into groups stepped on separate
//! threads. Each stream may wear its own subject's offsets (several people).

use rayon::prelude::*;

use empose_body::Pose;
use empose_nn::{GemmScratch, LstmRows};
use empose_sensors::{SensorOffset, SensorReading};

use crate::estimator::{skin_with, Estimator};
use crate::gate::GateState;
use crate::gradient::Scratch;
use crate::input::{Normalised, Normaliser};
use crate::nets::Initialiser;
use crate::shape::ShapePool;
use crate::ModelError;

/// `count` causal streams stepped together; equal to as many [`crate::Stream`]s
/// up to rounding (the sums of a matrix product are taken in another order).
#[derive(Debug, Clone)]
pub struct Streams<'a> {
    est: &'a Estimator,
    groups: Vec<Group>,
}

/// The streams one thread steps, as the rows of its matrices.
#[derive(Debug, Clone)]
struct Group {
    /// Index of its first stream.
    first: usize,
    norms: Vec<Normaliser>,
    /// Each stream's own calibrated offsets, where it was given some (else the estimator's).
    offsets: Vec<Option<Vec<SensorOffset>>>,
    lstm: Option<LstmRows>,
    gates: Vec<Option<GateState>>,
    shapes: Vec<ShapePool>,
    /// This step's normalised frames, network inputs (rows x input) and Omega (rows x |Omega|).
    frames: Vec<Normalised>,
    xs: Vec<f32>,
    params: Vec<f32>,
    gemm: GemmScratch,
    skin: Vec<SensorReading>,
    scratch: Scratch,
}

impl Estimator {
    /// `count` causal streams estimated together, in `groups` groups stepped on
    /// separate threads (0: one per thread of the current pool, at most one per
    /// stream). Refused for the bidirectional baseline, which needs the future.
    pub fn streams(&self, count: usize, groups: usize) -> Result<Streams<'_>, ModelError> {
        if !self.config.arch.causal() {
            return Err(ModelError::Input(format!("'{}' is not causal and cannot stream", self.config.arch.name())));
        }
        let groups = if groups == 0 { rayon::current_num_threads() } else { groups }.clamp(1, count.max(1));
        let groups = (0..groups)
            .map(|g| {
                let (first, end) = (g * count / groups, (g + 1) * count / groups);
                let rows = end - first;
                Group {
                    first,
                    norms: (0..rows).map(|_| self.normaliser()).collect(),
                    offsets: vec![None; rows],
                    lstm: match &self.net.init {
                        Initialiser::Rnn { rnn, .. } => Some(rnn.zero_rows(rows)),
                        _ => None,
                    },
                    gates: vec![None; rows],
                    shapes: vec![ShapePool::default(); rows],
                    frames: vec![Normalised::default(); rows],
                    xs: Vec::new(),
                    params: Vec::new(),
                    gemm: GemmScratch::default(),
                    skin: Vec::new(),
                    scratch: Scratch::default(),
                }
            })
            .filter(|g| !g.norms.is_empty())
            .collect();
        Ok(Streams { est: self, groups })
    }
}

impl Streams<'_> {
    /// The number of streams.
    pub fn len(&self) -> usize {
        self.groups.iter().map(|g| g.norms.len()).sum()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// One new frame of every stream (`frames[i]`: readings and mask of stream
    /// `i`, in the checkpoint's sensor order; missing sensors masked or NaN):
    /// the pose of each.
    pub fn push(&mut self, frames: &[(&[SensorReading], &[bool])]) -> Result<Vec<Pose>, ModelError> {
        let (est, s) = (self.est, self.est.rig.len());
        if frames.len() != self.len() {
            return Err(ModelError::Input(format!("{} frames given for {} streams", frames.len(), self.len())));
        }
        if let Some((i, (r, m))) = frames.iter().enumerate().find(|(_, (r, m))| r.len() != s || m.len() != r.len()) {
            return Err(ModelError::Input(format!(
                "stream {i}: a frame has {} readings and {} mask entries, expected {s}",
                r.len(),
                m.len()
            )));
        }
        let poses: Vec<Vec<Pose>> =
            self.groups.par_iter_mut().map(|g| g.push(est, &frames[g.first..g.first + g.norms.len()])).collect();
        Ok(poses.into_iter().flatten().collect())
    }

    /// Stream `i` from now on takes `offsets` (a subject's calibration, one per
    /// sensor in the checkpoint's order) out of its readings instead of the
    /// estimator's own: one person per stream.
    pub fn set_offsets(&mut self, i: usize, offsets: &[SensorOffset]) -> Result<(), ModelError> {
        let offsets = self.est.modelled_offsets(offsets)?;
        let (g, r) = self.locate(i)?;
        self.groups[g].offsets[r] = Some(offsets);
        Ok(())
    }

    /// The group of stream `i` and its row there.
    fn locate(&self, i: usize) -> Result<(usize, usize), ModelError> {
        self.groups
            .iter()
            .enumerate()
            .find(|(_, g)| (g.first..g.first + g.norms.len()).contains(&i))
            .map(|(k, g)| (k, i - g.first))
            .ok_or_else(|| ModelError::Input(format!("stream {i}: there are {} streams", self.len())))
    }

    /// Starts stream `i` over (a new recording or a new person); its offsets
    /// stay. A stream number out of range is refused by number.
    pub fn reset(&mut self, i: usize) -> Result<(), ModelError> {
        let (k, r) = self.locate(i)?;
        let g = &mut self.groups[k];
        g.norms[r].reset();
        g.gates[r] = None;
        g.shapes[r].reset();
        if let Some(lstm) = &mut g.lstm {
            lstm.reset(r);
        }
        Ok(())
    }
}

impl Group {
    fn push(&mut self, est: &Estimator, frames: &[(&[SensorReading], &[bool])]) -> Vec<Pose> {
        let (n, d) = (est.layout.len(), est.config.input_len());
        let rows = frames.len();
        let Group { norms, offsets, lstm, gates, shapes, frames: normalised, xs, params, gemm, skin, scratch, .. } =
            self;
        xs.clear();
        let inputs = norms.iter_mut().zip(offsets.iter()).zip(normalised.iter_mut()).zip(frames);
        for (((norm, own), frame), (readings, mask)) in inputs {
            let readings = match own {
                Some(o) => skin_with(o, readings, skin),
                None => est.skin(readings, skin),
            };
            norm.push_into(readings, mask, frame);
            xs.extend_from_slice(&frame.x);
        }
        params.clear();
        params.resize(rows * n, 0.0);
        let features = match (&est.net.init, lstm) {
            (Initialiser::Rnn { rnn, .. }, Some(state)) => (rnn.step_rows(state, xs, gemm), rnn.hidden),
            _ => (&xs[..], d),
        };
        est.block_params(normalised, features, params, scratch);
        if let Some(gate) = &est.net.gate {
            let (hidden, w) = features;
            for (r, state) in gates.iter_mut().enumerate() {
                let p = &mut params[r * n..(r + 1) * n];
                gate.apply(&hidden[r * w..(r + 1) * w], &normalised[r].rotation, state, p);
            }
        }
        for (r, (pool, frame)) in shapes.iter_mut().zip(normalised.iter()).enumerate() {
            est.pool_shape(pool, &frame.mask, &mut params[r * n..(r + 1) * n]);
        }
        normalised.iter().enumerate().map(|(r, f)| est.world_pose(f, &params[r * n..(r + 1) * n], scratch)).collect()
    }
}
