//! `empose`: reconstruct full-body pose and shape from body-worn EM trackers.
//! This binary is thin: argument parsing, progress and printing over the crates.
#![forbid(unsafe_code)]

mod bench;
mod bench_model;
mod bench_stream;
mod body_cmd;
mod demo;
mod em_cmd;
mod fit_cmd;
mod model_cmd;
mod motion_cmd;
mod render_cmd;
mod sensors_cmd;
mod stream_cmd;
#[cfg(feature = "train")]
mod train_cmd;

use std::path::PathBuf;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "empose", version, about = "Full-body pose and shape from sparse 6-DoF EM trackers (EM-POSE)")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Body model: facts and posed-mesh export.
    Body {
        #[command(subcommand)]
        command: BodyCommand,
    },
    /// Motion data: import (BVH, retargeted), inspect.
    Motion {
        #[command(subcommand)]
        command: MotionCommand,
    },
    /// Virtual sensors on the body model.
    Sensors {
        #[command(subcommand)]
        command: SensorsCommand,
    },
    /// The main job on embedded defaults: the demo walk through the simulated EM tracker into the shipped LGD-RNN models (12 and 6 sensors), with the EM-POSE metrics.
    Demo {
        /// Print one JSON object on stdout.
        #[arg(long)]
        json: bool,
        /// Also write every 10th frame, estimated and true, as OBJ (body + sensor boxes) into this folder.
        #[arg(long)]
        obj_dir: Option<PathBuf>,
        /// Seed of the subject and the EM noise.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Overwrite OBJ files already in --obj-dir.
        #[arg(long)]
        force: bool,
    },
    /// Draw a clip, or an estimate next to its truth, as a PNG contact sheet or an animated GIF (front and side).
    Render(render_cmd::RenderArgs),
    /// Draw a chart (lines against a swept quantity, or bars per category) from its JSON as a PNG.
    Plot(render_cmd::PlotArgs),
    /// Synthesise a sensor recording from a motion clip (ideal, or through the EM physics with --em).
    Simulate(em_cmd::SimulateArgs),
    /// Estimate a subject's sensor offsets from a calibration recording with reference poses.
    Calibrate(em_cmd::CalibrateArgs),
    /// Sensor accuracy (paper Sec. 6.1): align two tracks, per-sensor median errors.
    Accuracy(em_cmd::AccuracyArgs),
    /// Train an estimator on synthetic sensors (needs a build with --features train).
    #[cfg(feature = "train")]
    Train(train_cmd::TrainArgs),
    /// Train an estimator (this build has no training: see the message).
    #[cfg(not(feature = "train"))]
    #[command(disable_help_flag = true)]
    Train {
        #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
        args: Vec<String>,
    },
    /// Evaluate a checkpoint on recordings with ground truth (MPJPE, PA-MPJPE, MPJAE, jitter).
    Eval(model_cmd::EvalArgs),
    /// Estimate poses from a sensor recording; writes a motion clip.
    Infer(model_cmd::InferArgs),
    /// Run the estimator live: sensor packets in over UDP or TCP, poses out on a WebSocket (docs/stream.md).
    Stream(stream_cmd::StreamArgs),
    /// Send a recording as a tracker would, with network faults on demand (loss, outages, reordering, jitter).
    Replay(stream_cmd::ReplayArgs),
    /// Fit the body to a recording frame by frame (optimisation baseline, paper Table 1: pos-ori or pos-only).
    Fit(fit_cmd::FitArgs),
    /// Learn the pose prior of `fit` (a Gaussian mixture over joint rotations) from a motion directory's train split.
    Prior(fit_cmd::PriorArgs),
    /// Throughput and latency; without a subcommand, the estimator (and in a training build, training) benchmarks.
    Bench {
        #[command(subcommand)]
        command: Option<BenchCommand>,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum BodyCommand {
    /// Counts, joints, shape dimensions and height of a body model.
    Info {
        /// Body-model .npz (SMPL layout); default: the embedded open model.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Write a posed mesh with the sensors marked, as Wavefront OBJ.
    Export(body_cmd::ExportArgs),
}

#[derive(Subcommand)]
enum MotionCommand {
    /// Retarget BVH files onto the body model and write motion clips (.npz).
    Import(motion_cmd::ImportArgs),
    /// Write a clip as BVH on the body model's skeleton, or as OBJ frames.
    Export(motion_cmd::ExportArgs),
    /// Print a joint map's `[reference]` rotations derived from a frame where the actor stands naturally.
    Reference(motion_cmd::ReferenceArgs),
    /// Write the calibration sequence (paper Sec. 4.1: a T-pose, then head and limb rotations) as a clip.
    Calibration {
        /// Output clip (.npz).
        #[arg(long)]
        out: PathBuf,
        /// Length, seconds (the first half second is the T-pose).
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
        /// Body-model .npz; default: the embedded open model.
        #[arg(long)]
        model: Option<PathBuf>,
        /// Overwrite an existing output.
        #[arg(long)]
        force: bool,
    },
    /// Frames, fps, duration, joints and source of a motion clip.
    Info {
        /// Motion clip .npz.
        file: PathBuf,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
}

#[derive(Subcommand)]
enum SensorsCommand {
    /// Sensor positions and frames at the rest pose, mean shape, zero offsets.
    Show {
        /// 6, 12 or a placement TOML file.
        #[arg(long, default_value = "12")]
        preset: String,
        #[arg(long)]
        model: Option<PathBuf>,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Write a random plausible subject (how one person wears the sensors) as a subject TOML.
    Subject {
        /// Seed of the draw: the same seed gives the same subject.
        #[arg(long)]
        seed: u64,
        /// 6, 12 or a placement TOML file: the sensors the subject wears.
        #[arg(long, default_value = "12")]
        sensors: String,
        /// Output subject TOML.
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        model: Option<PathBuf>,
        /// Overwrite an existing output.
        #[arg(long)]
        force: bool,
    },
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Estimator speed: offline frames/s (one thread and all), causal per-frame latency (median,
    /// p99), and with --streams many causal streams at once.
    Infer {
        /// Checkpoint directory; default: the shipped lgd-rnn for 12 sensors.
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// Frames (at most the demo clip's).
        #[arg(long, default_value_t = 600)]
        frames: usize,
        /// Also run this many causal streams at once on all cores (repeatable or
        /// comma-separated, e.g. `--streams 1,4,16,64`): frames/s in all and each
        /// stream's latency.
        #[arg(long, value_delimiter = ',')]
        streams: Vec<usize>,
        /// Hold the weights in int8 with a scale per row and 64 columns.
        #[arg(long)]
        int8: bool,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// The live path: the shipped 12-sensor model's sensors at 120 Hz over loopback to it (int8, as `stream`), poses
    /// timed on a WebSocket client (end to end, median and p99), clean and with 20% loss and outages.
    Stream {
        /// Seconds of each run.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Serve this checkpoint directory instead of the shipped 12-sensor model (its own sensors are replayed).
        #[arg(long)]
        checkpoint: Option<PathBuf>,
        /// The model's weights as stored (f16), as `stream --f16`; default: int8, as `stream`.
        #[arg(long)]
        f16: bool,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Training frames/s of LGD-RNN, 12 sensors, authors' size and shipped size.
    #[cfg(feature = "train")]
    Train {
        #[arg(long, default_value_t = 10)]
        steps: usize,
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// cpu, cuda or cuda:N: where tch runs the networks.
        #[arg(long, default_value = "cpu")]
        device: String,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Speed of the EM simulation incl. the solver, 12 sensors at 120 Hz, one thread, as a multiple of real time.
    Em {
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
    /// Frames/s of L_r + gradient (Eq. 6) for 12 sensors, one thread and all threads.
    Body {
        /// Frames per timed pass.
        #[arg(long, default_value_t = 20000)]
        frames: usize,
        /// Print one JSON object on stdout (progress and logs go to stderr).
        #[arg(long)]
        json: bool,
    },
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Body { command: BodyCommand::Info { model, json } } => body_cmd::info(model.as_deref(), json),
        Command::Body { command: BodyCommand::Export(args) } => body_cmd::export(&args),
        Command::Render(args) => render_cmd::render(&args),
        Command::Plot(args) => render_cmd::plot(&args),
        Command::Motion { command: MotionCommand::Import(args) } => motion_cmd::import(&args),
        Command::Motion { command: MotionCommand::Export(args) } => motion_cmd::export(&args),
        Command::Motion { command: MotionCommand::Reference(args) } => motion_cmd::reference(&args),
        Command::Motion { command: MotionCommand::Info { file, json } } => motion_cmd::info(&file, json),
        Command::Motion { command: MotionCommand::Calibration { out, seconds, model, force } } => {
            motion_cmd::calibration(&out, seconds, model.as_deref(), force)
        }
        Command::Sensors { command: SensorsCommand::Subject { seed, sensors, out, model, force } } => {
            sensors_cmd::subject(seed, &sensors, &out, model.as_deref(), force)
        }
        Command::Sensors { command: SensorsCommand::Show { preset, model, json } } => {
            sensors_cmd::show(&preset, model.as_deref(), json)
        }
        Command::Simulate(args) => em_cmd::simulate(&args),
        Command::Accuracy(args) => em_cmd::accuracy(&args),
        Command::Calibrate(args) => em_cmd::calibrate(&args),
        #[cfg(feature = "train")]
        Command::Train(args) => train_cmd::train(&args),
        #[cfg(not(feature = "train"))]
        Command::Train { .. } => Err(anyhow::anyhow!(
            "this empose was built without training; build the training binary with \
             `source <(scripts/install-libtorch.sh --env) && cargo build --release -p empose-cli --features train` \
             (it installs libtorch from PyPI; see README)"
        )),
        Command::Eval(args) => model_cmd::eval(&args),
        Command::Infer(args) => model_cmd::infer(&args),
        Command::Stream(args) => stream_cmd::stream(&args),
        Command::Replay(args) => stream_cmd::replay(&args),
        Command::Fit(args) => fit_cmd::fit(&args),
        Command::Prior(args) => fit_cmd::prior(&args),
        Command::Bench { command: None, json } => bench_model::all(json),
        Command::Demo { json, obj_dir, seed, force } => demo::run(json, obj_dir.map(|d| (d, force)), seed),
        Command::Bench { command: Some(BenchCommand::Body { frames, json }), .. } => bench::body(frames, json),
        Command::Bench { command: Some(BenchCommand::Em { json }), .. } => bench::em(json),
        Command::Bench { command: Some(BenchCommand::Infer { checkpoint, frames, streams, int8, json }), .. } => {
            bench_model::infer(checkpoint.as_deref(), frames, &streams, int8, json)
        }
        Command::Bench { command: Some(BenchCommand::Stream { seconds, checkpoint, f16, json }), .. } => {
            bench_stream::stream(seconds, !f16, checkpoint.as_deref(), json)
        }
        #[cfg(feature = "train")]
        Command::Bench { command: Some(BenchCommand::Train { steps, threads, device, json }), .. } => {
            bench_model::train(steps, threads, &device, json)
        }
    };
    if let Err(e) = result {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}

/// Whether `path` is a stream recording (`stream --record`) rather than an `.npz`.
pub(crate) fn is_stream_record(path: &std::path::Path) -> bool {
    use std::io::Read;
    let mut head = vec![0u8; empose_stream::record::MAGIC.len()];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut head)).is_ok()
        && empose_stream::record::is_stream_record(&head)
}

/// A sensor recording: an `.npz` (empose or EM-POSE layout) or a stream recording
/// (`stream --record`), whose cut-short end, if any, is reported on stderr.
pub(crate) fn open_recording(path: &std::path::Path) -> anyhow::Result<empose_sensors::Recording> {
    if !is_stream_record(path) {
        return Ok(empose_sensors::Recording::open(path)?);
    }
    let read = empose_stream::record::read(path)?;
    if let Some(why) = &read.stopped {
        eprintln!("{}: read {} packets; stopped at {why} (the end a crash cut short)", path.display(), read.packets);
    }
    Ok(read.recording)
}

/// Prints a serialisable value as one JSON object on stdout.
pub(crate) fn print_json(value: &serde_json::Value) -> anyhow::Result<()> {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    match writeln!(out, "{}", serde_json::to_string(value)?) {
        // A reader that stopped early (`| head`) is not an error of ours.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => Ok(other?),
    }
}
