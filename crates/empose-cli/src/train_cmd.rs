//! `empose train` (built with `--features train`, which needs libtorch).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;

#[derive(Args)]
pub struct TrainArgs {
    /// lgd-rnn, lgd, birnn or resnet.
    #[arg(long, default_value = "lgd-rnn")]
    arch: String,
    /// 6 or 12.
    #[arg(long, default_value = "12")]
    sensors: String,
    /// Motion directory with manifest.json (`empose motion import ... --out DIR`).
    #[arg(long)]
    data: PathBuf,
    /// Output directory: checkpoint, resumable state, log.csv.
    #[arg(long)]
    out: PathBuf,
    /// Optimiser steps.
    #[arg(long, conflicts_with = "epochs")]
    steps: Option<usize>,
    /// Epochs: passes over the training frames (steps = epochs x frames / (batch x window)).
    #[arg(long)]
    epochs: Option<f64>,
    /// Simulate the EM tracker (physics, noise, drops) for the training sensors.
    #[arg(long)]
    em: bool,
    /// Continue the run in --out.
    #[arg(long)]
    resume: bool,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// LSTM hidden size (authors: 512).
    #[arg(long)]
    rnn_hidden: Option<usize>,
    /// LGD MLP width (authors: 512).
    #[arg(long)]
    mlp_hidden: Option<usize>,
    /// LGD iterations N (authors: 4 for 12 sensors, 2 for 6).
    #[arg(long)]
    iterations: Option<usize>,
    /// BiRNN / ResNet width (authors: 1024).
    #[arg(long)]
    baseline_hidden: Option<usize>,
    /// Windows per batch.
    #[arg(long)]
    batch: Option<usize>,
    /// Learning rate (authors: 1e-3 for 12 sensors, 5e-4 for 6).
    #[arg(long)]
    lr: Option<f64>,
    /// Rotation reference of the inputs: smoothed (default), every-frame, or first-frame (the authors').
    #[arg(long, default_value = "smoothed")]
    reference: String,
    /// Positions only (ablation).
    #[arg(long, conflicts_with = "ori_only")]
    pos_only: bool,
    /// Orientations only (ablation).
    #[arg(long)]
    ori_only: bool,
    /// Train without subject offsets: sensors on the skin (ablation; the
    /// calibrated offsets are still taken out at inference).
    #[arg(long)]
    no_offsets: bool,
    /// What training and the checkpoint model of the offsets: full, no-t
    /// (translations zero, Table 3) or no-rt (on the skin, raw readings in).
    #[arg(long, default_value = "full", conflicts_with = "no_offsets")]
    offsets: String,
    /// Subject TOML files whose offsets training draws, one per sequence (paper
    /// Table 4: known participants); default: a new random subject every sequence.
    #[arg(long, num_args = 1.., conflicts_with = "no_offsets")]
    subjects: Vec<std::path::PathBuf>,
    /// Validate every N steps.
    #[arg(long, default_value_t = 1000)]
    validate_every: usize,
    /// Validation clips.
    #[arg(long, default_value_t = 24)]
    validation_clips: usize,
    /// Checkpoint every N steps.
    #[arg(long, default_value_t = 200)]
    checkpoint_every: usize,
    /// Store inference weights as f16.
    #[arg(long)]
    f16: bool,
    /// Weight of the joint-acceleration loss against the truth's over each window
    /// (0: the authors' loss; it makes the raw estimate smooth, docs/estimator.md).
    #[arg(long, default_value_t = 0.0)]
    acc_weight: f64,
    /// End LGD-RNN in the temporal gate: the estimator's own learned smoothing
    /// (docs/estimator.md); may be added when resuming a run without it.
    #[arg(long)]
    gate: bool,
    /// Augmentation: draw half the windows from left/right mirrored motion.
    #[arg(long)]
    mirror: bool,
    /// Augmentation: play motion at a random speed in [1/W, W] (1: off).
    #[arg(long, default_value_t = 1.0)]
    time_warp: f64,
    /// Augmentation: sensors slip on the skin by up to this much over a window,
    /// mm (standard deviation per axis).
    #[arg(long, default_value_t = 0.0)]
    slip_mm: f64,
    /// Augmentation: sensors turn on the skin by this much over a window, degrees.
    #[arg(long, default_value_t = 0.0)]
    slip_deg: f64,
    /// Augmentation: poses beyond the motion's own, every joint that moves a
    /// sensor turned by a random rotation of up to this standard deviation per axis (degrees;
    /// scaled per sequence by a uniform draw in [0, 1]), drifting over the
    /// window and moved back into its anatomical limits (0: off).
    #[arg(long, default_value_t = 0.0)]
    pose_deg: f64,
    /// Augmentation: this share of the windows move their arms (both collars and
    /// all below them) as another training window does, the rest of the body its own (0: off).
    #[arg(long, default_value_t = 0.0)]
    arm_swap: f64,
    /// With --arm-swap and --drops: windows given another window's arms lose no
    /// samples beyond the tracker's own, and the others take the lossy half, so
    /// that a missing sensor is learned on bodies whose limbs move together.
    #[arg(long)]
    arm_swap_intact: bool,
    /// Augmentation: each sequence wears a random subset of at least this many of
    /// the sensors (the anchor among them; a quarter keep all, a share the
    /// 6-sensor preset, see --subsets-preset-share): one model for any sensor set (0: off).
    #[arg(long, default_value_t = 0)]
    subsets: usize,
    /// With --subsets: the share of the sequences that wear the 6-sensor preset
    /// (a quarter wear all, the rest a random subset).
    #[arg(long, default_value_t = 0.25)]
    subsets_preset_share: f64,
    /// Augmentation (with --em): half the sequences lose a share of their sensor
    /// samples drawn uniformly in [0, F], in the tracker's bursts (0: off).
    #[arg(long, default_value_t = 0.0)]
    drops: f64,
    /// With --drops: each lossy sequence's bursts last on average a time drawn
    /// log-uniformly from the tracker's own (50 ms) up to this many milliseconds,
    /// so that sensors lost for a while are trained on (0: the tracker's).
    #[arg(long, default_value_t = 0.0)]
    drop_burst_ms: f64,
    /// Far-off starts: half the windows begin the learned steps from the
    /// initial estimate with every joint turned by a random rotation of up to
    /// this standard deviation per axis (degrees; scaled per window by a
    /// uniform draw in [0, 1]; the RNN is not trained through those windows), so the
    /// steps learn to correct large errors (0: off; measured at 8° and 20°, it did not
    /// help: docs/estimator.md, "Far-off starts").
    #[arg(long, default_value_t = 0.0)]
    init_noise_deg: f64,
    /// Start from this checkpoint's weights (a fine-tune of the same network;
    /// the optimiser starts afresh). The run records it: a --resume gives it again,
    /// and then the weights come from the run's own state.
    #[arg(long)]
    init_from: Option<PathBuf>,
    /// Train (and validate) on these datasets of the manifest only (repeatable;
    /// default: all), e.g. `--dataset bandai-namco` for a cross-dataset check.
    #[arg(long = "dataset")]
    datasets: Vec<String>,
    /// Standard deviation of the random body shapes (1: the shape space's own).
    #[arg(long, default_value_t = 1.0)]
    shape_sigma: f64,
    /// What training leaves out of the motion outside the anatomical limits:
    /// `frames` (every window that holds such a frame, from every clip) or
    /// `clips` (the import's quarantined clips whole, the others whole: the
    /// rule before imports recorded the frames).
    #[arg(long, default_value = "frames")]
    quarantine: String,
    /// Joints moved into their anatomical limits on the frames that would be
    /// left out, comma-separated (`feet`: both feet and toes, whose violations
    /// in the CMU conversion are the source's and read by no sensor); a frame
    /// is left out only if another joint stays outside.
    #[arg(long, value_delimiter = ',')]
    clamp_joints: Vec<String>,
    /// Threads (torch and rayon); default: all cores.
    #[arg(long)]
    threads: Option<usize>,
    /// Where tch runs the networks: cpu, cuda or cuda:N (CUDA needs
    /// `scripts/install-libtorch.sh --cuda`); the data and the analytic terms stay on the CPU.
    #[arg(long, default_value = "cpu")]
    device: String,
    /// Overwrite an existing run in --out.
    #[arg(long)]
    force: bool,
    /// Body-model .npz to train on; default: the embedded open model.
    #[arg(long)]
    model: Option<std::path::PathBuf>,
}

