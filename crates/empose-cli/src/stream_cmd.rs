//! `empose stream` (sensor packets in, poses out on a WebSocket) and `empose
//! replay` (a recording sent as a tracker would, with network faults): docs/stream.md.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use serde_json::json;

use empose_body::BodyModel;
use empose_sensors::Subject;
use empose_stream::replay::{frames_of, schedule, send};
use empose_stream::{AssemblerSettings, Endpoint, Faults, SensorSample, ServerSettings};

/// The estimator as a live stream runs it by default: as many learned steps on complete frames
/// as on the others (`complete_iterations` left out), which keeps the stream's p99 latency
/// under 2 ms where the extra steps took it past (docs/stream.md, "More steps on complete frames").
pub fn live(est: empose_model::Estimator) -> Result<empose_model::Estimator> {
    let steps = est.config.inference_steps();
    Ok(est.lgd_steps_at_inference(steps)?)
}

#[derive(Args)]
pub struct StreamArgs {
    /// Checkpoint directory (its sensor list gives the packets' sensor ids: id i is its i-th
    /// sensor); default: the shipped 12-sensor LGD-RNN (embedded).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Calibrated subject (TOML from `empose calibrate`); default: no offsets.
    #[arg(long)]
    subject: Option<PathBuf>,
    /// Use the calibration of the demo recording's subject instead (the one `replay --demo
    /// --seed SEED` sends; SEED defaults to 0).
    #[arg(long, value_name = "SEED", num_args = 0..=1, default_missing_value = "0", conflicts_with = "subject")]
    demo_subject: Option<u64>,
    #[command(flatten)]
    running: crate::model_cmd::RunOptions,
    /// Run the weights as stored (f16 in the shipped models) instead of in int8, the stream's default: the poses
    /// `infer` gives without `--int8`, taking about 1.5x the time per frame (docs/stream.md).
    #[arg(long, conflicts_with = "int8")]
    f16: bool,
    /// Also run the checkpoint's extra learned steps on frames where every sensor is present
    /// (`complete_iterations`), as `infer` does; the stream leaves them out by default, for they
    /// cost it 0.3 ms of a p99 latency it holds under 2 ms (docs/stream.md).
    #[arg(long, conflicts_with = "lgd_steps")]
    complete_steps: bool,
    /// Body-model .npz the checkpoint was trained on; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Where sensor packets come in: udp://HOST:PORT or tcp://HOST:PORT.
    #[arg(long)]
    listen: String,
    /// WebSocket endpoint for the poses, HOST:PORT (JSON; `?format=binary` in the URL for binary).
    #[arg(long)]
    ws: Option<String>,
    /// Serve the browser viewer on HOST:PORT (http://HOST:PORT/): the body, the sensors,
    /// frames/s and latency (opens a WebSocket on a free port when --ws is not given).
    #[arg(long)]
    view: Option<String>,
    /// Send every pose as VMC over OSC (Unity humanoid bones) to udp://HOST:PORT.
    #[arg(long)]
    vmc: Option<String>,
    /// Frames a newer complete frame may be ahead before an incomplete one is sent on masked
    /// (0: at once, the least latency; more puts reordered packets back in order).
    #[arg(long, default_value_t = 0)]
    reorder_window: u32,
    /// The longest a frame waits for its missing packets, milliseconds.
    #[arg(long, default_value_t = 20.0)]
    max_wait_ms: f64,
    /// Poses a WebSocket client may fall behind before it loses frames (counted and reported to it).
    #[arg(long, default_value_t = 256)]
    client_queue: usize,
    /// Append every packet that arrives to this new file, as it arrives (a crash loses at most
    /// half a second); `infer`, `fit` and `replay` read it.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    seconds: Option<f64>,
    /// Print the final figures as one JSON object on stdout (logs go to stderr).
    #[arg(long)]
    json: bool,
}

