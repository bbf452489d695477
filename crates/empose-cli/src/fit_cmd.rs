//! `empose fit` and `empose prior`: the optimisation baselines (paper Table 1)
//! on a recording, and the pose prior they use, learned from staged motion.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::json;

use empose_body::{BodyModel, Pose, Vec3};
use empose_fit::{Anchor, FitMethod, FitSettings, Fitter, PosePrior, PriorSettings, Refit};
use empose_model::{Estimator, MAX_PERSISTENCE};
use empose_motion::manifest::Quarantine;
use empose_motion::split::Split;
use empose_sensors::{Placement, SensorRig, Subject};
use empose_synth::{Clips, PoseMethod, Refined};

/// The pose prior shipped with empose: learned by `empose prior` from the train
/// split of the import in docs/motion.md (assets/priors/README.md).
pub const DEFAULT_PRIOR: &[u8] = include_bytes!("../../../assets/priors/pose-gmm-32.safetensors");

/// How an optimisation baseline runs: shared by `fit` and `eval --method`.
#[derive(Args, Clone)]
pub struct FitOptions {
    /// Sensors fitted: 6, 12 (the paper's presets) or a placement TOML file.
    #[arg(long, default_value = "12")]
    pub sensors: String,
    /// Pose prior (.safetensors from `empose prior`: a mixture or a VAE); default: the shipped mixture.
    #[arg(long)]
    pub prior: Option<PathBuf>,
    /// Weight of the prior's energy (lambda_p).
    #[arg(long, default_value_t = FitSettings::default().prior_weight)]
    pub prior_weight: f64,
    /// Weight of the shape regulariser |beta|^2 / 2 (lambda_beta).
    #[arg(long, default_value_t = FitSettings::default().shape_weight)]
    pub shape_weight: f64,
    /// Position noise sigma_p of the sensor term, metres.
    #[arg(long, default_value_t = FitSettings::default().position_sigma_m)]
    pub position_sigma: f64,
    /// Orientation noise sigma_R of the sensor term, radians.
    #[arg(long, default_value_t = FitSettings::default().orientation_sigma_rad)]
    pub orientation_sigma: f64,
    /// L-BFGS iterations per frame at most.
    #[arg(long, default_value_t = FitSettings::default().iterations)]
    pub iterations: u64,
    /// Start every frame from this checkpoint's causal estimate instead of the
    /// previous frame's fit (a refinement of the learned pose; same sensors).
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Hold each frame near a prediction, by this standard deviation per joint
    /// rotation component, degrees (each shape coefficient by the same sigma in radians):
    /// with --init, the learned estimate corrected as the frame before was
    /// (--anchor-memory); without it, the previous frame's fit (docs/fit.md,
    /// "The anchored refinement"). Needs --anchor-mm.
    #[arg(long, requires = "anchor_mm")]
    pub anchor_deg: Option<f64>,
    /// The same for the root translation, millimetres. Needs --anchor-deg.
    #[arg(long, requires = "anchor_deg")]
    pub anchor_mm: Option<f64>,
    /// With --init and --anchor-deg: the share of a frame's correction of the
    /// learned estimate that the next frame's prediction keeps (per frame).
    #[arg(long, default_value_t = 1.0, requires = "anchor_deg")]
    pub anchor_memory: f64,
    /// With --init: fit only the frames where some sensor of the predicted body
    /// is farther than this from its reading, millimetres; keep the others as
    /// predicted (docs/fit.md, "Refitting only where the learned estimate
    /// disagrees with its sensors"). Needs --refit-deg.
    #[arg(long, requires_all = ["refit_deg", "init"])]
    pub refit_mm: Option<f64>,
    /// The same for orientations, degrees. Needs --refit-mm.
    #[arg(long, requires_all = ["refit_mm", "init"])]
    pub refit_deg: Option<f64>,
    /// With --refit-mm: fit only frames where every sensor is present.
    #[arg(long, requires = "refit_mm")]
    pub refit_complete_frames: bool,
    /// With --refit-mm: fit a frame only where it and the frames before it have
    /// disagreed this many frames in a row (or right after a fitted frame).
    #[arg(long, default_value_t = 1, requires = "refit_mm")]
    pub refit_frames: usize,
    /// With --refit-mm: ease each correction into the output through two
    /// first-order lags of this time constant, frames, instead of taking it at once.
    #[arg(long, requires = "refit_mm")]
    pub refit_ease_frames: Option<f64>,
}