/// The training options the flags ask for: the authors' settings for the
/// architecture and sensors, with every flag given applied and checked.
fn options(a: &TrainArgs, model: &empose_body::BodyModel) -> Result<empose_train::TrainOptions> {
    use empose_model::{Arch, Reference};
    let arch = Arch::parse(&a.arch)
        .ok_or_else(|| anyhow::anyhow!("--arch: '{}' is not lgd-rnn, lgd, birnn or resnet", a.arch))?;
    let placement = empose_sensors::Placement::preset(&a.sensors, model)?;
    let mut o = empose_train::TrainOptions::authors(arch, placement.names());
    o.seed = a.seed;
    o.em = a.em;
    o.offsets = !a.no_offsets;
    o.offset_model = empose_model::OffsetModel::parse(&a.offsets)
        .ok_or_else(|| anyhow::anyhow!("--offsets: '{}' is not full, no-t or no-rt", a.offsets))?;
    o.subjects = a.subjects.iter().map(|p| empose_sensors::Subject::from_file(p)).collect::<Result<_, _>>()?;
    for (s, path) in o.subjects.iter().zip(&a.subjects) {
        s.mean_offsets(&o.sensors).with_context(|| format!("--subjects {}", path.display()))?;
    }
    o.f16 = a.f16;
    o.validate_every = a.validate_every;
    o.validation_clips = a.validation_clips;
    o.reference = match a.reference.as_str() {
        "smoothed" => Reference::Smoothed,
        "every-frame" => Reference::EveryFrame,
        "first-frame" => Reference::FirstFrame,
        other => bail!("--reference: '{other}' is not smoothed, every-frame or first-frame"),
    };
    o.inputs.positions = !a.ori_only;
    o.inputs.orientations = !a.pos_only;
    if let Some(h) = a.rnn_hidden {
        o.sizes.rnn_hidden = h;
    }
    if let Some(h) = a.mlp_hidden {
        o.sizes.mlp_hidden = h;
    }
    if a.gate && arch != Arch::LgdRnn {
        bail!("--gate needs --arch lgd-rnn (the gate reads the RNN's state)");
    }
    o.sizes.gate = a.gate;
    if let Some(n) = a.iterations {
        o.sizes.iterations = n;
    }
    if let Some(h) = a.baseline_hidden {
        o.sizes.birnn_hidden = h;
        o.sizes.resnet_hidden = h;
    }
    if let Some(b) = a.batch {
        o.batch = b;
    }
    if let Some(lr) = a.lr {
        o.lr = lr;
    }
    if !(a.acc_weight.is_finite() && a.acc_weight >= 0.0) {
        bail!("--acc-weight must be zero or positive, found {}", a.acc_weight);
    }
    o.weights.acc = a.acc_weight;
    for (flag, v, min) in [
        ("--time-warp", a.time_warp, 1.0),
        ("--slip-mm", a.slip_mm, 0.0),
        ("--slip-deg", a.slip_deg, 0.0),
        ("--pose-deg", a.pose_deg, 0.0),
        ("--init-noise-deg", a.init_noise_deg, 0.0),
        ("--shape-sigma", a.shape_sigma, 0.0),
    ] {
        if !(v.is_finite() && v >= min) {
            bail!("{flag} must be at least {min}, found {v}");
        }
    }
    o.shape_sigma = a.shape_sigma;
    o.init_noise = a.init_noise_deg.to_radians();
    if a.init_noise_deg > 0.0 && !arch.uses_lgd() {
        bail!("--init-noise-deg moves where the learned steps set out: it needs --arch lgd-rnn or lgd");
    }
    o.datasets = a.datasets.clone();
    o.quarantine = match a.quarantine.as_str() {
        "frames" => empose_motion::manifest::Quarantine::Frames,
        "clips" => empose_motion::manifest::Quarantine::Clips,
        other => bail!("--quarantine must be 'frames' or 'clips', found '{other}'"),
    };
    o.clamp_joints = a
        .clamp_joints
        .iter()
        .flat_map(|n| match n.as_str() {
            "feet" => ["LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase"].map(String::from).to_vec(),
            _ => vec![n.clone()],
        })
        .collect();
    if !o.clamp_joints.is_empty() && o.quarantine == empose_motion::manifest::Quarantine::Clips {
        bail!("--clamp-joints acts on the frames `--quarantine frames` leaves out; with `--quarantine clips` it would change nothing");
    }
    o.augment = empose_synth::Augment {
        mirror: a.mirror,
        time_warp: a.time_warp,
        slip: (a.slip_mm / 1000.0, a.slip_deg.to_radians()),
        subsets: a.subsets,
        preset_share: a.subsets_preset_share,
        pose: a.pose_deg.to_radians(),
        drops: a.drops,
        drop_burst_ms: a.drop_burst_ms,
        arm_swap: a.arm_swap,
        arm_swap_intact: a.arm_swap_intact,
    };
    if a.arm_swap_intact && (a.arm_swap == 0.0 || a.drops == 0.0) {
        bail!(
            "--arm-swap-intact keeps the swapped windows' samples from --drops: it needs both --arm-swap and --drops"
        );
    }
    if !(0.0..=1.0).contains(&a.arm_swap) {
        bail!("--arm-swap must be a share of the windows from 0 to 1, found {}", a.arm_swap);
    }
    if !(0.0..=0.9).contains(&a.drops) {
        bail!("--drops must be a share of the samples from 0 to 0.9, found {}", a.drops);
    }
    if a.drops > 0.0 && !o.em {
        bail!("--drops raises the EM tracker's packet loss: it needs --em");
    }
    if !(0.0..=60_000.0).contains(&a.drop_burst_ms) || (a.drop_burst_ms > 0.0 && a.drops == 0.0) {
        bail!("--drop-burst-ms must be from 0 to 60000 ms and needs --drops, found {}", a.drop_burst_ms);
    }
    if !(0.0..=0.75).contains(&a.subsets_preset_share) {
        bail!(
            "--subsets-preset-share must be 0 to 0.75 (a quarter of the sequences wear every sensor), found {}",
            a.subsets_preset_share
        );
    }
    if a.subsets > o.sensors.len() {
        bail!("--subsets {} asks for more sensors than the {} trained", a.subsets, o.sensors.len());
    }
    o.init_from = a.init_from.as_ref().map(|p| p.display().to_string());
    // Steps from epochs need the frame count, known once the clips are loaded.
    o.steps = a.steps.unwrap_or(1000);
    Ok(o)
}