pub fn stream(a: &StreamArgs) -> Result<()> {
    let listen = Endpoint::parse(&a.listen).map_err(|e| anyhow!("--listen {e}"))?;
    let ws =
        a.ws.as_deref().map(|s| s.parse().map_err(|e| anyhow!("--ws '{s}': expected HOST:PORT ({e})"))).transpose()?;
    if !(a.max_wait_ms >= 0.0 && a.max_wait_ms.is_finite()) || a.seconds.is_some_and(|s| s.is_nan() || s <= 0.0) {
        bail!("--max-wait-ms must be >= 0 and --seconds > 0");
    }
    let view = a
        .view
        .as_deref()
        .map(|s| s.parse().map_err(|e| anyhow!("--view '{s}': expected HOST:PORT ({e})")))
        .transpose()?;
    let vmc = match a.vmc.as_deref().map(Endpoint::parse).transpose().map_err(|e| anyhow!("--vmc {e}"))? {
        Some(Endpoint::Udp(addr)) => Some(addr),
        Some(Endpoint::Tcp(_)) => bail!("--vmc: VMC is OSC over UDP; expected udp://HOST:PORT"),
        None => None,
    };
    let model = BodyModel::load_or_default(a.model.as_deref())?;
    // int8 unless asked: it held the 2 ms p99 over ten minutes where f16 did not, within 0.2 mm of it.
    let running = crate::model_cmd::RunOptions { int8: !a.f16, ..a.running };
    let mut est = running.apply(crate::demo::checkpoint_or_shipped_12(a.checkpoint.as_deref(), model)?)?;
    if a.running.lgd_steps.is_none() && !a.complete_steps {
        est = live(est)?;
    }
    if let Some(addr) = vmc {
        eprintln!("VMC (OSC) to udp://{addr}");
    }
    if let Some(p) = &a.subject {
        let offsets = Subject::from_file(p)?.mean_offsets(&est.config.sensors)?;
        est = est.with_offsets(offsets)?;
    }
    if let Some(seed) = a.demo_subject {
        let (rec, _) = crate::demo::demo_recording(seed)?;
        let offsets = empose_synth::calibrated_offsets(&rec, &est.config.sensors);
        est = est.with_offsets(offsets)?;
    }
    let sensors = est.config.sensors.len();
    // As the estimator holds them, not as asked: what ran is what is reported.
    let weights = est.storage();
    let steps = (est.config.inference_steps(), est.config.complete_steps());
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let settings = ServerSettings {
        listen,
        ws,
        assembler: AssemblerSettings {
            sensors,
            window: a.reorder_window,
            max_wait: Duration::from_secs_f64(a.max_wait_ms / 1000.0),
        },
        client_queue: a.client_queue,
        duration: a.seconds.map(Duration::from_secs_f64),
        ready: Some(ready_tx),
        record: a.record.clone(),
        view: view.map(|addr| empose_stream::View { addr, betas: vec![0.0; est.model.shape_dims] }),
        vmc,
    };
    let names = est.config.sensors.clone();
    let announce = std::thread::spawn(move || {
        if let Ok(bound) = ready_rx.recv() {
            let packets = match bound.packets {
                Endpoint::Udp(a) => format!("udp://{a}"),
                Endpoint::Tcp(a) => format!("tcp://{a}"),
            };
            eprintln!("sensor packets on {packets} (ids 0-{}: {})", names.len() - 1, names.join(", "));
            eprintln!("weights in {weights}");
            if let Some(w) = bound.ws {
                eprintln!("poses on ws://{w} (JSON; ws://{w}/?format=binary for binary)");
            }
            if let Some(v) = bound.view {
                eprintln!("viewer on http://{v}/");
            }
        }
    });
    let stats = empose_stream::serve(est, settings).map_err(|e| anyhow!(e))?;
    let _ = announce.join();
    if a.json {
        let mut v = serde_json::to_value(&stats)?;
        v["weights"] = weights.into();
        v["lgd_steps"] = json!({"every_frame": steps.0, "complete_frames": steps.1});
        return crate::print_json(&v);
    }
    eprintln!(
        "{} packets ({} malformed), {} frames ({} incomplete, {} lost, {} late packets), {} poses; latency median {} us, p99 {} us (the estimate alone {} / {} us)",
        stats.packets_in,
        stats.malformed,
        stats.assembly.frames,
        stats.assembly.incomplete,
        stats.assembly.lost,
        stats.assembly.late,
        stats.poses,
        stats.latency_us_median.map_or("-".into(), |v| format!("{v:.0}")),
        stats.latency_us_p99.map_or("-".into(), |v| format!("{v:.0}")),
        stats.estimate_us_median.map_or("-".into(), |v| format!("{v:.0}")),
        stats.estimate_us_p99.map_or("-".into(), |v| format!("{v:.0}"))
    );
    Ok(())
}

