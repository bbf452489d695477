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
use crate::nets::{frame_head, Initialiser, Network};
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
    net: Network,
    normaliser: Normaliser,
    offsets: Vec<SensorOffset>,
}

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
        Ok(Self { config, model, rig, layout, net, normaliser, offsets: Vec::new() })
    }

    /// Takes a subject's calibrated (mean) offsets out of every reading before
    /// estimation (inverse Eq. 4), so the network sees skin-frame sensors; without
    /// them the sensors are taken to sit on the skin.
    pub fn with_offsets(mut self, offsets: Vec<SensorOffset>) -> Result<Self, ModelError> {
        if !offsets.is_empty() && offsets.len() != self.rig.len() {
            return Err(ModelError::Input(format!(
                "{} offsets given for {} sensors {:?}",
                offsets.len(),
                self.rig.len(),
                self.config.sensors
            )));
        }
        self.offsets = offsets;
        Ok(self)
    }

    /// The gradient input of this estimator (on skin-frame readings).
    pub fn gradient(&self) -> LgdGradient<'_> {
        LgdGradient {
            model: &self.model,
            rig: &self.rig,
            offsets: &[],
            config: loss_config(&self.config),
            layout: &self.layout,
        }
    }

    /// A fresh input normaliser.
    pub fn normaliser(&self) -> Normaliser {
        let mut n = self.normaliser.clone();
        n.reset();
        n
    }

    /// Readings with the subject's offsets removed.
    fn skin<'r>(&self, readings: &'r [SensorReading]) -> std::borrow::Cow<'r, [SensorReading]> {
        if self.offsets.is_empty() {
            return readings.into();
        }
        let s = self.rig.len();
        readings.iter().enumerate().map(|(i, r)| self.offsets[i % s].remove(r)).collect::<Vec<_>>().into()
    }

    /// The N learned gradient steps of Eq. 5 on one frame, in place.
    fn refine(&self, frame: &Normalised, params: &mut [f32], scratch: &mut Scratch) {
        if self.net.step.is_some() {
            for _ in 0..self.config.sizes.iterations {
                self.lgd_step(frame, params, scratch);
            }
        }
    }

    /// One learned gradient step (Eq. 5), `Omega + alpha N(x, Omega, dL_r/dOmega)`,
    /// in place; nothing for architectures without LGD.
    pub fn lgd_step(&self, frame: &Normalised, params: &mut [f32], scratch: &mut Scratch) {
        let Some(step) = &self.net.step else { return };
        let (n, pl, d) = (params.len(), self.layout.pose_len(), frame.x.len());
        let mut input = vec![0.0f32; d + 2 * n];
        input[..d].copy_from_slice(&frame.x);
        input[d..d + n].copy_from_slice(params);
        self.gradient().evaluate(params, &frame.measured, &frame.mask, scratch, &mut input[d + n..]);
        let (mut dp, mut ds) = (vec![0.0f32; pl], vec![0.0f32; n - pl]);
        step.pose.forward(&input, &mut dp);
        step.shape.forward(&input, &mut ds);
        let alpha = self.config.sizes.alpha;
        for (p, delta) in params.iter_mut().zip(dp.iter().chain(&ds)) {
            *p += alpha * delta;
        }
    }

    /// The world pose of a frame's final Omega: root orientation and translation
    /// taken back out of the normalised frame.
    fn world_pose(&self, frame: &Normalised, params: &[f32], scratch: &mut Scratch) -> Pose {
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
    /// architectures this equals streaming the frames one by one.
    pub fn estimate(&self, readings: &[SensorReading], mask: &[bool]) -> Result<Vec<Pose>, ModelError> {
        let (frames, params) = self.estimate_params(readings, mask)?;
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
        let readings = &self.skin(readings);
        let mut norm = self.normaliser();
        let normalised: Vec<Normalised> =
            (0..frames).map(|f| norm.push(&readings[f * s..(f + 1) * s], &mask[f * s..(f + 1) * s])).collect();
        let features = self.hidden(&normalised);
        let n = self.layout.len();
        let params = (0..frames)
            .into_par_iter()
            .map_init(Scratch::default, |scratch, f| {
                let frame = &normalised[f];
                let mut params = vec![0.0f32; n];
                match &features {
                    Some((h, w)) => frame_head(&self.net.init, &h[f * w..(f + 1) * w], &mut params),
                    None => frame_head(&self.net.init, &frame.x, &mut params),
                }
                self.refine(frame, &mut params, scratch);
                params
            })
            .collect();
        let params = match (&self.net.gate, &features) {
            (Some(_), Some((h, w))) => self.gated(&normalised, h, *w, params),
            _ => params,
        };
        Ok((normalised, params))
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
        Ok(Stream { est: self, norm: self.normaliser(), lstm, scratch: Scratch::default(), gate: None })
    }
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
        let frame = self.norm.push(&est.skin(readings), mask);
        let mut params = vec![0.0f32; est.layout.len()];
        let hidden = match (&est.net.init, &mut self.lstm) {
            (Initialiser::Rnn { rnn, .. }, Some(state)) => {
                let h = rnn.step(state, &frame.x).to_vec();
                frame_head(&est.net.init, &h, &mut params);
                h
            }
            (init, _) => {
                frame_head(init, &frame.x, &mut params);
                Vec::new()
            }
        };
        est.refine(&frame, &mut params, &mut self.scratch);
        if let Some(gate) = &est.net.gate {
            gate.apply(&hidden, &frame.rotation, &mut self.gate, &mut params);
        }
        Ok(est.world_pose(&frame, &params, &mut self.scratch))
    }

    /// Starts over (a new recording).
    pub fn reset(&mut self) {
        self.norm.reset();
        self.gate = None;
        if let (Initialiser::Rnn { rnn, .. }, Some(s)) = (&self.est.net.init, &mut self.lstm) {
            *s = rnn.zero_state();
        }
    }
}