pub fn train(a: &TrainArgs) -> Result<()> {
    let model = empose_body::BodyModel::load_or_default(a.model.as_deref())?;
    let o = options(a, &model)?;
    let arch = o.arch;
    let device = empose_train::parse_device(&a.device)?;
    empose_train::device::ensure_available(device)?;
    if let Some(t) = a.threads {
        tch::set_num_threads(t as i32);
        let _ = rayon::ThreadPoolBuilder::new().num_threads(t).build_global();
    }
    let state = a.out.join("state.json");
    if state.exists() && !a.resume && !a.force {
        bail!("{} holds a run; pass --resume to continue it or --force to start over", a.out.display());
    }
    eprintln!("loading clips from {}", a.data.display());
    let mut trainer = empose_train::Trainer::new(o.clone(), &a.data, model)?;
    if let Some(e) = a.epochs {
        let frames = trainer.data.train_frames();
        let steps = (e * frames as f64 / (o.batch * o.window) as f64).ceil() as usize;
        trainer.data.options.steps = steps.max(1);
        trainer.data.config.training = serde_json::to_value(&trainer.data.options)?;
    }
    if let (Some(dir), false) = (&a.init_from, a.resume && state.exists()) {
        trainer.init_from(dir).with_context(|| format!("--init-from {}", dir.display()))?;
        eprintln!("starting from the weights of {}", dir.display());
    }
    if a.resume && state.exists() {
        for d in [a.out.clone(), a.out.join("best")].iter().filter(|d| d.is_dir()) {
            let n = empose_io::remove_stale_temporaries(d)?;
            if n > 0 {
                eprintln!("removed {n} temporary files of interrupted writes in {}", d.display());
            }
        }
        trainer.load_state(&a.out)?;
        eprintln!("resuming at step {}", trainer.step);
    }
    trainer.set_device(device)?;
    eprintln!(
        "{} for {} sensors: {} parameters, {} training frames, {} steps of {} x {} frames",
        arch.name(),
        trainer.data.options.sensors.len(),
        trainer.parameter_count(),
        trainer.data.train_frames(),
        trainer.data.options.steps,
        trainer.data.options.batch,
        trainer.data.options.window
    );
    trainer.run(&a.out, a.checkpoint_every)?;
    eprintln!("checkpoint in {}", a.out.display());
    Ok(())
}
