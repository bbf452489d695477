//! `empose bench infer` (pure Rust) and `empose bench train` (tch): estimator
//! throughput and latency, training frames/s.

use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Result};
use serde_json::json;

use empose_body::BodyModel;
use empose_model::{Estimator, ShapeMode};
use empose_sensors::SensorReading;
use empose_synth::{EvalSequence, Sensors, Synthesis};

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Offline frames/s (blocked and bit-exact on one thread, blocked on all),
/// causal per-frame latency (median, p99), and `streams` causal streams at once.
pub fn infer(checkpoint: Option<&Path>, frames: usize, streams: &[usize], int8: bool, json_out: bool) -> Result<()> {
    let v = measure_infer(checkpoint, frames, streams, int8)?;
    if json_out {
        return crate::print_json(&v);
    }
    print_infer(&v);
    Ok(())
}

fn print_infer(v: &serde_json::Value) {
    let sizes = &v["sizes"];
    println!(
        "{} ({} sensors, LSTM {}, MLP {}, N = {}, {} weights), demo clip {} frames (offline: {}):",
        v["arch"].as_str().unwrap_or("?"),
        v["sensors"],
        sizes["rnn_hidden"],
        sizes["mlp_hidden"],
        sizes["iterations"],
        v["weights"].as_str().unwrap_or("?"),
        v["frames"],
        v["offline_frames"]
    );
    print_rows(v);
    if v["as_trained"].is_object() {
        println!(
            "  as trained: every learned step in full, as many as in training, each frame's own shape (timed in turn):"
        );
        print_rows(&v["as_trained"]);
    }
    if v["int8"].is_object() {
        println!(
            "  the same with int8 weights ({} kernel; timed in turn with the above):",
            v["int8"]["kernel"].as_str().unwrap_or("?")
        );
        print_rows(&v["int8"]);
    }
}

fn print_rows(v: &serde_json::Value) {
    let f = |x: &serde_json::Value| x.as_f64().unwrap_or(f64::NAN);
    println!(
        "  offline: {:.0} frames/s on one thread ({:.0} bit-exact), {:.0} on {} threads",
        f(&v["offline_frames_per_s"]),
        f(&v["offline_bit_exact_frames_per_s"]),
        f(&v["offline_all_threads"]["frames_per_s"]),
        v["offline_all_threads"]["threads"]
    );
    if let (Some(m), Some(p)) = (v["causal_latency_ms"]["median"].as_f64(), v["causal_latency_ms"]["p99"].as_f64()) {
        println!("  causal, one frame in, one pose out: median {m:.3} ms, p99 {p:.3} ms ({:.0} frames/s)", 1e3 / m);
    }
    let cold = &v["causal_cold_cache_latency_ms"];
    if let (Some(m), Some(p)) = (cold["median"].as_f64(), cold["p99"].as_f64()) {
        println!("  the same, each frame after the caches were emptied (as between live frames): median {m:.3} ms, p99 {p:.3} ms");
    }
    for r in v["streams"].as_array().into_iter().flatten() {
        println!(
            "  {} streams at once on {} threads: {:.0} frames/s in all, a step (one frame of each) median {:.3} ms, p99 {:.3} ms",
            r["count"],
            r["threads"],
            f(&r["frames_per_s"]),
            f(&r["step_ms"]["median"]),
            f(&r["step_ms"]["p99"])
        );
    }
}

