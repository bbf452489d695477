//! `empose eval` and `empose infer`: a checkpoint on recordings (pure Rust).

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::json;

use empose_body::{BodyModel, Pose, Vec3};
use empose_eval::Evaluation;
use empose_model::{Estimator, OneEuro, PoseSmoother, ShapeMode};
use empose_motion::split::Split;
use empose_motion::MotionClip;
use empose_sensors::{Recording, Subject};
use empose_synth::{AtRate, Clips, EvalSequence, RateChange, Sensors, Synthesis, Wearer};

use crate::fit_cmd::{FitOptions, FitParts};

/// How a checkpoint runs: its weights' storage and how it reports the shape.
#[derive(Args, Clone, Copy, Default)]
pub struct RunOptions {
    /// Hold the weights in int8 with a scale per row and 64 columns (half the bytes of f16 per
    /// frame; its cost in accuracy: docs/performance.md). `stream` does so by default.
    #[arg(long)]
    pub int8: bool,
    /// Report each frame's own shape estimate, as the paper's models do, instead of the
    /// causal mean over the sequence (one person wears the sensors; docs/estimator.md).
    #[arg(long)]
    pub per_frame_shape: bool,
    /// Learned gradient steps on every frame (Eq. 5); default: the checkpoint's own
    /// (`inference_iterations` in its config.json, else as many as it was trained with,
    /// and `complete_iterations` on frames where every sensor is present).
    #[arg(long, value_parser = clap::value_parser!(u64).range(0..=empose_model::config::MAX_STEPS as u64))]
    pub lgd_steps: Option<u64>,
    /// Take every learned step in full, as trained (Eq. 5), instead of shortening or
    /// skipping a step where it would raise L_r (docs/estimator.md, "Backtracking").
    #[arg(long)]
    pub no_backtrack: bool,
}

impl RunOptions {
    /// `est` set up to run so.
    pub fn apply(self, est: Estimator) -> Result<Estimator> {
        let mut est = est
            .shape(if self.per_frame_shape { ShapeMode::PerFrame } else { ShapeMode::Pooled })
            .backtracking(!self.no_backtrack);
        if let Some(n) = self.lgd_steps {
            est = est.lgd_steps_at_inference(n as usize)?;
        }
        Ok(if self.int8 { est.int8() } else { est })
    }
}

