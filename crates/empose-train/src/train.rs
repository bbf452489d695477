//! The training loop: synthetic batches, the LGD unrolled over N steps with the
//! gradient input from the analytic body code, the authors' loss over all N+1
//! estimates, Adam, validation with the pure-Rust estimator, checkpoints written
//! atomically and a CSV log. `--resume` continues bit-identically: batches are a
//! function of (seed, step) and the optimiser state is in the checkpoint.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::Serialize;
use tch::nn::VarStore;
use tch::{Device, Kind, Tensor};

use empose_body::{BodyModel, Vec3};
use empose_eval::{JointSets, ScoredSequence};
use empose_model::gradient::{joint_loss, joint_positions, Scratch};
use empose_model::{config::FORMAT, Estimator, ModelConfig, Normaliser, ParamLayout};

use crate::adam::Adam;
use crate::nets::{l1, Network};
use crate::options::TrainOptions;
use empose_motion::split::Split;
use empose_synth::{prepare, Augment, Clips, Prepared, Sensors, Sequence, Synthesis, Wearer};

/// Losses of one step (means over the N+1 estimates).
#[derive(Debug, Clone, Copy, Default)]
pub struct StepLosses {
    /// Total weighted loss.
    pub total: f64,
    /// Pose L1 (rad).
    pub pose: f64,
    /// Shape L1.
    pub shape: f64,
    /// Mean joint error (m).
    pub joint_m: f64,
    /// L_r per frame.
    pub r: f64,
}

/// Validation metrics from the pure-Rust estimator: the paper protocol, or every
/// frame when no validation frame has every sensor present.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Validation {
    /// MPJPE, mm.
    pub mpjpe_mm: f64,
    /// PA-MPJPE, mm.
    pub pa_mpjpe_mm: f64,
    /// MPJAE, degrees.
    pub mpjae_deg: f64,
}

/// Where training time went, in seconds summed over steps (`empose bench train`).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct StepProfile {
    /// Steps measured.
    pub steps: usize,
    /// Drawing and synthesising the batch (body, sensors, EM simulation).
    pub synthesis_s: f64,
    /// tch forward passes: the initial estimate, the N LGD updates, the gate, the losses.
    pub forward_s: f64,
    /// The Rust analytic terms: the L_r gradient (LGD input) and the fk, r and
    /// acceleration loss gradients.
    pub analytic_s: f64,
    /// tch backward pass.
    pub backward_s: f64,
    /// Adam update.
    pub optimiser_s: f64,
}

impl StepProfile {
    /// Adds another profile's steps and times to this one.
    pub fn add(&mut self, other: &StepProfile) {
        self.steps += other.steps;
        self.synthesis_s += other.synthesis_s;
        self.forward_s += other.forward_s;
        self.analytic_s += other.analytic_s;
        self.backward_s += other.backward_s;
        self.optimiser_s += other.optimiser_s;
    }
}

/// The plain-Rust half of a run (data, sensors, body math), shared by threads.
pub struct Data {
    /// Options.
    pub options: TrainOptions,
    /// Body model.
    pub model: BodyModel,
    /// The sidecar the checkpoint will carry.
    pub config: ModelConfig,
    sensors: Sensors,
    layout: ParamLayout,
    normaliser: Normaliser,
    synthesis: Synthesis,
    train: Clips,
    /// The training clips mirrored left/right (empty unless `augment.mirror`).
    mirrored: Vec<empose_motion::MotionClip>,
    /// The joints that `augment.arm_swap` takes from another window (empty unless it is on).
    arms: Vec<usize>,
    /// (clip, first frame) of every window start, for uniform sampling.
    starts: Vec<WindowStart>,
    /// Cumulative sampling weight over `starts` (each start weighs its clip's weight).
    cumulative: Vec<f64>,
    validation: Vec<Sequence>,
}

/// A training run in progress.
pub struct Trainer {
    /// Data, sensors and body math.
    pub data: Data,
    vs: VarStore,
    net: Network,
    adam: Adam,
    /// Steps done.
    pub step: usize,
    /// Time per phase since the trainer was made.
    pub profile: StepProfile,
    /// Synthesise the next step's batch on a thread of its own while tch runs
    /// this one (the batches are the same either way).
    prefetch: bool,
    /// The next step's batch, when it was synthesised ahead.
    ahead: Option<(usize, Vec<Prepared>)>,
    /// The one thread that synthesises ahead, so that it never takes the
    /// analytic terms' threads.
    ahead_pool: Option<rayon::ThreadPool>,
    /// Where tch's networks, moments and steps run (the Rust half is on the CPU).
    device: Device,
}