impl FitOptions {
    /// The first option set away from its default, by flag (`eval --checkpoint`
    /// refuses it rather than ignore it; clap's `requires` skips defaulted options).
    pub fn first_set(&self) -> Option<&'static str> {
        let d = FitSettings::default();
        [
            ("--sensors", self.sensors != "12"),
            ("--prior", self.prior.is_some()),
            ("--prior-weight", self.prior_weight != d.prior_weight),
            ("--shape-weight", self.shape_weight != d.shape_weight),
            ("--position-sigma", self.position_sigma != d.position_sigma_m),
            ("--orientation-sigma", self.orientation_sigma != d.orientation_sigma_rad),
            ("--iterations", self.iterations != d.iterations),
            ("--init", self.init.is_some()),
            ("--anchor-deg", self.anchor_deg.is_some()),
            ("--anchor-memory", self.anchor_memory != 1.0),
            ("--refit-mm", self.refit_mm.is_some()),
        ]
        .into_iter()
        .find_map(|(flag, set)| set.then_some(flag))
    }

    /// The fit settings these options ask for.
    pub fn settings(&self) -> Result<FitSettings> {
        let s = FitSettings {
            prior_weight: self.prior_weight,
            shape_weight: self.shape_weight,
            position_sigma_m: self.position_sigma,
            orientation_sigma_rad: self.orientation_sigma,
            iterations: self.iterations,
            anchor: self.anchor_deg.zip(self.anchor_mm).map(|(deg, mm)| Anchor {
                rotation_sigma_rad: deg.to_radians(),
                translation_sigma_m: mm / 1000.0,
                memory: self.anchor_memory,
            }),
            refit: self.refit_mm.zip(self.refit_deg).map(|(mm, deg)| Refit {
                position_m: mm / 1000.0,
                orientation_rad: deg.to_radians(),
                complete_frames_only: self.refit_complete_frames,
                persistence: self.refit_frames,
                easing_frames: self.refit_ease_frames,
            }),
            ..FitSettings::default()
        };
        if let Some((mm, deg)) = self.refit_mm.zip(self.refit_deg).filter(|&(m, d)| !(m >= 0.0 && d >= 0.0)) {
            bail!("--refit-mm and --refit-deg must be >= 0, found {mm} and {deg}");
        }
        if let Some((deg, mm)) = self.anchor_deg.zip(self.anchor_mm).filter(|&(d, m)| !(d > 0.0 && m > 0.0)) {
            bail!("--anchor-deg and --anchor-mm must be > 0, found {deg} and {mm}");
        }
        if let Some(tau) = self.refit_ease_frames.filter(|&t| !(t.is_finite() && t > 0.0)) {
            bail!("--refit-ease-frames must be a positive number of frames, found {tau}");
        }
        if !(1..=MAX_PERSISTENCE).contains(&self.refit_frames) {
            bail!("--refit-frames must be 1 to {MAX_PERSISTENCE}, found {}", self.refit_frames);
        }
        if !(0.0..=1.0).contains(&self.anchor_memory) {
            bail!("--anchor-memory must be in [0, 1], found {}", self.anchor_memory);
        }
        if !(s.prior_weight >= 0.0
            && s.shape_weight >= 0.0
            && s.position_sigma_m > 0.0
            && s.orientation_sigma_rad > 0.0)
        {
            bail!("--prior-weight and --shape-weight must be >= 0, --position-sigma and --orientation-sigma > 0");
        }
        Ok(s)
    }

    /// The prior, bound to `model`.
    pub fn prior(&self, model: &BodyModel) -> Result<PosePrior> {
        let prior = match &self.prior {
            Some(p) => PosePrior::read(p)?,
            None => PosePrior::from_bytes("the shipped prior", DEFAULT_PRIOR)?,
        };
        Ok(prior.for_model(model)?)
    }

    /// The sensors fitted, on `model`.
    pub fn rig(&self, model: &BodyModel) -> Result<SensorRig> {
        Ok(SensorRig::new(model, &Placement::preset(&self.sensors, model)?)?)
    }
}

