//! `empose bench stream`: the shipped 12-sensor model (or a checkpoint) served in
//! this process, its sensors at 120 Hz replayed to it over loopback UDP, and a WebSocket client
//! (binary poses) timing each pose: packet sent to pose received, in one clock.
//! Run once clean and once with 20% loss and 50 ms outages; packets in, poses
//! out, drops by cause, and the process's resident memory once the server runs
//! and again after the last frame (the benchmark's own buffers allocated before).

use std::net::UdpSocket;
use std::path::Path;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use serde_json::json;

use empose_body::BodyModel;
use empose_stream::replay::{frames_of, schedule};
use empose_stream::{AssemblerSettings, Endpoint, Faults, Packet, SensorSample, ServerSettings};
use empose_synth::{EvalSequence, Sensors, Synthesis};

/// Resident memory of this process, kB (Linux `/proc/self/status`), if known.
fn rss_kb() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * q).round() as usize])
}

/// The shipped 12-sensor model or `checkpoint` as `stream` runs it (its weights in int8 unless f16
/// is asked; its steps [`crate::stream_cmd::live`]) and `n` frames of the EM demo walk at 120 Hz
/// (cycled), calibrated.
fn setup(n: usize, int8: bool, checkpoint: Option<&Path>) -> Result<(empose_model::Estimator, Vec<Vec<SensorSample>>)> {
    let model = BodyModel::open_default();
    let mut est = crate::stream_cmd::live(crate::demo::checkpoint_or_shipped_12(checkpoint, model.clone())?)?;
    if int8 {
        est = est.int8();
    }
    let sensors = Sensors::new(&model, &est.config.sensors)?;
    let synthesis = Synthesis { em: Some(empose_em::EmConfig::default()), fps: 120.0, ..Synthesis::default() };
    let rec = synthesis.recording(&model, &sensors, &crate::demo::demo_clip(), 1)?;
    let seq = EvalSequence::from_recording(&rec, &est.config.sensors, &model, 120.0, false)?;
    let est = est.with_offsets(seq.offsets.clone())?;
    let s = est.rig.len();
    let walk: Vec<Vec<SensorSample>> = frames_of(&seq.readings, &seq.mask, s);
    Ok((est, walk.iter().cycle().take(n).cloned().collect()))
}