/// libtorch's generator is global: held from seeding to the last draw a run
/// needs to be reproducible (a trainer's initial weights, a whole VAE training).
pub(crate) static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn mix(seed: u64, step: u64, k: u64) -> u64 {
    // SplitMix64 of the triple: independent streams per (seed, step, window).
    let mut z = seed ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The checkpoint sidecar of a run: the options' network, sensors and
/// normalisation on `model`, anchored at the back sensor.
fn checkpoint_config(options: &TrainOptions, model: &BodyModel, layout: &ParamLayout) -> Result<ModelConfig> {
    let anchor = empose_synth::subsets::ANCHOR.to_string();
    if !options.sensors.contains(&anchor) {
        bail!("the sensors must include '{anchor}', the anchor of the normalisation");
    }
    Ok(ModelConfig {
        format: FORMAT,
        arch: options.arch,
        sizes: options.sizes,
        sensors: options.sensors.clone(),
        anchor,
        body_model: model.id.clone(),
        joints: layout.joints.iter().map(|&j| model.joint_names[j].clone()).collect(),
        shape_dims: layout.shape_dims,
        reference: options.reference,
        inputs: options.inputs,
        fps: Synthesis::default().fps,
        offsets: options.offset_model,
        inference_iterations: None,
        complete_iterations: None,
        refit: None,
        training: serde_json::to_value(options)?,
    })
}

/// A training window's first frame: (clip, frame).
type WindowStart = (u32, u32);

/// Every window start (clip, frame) of the training clips and the cumulative
/// sampling weight up to each (the clip's weight per window). A window holds
/// no frame the clips leave out (outside the anatomical limits).
fn window_starts(train: &Clips, window: usize) -> Result<(Vec<WindowStart>, Vec<f64>)> {
    let (mut starts, mut cumulative, mut total) = (Vec::new(), Vec::new(), 0.0);
    for (c, clip) in train.clips.iter().enumerate() {
        let w = train.weights.get(c).copied().unwrap_or(1.0);
        let left_out = train.left_out.get(c).map_or(&[][..], |r| r.as_slice());
        let holds_left_out = |f: usize| left_out.iter().any(|&[a, b]| a < f + window && f < b);
        for f in (0..clip.frames().saturating_sub(window - 1)).filter(|&f| !holds_left_out(f)) {
            starts.push((c as u32, f as u32));
            total += w;
            cumulative.push(total);
        }
    }
    if starts.is_empty() {
        bail!("no training clip has {window} frames in a row inside the anatomical limits");
    }
    Ok((starts, cumulative))
}

/// How the windows are drawn among the datasets (by weight), as the log says
/// it: ", drawn 89.2% bandai-namco, 10.8% cmu-iclone"; empty for clips of no manifest.
fn dataset_shares(train: &Clips, starts: &[WindowStart]) -> String {
    let mut by: std::collections::BTreeMap<&str, f64> = Default::default();
    for &(c, _) in starts {
        let c = c as usize;
        let name = train.datasets.get(c).map_or("", String::as_str);
        *by.entry(name).or_default() += train.weights.get(c).copied().unwrap_or(1.0);
    }
    let total: f64 = by.values().sum();
    if by.contains_key("") || total <= 0.0 {
        return String::new();
    }
    let shares: Vec<String> = by.iter().map(|(d, w)| format!("{:.1}% {d}", 100.0 * w / total)).collect();
    format!(", drawn {}", shares.join(", "))
}

/// Moves the named joints of the training clips into the body model's
/// anatomical limits where training would leave frames out.
fn clamp_into_limits(train: &mut Clips, model: &BodyModel, joints: &[String]) -> Result<(usize, usize)> {
    let target = empose_synth::target_skeleton(model);
    let limits = built_in_limits(model, &target, "joints can be clamped into limits")?;
    let index = joints
        .iter()
        .map(|n| {
            let j = target.index(n).with_context(|| format!("clamped joint '{n}' is not in {:?}", target.names))?;
            if !limits.is_limited(j) {
                bail!("clamped joint '{n}' has no anatomical limits");
            }
            Ok(j)
        })
        .collect::<Result<Vec<_>>>()?;
    train.clamp_into_limits(&limits, &target.names, &index)
}

/// The joints the pose augmentation turns, where it is on.
fn turnable(
    options: &TrainOptions,
    model: &BodyModel,
    sensors: &Sensors,
) -> Result<Option<std::sync::Arc<empose_synth::bends::Turnable>>> {
    if options.augment.pose <= 0.0 {
        return Ok(None);
    }
    let target = empose_synth::target_skeleton(model);
    let limits = built_in_limits(model, &target, "the pose augmentation turns joints within their limits")?;
    Ok(Some(std::sync::Arc::new(empose_synth::bends::Turnable::new(model, &sensors.rig, limits))))
}

/// The body model's built-in anatomical limits on its skeleton `target`; without
/// them, an error saying that `what` needs them.
fn built_in_limits(
    model: &BodyModel,
    target: &empose_motion::TargetSkeleton,
    what: &str,
) -> Result<empose_motion::JointLimits> {
    match empose_motion::JointLimits::built_in(&model.id, target)? {
        Some(limits) => Ok(limits),
        None => bail!("{what} only on a model with built-in limits (assets/limits), not on '{}'", model.id),
    }
}

/// Fixed validation sequences: up to 10 s of each clip, one seeded subject each.
fn validation_sequences(
    plain: &Synthesis,
    model: &BodyModel,
    sensors: &Sensors,
    clips: &Clips,
) -> Result<Vec<Sequence>> {
    clips
        .clips
        .par_iter()
        .enumerate()
        .map(|(i, clip)| {
            let frames = clip.frames().min(600);
            plain.sequence(model, sensors, clip, 0.0, frames, 1_000_003 + i as u64)
        })
        .collect()
}

impl Trainer {
    /// A fresh run (weights from `options.seed`) on the clips of `data`.
    pub fn new(options: TrainOptions, data: &Path, model: BodyModel) -> Result<Self> {
        let mut train = Clips::load_by(data, Split::Train, None, &options.datasets, options.quarantine)?;
        if !options.clamp_joints.is_empty() {
            let (changed, freed) = clamp_into_limits(&mut train, &model, &options.clamp_joints)?;
            eprintln!(
                "{changed} training frames had {} moved into their limits; {freed} frames are no longer left out",
                options.clamp_joints.join(", ")
            );
        }
        let validation_clips =
            Clips::load(data, Split::Validation, Some(options.validation_clips), &options.datasets).ok();
        Self::with_clips(options, train, validation_clips, model)
    }

    /// A fresh run on given clips.
    pub fn with_clips(
        options: TrainOptions,
        train: Clips,
        validation: Option<Clips>,
        model: BodyModel,
    ) -> Result<Self> {
        if options.window < 2 || options.batch == 0 {
            bail!("the window needs 2+ frames and the batch 1+ windows");
        }
        let layout = ParamLayout::articulated(&model);
        let config = checkpoint_config(&options, &model, &layout)?;
        let sensors = Sensors::new(&model, &options.sensors)?;
        let normaliser = Normaliser::for_rig(
            &model,
            &sensors.rig,
            config.anchor_index(),
            options.reference,
            options.inputs,
            config.fps,
        );
        let synthesis = Synthesis {
            wearer: match (options.offsets, options.subjects.is_empty()) {
                (false, _) => Wearer::Skin,
                (true, true) => Wearer::Random,
                (true, false) => Wearer::OneOf(options.subjects.clone()),
            },
            em: options.em.then(empose_em::EmConfig::default),
            shape_sigma: options.shape_sigma,
            augment: options.augment,
            offset_model: options.offset_model,
            turnable: turnable(&options, &model, &sensors)?,
            ..Synthesis::default()
        };
        // Validation measures the plain synthesis, whatever the training draws.
        let plain = Synthesis { augment: Augment::default(), shape_sigma: 1.0, ..synthesis.clone() };
        let mirrored =
            if options.augment.mirror { train.clips.par_iter().map(|c| c.mirrored()).collect() } else { Vec::new() };
        let arms = if options.augment.arm_swap > 0.0 { empose_synth::arm_joints(&model)? } else { Vec::new() };
        // libtorch's generator is global: hold a lock from seeding to the last
        // initial draw, so trainers made on other threads cannot interleave draws.
        let (vs, net) = {
            let _guard = INIT.lock().unwrap_or_else(|e| e.into_inner());
            tch::manual_seed(options.seed as i64);
            let vs = VarStore::new(Device::Cpu);
            let net = Network::new(&vs.root(), &config);
            (vs, net)
        };
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let adam = Adam::new(named, options.lr);
        let (starts, cumulative) = window_starts(&train, options.window)?;
        eprintln!(
            "{} training windows of {} frames, weighted {:.0}{}",
            starts.len(),
            options.window,
            cumulative.last().copied().unwrap_or(0.0),
            dataset_shares(&train, &starts)
        );
        let validation =
            validation.map(|v| validation_sequences(&plain, &model, &sensors, &v)).transpose()?.unwrap_or_default();
        let data = Data {
            options,
            model,
            config,
            sensors,
            layout,
            normaliser,
            synthesis,
            train,
            mirrored,
            arms,
            starts,
            cumulative,
            validation,
        };
        let ahead_pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .map_err(|e| eprintln!("warning: no thread to synthesise batches ahead ({e}); they are made in turn"))
            .ok();
        Ok(Self {
            data,
            vs,
            net,
            adam,
            step: 0,
            profile: StepProfile::default(),
            prefetch: true,
            ahead: None,
            ahead_pool,
            device: Device::Cpu,
        })
    }

    /// Trainable parameters.
    pub fn parameter_count(&self) -> i64 {
        self.adam.params.iter().map(|(_, p, _, _)| p.numel() as i64).sum()
    }

    /// Whether the next step's batch is synthesised while tch runs this one
    /// (on by default; the batches, and so the run, are the same either way).
    pub fn set_prefetch(&mut self, on: bool) {
        self.prefetch = on;
        if !on {
            self.ahead = None;
        }
    }

    /// Moves the networks and the optimiser's moments to `device` (`--device`);
    /// the batches and the analytic terms stay on the CPU. Weights start on the
    /// CPU, so a run begins from the same weights on every device.
    pub fn set_device(&mut self, device: Device) -> Result<()> {
        crate::device::ensure_available(device)?;
        self.vs.set_device(device);
        for (_, _, m, v) in &mut self.adam.params {
            m.set_data(&m.to_device(device));
            v.set_data(&v.to_device(device));
        }
        self.device = device;
        Ok(())
    }

    /// One optimiser step on the batch of the current step.
    pub fn train_step(&mut self) -> StepLosses {
        let start = Instant::now();
        let batch = match self.ahead.take() {
            Some((step, batch)) if step == self.step => batch,
            _ => self.data.batch(self.step),
        };
        let far = self.data.far_off_starts(self.step);
        self.profile.synthesis_s += start.elapsed().as_secs_f64();
        let next = self.step + 1;
        let (data, net, adam, profile, device) =
            (&self.data, &self.net, &mut self.adam, &mut self.profile, self.device);
        let mut learn = |batch: &[Prepared]| Self::learn(data, net, adam, profile, device, batch, far.as_deref());
        let losses = match (&self.ahead_pool, self.prefetch) {
            (Some(pool), true) => std::thread::scope(|scope| {
                let ahead = scope.spawn(move || pool.install(|| data.batch(next)));
                let losses = learn(&batch);
                // A panic while synthesising ahead is the step's own: raise it here.
                let batch = ahead.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic));
                self.ahead = Some((next, batch));
                losses
            }),
            _ => learn(&batch),
        };
        self.profile.steps += 1;
        self.step += 1;
        losses
    }

    /// Forward, backward and one Adam update on a batch; `far`: offsets added to
    /// Omega^(0) where the learned steps set out (`Data::far_off_starts`).
    fn learn(
        data: &Data,
        net: &Network,
        adam: &mut Adam,
        profile: &mut StepProfile,
        device: Device,
        batch: &[Prepared],
        far: Option<&[f32]>,
    ) -> StepLosses {
        let forward_start = Instant::now();
        let mut analytic_s = 0.0;
        let (b, t) = (batch.len() as i64, data.options.window as i64);
        let (d, n) = (data.config.input_len() as i64, data.layout.len() as i64);
        let pl = data.layout.pose_len() as i64;
        let x = inputs(batch, [b, t, d], device);
        let target = Tensor::from_slice(&batch.iter().flat_map(|p| p.targets.iter().copied()).collect::<Vec<_>>())
            .reshape([b, t, n])
            .to_device(device);
        let (tp, ts) = (target.narrow(2, 0, pl), target.narrow(2, pl, n - pl));
        let w = data.options.weights;
        let (mut omega, hidden) = net.initial(&x, true);
        let refined = if data.config.arch.uses_lgd() { data.config.sizes.iterations + 1 } else { 1 };
        // The gated output is one more estimate, with the same loss terms.
        let estimates = refined + usize::from(net.has_gate());
        let mut total = Tensor::zeros([], (Kind::Float, device));
        let mut out = StepLosses::default();
        for k in 0..estimates {
            let values = host_values(&omega);
            // With the gate, smoothness is the gate's job: the acceleration term
            // applies to the gated output only, and the refinement stays per frame.
            let smooth = !net.has_gate() || k + 1 == estimates;
            let analytic_start = Instant::now();
            let (g_r, g_loss, (fk, r, acc)) = data.analytic_terms(batch, &values, smooth);
            analytic_s += analytic_start.elapsed().as_secs_f64();
            let (op, os) = (omega.narrow(2, 0, pl), omega.narrow(2, pl, n - pl));
            let (lp, ls) = (l1(&op, &tp), l1(&os, &ts));
            let g_loss = Tensor::from_slice(&g_loss).reshape([b, t, n]).to_device(device);
            // Surrogate whose gradient is the analytic one: d/dθ sum(omega * g) = g dω/dθ.
            let analytic = (&omega * &g_loss).sum(Kind::Float);
            total = total + &lp * w.pose + &ls * w.shape + analytic;
            let (lpv, lsv) = (lp.double_value(&[]), ls.double_value(&[]));
            out.pose += lpv;
            out.shape += lsv;
            out.joint_m += fk / data.layout.joints.len() as f64;
            out.r += r;
            out.total += w.pose * lpv + w.shape * lsv + w.fk * fk + w.r * r + acc;
            if k + 1 < refined {
                // Omega^(0) is scored where the network put it; a far-off start
                // moves only where the first step sets out, with its gradient input.
                // Those windows train the steps alone: were the RNN trained through
                // them, it would learn to place Omega^(0) for the turn it is given.
                let (from, g_r) = match (k, far) {
                    (0, Some(offsets)) => {
                        let far_windows: Vec<f32> = offsets
                            .chunks(data.options.window * data.layout.len())
                            .map(|w| f32::from(w.iter().any(|&v| v != 0.0)))
                            .collect();
                        let m = Tensor::from_slice(&far_windows).reshape([b, 1, 1]).to_device(device);
                        let from = &omega - (&omega - omega.detach()) * m
                            + Tensor::from_slice(offsets).reshape([b, t, n]).to_device(device);
                        // The other windows start where Omega^(0) is: their gradient input is g_r's.
                        let analytic_start = Instant::now();
                        let mut g_from = g_r;
                        data.gradient_inputs_of_windows(batch, &host_values(&from), &mut g_from, |w| {
                            far_windows[w] != 0.0
                        });
                        analytic_s += analytic_start.elapsed().as_secs_f64();
                        (from, g_from)
                    }
                    _ => (omega.shallow_clone(), g_r),
                };
                let g = Tensor::from_slice(&g_r).reshape([b, t, n]).to_device(device);
                omega = net.update(&x, &from, &g, data.config.sizes.alpha as f64, true);
            } else if k + 1 < estimates {
                let h = hidden.as_ref().expect("the gate follows an RNN");
                omega = net.gate(&omega, h, &turns(batch).to_device(device));
            }
        }
        let e = estimates as f64;
        let loss = total / e;
        adam.zero_grad();
        let backward_start = Instant::now();
        profile.forward_s += (backward_start - forward_start).as_secs_f64() - analytic_s;
        profile.analytic_s += analytic_s;
        loss.backward();
        let optimiser_start = Instant::now();
        profile.backward_s += (optimiser_start - backward_start).as_secs_f64();
        adam.step();
        profile.optimiser_s += optimiser_start.elapsed().as_secs_f64();
        StepLosses {
            total: out.total / e,
            pose: out.pose / e,
            shape: out.shape / e,
            joint_m: out.joint_m / e,
            r: out.r / e,
        }
    }

    /// Writes the inference checkpoint (`config.json`, `weights.safetensors`) to `dir`.
    pub fn export(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut vars: Vec<(String, Tensor)> = self.vs.variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let kind = if self.data.options.f16 { Kind::Half } else { Kind::Float };
        let vars: Vec<(String, Tensor)> =
            vars.into_iter().map(|(k, t)| (k, t.detach().to_device(Device::Cpu).to_kind(kind))).collect();
        empose_io::write_atomic_path(&dir.join("weights.safetensors"), |tmp| {
            Tensor::write_safetensors(&vars, tmp).map_err(std::io::Error::other)
        })?;
        let mut config = self.data.config.clone();
        config.training["steps_done"] = self.step.into();
        config.write(&dir.join("config.json"))?;
        Ok(())
    }

    /// Writes the resumable state (weights, running stats, Adam moments, step).
    pub fn save_state(&self, dir: &Path) -> Result<()> {
        let host = |t: &Tensor| t.detach().to_device(Device::Cpu);
        let mut tensors: Vec<(String, Tensor)> =
            self.vs.variables().iter().map(|(k, t)| (k.clone(), host(t))).collect();
        for (name, _, m, v) in &self.adam.params {
            tensors.push((format!("adam.m.{name}"), host(m)));
            tensors.push((format!("adam.v.{name}"), host(v)));
        }
        tensors.sort_by(|a, b| a.0.cmp(&b.0));
        empose_io::write_atomic_path(&dir.join("state.safetensors"), |tmp| {
            Tensor::write_safetensors(&tensors, tmp).map_err(std::io::Error::other)
        })?;
        let meta = serde_json::json!({"step": self.step, "adam_t": self.adam.t, "options": self.data.options});
        empose_io::write_bytes(&dir.join("state.json"), serde_json::to_string_pretty(&meta)?.as_bytes())?;
        Ok(())
    }

    /// Starts from the weights of the inference checkpoint in `dir` (a fine-tune;
    /// the optimiser's moments start at zero). Its network must be this run's:
    /// every variable present with the same shape, none extra.
    pub fn init_from(&mut self, dir: &Path) -> Result<()> {
        let path = dir.join("weights.safetensors");
        let stored: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&path)
            .with_context(|| format!("reading {}", path.display()))?
            .into_iter()
            .collect();
        let vars = self.vs.variables();
        if let Some(extra) = stored.keys().find(|k| !vars.contains_key(*k)) {
            bail!("{}: '{extra}' is not a weight of this run's network (other architecture or sizes?)", path.display());
        }
        tch::no_grad(|| -> Result<()> {
            for (name, mut var) in vars {
                let w = stored.get(&name).with_context(|| {
                    format!(
                        "{}: no '{name}', a weight of this run's network (other architecture or sizes?)",
                        path.display()
                    )
                })?;
                if w.size() != var.size() {
                    bail!("{}: '{name}' is {:?}, this run's network has {:?}", path.display(), w.size(), var.size());
                }
                var.copy_(&w.to_kind(Kind::Float));
            }
            Ok(())
        })
    }

    /// Restores the state written by [`Self::save_state`]; the options must match.
    pub fn load_state(&mut self, dir: &Path) -> Result<()> {
        let meta_path = dir.join("state.json");
        let meta: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(&meta_path).with_context(|| format!("reading {}", meta_path.display()))?,
        )?;
        let saved: TrainOptions = serde_json::from_value(meta["options"].clone())
            .with_context(|| format!("{}: no training options", meta_path.display()))?;
        let adds_gate = self
            .data
            .options
            .resumes(&saved)
            .map_err(|e| anyhow::anyhow!("{}: the checkpoint was made with other options: {e}", meta_path.display()))?
            .adds_gate;
        let path = dir.join("state.safetensors");
        let stored: std::collections::HashMap<String, Tensor> = Tensor::read_safetensors(&path)?.into_iter().collect();
        let get = |name: &str| stored.get(name).with_context(|| format!("{}: missing '{name}'", path.display()));
        let fresh = |name: &str| adds_gate && name.starts_with("gate.");
        tch::no_grad(|| -> Result<()> {
            for (name, mut var) in self.vs.variables() {
                if !fresh(&name) {
                    var.copy_(get(&name)?);
                }
            }
            for (name, _, m, v) in &mut self.adam.params {
                if !fresh(name) {
                    m.copy_(get(&format!("adam.m.{name}"))?);
                    v.copy_(get(&format!("adam.v.{name}"))?);
                }
            }
            Ok(())
        })?;
        self.step = meta["step"].as_u64().unwrap_or(0) as usize;
        self.adam.t = meta["adam_t"].as_i64().unwrap_or(0);
        Ok(())
    }

    /// Metrics of the current weights on the validation sequences, through the
    /// exported checkpoint and the pure-Rust estimator (what users will run).
    pub fn validate(&self, scratch_dir: &Path) -> Result<Option<Validation>> {
        if self.data.validation.is_empty() {
            return Ok(None);
        }
        self.export(scratch_dir)?;
        let est = Estimator::load(scratch_dir, self.data.model.clone())?;
        let sets = JointSets::for_model(&self.data.model)?;
        let s = self.data.sensors.rig.len();
        let pred = self
            .data
            .validation
            .iter()
            .map(|seq| est.estimate(&seq.readings, &seq.mask))
            .collect::<Result<Vec<_>, _>>()?;
        let seqs: Vec<ScoredSequence> = self
            .data
            .validation
            .iter()
            .zip(&pred)
            .map(|(seq, p)| ScoredSequence::new(p, &seq.truth, &seq.mask, s, self.data.synthesis.fps))
            .collect();
        let scores = empose_eval::score(&self.data.model, &sets, &seqs)?;
        // Validation windows drop sensors at random: pool every frame when none has them all.
        let e = scores.paper.unwrap_or(scores.all);
        Ok(Some(Validation { mpjpe_mm: e.mpjpe_mm, pa_mpjpe_mm: e.pa_mpjpe_mm, mpjae_deg: e.mpjae_deg }))
    }

    /// Trains up to `options.steps`, checkpointing into `out` every `every` steps,
    /// with a progress bar and `out/log.csv`.
    pub fn run(&mut self, out: &Path, every: usize) -> Result<()> {
        std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
        let log_path = out.join("log.csv");
        truncate_log(&log_path, self.step)?;
        let mut log = std::fs::OpenOptions::new().create(true).append(true).open(&log_path)?;
        if log.metadata()?.len() == 0 {
            writeln!(log, "step,loss,pose_l1,shape_l1,joint_m,l_r,val_mpjpe_mm,val_pa_mpjpe_mm,val_mpjae_deg,seconds")?;
        }
        let bar = indicatif::ProgressBar::new(self.data.options.steps as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {per_sec} {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        bar.set_position(self.step as u64);
        let started = std::time::Instant::now();
        let scratch: PathBuf = out.join("validation-export");
        let (mut acc, mut count) = (StepLosses::default(), 0usize);
        while self.step < self.data.options.steps {
            let l = self.train_step();
            acc.total += l.total;
            acc.pose += l.pose;
            acc.shape += l.shape;
            acc.joint_m += l.joint_m;
            acc.r += l.r;
            count += 1;
            bar.inc(1);
            bar.set_message(format!("loss {:.4} joints {:.1} mm", l.total, l.joint_m * 1e3));
            let done = self.step == self.data.options.steps;
            let validate_now = done
                || (self.data.options.validate_every > 0 && self.step.is_multiple_of(self.data.options.validate_every));
            if self.step.is_multiple_of(50) || validate_now {
                let val = if validate_now { self.validate(&scratch)? } else { None };
                let c = count.max(1) as f64;
                let v = |f: fn(&Validation) -> f64| val.as_ref().map(|x| format!("{:.2}", f(x))).unwrap_or_default();
                writeln!(
                    log,
                    "{},{:.6},{:.6},{:.6},{:.6},{:.6},{},{},{},{:.1}",
                    self.step,
                    acc.total / c,
                    acc.pose / c,
                    acc.shape / c,
                    acc.joint_m / c,
                    acc.r / c,
                    v(|x| x.mpjpe_mm),
                    v(|x| x.pa_mpjpe_mm),
                    v(|x| x.mpjae_deg),
                    started.elapsed().as_secs_f64()
                )?;
                log.flush()?;
                if let Some(v) = val {
                    bar.println(format!(
                        "step {}: validation MPJPE {:.1} mm, PA-MPJPE {:.1} mm, MPJAE {:.1} deg",
                        self.step, v.mpjpe_mm, v.pa_mpjpe_mm, v.mpjae_deg
                    ));
                    // Keep the checkpoint that validates best so far in best/.
                    if best_mpjpe(out).is_none_or(|b| v.mpjpe_mm < b) {
                        self.export(&out.join("best"))?;
                        let record = serde_json::json!({"step": self.step, "validation": v});
                        empose_io::write_bytes(
                            &out.join("best").join("validation.json"),
                            serde_json::to_string(&record)?.as_bytes(),
                        )?;
                    }
                }
                (acc, count) = (StepLosses::default(), 0);
            }
            if self.step.is_multiple_of(every.max(1)) || done {
                self.save_state(out)?;
                self.export(out)?;
            }
        }
        bar.finish();
        let _ = std::fs::remove_dir_all(&scratch);
        // Also when nothing was left to train: a resumed, finished run re-exports
        // (e.g. with other weight storage).
        self.save_state(out)?;
        self.export(out)
    }

    /// The tch network in eval mode on inputs (B, T, D): every estimate Omega^(0..=N)
    /// (B, T, |Omega|), with the gradient input computed as in training (for parity tests).
    pub fn forward_eval(&mut self, batch: &[Prepared]) -> Vec<Tensor> {
        let (b, t) = (batch.len() as i64, batch[0].frames.len() as i64);
        let (d, n) = (self.data.config.input_len() as i64, self.data.layout.len() as i64);
        let x = inputs(batch, [b, t, d], self.device);
        let (mut omega, hidden) = self.net.initial(&x, false);
        let mut all = vec![omega.shallow_clone()];
        if self.data.config.arch.uses_lgd() {
            for _ in 0..self.data.config.sizes.iterations {
                let g = self.data.gradient_inputs(batch, &host_values(&omega));
                let g = Tensor::from_slice(&g).reshape([b, t, n]).to_device(self.device);
                omega = self.net.update(&x, &omega, &g, self.data.config.sizes.alpha as f64, false);
                all.push(omega.shallow_clone());
            }
        }
        if let (true, Some(h)) = (self.net.has_gate(), &hidden) {
            all.push(self.net.gate(&omega, h, &turns(batch).to_device(self.device)));
        }
        all
    }

    /// Prepares sequences with this run's normalisation (for tests and tools).
    pub fn prepare(&self, seq: &Sequence) -> Prepared {
        prepare(&self.data.model, &self.data.layout, &self.data.normaliser, seq, self.data.sensors.rig.len())
    }

    /// A fresh synthetic sequence from a training clip (for tests and tools).
    pub fn synthesize(&self, clip: usize, frames: usize, seed: u64) -> Result<Sequence> {
        let clip = &self.data.train.clips[clip];
        self.data.synthesis.sequence(&self.data.model, &self.data.sensors, clip, 0.0, frames.min(clip.frames()), seed)
    }
}

impl Data {
    /// The LGD gradient input, as the estimator computes it (on skin-frame sensors).
    fn gradient_input(&self) -> empose_model::LgdGradient<'_> {
        empose_model::LgdGradient::new(
            &self.model,
            &self.sensors.rig,
            empose_model::loss_config(&self.config),
            &self.layout,
        )
    }

    /// dL_r/dOmega at `omega` (frames x |Omega|, frame-major over the batch's
    /// windows): the input of the learned steps.
    fn gradient_inputs(&self, batch: &[Prepared], omega: &[f32]) -> Vec<f32> {
        let mut g = vec![0.0f32; omega.len()];
        self.gradient_inputs_of_windows(batch, omega, &mut g, |_| true);
        g
    }

    /// [`Self::gradient_inputs`] into `g` for the windows `window` picks (by index
    /// in the batch), the others' rows left as they are.
    fn gradient_inputs_of_windows(
        &self,
        batch: &[Prepared],
        omega: &[f32],
        g: &mut [f32],
        window: impl Fn(usize) -> bool + Sync,
    ) {
        let (n, t) = (self.layout.len(), batch.first().map_or(0, |p| p.frames.len()));
        let grad_input = self.gradient_input();
        g.par_chunks_mut(n).enumerate().filter(|(i, _)| window(i / t)).for_each_init(
            Scratch::default,
            |scratch, (i, chunk)| {
                let frame = &batch[i / t].frames[i % t];
                grad_input.evaluate(&omega[i * n..(i + 1) * n], &frame.measured, &frame.mask, scratch, chunk);
            },
        );
    }

    /// The far-off starts of step `step` (`TrainOptions::init_noise`), a pure
    /// function of the seed and the step: batch x window x |Omega| offsets, zero
    /// on the shape and on the windows that start where the network put them.
    fn far_off_starts(&self, step: usize) -> Option<Vec<f32>> {
        let sigma = self.options.init_noise;
        if sigma <= 0.0 || !self.config.arch.uses_lgd() {
            return None;
        }
        let (t, n, pl) = (self.options.window, self.layout.len(), self.layout.pose_len());
        let mut offsets = vec![0.0f32; self.options.batch * t * n];
        for (k, window) in offsets.chunks_mut(t * n).enumerate() {
            let mut rng =
                rand::rngs::StdRng::seed_from_u64(mix(mix(self.options.seed, step as u64, k as u64), 0x4641_524F, 1));
            if rng.random::<bool>() {
                continue;
            }
            let scale = sigma * rng.random::<f64>();
            let turn: Vec<f32> = (0..pl)
                .map(|_| {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    (scale * z) as f32
                })
                .collect();
            for frame in window.chunks_mut(n) {
                frame[..pl].copy_from_slice(&turn);
            }
        }
        Some(offsets)
    }

    /// Frames of the training clips.
    pub fn train_frames(&self) -> usize {
        self.train.frames()
    }

    /// The training window a draw from `rng` picks by the sampling weights:
    /// its clip (mirrored when `flip` and mirroring is on) and start, seconds.
    fn window(&self, rng: &mut impl Rng, flip: bool) -> (&empose_motion::MotionClip, f64) {
        let u = rng.random_range(0.0..*self.cumulative.last().expect("starts"));
        let i = self.cumulative.partition_point(|&c| c <= u).min(self.starts.len() - 1);
        let (c, f) = self.starts[i];
        let clip =
            if flip && !self.mirrored.is_empty() { &self.mirrored[c as usize] } else { &self.train.clips[c as usize] };
        (clip, f as f64 / clip.fps)
    }

    /// The batch of step `step`: a pure function of the seed and the step.
    fn batch(&self, step: usize) -> Vec<Prepared> {
        let s = self.sensors.rig.len();
        (0..self.options.batch)
            .into_par_iter()
            .map(|k| {
                let seed = mix(self.options.seed, step as u64, k as u64);
                let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
                // Separate streams, so that runs without mirroring or arms from
                // another window keep their batches.
                let flip = mix(seed, 0x4D49_5252, 1) & 1 == 1;
                let (clip, start) = self.window(&mut rng, flip);
                let mut other = rand::rngs::StdRng::seed_from_u64(mix(seed, 0x4152_4D53, 1));
                let arms = (other.random::<f64>() < self.options.augment.arm_swap).then(|| {
                    let flip = other.random::<bool>();
                    let (clip, start) = self.window(&mut other, flip);
                    empose_synth::Arms { clip, start, joints: &self.arms }
                });
                // Training wears random subjects or none, whose draws cannot fail.
                let seq = self
                    .synthesis
                    .sequence_with_arms(&self.model, &self.sensors, clip, start, self.options.window, seed, arms)
                    .expect("a random or skin wearer covers every sensor");
                prepare(&self.model, &self.layout, &self.normaliser, &seq, s)
            })
            .collect()
    }

    /// The Rust side of one estimate: per frame, the L_r gradient (the LGD input)
    /// and the gradient of the fk, r and acceleration loss terms, plus their
    /// values (fk and r per frame, acceleration per frame of each window).
    fn analytic_terms(&self, batch: &[Prepared], omega: &[f32], smooth: bool) -> (Vec<f32>, Vec<f32>, (f64, f64, f64)) {
        let n = self.layout.len();
        let t = self.options.window;
        let frames = batch.len() * t;
        let grad_input = self.gradient_input();
        let w = self.options.weights;
        let uses_lgd = self.config.arch.uses_lgd();
        let (temporal, acc) =
            if w.acc > 0.0 && smooth { self.acceleration_forces(batch, omega) } else { (Vec::new(), 0.0) };
        let nj = self.layout.joints.len();
        let per_frame: Vec<(Vec<f32>, Vec<f32>, f64, f64)> = (0..frames)
            .into_par_iter()
            .map_init(Scratch::default, |scratch, i| {
                let (b, f) = (i / t, i % t);
                let params = &omega[i * n..(i + 1) * n];
                let frame = &batch[b].frames[f];
                // L_r (the LGD input, and a loss term) exists only for LGD architectures;
                // the baselines are supervised on pose, shape and joints alone.
                let mut g_r = vec![0.0f32; n];
                let lr = if uses_lgd {
                    grad_input.evaluate(params, &frame.measured, &frame.mask, scratch, &mut g_r).0
                } else {
                    0.0
                };
                let extra = temporal.get(i * nj..(i + 1) * nj).unwrap_or(&[]);
                let mut g_fk = vec![0.0f32; n];
                let target = &batch[b].joints[f];
                let lfk = joint_loss(&self.model, &self.layout, params, target, (w.fk, extra), scratch, &mut g_fk);
                let scale = 1.0 / frames as f32;
                let g_loss: Vec<f32> = g_fk.iter().zip(&g_r).map(|(a, r)| scale * (a + w.r as f32 * r)).collect();
                (g_r, g_loss, lfk, lr)
            })
            .collect();
        let mut g_r = Vec::with_capacity(frames * n);
        let mut g_loss = Vec::with_capacity(frames * n);
        let (mut fk, mut r) = (0.0, 0.0);
        for (a, b, lf, lr) in per_frame {
            g_r.extend(a);
            g_loss.extend(b);
            fk += lf;
            r += lr;
        }
        (g_r, g_loss, (fk / frames as f64, r / frames as f64, acc / frames as f64))
    }

    /// dL_acc/dJ (weighted) for every frame and layout joint, frame-major, and the
    /// weighted L_acc summed over the batch.
    fn acceleration_forces(&self, batch: &[Prepared], omega: &[f32]) -> (Vec<Vec3>, f64) {
        let (n, t, nj) = (self.layout.len(), self.options.window, self.layout.joints.len());
        let joints: Vec<Vec<Vec3>> = (0..batch.len() * t)
            .into_par_iter()
            .map_init(Scratch::default, |scratch, i| {
                joint_positions(&self.model, &self.layout, &omega[i * n..(i + 1) * n], scratch)
            })
            .collect();
        let w = self.options.weights.acc;
        let mut force = Vec::with_capacity(batch.len() * t * nj);
        let mut loss = 0.0;
        for (b, p) in batch.iter().enumerate() {
            let (f, l) = acceleration_loss(&joints[b * t..(b + 1) * t], &p.joints, w);
            force.extend(f.into_iter().flatten());
            loss += l;
        }
        (force, loss)
    }
}

