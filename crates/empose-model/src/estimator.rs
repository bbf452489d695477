//! The estimator: a checkpoint bound to a body model and its sensors, run over a
//! whole recording (batched) or one frame at a time (causal streaming).

use std::path::Path;

use rayon::prelude::*;

use empose_body::{rotation, BodyModel, Pose};
use empose_nn::{LstmState, Weights};
use empose_sensors::{LossConfig, Placement, SensorOffset, SensorReading, SensorRig};

use crate::config::ModelConfig;
use crate::gradient::{LgdGradient, Scratch};
use crate::input::{Normalised, Normaliser};
use crate::layout::ParamLayout;
use crate::nets::{frame_head, Activations, Initialiser, Network};
use crate::shape::{ShapeMode, ShapePool};
use crate::ModelError;

/// A trained estimator ready to run.
#[derive(Debug, Clone)]
pub struct Estimator {
    /// The checkpoint's sidecar.
    pub config: ModelConfig,
    /// Body model the poses are on.
    pub model: BodyModel,
    /// The sensors, in input order.
    pub rig: SensorRig,
    /// Omega's layout.
    pub layout: ParamLayout,
    pub(crate) net: Network,
    normaliser: Normaliser,
    offsets: Vec<SensorOffset>,
    /// Whether a whole recording runs the streaming arithmetic frame by frame
    /// (bit-identical to a stream) instead of matrix products over blocks.
    bit_exact: bool,
    /// Whether beta is each frame's own or pooled over the sequence.
    shape: ShapeMode,
    /// Whether a learned step is shortened or skipped where it would raise L_r
    /// ([`Self::backtracking`]).
    backtrack: bool,
}

/// Reusable buffers of rows of frames through the networks: the heads' and the
/// MLPs' activations, the LGD steps' inputs `[x, Omega, dL_r/dOmega]` (rows x
/// (|x| + 2 |Omega|)) and updates (rows x |Omega|).
#[derive(Debug, Clone, Default)]
pub(crate) struct StepBuffers {
    act: Activations,
    input: Vec<f32>,
    delta: Vec<f32>,
}

/// The recurrent features of a recording: frames x width, and the width.
type Features = (Vec<f32>, usize);

/// Step lengths a backtracking step tries in turn, as fractions of the learned
/// step (`Estimator::backtracking`): where a quarter of it still raises L_r, a
/// smaller one did no better on the validation clips (12 sensors; docs/estimator.md).
pub(crate) const BACKTRACK_TRIES: [f32; 3] = [1.0, 0.5, 0.25];

/// The rise of L_r, relative to it, that a backtracking step still counts as no
/// rise: L_r's own rounding. Once the steps have converged a step changes L_r by
/// about that much, and a strict comparison let the rounding decide whether it was
/// kept: the blocked and the streamed paths, which round differently, then went
/// up to 1 mm apart at a joint (8 steps; crates/empose-synth/tests/offline.rs).
pub const BACKTRACK_TOLERANCE: f64 = 1e-5;

/// One backtracking step of one frame: `params + t alpha delta` for the first `t`
/// of [`BACKTRACK_TRIES`] at which L_r is no higher than `loss` (L_r at `params`;
/// within [`BACKTRACK_TOLERANCE`]),
/// else `params` unchanged. Returns L_r at the new `params` and leaves its
/// gradient in `grad` (which holds the gradient at `params` on entry), so that
/// the next step needs no evaluation of its own.
#[allow(clippy::too_many_arguments)]
fn backtrack(
    gradient: &LgdGradient<'_>,
    frame: &Normalised,
    alpha: f32,
    delta: &[f32],
    params: &mut [f32],
    loss: f64,
    grad: &mut [f32],
    scratch: &mut Scratch,
) -> f64 {
    let (mut trial, mut trial_grad) = (std::mem::take(&mut scratch.trial), std::mem::take(&mut scratch.trial_grad));
    trial.resize(params.len(), 0.0);
    trial_grad.resize(grad.len(), 0.0);
    let mut result = loss;
    for t in BACKTRACK_TRIES {
        for ((x, p), dp) in trial.iter_mut().zip(params.iter()).zip(delta) {
            *x = p + t * alpha * dp;
        }
        let l = gradient.evaluate(&trial, &frame.measured, &frame.mask, scratch, &mut trial_grad).0;
        if l <= loss * (1.0 + BACKTRACK_TOLERANCE) {
            params.copy_from_slice(&trial);
            grad.copy_from_slice(&trial_grad);
            result = l;
            break;
        }
    }
    (scratch.trial, scratch.trial_grad) = (trial, trial_grad);
    result
}