/// A fit method's parts, owned: what a [`Fitter`] borrows.
pub struct FitParts {
    pub model: BodyModel,
    pub rig: SensorRig,
    pub prior: PosePrior,
    pub method: FitMethod,
    pub settings: FitSettings,
}

impl FitParts {
    /// The parts for `method` with `options` on `model`.
    pub fn new(method: &str, options: &FitOptions, model: BodyModel) -> Result<Self> {
        let method = FitMethod::parse(method)?;
        let rig = options.rig(&model)?;
        let prior = options.prior(&model)?;
        Ok(Self { model, rig, prior, method, settings: options.settings()? })
    }

    /// The fitter over these parts.
    pub fn fitter(&self) -> Fitter<'_> {
        Fitter { model: &self.model, rig: &self.rig, prior: &self.prior, method: self.method, settings: self.settings }
    }

    /// The checkpoint of `--init`, if given, on the fit's body model; its sensors must be the fit's.
    pub fn init(&self, options: &FitOptions) -> Result<Option<Estimator>> {
        let Some(dir) = &options.init else { return Ok(None) };
        let est = Estimator::load(dir, self.model.clone())?;
        if est.config.sensors != self.rig.names {
            bail!(
                "--init {}: its sensors {:?} are not the fitted ones {:?} (give --sensors to match)",
                dir.display(),
                est.config.sensors,
                self.rig.names
            );
        }
        Ok(Some(est))
    }
}

/// A checkpoint's own refit (its config.json's `refit`): the shipped prior on
/// its body model and the fit settings, to refine its estimates with.
pub struct CheckpointRefit {
    prior: PosePrior,
    settings: FitSettings,
}

impl CheckpointRefit {
    /// The refit `est`'s sidecar sets; none where it sets none.
    pub fn of(est: &Estimator) -> Result<Option<Self>> {
        let Some(r) = est.config.refit else { return Ok(None) };
        let settings = FitSettings {
            refit: Some(Refit {
                position_m: r.position_mm / 1000.0,
                orientation_rad: r.orientation_deg.to_radians(),
                complete_frames_only: r.complete_frames_only,
                persistence: r.persistence_frames,
                easing_frames: r.easing_frames,
            }),
            anchor: Some(Anchor {
                rotation_sigma_rad: r.anchor_deg.to_radians(),
                translation_sigma_m: r.anchor_mm / 1000.0,
                memory: 1.0,
            }),
            prior_weight: r.prior_weight,
            ..FitSettings::default()
        };
        let prior = PosePrior::from_bytes("the shipped prior", DEFAULT_PRIOR)?.for_model(&est.model)?;
        Ok(Some(Self { prior, settings }))
    }

    /// `est`'s estimates refined by this refit (pos+ori, the checkpoint's own sensors).
    fn refined<'a>(&'a self, est: &'a Estimator) -> Refined<'a> {
        let fitter = Fitter {
            model: &est.model,
            rig: &est.rig,
            prior: &self.prior,
            method: FitMethod::PosOri,
            settings: self.settings,
        };
        Refined::new(est, fitter)
    }
}

/// A checkpoint as `empose` runs it: its estimates, refitted where its sidecar
/// sets a refit (and `refit` is given), else as they are.
pub struct AsRun<'a> {
    est: &'a Estimator,
    refined: Option<Refined<'a>>,
}