/// The acceleration term over one window: `w sum_t sum_j ||A_tj - A*_tj||` for
/// estimated joints `est[t][j]` and true ones `truth[t][j]`, with `A_t = J_{t+1} -
/// 2 J_t + J_{t-1}`, and its gradient w.r.t. every estimated joint.
fn acceleration_loss(est: &[Vec<Vec3>], truth: &[Vec<Vec3>], w: f64) -> (Vec<Vec<Vec3>>, f64) {
    let t = est.len();
    let mut force: Vec<Vec<Vec3>> = est.iter().map(|f| vec![Vec3::zeros(); f.len()]).collect();
    let mut loss = 0.0;
    for c in 1..t.saturating_sub(1) {
        for k in 0..est[c].len() {
            let a = est[c + 1][k] - 2.0 * est[c][k] + est[c - 1][k];
            let a_true = truth[c + 1][k] - 2.0 * truth[c][k] + truth[c - 1][k];
            let d = a - a_true;
            let len = d.norm();
            loss += w * len;
            if len > 0.0 {
                let u = d * (w / len);
                force[c + 1][k] += u;
                force[c][k] -= 2.0 * u;
                force[c - 1][k] += u;
            }
        }
    }
    (force, loss)
}

/// Per window and frame, the quaternion (w, x, y, z) of `R_t^T R_(t-1)` between
/// consecutive normalised frames (identity at frame 0): (B, T, 4).
fn turns(batch: &[Prepared]) -> Tensor {
    let mut q = Vec::with_capacity(batch.len() * batch[0].frames.len() * 4);
    for p in batch {
        for (f, frame) in p.frames.iter().enumerate() {
            let prev = if f == 0 { &frame.rotation } else { &p.frames[f - 1].rotation };
            let turn = nalgebra::UnitQuaternion::from_scaled_axis(empose_body::rotation::log(
                &(frame.rotation.transpose() * prev),
            ));
            q.extend([turn.w, turn.i, turn.j, turn.k].map(|c| c as f32));
        }
    }
    Tensor::from_slice(&q).reshape([batch.len() as i64, batch[0].frames.len() as i64, 4])
}