#[derive(Args)]
#[command(group(clap::ArgGroup::new("estimator").required(true).args(["checkpoint", "method"])))]
pub struct EvalArgs {
    /// Checkpoint directory (config.json + weights.safetensors).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// An optimisation baseline instead of a checkpoint: pos-ori or pos-only (`empose fit`).
    #[arg(long)]
    method: Option<String>,
    /// How the baseline runs (with --method only).
    #[command(flatten)]
    fit: FitOptions,
    /// Body-model .npz the checkpoint was trained on; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Recordings with ground truth (.npz from `empose simulate`), motion clips
    /// (.npz, simulated here), or motion directories (their test split, simulated here).
    #[arg(long, num_args = 1.., required = true)]
    data: Vec<PathBuf>,
    /// Simulate the EM tracker for data that is simulated here.
    #[arg(long)]
    em: bool,
    /// EM profile TOML for data simulated here (noise, drops, metal; docs/em.md).
    #[arg(long, requires = "em")]
    profile: Option<PathBuf>,
    /// Calibration error of the offsets taken out, for data simulated here:
    /// standard deviation per axis, millimetres.
    #[arg(long, default_value_t = Synthesis::default().calibration_sigma.0 * 1000.0)]
    calibration_mm: f64,
    /// The same for the offsets' rotations, degrees.
    #[arg(long, default_value_t = Synthesis::default().calibration_sigma.1.to_degrees())]
    calibration_deg: f64,
    /// Who wears the sensors in data simulated here: a subject TOML (default: a
    /// random subject per sequence).
    #[arg(long)]
    subject: Option<PathBuf>,
    /// The offsets the estimator is given for data simulated here: a subject TOML
    /// from `empose calibrate` (default: the wearer's mean offsets with the
    /// --calibration-mm/--calibration-deg error).
    #[arg(long, conflicts_with_all = ["calibration_mm", "calibration_deg"])]
    calibration: Option<PathBuf>,
    /// Seed of the simulated subjects: the i-th sequence simulated here (in the
    /// order of --data, a folder's clips in manifest order) draws from
    /// `seed * 7919 + 2 i`, its own stream.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Each motion clip simulated here is worn by this many subjects in turn
    /// (each its own sequence, seeded as above): on a small test set the score
    /// moves with who wears the sensors, and K draws average that out. The
    /// JSON's `clips` gives each clip's score over its wearers. A recording was
    /// worn once: more than one wearer of it is an error.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=100))]
    wearers: u64,
    /// Run frame by frame with the state carried (causal checkpoints only).
    #[arg(long)]
    causal: bool,
    /// Offline: the streaming arithmetic frame by frame, bit-identical to
    /// --causal (slower); default: blocks of frames through matrix products,
    /// equal to it up to rounding.
    #[arg(long, conflicts_with = "causal")]
    bit_exact: bool,
    #[command(flatten)]
    running: RunOptions,
    /// Leave out the checkpoint's refit (its config.json's `refit`: frames whose estimate
    /// disagrees with the sensors fitted to them, docs/fit.md): the learned estimate alone.
    #[arg(long)]
    no_refit: bool,
    /// Clips of a motion directory to use (0: all of the split).
    #[arg(long, default_value_t = 0)]
    clips: usize,
    /// Split of a motion directory: test, validation or train.
    #[arg(long, default_value = "test")]
    split: Split,
    /// Clips of these datasets of a motion directory's manifest only (repeatable; default: all).
    #[arg(long = "dataset")]
    datasets: Vec<String>,
    /// Also smooth the poses causally (One-Euro filter) and report both.
    #[arg(long)]
    smooth: bool,
    /// One-Euro cutoff at rest, Hz.
    #[arg(long, default_value_t = empose_model::OneEuro::default().min_cutoff)]
    smooth_min_cutoff: f64,
    /// One-Euro cutoff increase per rad/s (or m/s).
    #[arg(long, default_value_t = empose_model::OneEuro::default().beta)]
    smooth_beta: f64,
    /// Only these sensors are worn, the others missing in every frame: 6 (the
    /// paper's 6-sensor preset) or comma-separated names, 'back' among them.
    #[arg(long, conflicts_with = "random_sensors")]
    sensors_worn: Option<String>,
    /// Each sequence wears a random K of the sensors ('back' among them), drawn
    /// from the sequence's seed.
    #[arg(long)]
    random_sensors: Option<usize>,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

/// The sequences with only the sensors `--sensors-worn` or `--random-sensors`
/// ask for worn (all of them unchanged when neither is given).
fn wear_subsets(a: &EvalArgs, names: &[String], seqs: Vec<EvalSequence>) -> Result<Vec<EvalSequence>> {
    use empose_synth::subsets::{named_subset, random_subset};
    if let Some(spec) = &a.sensors_worn {
        let subset: Vec<String> = match spec.as_str() {
            "6" => empose_sensors::PRESET_6.iter().map(|s| s.to_string()).collect(),
            list => list.split(',').map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect(),
        };
        let kept = named_subset(names, &subset).context("--sensors-worn")?;
        return Ok(seqs.into_iter().map(|q| q.wearing(kept.clone())).collect());
    }
    let Some(k) = a.random_sensors else { return Ok(seqs) };
    seqs.into_iter()
        .enumerate()
        .map(|(i, q)| {
            let seed = a.seed.wrapping_mul(7919).wrapping_add(sequence_seed(i)) ^ 0x5E45_0125_0000_0013;
            let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(seed);
            Ok(q.wearing(random_subset(names, k, &mut rng).context("--random-sensors")?))
        })
        .collect()
}

/// How `rec` runs at the checkpoint's rate (`empose_synth::at_rate`), said on
/// stderr when it is resampled.
fn checkpoint_rate(rec: &Recording, est: &Estimator, path: &Path) -> Result<AtRate> {
    let rate = empose_synth::at_rate(rec, est.config.fps).with_context(|| path.display().to_string())?;
    let (from, to) = (rate.recorded_fps, rate.fps);
    match rate.change {
        RateChange::Same => {}
        RateChange::Upsampled(k) => eprintln!(
            "note: {}: recorded at {from:.2} frames/s, run at {to} (the checkpoint's training rate) with {} frames interpolated between each pair; the output keeps the recording's frames",
            path.display(),
            k - 1
        ),
        RateChange::Decimated(k) => eprintln!(
            "note: {}: recorded at {from:.2} frames/s, run at {to} (the checkpoint's training rate) on one frame in {k}; the output is at that rate",
            path.display()
        ),
    }
    Ok(rate)
}

/// The seed offset of the i-th evaluation sequence: distinct for every sequence
/// of one evaluation (2 i: what a lone folder always gave, so its figures stand).
fn sequence_seed(i: usize) -> u64 {
    2 * i as u64
}

/// What evaluation sequences are made for: a body model, its sensors, the rate
/// motion is simulated at, and the checkpoint whose training rate recordings
/// are brought to (none for an optimisation baseline: recordings run as recorded).
pub struct SequenceTarget<'a> {
    pub model: &'a BodyModel,
    pub names: &'a [String],
    pub fps: f64,
    pub checkpoint: Option<&'a Estimator>,
}