impl<'a> AsRun<'a> {
    /// `est`, refined by `refit` where one is given.
    pub fn new(est: &'a Estimator, refit: Option<&'a CheckpointRefit>) -> Self {
        Self { est, refined: refit.map(|r| r.refined(est)) }
    }

    /// With a refit: the share of the frames estimated so far that it fitted.
    pub fn fitted_share(&self) -> Option<f64> {
        self.refined.as_ref().map(Refined::fitted_share)
    }
}

impl PoseMethod for AsRun<'_> {
    fn body_model(&self) -> &BodyModel {
        &self.est.model
    }
    fn sensor_count(&self) -> usize {
        self.est.rig.len()
    }
    fn poses(
        &self,
        readings: &[empose_sensors::SensorReading],
        mask: &[bool],
        offsets: &[empose_sensors::SensorOffset],
        causal: bool,
    ) -> anyhow::Result<Vec<Pose>> {
        match &self.refined {
            Some(r) => r.poses(readings, mask, offsets, causal),
            None => self.est.poses(readings, mask, offsets, causal),
        }
    }
}

#[derive(Args)]
pub struct FitArgs {
    /// Sensor recording (.npz, empose or EM-POSE layout).
    #[arg(long)]
    input: PathBuf,
    /// pos-ori (positions and orientations) or pos-only (positions, as MoSh).
    #[arg(long)]
    method: String,
    #[command(flatten)]
    options: FitOptions,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Calibrated subject (TOML from `empose calibrate`); default: the recording's offsets, else none.
    #[arg(long)]
    subject: Option<PathBuf>,
    /// Output motion clip (.npz): poses, trans, betas on the body model.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

pub fn fit(a: &FitArgs) -> Result<()> {
    if let Some(out) = &a.out {
        empose_io::check_output(out, a.force)?;
    }
    let parts = FitParts::new(&a.method, &a.options, BodyModel::load_or_default(a.model.as_deref())?)?;
    let fitter = parts.fitter();
    let rec = crate::open_recording(&a.input)?;
    let names = parts.rig.names.clone();
    let empose_synth::SensorInputs { readings, mask, .. } =
        empose_synth::sensor_inputs(&rec, &names, false).with_context(|| a.input.display().to_string())?;
    let offsets = match &a.subject {
        Some(p) => Subject::from_file(p)?.mean_offsets(&names)?,
        None => empose_synth::calibrated_offsets(&rec, &names),
    };
    let fps = empose_synth::recorded_fps(&rec)
        .with_context(|| a.input.display().to_string())?
        .unwrap_or(empose_sensors::recording::EMPOSE_FPS);
    let init = parts.init(&a.options)?;
    let start = Instant::now();
    let poses = match &init {
        Some(est) => Refined::new(est, fitter.clone()).poses(&readings, &mask, &offsets, true)?,
        None => fit_with_progress(&fitter, &readings, &mask, &offsets, a.json)?,
    };
    let seconds = start.elapsed().as_secs_f64();
    let speed = poses.len() as f64 / seconds.max(1e-9);
    let scores = match &rec.truth {
        Some(_) => {
            let seq = empose_synth::EvalSequence::from_recording(&rec, &names, &parts.model, fps, false)?;
            Some(empose_synth::evaluation::score_poses(
                &fitter,
                std::slice::from_ref(&seq),
                std::slice::from_ref(&poses),
            )?)
        }
        None => None,
    };
    if let Some(out) = &a.out {
        crate::model_cmd::clip_of(
            &parts.model,
            &poses,
            fps,
            format!("fitted by {} from {}", parts.method.name(), a.input.display()),
        )
        .write(out)?;
    }
    let paper = scores.as_ref().and_then(|s| s.paper.clone());
    if a.json {
        return crate::print_json(&json!({
            "method": parts.method.name(), "sensors": names.len(), "frames": poses.len(), "frames_per_s": speed,
            "out": a.out.as_ref().map(|p| p.display().to_string()),
            "mpjpe_mm": paper.as_ref().map(|e| e.mpjpe_mm), "pa_mpjpe_mm": paper.as_ref().map(|e| e.pa_mpjpe_mm),
            "mpjae_deg": paper.as_ref().map(|e| e.mpjae_deg), "jitter": paper.as_ref().map(|e| e.jitter),
        }));
    }
    println!("{} ({} sensors): {} frames, {speed:.0} frames/s", parts.method.name(), names.len(), poses.len());
    if let Some(e) = &paper {
        println!(
            "against the recording's truth (paper protocol, {} frames): MPJPE {:.1} mm, PA-MPJPE {:.1} mm, MPJAE {:.1}°, jitter {:.0} m/s³",
            e.frames, e.mpjpe_mm, e.pa_mpjpe_mm, e.mpjae_deg, e.jitter
        );
    }
    if let Some(out) = &a.out {
        eprintln!("wrote {}", out.display());
    }
    Ok(())
}

/// Fits frame by frame with a progress bar on stderr (hidden for `quiet`).
fn fit_with_progress(
    fitter: &Fitter<'_>,
    readings: &[empose_sensors::SensorReading],
    mask: &[bool],
    offsets: &[empose_sensors::SensorOffset],
    quiet: bool,
) -> Result<Vec<Pose>> {
    let frames = readings.len() / fitter.sensor_count().max(1);
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(frames as u64) };
    bar.set_style(
        ProgressStyle::with_template("fitting {bar:40} {pos}/{len} frames, {per_sec}, {eta}")
            .unwrap_or(ProgressStyle::default_bar()),
    );
    let poses = fitter.fit_reporting(readings, mask, offsets, || bar.inc(1))?;
    bar.finish_and_clear();
    Ok(poses)
}

