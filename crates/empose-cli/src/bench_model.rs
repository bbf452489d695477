//! `empose bench infer` (pure Rust) and `empose bench train` (tch): estimator
//! throughput and latency, training frames/s.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Result};
use serde_json::json;

use empose_body::BodyModel;
use empose_model::Estimator;
use empose_synth::{EvalSequence, Sensors, Synthesis};

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Offline frames/s on one thread and causal per-frame latency (median, p99).
pub fn infer(checkpoint: Option<&Path>, frames: usize, json_out: bool) -> Result<()> {
    let v = measure_infer(checkpoint, frames)?;
    if json_out {
        return crate::print_json(&v);
    }
    print_infer(&v);
    Ok(())
}

fn print_infer(v: &serde_json::Value) {
    println!("{} ({} sensors), {} frames, one thread:", v["arch"].as_str().unwrap_or("?"), v["sensors"], v["frames"]);
    println!("  offline (batched): {:.0} frames/s", v["offline_frames_per_s"].as_f64().unwrap_or(f64::NAN));
    if let (Some(m), Some(p)) = (v["causal_latency_ms"]["median"].as_f64(), v["causal_latency_ms"]["p99"].as_f64()) {
        println!("  causal, one frame in, one pose out: median {m:.3} ms, p99 {p:.3} ms ({:.0} frames/s)", 1e3 / m);
    }
}

/// `empose bench`: the estimator benchmark and, in a training build, the training one.
pub fn all(json_out: bool) -> Result<()> {
    let infer = measure_infer(None, 600)?;
    #[cfg(feature = "train")]
    let train = Some(measure_train(5, 2)?);
    #[cfg(not(feature = "train"))]
    let train: Option<serde_json::Value> = None;
    if json_out {
        return crate::print_json(&json!({"infer": infer, "train": train}));
    }
    print_infer(&infer);
    #[cfg(feature = "train")]
    if let Some(t) = &train {
        print_train(t);
    }
    if train.is_none() {
        println!("training: not in this build (build with --features train for `empose bench train`)");
    }
    Ok(())
}

/// Frames `bench infer` needs: ten to warm up, then enough for a median and a 99th percentile.
const MIN_BENCH_FRAMES: usize = 20;

fn measure_infer(checkpoint: Option<&Path>, frames: usize) -> Result<serde_json::Value> {
    let model = BodyModel::open_default();
    let est = match checkpoint {
        Some(dir) => Estimator::load(dir, model.clone())?,
        None => crate::demo::shipped("lgd-rnn-12", model.clone())?,
    };
    let sensors = Sensors::new(&model, &est.config.sensors)?;
    let synthesis = Synthesis { em: Some(empose_em::EmConfig::default()), fps: est.config.fps, ..Synthesis::default() };
    let clip = crate::demo::demo_clip();
    let n = frames.min(clip.frames_at(synthesis.fps));
    if n < MIN_BENCH_FRAMES {
        bail!("--frames {frames}: the benchmark needs at least {MIN_BENCH_FRAMES} frames (10 to warm up)");
    }
    // The input `eval` scores for this clip, its calibration taken out by the estimator.
    let rec = synthesis.recording(&model, &sensors, &clip, 1)?;
    let seq = EvalSequence::from_recording(&rec, &est.config.sensors, &model, synthesis.fps, false)?;
    let est = est.with_offsets(seq.offsets.clone())?;
    let s = est.rig.len();
    let (readings, mask) = (&seq.readings[..n * s], &seq.mask[..n * s]);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    // Warm up, then time the batched mode on one thread.
    pool.install(|| est.estimate(&readings[..10 * s], &mask[..10 * s]))?;
    // Best of three passes (the VM is shared; the minimum is the least disturbed).
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let start = Instant::now();
        pool.install(|| est.estimate(readings, mask))?;
        best = best.min(start.elapsed().as_secs_f64());
    }
    let offline_fps = n as f64 / best;
    let mut latencies = Vec::with_capacity(n);
    let causal = est.config.arch.causal();
    if causal {
        let mut stream = est.stream()?;
        for (r, m) in readings.chunks(s).zip(mask.chunks(s)) {
            let t = Instant::now();
            stream.push(r, m)?;
            latencies.push(t.elapsed().as_secs_f64() * 1e3);
        }
        latencies.sort_by(f64::total_cmp);
    }
    let latency = causal.then(|| {
        let (median, p99) = (percentile(&latencies, 0.5), percentile(&latencies, 0.99));
        json!({"median": median, "p99": p99})
    });
    Ok(json!({
        "arch": est.config.arch.name(), "sensors": s, "frames": n, "threads": 1,
        "offline_frames_per_s": offline_fps,
        "causal_latency_ms": latency,
        "causal_frames_per_s": latency.as_ref().and_then(|l| l["median"].as_f64()).map(|m| 1e3 / m),
        "sizes": est.config.sizes,
    }))
}

/// Training frames/s of the authors' full-size model and of the shipped size, on
/// the demo clip (no data needed).
#[cfg(feature = "train")]
pub fn train(steps: usize, threads: usize, json_out: bool) -> Result<()> {
    let v = measure_train(steps, threads)?;
    if json_out {
        return crate::print_json(&v);
    }
    print_train(&v);
    Ok(())
}

#[cfg(feature = "train")]
fn print_train(v: &serde_json::Value) {
    println!("LGD-RNN training, 12 sensors, batch 16 x 32 frames, EM simulation, {} threads:", v["threads"]);
    for r in v["results"].as_array().into_iter().flatten() {
        println!(
            "  {}: {} parameters, {:.2} steps/s, {:.0} frames/s",
            r["model"].as_str().unwrap_or("?"),
            r["parameters"],
            r["steps_per_s"].as_f64().unwrap_or(f64::NAN),
            r["frames_per_s"].as_f64().unwrap_or(f64::NAN)
        );
    }
}

#[cfg(feature = "train")]
fn measure_train(steps: usize, threads: usize) -> Result<serde_json::Value> {
    use empose_model::Arch;
    use empose_sensors::PRESET_12;
    use empose_synth::Clips;
    use empose_train::{TrainOptions, Trainer};
    tch::set_num_threads(threads as i32);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let names: Vec<String> = PRESET_12.iter().map(|s| s.to_string()).collect();
    let clips = || Clips::new(vec![crate::demo::demo_clip()], vec!["demo".into()]);
    let mut rows = Vec::new();
    for (label, hidden) in [("authors (LSTM 512, MLP 512, N=4)", 512), ("shipped (LSTM 256, MLP 256, N=4)", 256)] {
        let mut o = TrainOptions::authors(Arch::LgdRnn, names.clone());
        o.sizes.rnn_hidden = hidden;
        o.sizes.mlp_hidden = hidden;
        o.em = true;
        let per_step = (o.batch * o.window) as f64;
        let mut t = Trainer::with_clips(o, clips(), None, BodyModel::open_default())?;
        pool.install(|| t.train_step());
        let start = Instant::now();
        pool.install(|| {
            for _ in 0..steps {
                t.train_step();
            }
        });
        let sec = start.elapsed().as_secs_f64();
        rows.push((label, t.parameter_count(), steps as f64 / sec, steps as f64 * per_step / sec));
    }
    let r: Vec<_> = rows
        .iter()
        .map(|(l, p, s, f)| json!({"model": l, "parameters": p, "steps_per_s": s, "frames_per_s": f}))
        .collect();
    Ok(json!({"threads": threads, "batch": "16 x 32 frames, EM simulation on", "results": r}))
}