/// The clip or recording an evaluation sequence was made from: its name, and
/// its place among everything given (two folders may both hold a `001.npz`).
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceClip {
    pub index: usize,
    pub name: String,
}

/// Loads or simulates (by `synthesis`, at the target's rate) the evaluation
/// sequences of `paths`, each with the clip or recording it was made from;
/// every motion clip is simulated `wearers` times, each with its own subject.
#[allow(clippy::too_many_arguments)]
pub fn sequences(
    target: &SequenceTarget,
    paths: &[PathBuf],
    synthesis: &Synthesis,
    seed: u64,
    wearers: usize,
    max_clips: usize,
    split: Split,
    datasets: &[String],
) -> Result<(Vec<SequenceClip>, Vec<EvalSequence>)> {
    let (model, sensor_names) = (target.model, target.names);
    let sensors = Sensors::new(model, sensor_names)?;
    let synthesis = Synthesis { fps: target.fps, ..synthesis.clone() };
    // Motion is scored as the recording `simulate` would write of it.
    let simulate = |clip: &MotionClip, k: u64| -> Result<EvalSequence> {
        let rec = synthesis.recording(model, &sensors, clip, seed.wrapping_mul(7919).wrapping_add(k))?;
        EvalSequence::from_recording(&rec, sensor_names, model, synthesis.fps, false)
    };
    let (mut out, mut origins) = (Vec::new(), Vec::new());
    let mut clips_seen = 0;
    let mut next_clip = |name: String| {
        let index = clips_seen;
        clips_seen += 1;
        SequenceClip { index, name }
    };
    for path in paths {
        let context = || path.display().to_string();
        let file_name = path.file_name().map_or_else(context, |n| n.to_string_lossy().into_owned());
        if path.is_dir() {
            let clips = Clips::load(path, split, (max_clips > 0).then_some(max_clips), datasets)?;
            for (clip, name) in clips.clips.iter().zip(&clips.names) {
                let tag = next_clip(name.clone());
                for _ in 0..wearers.max(1) * usize::from(clip.frames() >= 2) {
                    let seq = simulate(clip, sequence_seed(out.len()))
                        .with_context(|| path.join(name).display().to_string())?;
                    out.push(seq);
                    origins.push(tag.clone());
                }
            }
            continue;
        }
        if crate::is_stream_record(path) {
            bail!(
                "{}: a stream recording has no ground truth to score against (`empose infer` takes it)",
                path.display()
            );
        }
        let reader = empose_npz::NpzReader::open(path)?;
        if reader.has("sensor_pos") {
            if wearers > 1 {
                bail!(
                    "{}: --wearers {wearers}: a recording was worn once, by the subject it was made with; \
                     --wearers applies to motion clips and motion folders",
                    path.display()
                );
            }
            let rec = Recording::open(path)?;
            let Some(est) = target.checkpoint else {
                let fps = empose_synth::recorded_fps(&rec).with_context(context)?.unwrap_or(target.fps);
                out.push(EvalSequence::from_recording(&rec, sensor_names, model, fps, false).with_context(context)?);
                origins.push(next_clip(file_name));
                continue;
            };
            let rate = checkpoint_rate(&rec, est, path)?;
            let seq =
                EvalSequence::from_recording(&rate.apply(&rec), sensor_names, model, rate.fps, est.config.any_subset())
                    .with_context(context)?;
            out.push(seq.scored_every(rate.step()));
            origins.push(next_clip(file_name));
        } else {
            let clip = MotionClip::from_reader(reader)?;
            let tag = next_clip(file_name);
            for _ in 0..wearers.max(1) {
                out.push(simulate(&clip, sequence_seed(out.len())).with_context(context)?);
                origins.push(tag.clone());
            }
        }
    }
    Ok((origins, out))
}