#[derive(Args)]
pub struct PriorArgs {
    /// Motion directory with manifest.json (its train split is used).
    #[arg(long)]
    data: PathBuf,
    /// Output prior (.safetensors).
    #[arg(long)]
    out: PathBuf,
    /// mixture (a Gaussian mixture fitted by EM) or vae (a VAE trained with libtorch;
    /// needs a build with --features train).
    #[arg(long, default_value = "mixture")]
    kind: String,
    /// Mixture components.
    #[arg(long, default_value_t = PriorSettings::default().components)]
    components: usize,
    /// Frames drawn from the split (evenly spaced over all its frames).
    #[arg(long, default_value_t = 20_000)]
    frames: usize,
    /// Frames drawn from the validation split: the prior's mean energy on them is
    /// reported (a VAE keeps the weights for which it is lowest).
    #[arg(long, default_value_t = 5_000)]
    validation_frames: usize,
    #[command(flatten)]
    vae: VaeArgs,
    /// Clips of these datasets of the manifest only (repeatable; default: all).
    #[arg(long = "dataset")]
    datasets: Vec<String>,
    /// Body-model .npz the clips are on; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

/// Sizes and budget of `prior --kind vae` (empose_train::vae::VaeSettings).
#[derive(Args)]
pub struct VaeArgs {
    /// VAE: latent dimensions.
    #[arg(long, default_value_t = 32)]
    latent: usize,
    /// VAE: units of each hidden layer.
    #[arg(long, default_value_t = 256)]
    width: usize,
    /// VAE: hidden layers of the encoder and of the decoder.
    #[arg(long, default_value_t = 2)]
    hidden_layers: usize,
    /// VAE: Adam steps (256 poses each).
    #[arg(long, default_value_t = 20_000)]
    steps: usize,
    /// VAE: floor of the decoder's noise sigma, radians.
    #[arg(long, default_value_t = 0.01)]
    min_sigma: f64,
    /// VAE: seed of the weights and the batches.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn prior(a: &PriorArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    if a.frames == 0 {
        bail!("--frames must be at least 1");
    }
    if !matches!(a.kind.as_str(), "mixture" | "vae") {
        bail!("--kind '{}': expected mixture or vae", a.kind);
    }
    let model = BodyModel::load_or_default(a.model.as_deref())?;
    // What training learns from: every clip, less the frames outside the anatomical limits.
    let clips = Clips::load_by(&a.data, Split::Train, None, &a.datasets, Quarantine::Frames)?;
    let poses = sample_poses(&model, &clips, a.frames, &a.data)?;
    let validation = Clips::load(&a.data, Split::Validation, None, &a.datasets)?;
    let held_out = sample_poses(&model, &validation, a.validation_frames.max(1), &a.data)?;
    if a.kind == "vae" {
        return vae_prior(a, &model, &poses, &held_out, clips.clips.len());
    }
    let start = Instant::now();
    eprintln!("fitting {} components to {} poses from {} clips", a.components, poses.len(), clips.clips.len());
    let settings = PriorSettings { components: a.components, ..PriorSettings::default() };
    let prior = PosePrior::learn(&model, &poses, settings)?.for_model(&model)?;
    let bytes = prior.to_bytes();
    empose_io::write_atomic(&a.out, |w| w.write_all(&bytes)).with_context(|| a.out.display().to_string())?;
    let seconds = start.elapsed().as_secs_f64();
    let validation_energy = mean_energy(&prior, &model, &held_out);
    if a.json {
        return crate::print_json(&json!({"out": a.out.display().to_string(), "kind": "mixture", "poses": poses.len(),
            "validation_poses": held_out.len(), "clips": clips.clips.len(), "components": a.components,
            "validation_energy": validation_energy, "seconds": seconds}));
    }
    eprintln!("wrote {} ({seconds:.0} s): validation energy {validation_energy:.2}", a.out.display());
    Ok(())
}