/// Frames per block of the batched estimate: enough rows for the matrix products
/// to run near the cores' speed, few enough for blocks to share the cores.
const BLOCK: usize = 128;

/// The built-in placement's sensors `names`, in that order, on `model`.
pub fn rig_for(model: &BodyModel, names: &[String]) -> Result<SensorRig, ModelError> {
    Ok(SensorRig::new(model, &Placement::builtin(&model.id)?.select(names)?)?)
}

/// The residual form of the gradient input, restricted to the quantities the model sees.
pub fn loss_config(config: &ModelConfig) -> LossConfig {
    LossConfig {
        position_weight: if config.inputs.positions { 1.0 } else { 0.0 },
        orientation_weight: if config.inputs.orientations { 1.0 } else { 0.0 },
        ..LossConfig::authors()
    }
}

impl Estimator {
    /// Loads `DIR/config.json` and `DIR/weights.safetensors` onto `model`.
    pub fn load(dir: &Path, model: BodyModel) -> Result<Self, ModelError> {
        let config = ModelConfig::read(&dir.join("config.json"))?;
        let weights = Weights::read(&dir.join("weights.safetensors"))?;
        Self::new(config, &weights, model)
    }

    /// Binds a sidecar and its weights to `model`.
    pub fn new(config: ModelConfig, weights: &Weights, model: BodyModel) -> Result<Self, ModelError> {
        if config.body_model != model.id {
            return Err(ModelError::Input(format!(
                "the checkpoint was trained on body model '{}', not '{}'",
                config.body_model, model.id
            )));
        }
        let layout = ParamLayout::named(&model, &config.joints, config.shape_dims)?;
        let rig = rig_for(&model, &config.sensors)?;
        let net = Network::load(&config, weights)?;
        let anchor = config.anchor_index();
        let normaliser = Normaliser::for_rig(&model, &rig, anchor, config.reference, config.inputs, config.fps);
        Ok(Self {
            config,
            model,
            rig,
            layout,
            net,
            normaliser,
            offsets: Vec::new(),
            bit_exact: false,
            shape: ShapeMode::default(),
            backtrack: true,
        })
    }

    /// Takes a subject's calibrated (mean) offsets out of every reading before
    /// estimation (inverse Eq. 4), so the network sees skin-frame sensors; without
    /// them the sensors are taken to sit on the skin. Only the part the checkpoint
    /// models ([`crate::OffsetModel`]) is taken out.
    pub fn with_offsets(mut self, offsets: Vec<SensorOffset>) -> Result<Self, ModelError> {
        self.offsets = self.modelled_offsets(&offsets)?;
        Ok(self)
    }

    /// A subject's offsets checked against the sensors, cut to the part the
    /// checkpoint models.
    pub(crate) fn modelled_offsets(&self, offsets: &[SensorOffset]) -> Result<Vec<SensorOffset>, ModelError> {
        if !offsets.is_empty() && offsets.len() != self.rig.len() {
            return Err(ModelError::Input(format!(
                "{} offsets given for {} sensors {:?}",
                offsets.len(),
                self.rig.len(),
                self.config.sensors
            )));
        }
        Ok(self.config.offsets.modelled(offsets))
    }

    /// Whole recordings frame by frame with the streaming arithmetic (`true`:
    /// bit-identical to [`Stream`], and slower), or in blocks of frames through
    /// matrix products (`false`, the default: equal to a stream up to rounding).
    pub fn bit_exact(mut self, on: bool) -> Self {
        self.bit_exact = on;
        self
    }