/// The score of each clip over its sequences (its wearers), in order: `clips`
/// gives each sequence's clip, a clip's sequences one after another.
fn clip_scores<M: empose_synth::PoseMethod + ?Sized>(
    method: &M,
    clips: &[SequenceClip],
    seqs: &[EvalSequence],
    poses: &[Vec<Pose>],
) -> Result<Vec<serde_json::Value>> {
    let mut out = Vec::new();
    let mut start = 0;
    while start < clips.len() {
        let end = start + clips[start..].iter().take_while(|c| c.index == clips[start].index).count();
        let sc = empose_synth::score_poses(method, &seqs[start..end], &poses[start..end])?;
        let e = sc.paper.as_ref().unwrap_or(&sc.all);
        out.push(json!({
            "name": clips[start].name, "sequences": end - start, "frames": e.frames, "paper_protocol": sc.paper.is_some(),
            "mpjpe_mm": e.mpjpe_mm, "pa_mpjpe_mm": e.pa_mpjpe_mm, "mpjae_deg": e.mpjae_deg,
        }));
        start = end;
    }
    Ok(out)
}

/// How `eval` simulates motion: the EM tracker asked for and the calibration error.
fn simulation(a: &EvalArgs) -> Result<Synthesis> {
    let (mm, deg) = (a.calibration_mm, a.calibration_deg);
    if !(mm.is_finite() && (0.0..=1000.0).contains(&mm) && deg.is_finite() && (0.0..=180.0).contains(&deg)) {
        bail!("--calibration-mm {mm} / --calibration-deg {deg}: expected 0 to 1000 mm and 0 to 180 degrees");
    }
    let subject = |p: &Option<PathBuf>| p.as_deref().map(Subject::from_file).transpose();
    Ok(Synthesis {
        em: crate::em_cmd::em_config(a.em, a.profile.as_deref())?,
        calibration_sigma: (mm / 1000.0, deg.to_radians()),
        wearer: subject(&a.subject)?.map_or(Wearer::Random, |s| Wearer::OneOf(vec![s])),
        calibration: subject(&a.calibration)?,
        ..Synthesis::default()
    })
}