/// `prior --kind vae`: trains the VAE on `poses`, validating on the validation split.
#[cfg(feature = "train")]
fn vae_prior(
    a: &PriorArgs,
    model: &BodyModel,
    poses: &[Vec<Vec3>],
    held_out: &[Vec<Vec3>],
    clips: usize,
) -> Result<()> {
    use empose_fit::prior::{pose_features, prior_joints};
    let indices = prior_joints(model);
    let joints: Vec<String> = indices.iter().map(|&j| model.joint_names[j].clone()).collect();
    let (train, val) = (pose_features(model, &indices, poses)?, pose_features(model, &indices, held_out)?);
    let v = &a.vae;
    let settings = empose_train::vae::VaeSettings {
        width: v.width,
        hidden_layers: v.hidden_layers,
        latent: v.latent,
        steps: v.steps,
        min_sigma: v.min_sigma,
        seed: v.seed,
        ..Default::default()
    };
    eprintln!(
        "training a VAE (latent {}, {} x {} hidden) on {} poses from {clips} clips, validating on {}",
        v.latent,
        v.hidden_layers,
        v.width,
        train.len(),
        val.len()
    );
    let bar = if a.json { ProgressBar::hidden() } else { ProgressBar::new(v.steps as u64) };
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} {per_sec} {msg}")
            .unwrap_or(ProgressStyle::default_bar()),
    );
    let start = Instant::now();
    let mut last_val = f64::NAN;
    let (prior, report) = empose_train::vae::train_vae(&joints, &train, &val, settings, |_, loss, val| {
        last_val = val.unwrap_or(last_val);
        bar.inc(1);
        bar.set_message(format!("loss {loss:.2} validation {last_val:.2}"));
    })?;
    bar.finish_and_clear();
    let bytes = PosePrior::Vae(prior).to_bytes();
    empose_io::write_atomic(&a.out, |w| w.write_all(&bytes)).with_context(|| a.out.display().to_string())?;
    let seconds = start.elapsed().as_secs_f64();
    if a.json {
        return crate::print_json(&json!({"out": a.out.display().to_string(), "kind": "vae", "poses": train.len(),
            "validation_poses": val.len(), "clips": clips, "latent": v.latent, "width": v.width,
            "hidden_layers": v.hidden_layers, "steps": v.steps, "report": report, "seconds": seconds}));
    }
    eprintln!(
        "wrote {} ({seconds:.0} s): best at step {}, validation energy {:.2} (negative ELBO {:.2}), train {:.2}",
        a.out.display(),
        report.best_step,
        report.validation_energy,
        report.validation_neg_elbo,
        report.train_energy
    );
    Ok(())
}