    /// Reports each frame's own shape estimate, or (the default) the causal mean
    /// over the sequence ([`crate::shape`]).
    pub fn shape(mut self, mode: ShapeMode) -> Self {
        self.shape = mode;
        self
    }

    /// Takes each learned step at inference only as far as L_r does not rise
    /// (`true`, the default): the full step, else half, else a quarter, else none;
    /// `false` runs Eq. 5 as trained, every step in full.
    /// A learned step overshoots on some frames, most on motion unlike the
    /// training data; measured in docs/estimator.md ("Backtracking").
    pub fn backtracking(mut self, on: bool) -> Self {
        self.backtrack = on;
        self
    }

    /// Runs `steps` learned gradient steps on every frame instead of the checkpoint's
    /// ([`ModelConfig::inference_steps`], [`ModelConfig::complete_steps`]); an error past the sidecar's bound.
    pub fn lgd_steps_at_inference(mut self, steps: usize) -> Result<Self, ModelError> {
        if steps > crate::config::MAX_STEPS {
            let max = crate::config::MAX_STEPS;
            return Err(ModelError::Input(format!("{steps} learned gradient steps per frame: expected 0 to {max}")));
        }
        self.config.inference_iterations = Some(steps);
        self.config.complete_iterations = None;
        Ok(self)
    }

    /// The shape of a sequence's next frame (`params`: its Omega) under this
    /// estimator's [`ShapeMode`], with `pool` carried from frame to frame.
    pub(crate) fn pool_shape(&self, pool: &mut ShapePool, mask: &[bool], params: &mut [f32]) {
        if self.shape == ShapeMode::Pooled {
            pool.apply(mask, &mut params[self.layout.pose_len()..]);
        }
    }