pub fn eval(a: &EvalArgs) -> Result<()> {
    let model = BodyModel::load_or_default(a.model.as_deref())?;
    let filter = OneEuro { min_cutoff: a.smooth_min_cutoff, beta: a.smooth_beta, ..OneEuro::default() };
    let smooth = a.smooth.then_some(filter);
    let synthesis = simulation(a)?;
    let seqs_for = |target: &SequenceTarget| -> Result<(Vec<SequenceClip>, Vec<EvalSequence>)> {
        let wearers = a.wearers as usize;
        let (origins, seqs) = sequences(target, &a.data, &synthesis, a.seed, wearers, a.clips, a.split, &a.datasets)?;
        let seqs = wear_subsets(a, target.names, seqs)?;
        if seqs.is_empty() {
            bail!("no sequences to evaluate");
        }
        Ok((origins, seqs))
    };
    // Where a refinement runs (--init, or a checkpoint's refit): the share of the frames it fitted.
    let mut fitted = None;
    let (name, sensors, causal, seqs, report, clips) = match (&a.checkpoint, &a.method) {
        (Some(path), _) => {
            if let Some(flag) = a.fit.first_set() {
                bail!("{flag} sets up an optimisation baseline: give it with --method, not --checkpoint");
            }
            let est = a.running.apply(Estimator::load(path, model)?.bit_exact(a.bit_exact))?;
            if a.causal && !est.config.arch.causal() {
                bail!("--causal: '{}' is not a causal architecture", est.config.arch.name());
            }
            let target = SequenceTarget {
                model: &est.model,
                names: &est.config.sensors,
                fps: est.config.fps,
                checkpoint: Some(&est),
            };
            let (clips, seqs) = seqs_for(&target)?;
            let refit = if a.no_refit { None } else { crate::fit_cmd::CheckpointRefit::of(&est)? };
            let method = crate::fit_cmd::AsRun::new(&est, refit.as_ref());
            let report = empose_synth::evaluate(&method, &seqs, a.causal, smooth)?;
            let clips = if a.json { clip_scores(&method, &clips, &seqs, &report.poses)? } else { Vec::new() };
            fitted = method.fitted_share();
            let causal = a.causal || est.config.arch.causal();
            (est.config.arch.name().to_string(), est.config.sensors.len(), causal, seqs, report, clips)
        }
        (None, Some(method)) => {
            let parts = FitParts::new(method, &a.fit, model)?;
            let names = parts.rig.names.clone();
            // Motion is simulated at the rate the shipped checkpoints were trained at, so the rows compare.
            let target =
                SequenceTarget { model: &parts.model, names: &names, fps: Synthesis::default().fps, checkpoint: None };
            let (clips, seqs) = seqs_for(&target)?;
            let fitter = parts.fitter();
            let (name, report, clips) = match parts.init(&a.fit)? {
                Some(est) => {
                    let refined = empose_synth::Refined::new(&est, fitter);
                    let report = empose_synth::evaluate(&refined, &seqs, true, smooth)?;
                    let clips = if a.json { clip_scores(&refined, &clips, &seqs, &report.poses)? } else { Vec::new() };
                    fitted = Some(refined.fitted_share());
                    (format!("{}+{}", est.config.arch.name(), parts.method.name()), report, clips)
                }
                None => {
                    let report = empose_synth::evaluate(&fitter, &seqs, true, smooth)?;
                    let clips = if a.json { clip_scores(&fitter, &clips, &seqs, &report.poses)? } else { Vec::new() };
                    (parts.method.name().to_string(), report, clips)
                }
            };
            (name, names.len(), true, seqs, report, clips)
        }
        (None, None) => bail!("give --checkpoint or --method"),
    };
    let sc = &report.scores;
    // With many drops no frame may have every sensor: the paper's protocol then
    // scores nothing (null in --json), and every frame is still scored.
    let paper = sc.paper.as_ref();
    if paper.is_none() {
        eprintln!("no frame has every sensor present, so the paper's protocol scores none; all frames are scored");
    }
    let smoothed = report.smoothed.as_ref().and_then(|s| s.paper.as_ref());
    // Missing among the sensors worn: what the tracker dropped, not what was left off.
    let worn_samples = |q: &EvalSequence| match q.worn.iter().filter(|&&w| w).count() {
        0 => q.mask.len(),
        k => q.mask.len() / q.worn.len() * k,
    };
    let samples: usize = seqs.iter().map(worn_samples).sum();
    let missing = seqs.iter().map(|q| q.scoring_mask().iter().filter(|&&m| !m).count()).sum::<usize>() as f64
        / samples.max(1) as f64;
    let worn = seqs.first().map_or(sensors, |q| q.worn.iter().filter(|&&w| w).count());
    let worn = if worn == 0 { sensors } else { worn };
    if a.json {
        return crate::print_json(&json!({
            "missing_samples_frac": missing,
            "mpjpe_mm": paper.map(|p| p.mpjpe_mm), "pa_mpjpe_mm": paper.map(|p| p.pa_mpjpe_mm),
            "mpjae_deg": paper.map(|p| p.mpjae_deg), "std": paper.map(spread), "jitter": paper.map(|p| p.jitter),
            "truth_jitter": sc.truth_jitter, "frames": paper.map_or(0, |p| p.frames),
            "causal": causal, "sensors": sensors, "sensors_worn": worn, "arch": name,
            "sequences": seqs.len(), "wearers": a.wearers, "clips": clips, "frames_per_s": report.frames_per_s(),
            "fitted_frames_frac": fitted,
            "all_frames": {"mpjpe_mm": sc.all.mpjpe_mm, "pa_mpjpe_mm": sc.all.pa_mpjpe_mm, "mpjae_deg": sc.all.mpjae_deg, "std": spread(&sc.all), "frames": sc.all.frames},
            "per_joint_mm": paper.map(|p| p.per_joint.iter().map(|e| json!({"joint": e.joint, "smpl": e.smpl, "mpjpe_mm": e.mpjpe_mm})).collect::<Vec<_>>()),
            "smoothed": smoothed.map(|s| json!({"mpjpe_mm": s.mpjpe_mm, "pa_mpjpe_mm": s.pa_mpjpe_mm, "mpjae_deg": s.mpjae_deg, "std": spread(s), "jitter": s.jitter, "min_cutoff_hz": filter.min_cutoff, "beta": filter.beta})),
        }));
    }
    let worn_note = if worn < sensors { format!(", {worn} worn") } else { String::new() };
    if let Some(f) = fitted {
        println!("the refinement fitted {:.1}% of the frames", 100.0 * f);
    }
    println!(
        "{name} ({sensors} sensors{worn_note}, {}): {} sequences",
        if causal { "causal" } else { "offline, bidirectional" },
        seqs.len()
    );
    println!("{:>12} {:>16} {:>16} {:>14} {:>12}", "frames", "MPJPE", "PA-MPJPE", "MPJAE", "jitter");
    let mut rows: Vec<(&str, &Evaluation)> = paper.map(|p| ("paper", p)).into_iter().collect();
    rows.push(("all frames", &sc.all));
    if let Some(s) = smoothed {
        rows.push(("smoothed", s));
    }
    for (label, e) in rows {
        println!(
            "{label:>10} {:>7} {:>6.1} ± {:>4.1} mm {:>6.1} ± {:>4.1} mm {:>5.1} ± {:>4.1}° {:>6.0} m/s³",
            e.frames,
            e.mpjpe_mm,
            e.mpjpe_std_mm,
            e.pa_mpjpe_mm,
            e.pa_mpjpe_std_mm,
            e.mpjae_deg,
            e.mpjae_std_deg,
            e.jitter
        );
    }
    println!(
        "± is the standard deviation over frames. Jitter of the ground truth itself: {:.0} m/s³; inference: {:.0} frames/s",
        sc.truth_jitter,
        report.frames_per_s()
    );
    Ok(())
}