#[cfg(not(feature = "train"))]
fn vae_prior(_: &PriorArgs, _: &BodyModel, _: &[Vec<Vec3>], _: &[Vec<Vec3>], _: usize) -> Result<()> {
    bail!(
        "--kind vae trains with libtorch, and this empose was built without training; build it with \
         `source <(scripts/install-libtorch.sh --env) && cargo build --release -p empose-cli --features train`"
    )
}

/// The mean prior energy of `poses` (one rotation per model joint each).
fn mean_energy(prior: &PosePrior, model: &BodyModel, poses: &[Vec<Vec3>]) -> f64 {
    let mut pose = Pose::rest(model);
    let mut sink = vec![Vec3::zeros(); model.num_joints()];
    let total: f64 = poses
        .iter()
        .map(|r| {
            pose.rotations.copy_from_slice(r);
            prior.energy(&pose, 0.0, &mut sink)
        })
        .sum();
    total / poses.len().max(1) as f64
}

/// About `n` poses evenly spaced over all frames of `clips` (each on `model`'s joints).
fn sample_poses(model: &BodyModel, clips: &Clips, n: usize, dir: &Path) -> Result<Vec<Vec<Vec3>>> {
    let j = model.num_joints();
    let kept = |c: usize| {
        let left_out = &clips.left_out[c];
        (0..clips.clips[c].frames()).filter(move |f| !left_out.iter().any(|&[a, b]| (a..b).contains(f)))
    };
    let total: usize = (0..clips.clips.len()).map(|c| kept(c).count()).sum();
    if total == 0 {
        bail!("{}: the split has no frames within the anatomical limits", dir.display());
    }
    let step = (total / n).max(1);
    let mut out = Vec::with_capacity(n);
    let mut k = 0usize;
    for (c, clip) in clips.clips.iter().enumerate() {
        if clip.joint_names != model.joint_names {
            bail!("{}: a clip ({}) is not on body model '{}'", dir.display(), clip.source, model.id);
        }
        for f in kept(c) {
            if k.is_multiple_of(step) {
                out.push(clip.poses[f * j..(f + 1) * j].to_vec());
            }
            k += 1;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_prior_samples_no_frame_training_leaves_out() {
        let model = BodyModel::open_default();
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
        let clip = empose_motion::MotionClip::read(&path).unwrap();
        let (n, j) = (clip.frames(), clip.joints());
        let mut clips = Clips::new(vec![clip.clone()], vec!["walk".into()]);
        let all = sample_poses(&model, &clips, n, Path::new("m")).unwrap();
        assert_eq!(all.len(), n);
        // Only the last ten frames are within the limits: every pose drawn is one of them.
        clips.left_out[0] = vec![[0, 5], [5, n - 10]];
        let kept = sample_poses(&model, &clips, n, Path::new("m")).unwrap();
        let last: Vec<&[Vec3]> = (n - 10..n).map(|f| &clip.poses[f * j..(f + 1) * j]).collect();
        assert_eq!(kept.len(), 10);
        assert!(kept.iter().all(|p| last.contains(&p.as_slice())));
        clips.left_out[0] = vec![[0, n]];
        let e = sample_poses(&model, &clips, n, Path::new("m")).unwrap_err().to_string();
        assert!(e.contains("m: the split has no frames within the anatomical limits"), "{e}");
    }
}