    /// How the weights are held: "f32", "f16" (as the file stored them) or "int8".
    pub fn storage(&self) -> &'static str {
        self.net.storage()
    }

    /// Every weight matrix in int8 with a scale per row and 64 columns (half the bytes of f16
    /// per streamed frame; its cost in accuracy is in docs/performance.md).
    pub fn int8(mut self) -> Self {
        self.net.quantize_int8();
        self
    }

    /// The gradient input of this estimator (on skin-frame readings).
    pub fn gradient(&self) -> LgdGradient<'_> {
        LgdGradient::new(&self.model, &self.rig, loss_config(&self.config), &self.layout)
    }

    /// A fresh input normaliser.
    pub fn normaliser(&self) -> Normaliser {
        let mut n = self.normaliser.clone();
        n.reset();
        n
    }

    /// Readings with the subject's offsets removed (Eq. 4 inverted), in `buffer`
    /// when there are offsets to remove.
    pub(crate) fn skin<'r>(
        &self,
        readings: &'r [SensorReading],
        buffer: &'r mut Vec<SensorReading>,
    ) -> &'r [SensorReading] {
        skin_with(&self.offsets, readings, buffer)
    }

    /// One learned gradient step (Eq. 5), `Omega + alpha N(x, Omega, dL_r/dOmega)`,
    /// on one frame, in place, backtracked unless [`Self::backtracking`] is off;
    /// nothing for architectures without LGD.
    pub fn lgd_step(&self, frame: &Normalised, params: &mut [f32], scratch: &mut Scratch) {
        self.lgd_steps(std::slice::from_ref(frame), params, 1, scratch);
    }

    /// `steps` learned gradient steps (Eq. 5) on rows of frames (`params`: rows x
    /// |Omega|, in place): each frame's input `[x, Omega, dL_r/dOmega]` built in
    /// turn, the pose and shape MLPs run over all rows at once, each row's step
    /// then backtracked on its own ([`backtrack`]) unless backtracking is off. With
    /// one row it is a stream's arithmetic.
    fn lgd_steps(&self, frames: &[Normalised], params: &mut [f32], steps: usize, scratch: &mut Scratch) {
        let Some(step) = &self.net.step else { return };
        let rows = frames.len();
        let (n, pl, d) = (self.layout.len(), self.layout.pose_len(), self.config.input_len());
        let stride = d + 2 * n;
        // Taken out of the scratch while the gradient input uses the rest of it.
        let StepBuffers { mut act, mut input, mut delta } = std::mem::take(&mut scratch.step);
        input.resize(rows * stride, 0.0);
        delta.resize(rows * n, 0.0);
        let (gradient, alpha) = (self.gradient(), self.config.sizes.alpha);
        // Each row's gradient input sits in its row of `input` from one step to the
        // next: at the start, then wherever a step leaves Omega.
        let mut losses = std::mem::take(&mut scratch.losses);
        losses.clear();
        for (r, frame) in frames.iter().enumerate().filter(|_| steps > 0) {
            let (row, omega) = (&mut input[r * stride..(r + 1) * stride], &params[r * n..(r + 1) * n]);
            losses.push(gradient.evaluate(omega, &frame.measured, &frame.mask, scratch, &mut row[d + n..]).0);
        }
        for k in 0..steps {
            for (r, frame) in frames.iter().enumerate() {
                let row = &mut input[r * stride..(r + 1) * stride];
                row[..d].copy_from_slice(&frame.x);
                row[d..d + n].copy_from_slice(&params[r * n..(r + 1) * n]);
            }
            step.pose.forward_rows((&input, stride), rows, (&mut delta, n), &mut act);
            step.shape.forward_rows((&input, stride), rows, (&mut delta[pl..], n), &mut act);
            for (r, frame) in frames.iter().enumerate() {
                let (p, dp) = (&mut params[r * n..(r + 1) * n], &delta[r * n..(r + 1) * n]);
                let grad = &mut input[r * stride + d + n..(r + 1) * stride];
                if self.backtrack {
                    losses[r] = backtrack(&gradient, frame, alpha, dp, p, losses[r], grad, scratch);
                } else {
                    p.iter_mut().zip(dp).for_each(|(p, dp)| *p += alpha * dp);
                    // Eq. 5 in full needs L_r only as the next step's input.
                    if k + 1 < steps {
                        gradient.evaluate(p, &frame.measured, &frame.mask, scratch, grad);
                    }
                }
            }
        }
        scratch.losses = losses;
        scratch.step = StepBuffers { act, input, delta };
    }

    /// The world pose of a frame's final Omega: root orientation and translation
    /// taken back out of the normalised frame.
    pub(crate) fn world_pose(&self, frame: &Normalised, params: &[f32], scratch: &mut Scratch) -> Pose {
        let t = self.gradient().translation(params, &frame.measured, &frame.mask, scratch);
        let mut pose = self.layout.to_pose(&self.model, params);
        let root = self.model.order[0];
        let local_root = rotation::exp(&pose.rotations[root]);
        pose.rotations[root] = rotation::log(&(frame.rotation * local_root));
        // The root joint sits at J_root + t in the normalised frame.
        let j_root = self.model.shaped_joint(root, &pose.betas);
        pose.trans = frame.to_world(&(j_root + t)) - j_root;
        pose
    }

    fn check(&self, readings: &[SensorReading], mask: &[bool]) -> Result<usize, ModelError> {
        let s = self.rig.len();
        if !readings.len().is_multiple_of(s) || mask.len() != readings.len() {
            return Err(ModelError::Input(format!(
                "expected frames x {s} sensor readings ({:?}) and a mask of the same length, got {} readings and {} mask entries",
                self.config.sensors,
                readings.len(),
                mask.len()
            )));
        }
        Ok(readings.len() / s)
    }

    /// Poses for a whole recording (`frames x sensors` readings in the checkpoint's
    /// sensor order, with presence mask), all frames at once. For causal
    /// architectures this equals streaming the frames one by one: up to rounding,
    /// or bit for bit with [`Self::bit_exact`].
    pub fn estimate(&self, readings: &[SensorReading], mask: &[bool]) -> Result<Vec<Pose>, ModelError> {
        let (frames, mut params) = self.estimate_params(readings, mask)?;
        let mut pool = ShapePool::default();
        for (frame, p) in frames.iter().zip(params.iter_mut()) {
            self.pool_shape(&mut pool, &frame.mask, p);
        }
        Ok(frames
            .par_iter()
            .zip(params.par_iter())
            .map_init(Scratch::default, |scratch, (frame, p)| self.world_pose(frame, p, scratch))
            .collect())
    }

    /// The normalised frames and the final Omega of each (in the normalised frame):
    /// what the network itself outputs, before the pose is taken back to the world.
    pub fn estimate_params(
        &self,
        readings: &[SensorReading],
        mask: &[bool],
    ) -> Result<(Vec<Normalised>, Vec<Vec<f32>>), ModelError> {
        let s = self.rig.len();
        let frames = self.check(readings, mask)?;
        let mut buffer = Vec::new();
        let readings = self.skin(readings, &mut buffer);
        let mut norm = self.normaliser();
        let normalised: Vec<Normalised> =
            (0..frames).map(|f| norm.push(&readings[f * s..(f + 1) * s], &mask[f * s..(f + 1) * s])).collect();
        let (params, features) = if self.bit_exact {
            let features = self.hidden(&normalised);
            (self.framewise(&normalised, &features), features)
        } else {
            self.blockwise(&normalised)
        };
        let params = match (&self.net.gate, &features) {
            (Some(_), Some((h, w))) => self.gated(&normalised, h, *w, params),
            _ => params,
        };
        Ok((normalised, params))
    }

    /// Omega^(N) of every frame, one frame at a time (the streaming arithmetic).
    fn framewise(&self, normalised: &[Normalised], features: &Option<Features>) -> Vec<Vec<f32>> {
        let (n, d) = (self.layout.len(), self.config.input_len());
        (0..normalised.len())
            .into_par_iter()
            .map_init(Scratch::default, |scratch, f| {
                let frame = &normalised[f];
                let features = match &features {
                    Some((h, w)) => (&h[f * w..(f + 1) * w], *w),
                    None => (&frame.x[..], d),
                };
                let mut params = vec![0.0f32; n];
                self.block_params(std::slice::from_ref(frame), features, &mut params, scratch);
                params
            })
            .collect()
    }

    /// Omega^(N) of every frame and the recurrent features, in blocks of
    /// [`BLOCK`] frames: each layer of the heads and of the LGD MLPs is one matrix
    /// product per block, and blocks run on all threads. The LSTM's recurrence is
    /// serial, so it runs on this thread block after block while the blocks it
    /// has finished are refined beside it.
    fn blockwise(&self, normalised: &[Normalised]) -> (Vec<Vec<f32>>, Option<Features>) {
        let (n, d) = (self.layout.len(), self.config.input_len());
        let xs: Vec<f32> = normalised.iter().flat_map(|f| f.x.iter().copied()).collect();
        let mut params = vec![0.0f32; normalised.len() * n];
        let features = match &self.net.init {
            Initialiser::Rnn { rnn, .. } => {
                let w = rnn.hidden;
                let mut hidden = vec![0.0f32; normalised.len() * w];
                rayon::scope(|s| {
                    let (mut state, mut gemm) = (rnn.zero_state(), empose_nn::GemmScratch::default());
                    let blocks = hidden.chunks_mut(BLOCK * w).zip(params.chunks_mut(BLOCK * n));
                    for (b, (h, p)) in blocks.enumerate() {
                        let frames = &normalised[b * BLOCK..b * BLOCK + p.len() / n];
                        let x = &xs[b * BLOCK * d..][..frames.len() * d];
                        h.copy_from_slice(&rnn.forward_block(&mut state, x, &mut gemm));
                        let h = &*h;
                        s.spawn(move |_| self.block_params(frames, (h, w), p, &mut Scratch::default()));
                    }
                });
                Some((hidden, w))
            }
            Initialiser::BiRnn { rnn, .. } => Some((rnn.forward(&xs), 2 * rnn.hidden)),
            Initialiser::Mlp(_) | Initialiser::ResNet(_) => None,
        };
        if !matches!(self.net.init, Initialiser::Rnn { .. }) {
            let (feats, w) = features.as_ref().map_or((xs.as_slice(), d), |(h, w)| (h.as_slice(), *w));
            params.par_chunks_mut(BLOCK * n).enumerate().for_each(|(b, p)| {
                let frames = &normalised[b * BLOCK..b * BLOCK + p.len() / n];
                let feats = (&feats[b * BLOCK * w..][..frames.len() * w], w);
                self.block_params(frames, feats, p, &mut Scratch::default());
            });
        }
        (params.chunks_exact(n).map(<[f32]>::to_vec).collect(), features)
    }

    /// Omega^(N) of rows of frames (`params`: rows x |Omega|) from their
    /// features (rows x width): the initial heads, then the N learned gradient
    /// steps of Eq. 5.
    pub(crate) fn block_params(
        &self,
        frames: &[Normalised],
        features: (&[f32], usize),
        params: &mut [f32],
        scratch: &mut Scratch,
    ) {
        frame_head(&self.net.init, features, frames.len(), params, &mut scratch.step.act);
        let (steps, complete) = (self.config.inference_steps(), self.config.complete_steps());
        self.lgd_steps(frames, params, steps, scratch);
        if complete > steps {
            self.steps_on_complete_frames(frames, params, complete - steps, scratch);
        }
    }

    /// `more` learned steps on the rows of `frames` where every sensor is present
    /// ([`ModelConfig::complete_steps`]), the others left as they are. The step
    /// network has no step index, so this is those rows' estimate at the larger count.
    fn steps_on_complete_frames(&self, frames: &[Normalised], params: &mut [f32], more: usize, scratch: &mut Scratch) {
        let n = self.layout.len();
        let is_complete = |r: &usize| frames[*r].mask.iter().all(|&m| m);
        // A stream's one frame is either: it allocates nothing here.
        match (0..frames.len()).filter(is_complete).count() {
            0 => return,
            c if c == frames.len() => return self.lgd_steps(frames, params, more, scratch),
            _ => {}
        }
        let complete: Vec<usize> = (0..frames.len()).filter(is_complete).collect();
        let rows: Vec<Normalised> = complete.iter().map(|&r| frames[r].clone()).collect();
        let mut p: Vec<f32> = complete.iter().flat_map(|&r| params[r * n..(r + 1) * n].iter().copied()).collect();
        self.lgd_steps(&rows, &mut p, more, scratch);
        for (k, &r) in complete.iter().enumerate() {
            params[r * n..(r + 1) * n].copy_from_slice(&p[k * n..(k + 1) * n]);
        }
    }

    /// The temporal gate over a whole recording (`gate`), frame after frame: the
    /// refined estimates `params` become the gated outputs.
    pub fn gated(
        &self,
        frames: &[Normalised],
        hidden: &[f32],
        width: usize,
        mut params: Vec<Vec<f32>>,
    ) -> Vec<Vec<f32>> {
        let Some(gate) = &self.net.gate else { return params };
        let mut state = None;
        for (f, p) in params.iter_mut().enumerate() {
            gate.apply(&hidden[f * width..(f + 1) * width], &frames[f].rotation, &mut state, p);
        }
        params
    }

    /// The recurrent features of the initialiser per frame (frames x width, and
    /// the width) for LGD-RNN and BiRNN; `None` for the others.
    pub fn hidden(&self, frames: &[Normalised]) -> Option<(Vec<f32>, usize)> {
        let d = self.config.input_len();
        let xs = || frames.iter().flat_map(|n| n.x.iter().copied()).collect::<Vec<f32>>();
        match &self.net.init {
            Initialiser::Rnn { rnn, .. } if self.bit_exact => Some((rnn.forward_stepwise(&xs(), d), rnn.hidden)),
            Initialiser::Rnn { rnn, .. } => Some((rnn.forward(&xs(), d), rnn.hidden)),
            Initialiser::BiRnn { rnn, .. } => Some((rnn.forward(&xs()), 2 * rnn.hidden)),
            _ => None,
        }
    }

    /// A causal stream: one frame in, one pose out, state carried. Refused for the
    /// bidirectional baseline, which needs the future.
    pub fn stream(&self) -> Result<Stream<'_>, ModelError> {
        if !self.config.arch.causal() {
            return Err(ModelError::Input(format!("'{}' is not causal and cannot stream", self.config.arch.name())));
        }
        let lstm = match &self.net.init {
            Initialiser::Rnn { rnn, .. } => Some(rnn.zero_state()),
            _ => None,
        };
        Ok(Stream {
            est: self,
            norm: self.normaliser(),
            lstm,
            scratch: Scratch::default(),
            gate: None,
            shape: ShapePool::default(),
            frame: Normalised::default(),
            params: Vec::new(),
            hidden: Vec::new(),
            skin: Vec::new(),
        })
    }
}