/// `empose bench`: the estimator benchmark and, in a training build, the training one.
pub fn all(json_out: bool) -> Result<()> {
    let infer = measure_infer(None, 600, &[1, 4, 16, 64], false)?;
    #[cfg(feature = "train")]
    let train = Some(measure_train(4, 2, tch::Device::Cpu)?);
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

/// Frames of the offline passes (the clip repeated): blocks enough for both cores.
const OFFLINE_FRAMES: usize = 2048;
/// Frames of the cold-cache causal figure, and the buffer read before each:
/// twice the 32 MB last-level cache of this machine class.
const COLD_FRAMES: usize = 200;
const EVICT_BYTES: usize = 64 << 20;

/// Seconds `run` takes.
fn seconds(run: impl FnOnce() -> Result<()>) -> Result<f64> {
    let start = Instant::now();
    run()?;
    Ok(start.elapsed().as_secs_f64())
}

fn latency(mut ms: Vec<f64>) -> serde_json::Value {
    ms.sort_by(f64::total_cmp);
    json!({"median": percentile(&ms, 0.5), "p99": percentile(&ms, 0.99)})
}

fn measure_infer(checkpoint: Option<&Path>, frames: usize, streams: &[usize], int8: bool) -> Result<serde_json::Value> {
    let model = BodyModel::open_default();
    let est = crate::demo::checkpoint_or_shipped_12(checkpoint, model.clone())?;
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
    // The estimator as run, for LGD architectures the same as the paper's models
    // run (`eval --per-frame-shape --no-backtrack --lgd-steps N`, N as trained:
    // the rows docs/results.md pins) and, with --int8, its int8 copy: their
    // timings alternate, so a ratio between them holds on a shared machine.
    let lgd = est.config.arch.uses_lgd();
    let mut variants = vec![est.clone()];
    if lgd {
        let trained = est.config.sizes.iterations;
        variants.push(est.clone().backtracking(false).shape(ShapeMode::PerFrame).lgd_steps_at_inference(trained)?);
    }
    if int8 {
        variants.push(est.clone().int8());
    }
    let s = est.rig.len();
    let (readings, mask) = (&seq.readings[..n * s], &seq.mask[..n * s]);
    let repeats = OFFLINE_FRAMES.div_ceil(n);
    let (long_r, long_m) = (readings.repeat(repeats), mask.repeat(repeats));
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let all = rayon::ThreadPoolBuilder::new().build()?;
    // Frames/s of each variant, best of three interleaved passes.
    let offline = |pool: &rayon::ThreadPool, bit_exact: bool| -> Result<Vec<f64>> {
        let ests: Vec<Estimator> = variants.iter().map(|e| e.clone().bit_exact(bit_exact)).collect();
        let mut best = vec![f64::INFINITY; ests.len()];
        for e in &ests {
            pool.install(|| e.estimate(&long_r[..10 * s], &long_m[..10 * s]))?;
        }
        for _ in 0..3 {
            for (b, e) in best.iter_mut().zip(&ests) {
                *b = b.min(seconds(|| Ok(pool.install(|| e.estimate(&long_r, &long_m)).map(drop)?))?);
            }
        }
        Ok(best.iter().map(|sec| (n * repeats) as f64 / sec).collect())
    };
    let (blocked, bit_exact, threaded) = (offline(&one, false)?, offline(&one, true)?, offline(&all, false)?);
    let causal = est.config.arch.causal();
    // Whole passes in turn, two rounds, the round with the lower median kept:
    // alternating the variants frame by frame would make each evict the other's
    // weights from the cache, which no stream does.
    let mut latencies: Vec<Vec<f64>> = vec![Vec::new(); variants.len()];
    for _ in 0..if causal { 2 } else { 0 } {
        for (e, kept) in variants.iter().zip(&mut latencies) {
            let mut stream = e.stream()?;
            let mut ms = Vec::with_capacity(n);
            for (r, m) in readings.chunks(s).zip(mask.chunks(s)) {
                let t = Instant::now();
                stream.push(r, m)?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            ms.sort_by(f64::total_cmp);
            if kept.is_empty() || percentile(&ms, 0.5) < percentile(kept, 0.5) {
                *kept = ms;
            }
        }
    }
    // A live tracker sends a frame every 8 ms (120 Hz), and in between this
    // machine's shared cache loses the weights: each frame here starts after
    // reading a buffer larger than every cache level.
    let evict: Vec<u64> = if causal { (0..EVICT_BYTES as u64 / 8).collect() } else { Vec::new() };
    let mut cold: Vec<Option<serde_json::Value>> = Vec::new();
    for e in &variants {
        cold.push(if causal {
            let mut stream = e.stream()?;
            let mut ms = Vec::with_capacity(COLD_FRAMES);
            for (r, m) in readings.chunks(s).zip(mask.chunks(s)).take(COLD_FRAMES) {
                std::hint::black_box(evict.iter().step_by(8).fold(0u64, |a, v| a.wrapping_add(*v)));
                let t = Instant::now();
                stream.push(r, m)?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            ms.sort_by(f64::total_cmp);
            Some(latency(ms))
        } else {
            None
        });
    }
    let mut rows = Vec::new();
    for (k, (e, ms)) in variants.iter().zip(latencies).enumerate() {
        let latency = causal.then(|| latency(ms));
        let mut stream_rows = Vec::new();
        for &count in streams.iter().filter(|_| causal) {
            stream_rows.push(all.install(|| measure_streams(e, readings, mask, count))?);
        }
        rows.push(json!({
            "lgd_steps": e.config.inference_steps(),
            "complete_steps": e.config.complete_steps(),
            "offline_frames_per_s": blocked[k],
            "offline_bit_exact_frames_per_s": bit_exact[k],
            "offline_all_threads": {"threads": all.current_num_threads(), "frames_per_s": threaded[k]},
            "causal_latency_ms": latency,
            "causal_cold_cache_latency_ms": cold[k],
            "causal_frames_per_s": latency.as_ref().and_then(|l| l["median"].as_f64()).map(|m| 1e3 / m),
            "streams": stream_rows,
        }));
    }
    let mut v = json!({
        "arch": est.config.arch.name(), "sensors": s, "frames": n, "sizes": est.config.sizes,
        "weights": est.storage(),
        "offline_frames": n * repeats,
    });
    for (key, value) in rows[0].as_object().into_iter().flatten() {
        v[key] = value.clone();
    }
    if lgd {
        v["as_trained"] = rows[1].clone();
    }
    if let Some(q) = rows.get(1 + usize::from(lgd)) {
        v["int8"] = q.clone();
        v["int8"]["kernel"] = empose_nn::int8_kernel().into();
    }
    Ok(v)
}

/// `count` causal streams at once on the current pool, each playing the clip
/// from its own start frame: frames/s in all, and the time of one step (a frame
/// of every stream: each stream's latency).
fn measure_streams(
    est: &Estimator,
    readings: &[SensorReading],
    mask: &[bool],
    count: usize,
) -> Result<serde_json::Value> {
    if count == 0 {
        bail!("--streams 0: give at least one stream");
    }
    let (s, n) = (est.rig.len(), mask.len() / est.rig.len());
    let mut streams = est.streams(count, 0)?;
    // Enough steps for a 99th percentile, at least about 4,000 frames in all.
    let steps = (4000 / count).clamp(120, 600);
    let mut ms = Vec::with_capacity(steps);
    for t in 0..steps + 10 {
        let frames: Vec<_> = (0..count)
            .map(|k| {
                let f = (t + 37 * k) % n;
                (&readings[f * s..(f + 1) * s], &mask[f * s..(f + 1) * s])
            })
            .collect();
        let start = Instant::now();
        streams.push(&frames)?;
        if t >= 10 {
            ms.push(start.elapsed().as_secs_f64() * 1e3);
        }
    }
    let total: f64 = ms.iter().sum();
    Ok(json!({
        "count": count, "threads": rayon::current_num_threads(),
        "frames_per_s": (count * steps) as f64 / (total / 1e3),
        "step_ms": latency(ms),
    }))
}

/// Training frames/s of the authors' full-size model and of the shipped size, on
/// the demo clip (no data needed).
#[cfg(feature = "train")]
pub fn train(steps: usize, threads: usize, device: &str, json_out: bool) -> Result<()> {
    let v = measure_train(steps, threads, empose_train::parse_device(device)?)?;
    if json_out {
        return crate::print_json(&v);
    }
    print_train(&v);
    Ok(())
}

#[cfg(feature = "train")]
fn print_train(v: &serde_json::Value) {
    println!(
        "LGD-RNN training, 12 sensors, batch 16 x 32 frames, EM simulation, {} threads, tch on {}:",
        v["threads"],
        v["device"].as_str().unwrap_or("?")
    );
    for r in v["results"].as_array().into_iter().flatten() {
        println!(
            "  {}: {} parameters, {:.2} steps/s, {:.0} frames/s",
            r["model"].as_str().unwrap_or("?"),
            r["parameters"],
            r["steps_per_s"].as_f64().unwrap_or(f64::NAN),
            r["frames_per_s"].as_f64().unwrap_or(f64::NAN)
        );
        println!(
            "    without synthesising ahead (timed in turn): {:.2} steps/s",
            r["steps_per_s_without_prefetch"].as_f64().unwrap_or(f64::NAN)
        );
        if let Some(phases) = r["step_ms_by_phase"].as_object() {
            let parts: Vec<String> = phases
                .iter()
                .map(|(k, v)| format!("{} {:.1}", k.trim_end_matches("_ms"), v.as_f64().unwrap_or(f64::NAN)))
                .collect();
            println!("    ms per step: {}", parts.join(", "));
        }
    }
}

#[cfg(feature = "train")]
fn measure_train(steps: usize, threads: usize, device: tch::Device) -> Result<serde_json::Value> {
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
        t.set_device(device)?;
        // Interleaved rounds, with and without synthesising ahead, each after one
        // untimed step in its mode (so that a prefetched round starts with a batch
        // ready). The phase profile is of the rounds without, where synthesis is
        // on the clock rather than hidden.
        let (rounds, per_round) = (4, steps.div_ceil(4).max(1));
        let mut seconds = [0.0f64; 2];
        let mut profile = empose_train::StepProfile::default();
        for round in 0..rounds {
            for k in 0..2 {
                let ahead = (k + round) % 2 == 0;
                t.set_prefetch(ahead);
                pool.install(|| t.train_step());
                t.profile = Default::default();
                let start = Instant::now();
                pool.install(|| {
                    (0..per_round).for_each(|_| {
                        t.train_step();
                    })
                });
                seconds[usize::from(ahead)] += start.elapsed().as_secs_f64();
                if !ahead {
                    profile.add(&t.profile);
                }
            }
        }
        t.profile = profile;
        let timed = (rounds * per_round) as f64;
        let (sec, serial_sec) = (seconds[1], seconds[0]);
        let p = t.profile;
        let ms = |s: f64| 1e3 * s / p.steps as f64;
        let profile = json!({
            "synthesis_ms": ms(p.synthesis_s), "forward_ms": ms(p.forward_s), "analytic_ms": ms(p.analytic_s),
            "backward_ms": ms(p.backward_s), "optimiser_ms": ms(p.optimiser_s),
        });
        rows.push(json!({
            "model": label, "parameters": t.parameter_count(), "steps_per_s": timed / sec,
            "frames_per_s": timed * per_step / sec, "steps_per_s_without_prefetch": timed / serial_sec,
            "step_ms_by_phase": profile,
        }));
    }
    let r = rows;
    Ok(json!({
        "threads": threads, "device": format!("{device:?}"), "batch": "16 x 32 frames, EM simulation on", "results": r,
    }))
}