/// The network inputs of a batch, (B, T, D), on `device`.
fn inputs(batch: &[Prepared], shape: [i64; 3], device: Device) -> Tensor {
    Tensor::from_slice(&batch.iter().flat_map(|p| p.x.iter().copied()).collect::<Vec<_>>())
        .reshape(shape)
        .to_device(device)
}

/// An estimate's values on the host, flattened, for the Rust analytic terms.
fn host_values(omega: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(omega.detach().to_device(Device::Cpu).reshape([-1])).expect("f32 omega")
}

/// Validation MPJPE of the checkpoint in `out/best`, if any.
fn best_mpjpe(out: &Path) -> Option<f64> {
    let text = std::fs::read_to_string(out.join("best").join("validation.json")).ok()?;
    serde_json::from_str::<serde_json::Value>(&text).ok()?["validation"]["mpjpe_mm"].as_f64()
}

/// Drops log rows after `step` (a resumed run rewrites them identically).
fn truncate_log(path: &Path, step: usize) -> Result<()> {
    let Ok(text) = std::fs::read_to_string(path) else { return Ok(()) };
    let kept: Vec<&str> = text
        .lines()
        .filter(|l| l.split(',').next().and_then(|s| s.parse::<usize>().ok()).is_none_or(|s| s <= step))
        .collect();
    empose_io::write_bytes(path, (kept.join("\n") + "\n").as_bytes())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use empose_model::{Arch, Sizes};

    fn demo_walk() -> empose_motion::MotionClip {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
        empose_motion::MotionClip::read(&path).unwrap()
    }

    /// The demo walk twice, as clips "a" and "b", and its frames.
    fn two_walks() -> (Clips, usize) {
        let walk = demo_walk();
        let n = walk.frames();
        (Clips::new(vec![walk.clone(), walk], vec!["a".into(), "b".into()]), n)
    }

    #[test]
    fn no_window_holds_a_frame_left_out() {
        let (mut clips, n) = two_walks();
        let all = window_starts(&clips, 32).unwrap().0;
        assert_eq!(all.len(), 2 * (n - 31));
        // Frames 100-149 of the first clip and the last frame of the second.
        clips.left_out = vec![vec![[100, 150]], vec![[n - 1, n]]];
        let (starts, cumulative) = window_starts(&clips, 32).unwrap();
        let holds = |&(c, f): &WindowStart, a: u32, b: u32| c == 0 && f < b && f + 32 > a;
        assert!(starts.iter().all(|w| !(holds(w, 100, 150) || (w.0 == 1 && w.1 + 32 > n as u32 - 1))));
        // Exactly those starts are gone: 69..=149 in the first, the last one in the second.
        assert_eq!(starts.len(), all.len() - (150 - 69) - 1);
        assert!(starts.contains(&(0, 68)) && starts.contains(&(0, 150)));
        assert_eq!(cumulative.len(), starts.len());
        // Nothing left: an error that says why.
        clips.left_out = vec![vec![[0, n]], vec![[0, 16], [40, n]]];
        let err = window_starts(&clips, 32).unwrap_err().to_string();
        assert!(err.contains("inside the anatomical limits"), "{err}");
    }

    #[test]
    fn the_log_gives_each_datasets_weighted_share_of_the_windows() {
        let (mut clips, n) = two_walks();
        // Not from a manifest: nothing to say.
        assert_eq!(dataset_shares(&clips, &window_starts(&clips, 32).unwrap().0), "");
        // The second clip weighs 3 per window and loses about half its windows to the limits.
        clips.datasets = vec!["bandai".into(), "cmu".into()];
        clips.weights = vec![1.0, 3.0];
        let b = (n - 31) / 2;
        clips.left_out = vec![vec![], vec![[0, b]]];
        let starts = window_starts(&clips, 32).unwrap().0;
        let cmu = starts.iter().filter(|w| w.0 == 1).count();
        assert_eq!(cmu, n - 31 - b);
        let share = 100.0 * 3.0 * cmu as f64 / (3.0 * cmu as f64 + (n - 31) as f64);
        assert_eq!(dataset_shares(&clips, &starts), format!(", drawn {:.1}% bandai, {share:.1}% cmu", 100.0 - share));
    }

    #[test]
    fn mirroring_draws_about_half_the_windows_from_the_mirrored_clip() {
        let clips = || Clips::new(vec![demo_walk()], vec!["walk".into()]);
        let trainer = |mirror: bool| {
            let mut o = TrainOptions::authors(Arch::LgdRnn, empose_sensors::PRESET_6.map(String::from).into());
            o.sizes = Sizes { rnn_hidden: 8, mlp_hidden: 8, mlp_blocks: 1, iterations: 1, ..Sizes::default() };
            o.batch = 8;
            o.augment.mirror = mirror;
            Trainer::with_clips(o, clips(), None, BodyModel::open_default()).unwrap()
        };
        let (plain, mirrored) = (trainer(false), trainer(true));
        let (mut same, mut flipped) = (0, 0);
        for step in 0..4 {
            for (a, b) in plain.data.batch(step).iter().zip(mirrored.data.batch(step)) {
                if a.targets == b.targets {
                    same += 1;
                } else {
                    // A mirrored window: the same motion seen in the mirror, not other motion.
                    let d = a.targets.iter().zip(&b.targets).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
                    assert!(d > 1e-3, "{d}");
                    flipped += 1;
                }
            }
        }
        assert!((8..=24).contains(&flipped) && same + flipped == 32, "{flipped} of 32 windows mirrored");
    }

    #[test]
    fn far_off_starts_turn_half_the_windows_by_one_draw_each_and_leave_the_shape() {
        let trainer = |deg: f64| {
            let mut o = TrainOptions::authors(Arch::LgdRnn, empose_sensors::PRESET_6.map(String::from).into());
            o.sizes = Sizes { rnn_hidden: 8, mlp_hidden: 8, mlp_blocks: 1, iterations: 1, ..Sizes::default() };
            o.batch = 16;
            o.init_noise = f64::to_radians(deg);
            let clips = Clips::new(vec![demo_walk()], vec!["walk".into()]);
            Trainer::with_clips(o, clips, None, BodyModel::open_default()).unwrap()
        };
        let (mut plain, mut far) = (trainer(0.0), trainer(20.0));
        assert!(plain.data.far_off_starts(3).is_none());
        let offsets = far.data.far_off_starts(3).unwrap();
        assert_eq!(Some(&offsets), far.data.far_off_starts(3).as_ref(), "a pure function of the step");
        let (t, n, pl) = (far.data.options.window, far.data.layout.len(), far.data.layout.pose_len());
        let (mut windows, mut turned, mut squares, mut values) = (0, 0, 0.0, 0);
        for step in 0..20 {
            let offsets = far.data.far_off_starts(step).unwrap();
            assert_eq!(offsets.len(), 16 * t * n);
            for window in offsets.chunks(t * n) {
                let first = &window[..n];
                assert!(first[pl..].iter().all(|&v| v == 0.0), "the shape is not moved");
                assert!(window.chunks(n).all(|frame| frame == first), "one turn for the whole window");
                windows += 1;
                if first.iter().any(|&v| v != 0.0) {
                    turned += 1;
                    squares += first[..pl].iter().map(|&v| (v as f64).powi(2)).sum::<f64>();
                    values += pl;
                }
            }
        }
        assert!((120..=200).contains(&turned), "{turned} of {windows} windows turned");
        // sigma times a uniform scale: RMS sigma / sqrt(3).
        let rms = (squares / values as f64).sqrt().to_degrees();
        assert!((rms - 20.0 / 3f64.sqrt()).abs() < 1.5, "RMS turn {rms} degrees");
        // The steps set out from the turned estimates: the same weights and batch learn otherwise.
        let (a, b) = (plain.train_step(), far.train_step());
        assert!(a.total.is_finite() && b.total.is_finite() && a.total != b.total, "{} {}", a.total, b.total);
    }

    #[test]
    fn arm_swap_gives_the_share_asked_of_the_windows_another_windows_arms() {
        let trainer = |share: f64| {
            let mut o = TrainOptions::authors(Arch::LgdRnn, empose_sensors::PRESET_6.map(String::from).into());
            o.sizes = Sizes { rnn_hidden: 8, mlp_hidden: 8, mlp_blocks: 1, iterations: 1, ..Sizes::default() };
            o.batch = 8;
            o.augment.arm_swap = share;
            let clips = Clips::new(vec![demo_walk()], vec!["walk".into()]);
            Trainer::with_clips(o, clips, None, BodyModel::open_default()).unwrap()
        };
        let (plain, none, half) = (trainer(0.0), trainer(1e-12), trainer(0.5));
        assert!(plain.data.arms.is_empty() && !half.data.arms.is_empty());
        let (mut same, mut swapped) = (0, 0);
        for step in 0..4 {
            let base = plain.data.batch(step);
            for (a, b) in base.iter().zip(none.data.batch(step)) {
                assert_eq!(a.x, b.x, "a share that draws nothing leaves the batch as it was");
            }
            for (a, b) in base.iter().zip(half.data.batch(step)) {
                if a.x == b.x {
                    same += 1;
                } else {
                    swapped += 1;
                }
            }
        }
        assert!((8..=24).contains(&swapped) && same + swapped == 32, "{swapped} of 32 windows with other arms");
    }

    #[test]
    fn acceleration_loss_matches_finite_differences_and_vanishes_on_the_truth() {
        let joints = |f: usize, k: usize, s: f64| {
            Vec3::new((f as f64 * 0.3 + k as f64).sin(), 0.1 * (f * f) as f64, s * (k as f64 + f as f64).cos())
        };
        let truth: Vec<Vec<Vec3>> = (0..6).map(|f| (0..3).map(|k| joints(f, k, 0.5)).collect()).collect();
        let est: Vec<Vec<Vec3>> =
            (0..6).map(|f| (0..3).map(|k| joints(f, k, 0.8) + Vec3::x() * 0.01 * (f % 2) as f64).collect()).collect();
        let (g, l) = acceleration_loss(&est, &truth, 0.3);
        assert!(l > 0.0);
        let h = 1e-6;
        for f in 0..6 {
            for k in 0..3 {
                for axis in 0..3 {
                    let (mut a, mut b) = (est.clone(), est.clone());
                    a[f][k][axis] += h;
                    b[f][k][axis] -= h;
                    let fd = (acceleration_loss(&a, &truth, 0.3).1 - acceleration_loss(&b, &truth, 0.3).1) / (2.0 * h);
                    assert!(
                        (fd - g[f][k][axis]).abs() < 1e-6,
                        "frame {f} joint {k} axis {axis}: {} vs {fd}",
                        g[f][k][axis]
                    );
                }
            }
        }
        // A constant offset or a constant velocity added to the truth costs nothing.
        let shifted: Vec<Vec<Vec3>> = truth
            .iter()
            .enumerate()
            .map(|(f, j)| j.iter().map(|p| p + Vec3::new(0.2, -0.1, 0.05 * f as f64)).collect())
            .collect();
        assert!(acceleration_loss(&shifted, &truth, 1.0).1 < 1e-12);
    }
}