fn run(seconds: f64, faults: Faults, int8: bool, checkpoint: Option<&Path>) -> Result<serde_json::Value> {
    let n = (seconds * 120.0).round().max(1.0) as usize;
    let (est, frames) = setup(n, int8, checkpoint)?;
    let (weights, sensors) = (est.storage(), est.rig.len());
    let steps = json!({"every_frame": est.config.inference_steps(), "complete_frames": est.config.complete_steps()});
    // Everything the benchmark itself keeps is allocated before the first memory reading,
    // so that the two readings differ by what the server grows.
    let (plan, counts) = schedule(&frames, 120.0, sensors, &faults);
    drop(frames);
    let mut sent_at: Vec<Option<Duration>> = vec![None; n];
    let (ready_tx, ready_rx) = mpsc::channel();
    let settings = ServerSettings {
        listen: Endpoint::Udp("127.0.0.1:0".parse()?),
        ws: Some("127.0.0.1:0".parse()?),
        assembler: AssemblerSettings { sensors, window: 0, max_wait: Duration::from_millis(20) },
        client_queue: 256,
        duration: Some(Duration::from_secs_f64(seconds + 2.0)),
        ready: Some(ready_tx),
        record: None,
        view: None,
        vmc: None,
    };
    let server = std::thread::spawn(move || empose_stream::serve(est, settings));
    let bound = ready_rx.recv_timeout(Duration::from_secs(30)).map_err(|_| anyhow!("the server did not start"))?;
    let (Endpoint::Udp(packets), Some(ws)) = (bound.packets, bound.ws) else {
        return Err(anyhow!("unexpected endpoints"));
    };
    let epoch = Instant::now();
    let client = std::thread::spawn(move || -> Vec<(u32, Duration)> {
        // Written once before the first memory reading: a reserved but untouched buffer
        // would join the resident set page by page as poses arrive, and read as growth.
        let mut got = vec![(0u32, Duration::ZERO); n];
        got.clear();
        let Ok((mut socket, _)) = tungstenite::connect(format!("ws://{ws}/?format=binary")) else { return got };
        while let Ok(msg) = socket.read() {
            if let tungstenite::Message::Binary(b) = msg {
                if b.len() >= 8 {
                    got.push((u32::from_le_bytes([b[4], b[5], b[6], b[7]]), epoch.elapsed()));
                }
            }
        }
        got
    });
    std::thread::sleep(Duration::from_millis(300));
    let socket = UdpSocket::bind("127.0.0.1:0")?;
    let rss_start = rss_kb();
    let start = epoch.elapsed();
    // A reading a tenth of the way in tells warm-up (lazily grown buffers) from growth.
    let mut rss_warm = None;
    for (i, p) in plan.iter().enumerate() {
        if i == plan.len() / 10 {
            rss_warm = rss_kb();
        }
        let due = start + p.at;
        let now = epoch.elapsed();
        if due > now {
            std::thread::sleep(due - now);
        }
        socket.send_to(&p.bytes, packets)?;
        if let Ok(packet) = Packet::decode(&p.bytes) {
            sent_at[packet.sequence as usize].get_or_insert(epoch.elapsed());
        }
    }
    // Read while the server still runs (it stops 2 s after the last frame was due).
    let rss_end = rss_kb();
    let stats = server.join().map_err(|_| anyhow!("the server panicked"))?.map_err(|e| anyhow!(e))?;
    let received = client.join().map_err(|_| anyhow!("the client panicked"))?;
    let mut latency_ms: Vec<f64> = received
        .iter()
        .filter_map(|&(seq, at)| {
            sent_at.get(seq as usize).copied().flatten().map(|s| (at.saturating_sub(s)).as_secs_f64() * 1e3)
        })
        .collect();
    latency_ms.sort_by(f64::total_cmp);
    Ok(json!({
        "seconds": seconds, "frames": n, "rate": 120, "sensors": sensors, "weights": weights, "lgd_steps": steps,
        "faults": {"loss": faults.loss, "burst_ms": faults.burst_ms},
        "replay": counts,
        "server": stats,
        "poses_received": received.len(),
        "every_arrived_frame_posed": stats.poses == stats.assembly.frames && received.len() as u64 == stats.poses,
        "end_to_end_ms": {"median": quantile(&latency_ms, 0.5), "p99": quantile(&latency_ms, 0.99),
                          "max": latency_ms.last()},
        "rss_kb": {"start": rss_start, "after_a_tenth": rss_warm, "end": rss_end},
    }))
}

/// `empose bench stream`: a clean run and a lossy one, `seconds` each, of the shipped 12-sensor model
/// or of `checkpoint`.
pub fn stream(seconds: f64, int8: bool, checkpoint: Option<&Path>, json_out: bool) -> Result<()> {
    if !(seconds > 0.0 && seconds.is_finite()) {
        return Err(anyhow!("--seconds {seconds}: expected a positive number"));
    }
    let clean = run(seconds, Faults::default(), int8, checkpoint)?;
    let lossy = run(seconds, Faults { loss: 0.2, burst_ms: 50.0, seed: 1, ..Faults::default() }, int8, checkpoint)?;
    if json_out {
        let weights = clean["weights"].clone();
        return crate::print_json(&json!({"clean": clean, "lossy": lossy, "weights": weights}));
    }
    for (name, v) in [("clean", &clean), ("20% loss + 50 ms outages", &lossy)] {
        let e = &v["end_to_end_ms"];
        println!(
            "{name}: {} packets in, {} poses out ({} received), lost {} frames; end to end median {:.2} ms, p99 {:.2} ms \
             (the estimate alone {:.0} / {:.0} us); memory {} -> {} (a tenth in) -> {} kB",
            v["server"]["packets_in"],
            v["server"]["poses"],
            v["poses_received"],
            v["server"]["assembly"]["lost"],
            e["median"].as_f64().unwrap_or(f64::NAN),
            e["p99"].as_f64().unwrap_or(f64::NAN),
            v["server"]["estimate_us_median"].as_f64().unwrap_or(f64::NAN),
            v["server"]["estimate_us_p99"].as_f64().unwrap_or(f64::NAN),
            v["rss_kb"]["start"],
            v["rss_kb"]["after_a_tenth"],
            v["rss_kb"]["end"]
        );
    }
    Ok(())
}