/// Per-frame standard deviations of an evaluation, for `--json`.
fn spread(e: &Evaluation) -> serde_json::Value {
    json!({"mpjpe_mm": e.mpjpe_std_mm, "pa_mpjpe_mm": e.pa_mpjpe_std_mm, "mpjae_deg": e.mpjae_std_deg})
}

#[derive(Args)]
pub struct InferArgs {
    /// Checkpoint directory.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Body-model .npz the checkpoint was trained on; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Sensor recording (.npz, EM-POSE layout).
    #[arg(long)]
    input: PathBuf,
    /// Output motion clip (.npz): poses, trans, betas on the body model.
    #[arg(long)]
    out: PathBuf,
    /// Calibrated subject (TOML from `empose calibrate`); default: the recording's offsets, else none.
    #[arg(long)]
    subject: Option<PathBuf>,
    /// Run frame by frame with the state carried.
    #[arg(long)]
    causal: bool,
    /// Offline: the streaming arithmetic frame by frame, bit-identical to
    /// --causal (slower); default: blocks of frames through matrix products,
    /// equal to it up to rounding.
    #[arg(long, conflicts_with = "causal")]
    bit_exact: bool,
    #[command(flatten)]
    running: RunOptions,
    /// Leave out the checkpoint's refit: the learned estimate alone, as `stream` gives it.
    #[arg(long)]
    no_refit: bool,
    /// Smooth the poses causally (One-Euro filter, default parameters).
    #[arg(long)]
    smooth: bool,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

/// How a checkpoint runs over a whole recording.
#[derive(Clone, Copy, Default)]
pub struct RecordingRun {
    /// Offline: the streaming arithmetic frame by frame.
    pub bit_exact: bool,
    /// The weights' storage, the shape, the learned steps.
    pub running: RunOptions,
    /// Leave out the checkpoint's refit.
    pub no_refit: bool,
}

/// A recording's poses as [`estimate_recording`] made them.
pub struct EstimatedRecording {
    /// The estimator that ran.
    pub est: Estimator,
    /// One pose per recorded frame.
    pub poses: Vec<Pose>,
    /// The recording, at the frames the poses are of.
    pub recording: Recording,
    /// Their frame rate.
    pub fps: f64,
    /// With the checkpoint's refit: the share of frames fitted.
    pub fitted: Option<f64>,
}

/// Poses estimated from a sensor recording by a checkpoint (offline or causal,
/// refined where its config.json sets a refit, optionally smoothed).
pub fn estimate_recording(
    checkpoint: &Path,
    model: BodyModel,
    input: &Path,
    subject: Option<&Path>,
    causal: bool,
    smooth: bool,
    how: RecordingRun,
) -> Result<EstimatedRecording> {
    let est = how.running.apply(Estimator::load(checkpoint, model)?.bit_exact(how.bit_exact))?;
    let names = est.config.sensors.clone();
    let recorded = crate::open_recording(input)?;
    let rate = checkpoint_rate(&recorded, &est, input)?;
    let run = rate.apply(&recorded);
    let empose_synth::SensorInputs { readings, mask, .. } =
        empose_synth::sensor_inputs(&run, &names, est.config.any_subset())
            .with_context(|| input.display().to_string())?;
    let offsets = match subject {
        Some(p) => Subject::from_file(p)?.mean_offsets(&names)?,
        None => empose_synth::calibrated_offsets(&run, &names),
    };
    let refit = if how.no_refit { None } else { crate::fit_cmd::CheckpointRefit::of(&est)? };
    let method = crate::fit_cmd::AsRun::new(&est, refit.as_ref());
    let mut poses = empose_synth::PoseMethod::poses(&method, &readings, &mask, &offsets, causal)?;
    let fitted = method.fitted_share();
    if smooth {
        poses = PoseSmoother::smooth(OneEuro::default(), rate.fps, &poses);
    }
    // The output is at the recorded frames: every step-th pose of an upsampled run.
    let step = rate.step();
    let poses: Vec<Pose> = if step > 1 { poses.into_iter().step_by(step).collect() } else { poses };
    let shown = match rate.change {
        RateChange::Decimated(_) => run.into_owned(),
        _ => {
            drop(run);
            recorded
        }
    };
    Ok(EstimatedRecording { est, poses, recording: shown, fps: rate.fps / step as f64, fitted })
}

/// Estimated poses as a motion clip on `model` (shape: the mean over frames).
pub fn clip_of(model: &BodyModel, poses: &[Pose], fps: f64, source: String) -> MotionClip {
    let mut betas = vec![0.0; model.shape_dims];
    for p in poses {
        for (b, v) in betas.iter_mut().zip(&p.betas) {
            *b += v / poses.len().max(1) as f64;
        }
    }
    MotionClip {
        joint_names: model.joint_names.clone(),
        poses: poses.iter().flat_map(|p| p.rotations.iter().copied()).collect(),
        trans: poses.iter().map(|p| p.trans).collect::<Vec<Vec3>>(),
        betas,
        fps,
        source,
        retarget_deg: None,
        retarget_check: None,
    }
}

pub fn infer(a: &InferArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    let start = Instant::now();
    let EstimatedRecording { est, poses, fps, fitted, .. } = estimate_recording(
        &a.checkpoint,
        BodyModel::load_or_default(a.model.as_deref())?,
        &a.input,
        a.subject.as_deref(),
        a.causal,
        a.smooth,
        RecordingRun { bit_exact: a.bit_exact, running: a.running, no_refit: a.no_refit },
    )?;
    let seconds = start.elapsed().as_secs_f64();
    let source =
        format!("estimated by {} ({}) from {}", est.config.arch.name(), a.checkpoint.display(), a.input.display());
    let clip = clip_of(&est.model, &poses, fps, source);
    clip.write(&a.out)?;
    if a.json {
        return crate::print_json(
            &json!({"out": a.out.display().to_string(), "frames": poses.len(), "frames_per_s": poses.len() as f64 / seconds.max(1e-9), "causal": a.causal, "fitted_frames_frac": fitted}),
        );
    }
    let refit = fitted.map_or(String::new(), |f| format!(", refitted: {:.1}% of the frames fitted", 100.0 * f));
    eprintln!(
        "wrote {} ({} frames, {:.0} frames/s{refit})",
        a.out.display(),
        poses.len(),
        poses.len() as f64 / seconds.max(1e-9)
    );
    Ok(())
}