/// `readings` with `offsets` (one per sensor, repeating per frame) removed
/// (Eq. 4 inverted), in `buffer`; as they are when there are none.
pub(crate) fn skin_with<'r>(
    offsets: &[SensorOffset],
    readings: &'r [SensorReading],
    buffer: &'r mut Vec<SensorReading>,
) -> &'r [SensorReading] {
    if offsets.is_empty() {
        return readings;
    }
    buffer.clear();
    buffer.extend(readings.iter().enumerate().map(|(i, r)| offsets[i % offsets.len()].remove(r)));
    buffer
}

/// Causal, frame-by-frame estimation with the recurrent state carried.
#[derive(Debug, Clone)]
pub struct Stream<'a> {
    est: &'a Estimator,
    norm: Normaliser,
    lstm: Option<LstmState>,
    scratch: Scratch,
    /// The temporal gate's state.
    gate: Option<crate::gate::GateState>,
    /// The pooled shape so far.
    shape: ShapePool,
    /// This frame's normalised input, Omega, recurrent features and skin-frame
    /// readings, kept so that a frame allocates only the pose it returns.
    frame: Normalised,
    params: Vec<f32>,
    hidden: Vec<f32>,
    skin: Vec<SensorReading>,
}

impl Stream<'_> {
    /// The pose of one new frame (`readings` and `mask` in the checkpoint's sensor
    /// order; missing sensors are masked, or NaN).
    pub fn push(&mut self, readings: &[SensorReading], mask: &[bool]) -> Result<Pose, ModelError> {
        let est = self.est;
        if readings.len() != est.rig.len() || mask.len() != readings.len() {
            return Err(ModelError::Input(format!(
                "a frame has {} readings and {} mask entries, expected {}",
                readings.len(),
                mask.len(),
                est.rig.len()
            )));
        }
        let readings = est.skin(readings, &mut self.skin);
        self.norm.push_into(readings, mask, &mut self.frame);
        let (frame, params, hidden) = (&self.frame, &mut self.params, &mut self.hidden);
        params.clear();
        params.resize(est.layout.len(), 0.0);
        hidden.clear();
        let features = match (&est.net.init, &mut self.lstm) {
            (Initialiser::Rnn { rnn, .. }, Some(state)) => {
                hidden.extend_from_slice(rnn.step(state, &frame.x));
                (&hidden[..], hidden.len())
            }
            _ => (&frame.x[..], frame.x.len()),
        };
        est.block_params(std::slice::from_ref(frame), features, params, &mut self.scratch);
        if let Some(gate) = &est.net.gate {
            gate.apply(hidden, &frame.rotation, &mut self.gate, params);
        }
        est.pool_shape(&mut self.shape, &frame.mask, params);
        Ok(est.world_pose(frame, params, &mut self.scratch))
    }

    /// Starts over (a new recording).
    pub fn reset(&mut self) {
        self.norm.reset();
        self.gate = None;
        self.shape.reset();
        if let (Initialiser::Rnn { rnn, .. }, Some(s)) = (&self.est.net.init, &mut self.lstm) {
            *s = rnn.zero_state();
        }
    }
}

#[cfg(test)]
#[path = "estimator_tests.rs"]
mod tests;