#[derive(Args)]
pub struct ReplayArgs {
    /// Sensor recording (.npz, empose or EM-POSE layout, or a `stream --record` file).
    #[arg(required_unless_present = "demo")]
    recording: Option<PathBuf>,
    /// Send the demo's recording instead (the demo walk, 12 simulated EM sensors, as `empose demo --seed`).
    #[arg(long, conflicts_with = "recording")]
    demo: bool,
    /// Send the recording this many times back to back (frame numbers go on counting).
    #[arg(long, default_value_t = 1)]
    repeat: usize,
    /// Where to send: udp://HOST:PORT or tcp://HOST:PORT.
    #[arg(long)]
    to: String,
    /// The receiver's sensor order, which the packets' ids follow: a checkpoint directory
    /// (its sensor list) or comma-separated names; default: the shipped 12-sensor model's.
    #[arg(long)]
    sensors: Option<String>,
    /// Frames per second (default: the recording's).
    #[arg(long)]
    rate: Option<f64>,
    /// Probability that a packet is lost.
    #[arg(long, default_value_t = 0.0)]
    loss: f64,
    /// Outages of this many milliseconds, one a second on average (0: none).
    #[arg(long, default_value_t = 0.0)]
    burst: f64,
    /// Probability that a packet is sent after the one behind it.
    #[arg(long, default_value_t = 0.0)]
    reorder: f64,
    /// Each packet is delayed by up to this many milliseconds (uniformly).
    #[arg(long, default_value_t = 0.0)]
    jitter: f64,
    /// Sensor samples per packet (a frame of more is split across packets).
    #[arg(long, default_value_t = 12)]
    per_packet: usize,
    /// Seed of the faults (and of the demo recording's subject, with --demo).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print what was sent as one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

/// The shipped 12-sensor model's sensor order: what `replay` sends by default.
const SHIPPED_12: &str = include_str!("../../../assets/models/lgd-rnn-12/config.json");

fn sensor_order(spec: Option<&str>) -> Result<Vec<String>> {
    let config = |text: &str, origin: &str| -> Result<Vec<String>> {
        let v: serde_json::Value = serde_json::from_str(text).with_context(|| origin.to_string())?;
        serde_json::from_value(v["sensors"].clone()).with_context(|| format!("{origin}: field 'sensors'"))
    };
    match spec {
        None => config(SHIPPED_12, "the shipped lgd-rnn-12 config.json"),
        Some(s) if std::path::Path::new(s).is_dir() => {
            let path = std::path::Path::new(s).join("config.json");
            config(
                &std::fs::read_to_string(&path).with_context(|| path.display().to_string())?,
                &path.display().to_string(),
            )
        }
        Some(s) => Ok(s.split(',').map(|n| n.trim().to_string()).filter(|n| !n.is_empty()).collect()),
    }
}

pub fn replay(a: &ReplayArgs) -> Result<()> {
    let to = Endpoint::parse(&a.to).map_err(|e| anyhow!("--to {e}"))?;
    for (flag, p) in [("--loss", a.loss), ("--reorder", a.reorder)] {
        if !(0.0..=1.0).contains(&p) {
            bail!("{flag} {p}: expected a probability in [0, 1]");
        }
    }
    if !(a.burst >= 0.0 && a.jitter >= 0.0) || a.per_packet == 0 {
        bail!("--burst and --jitter must be >= 0 and --per-packet at least 1");
    }
    let names = sensor_order(a.sensors.as_deref())?;
    if names.is_empty() || names.len() > 255 {
        bail!("--sensors: {} sensors; expected 1 to 255", names.len());
    }
    if a.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let (rec, origin, fps) = match &a.recording {
        Some(path) => {
            let rec = crate::open_recording(path)?;
            let fps = empose_synth::recorded_fps(&rec).with_context(|| path.display().to_string())?;
            (rec, path.display().to_string(), fps)
        }
        None => {
            let (rec, fps) = crate::demo::demo_recording(a.seed)?;
            (rec, "the demo recording".to_string(), Some(fps))
        }
    };
    let inputs = empose_synth::sensor_inputs(&rec, &names, true).with_context(|| origin.clone())?;
    let rate = match a.rate {
        Some(r) if r > 0.0 && r.is_finite() => r,
        Some(r) => bail!("--rate {r}: expected frames per second > 0"),
        None => fps.unwrap_or(empose_sensors::recording::EMPOSE_FPS),
    };
    let s = names.len();
    let once: Vec<Vec<SensorSample>> = frames_of(&inputs.readings, &inputs.mask, s);
    let frames: Vec<Vec<SensorSample>> = (0..a.repeat).flat_map(|_| once.iter().cloned()).collect();
    let faults = Faults { loss: a.loss, burst_ms: a.burst, reorder: a.reorder, jitter_ms: a.jitter, seed: a.seed };
    let (plan, counts) = schedule(&frames, rate, a.per_packet, &faults);
    eprintln!(
        "sending {} frames at {rate} frames/s to {} ({} packets, {} lost)",
        frames.len(),
        a.to,
        counts.sent,
        counts.lost + counts.burst_lost
    );
    send(&plan, to).with_context(|| format!("sending to {}", a.to))?;
    if a.json {
        return crate::print_json(&json!({"to": a.to, "rate": rate, "sensors": names, "counts": counts}));
    }
    eprintln!(
        "sent {} of {} packets ({} lost at random, {} in outages, {} reordered)",
        counts.sent, counts.packets, counts.lost, counts.burst_lost, counts.reordered
    );
    Ok(())
}
