//! `empose demo`: the main job on embedded defaults, end to end. The demo clip
//! (a Bandai Namco walk) is worn by a random subject with 12 EM sensors, the EM
//! tracker is simulated (physics, noise, drops), and the shipped LGD-RNN models
//! for 12 and for 6 sensors estimate pose and shape causally, frame by frame;
//! the EM-POSE metrics against the motion's ground truth are printed.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use serde_json::json;

use empose_body::{BodyModel, Pose};
use empose_eval::{evaluate, Evaluation, JointSets};
use empose_model::{Estimator, ModelConfig, OneEuro, PoseSmoother};
use empose_motion::MotionClip;
use empose_nn::Weights;
use empose_sensors::PRESET_12;
use empose_synth::{EvalSequence, Sensors, Synthesis};

/// The demo motion: a Bandai Namco walk (CC BY-NC 4.0, see assets/motion/ATTRIBUTION.md).
const DEMO_CLIP: &[u8] = include_bytes!("../../../assets/motion/demo-walk.npz");

/// The shipped checkpoints (trained on CC BY-NC data, see assets/models/README.md).
const MODELS: [(&str, &str, &[u8]); 2] = [
    (
        "lgd-rnn-12",
        include_str!("../../../assets/models/lgd-rnn-12/config.json"),
        include_bytes!("../../../assets/models/lgd-rnn-12/weights.safetensors"),
    ),
    (
        "lgd-rnn-6",
        include_str!("../../../assets/models/lgd-rnn-6/config.json"),
        include_bytes!("../../../assets/models/lgd-rnn-6/weights.safetensors"),
    ),
];

/// The embedded demo clip.
pub fn demo_clip() -> MotionClip {
    let reader =
        empose_npz::NpzReader::from_bytes("<embedded demo-walk.npz>", DEMO_CLIP).expect("embedded clip is an archive");
    MotionClip::from_reader(reader).expect("embedded clip is valid")
}

/// A shipped estimator by name (`lgd-rnn-12`, `lgd-rnn-6`).
pub fn shipped(name: &str, model: BodyModel) -> Result<Estimator> {
    let (_, config, weights) =
        MODELS.iter().find(|(n, _, _)| *n == name).with_context(|| format!("no shipped model '{name}'"))?;
    let origin = format!("<embedded assets/models/{name}>");
    let config = ModelConfig::parse(config, &format!("{origin}/config.json"))?;
    let weights = Weights::from_bytes(&format!("{origin}/weights.safetensors"), weights)?;
    Ok(Estimator::new(config, &weights, model)?)
}

struct Row {
    sensors: usize,
    paper: Evaluation,
    all: Evaluation,
    /// The same poses through the causal One-Euro filter.
    smoothed: Evaluation,
    fps: f64,
    latency_ms: f64,
    poses: Vec<Pose>,
}

/// `obj_dir`: the folder for OBJ frames and whether files there may be overwritten.
pub fn run(json_out: bool, obj_dir: Option<(PathBuf, bool)>, seed: u64) -> Result<()> {
    let model = BodyModel::open_default();
    let clip = demo_clip();
    // One recording of all 12 sensors; the 6-sensor model reads its subset of it.
    let names: Vec<String> = PRESET_12.iter().map(|s| s.to_string()).collect();
    let sensors = Sensors::new(&model, &names)?;
    let synthesis = Synthesis { em: Some(empose_em::EmConfig::default()), ..Synthesis::default() };
    // The recording `empose simulate` would write; each model reads its sensors of it.
    let rec = synthesis.recording(&model, &sensors, &clip, seed)?;
    let frames = rec.frames();
    let truth = rec
        .truth
        .as_ref()
        .context("a simulated recording has its truth")?
        .poses_on(&model)
        .map_err(anyhow::Error::msg)?;
    let sets = JointSets::for_model(&model)?;
    let mut rows = Vec::new();
    for (name, _, _) in MODELS {
        let est = shipped(name, model.clone())?;
        let seq = EvalSequence::from_recording(&rec, &est.config.sensors, &model, synthesis.fps)?;
        // Calibrated before the clock starts: the figure is the estimator's.
        let est = est.with_offsets(seq.offsets.clone())?;
        let start = Instant::now();
        let poses = empose_synth::estimate(&est, &seq.readings, &seq.mask, &[], true)?;
        let seconds = start.elapsed().as_secs_f64();
        let sensors_used = est.rig.len();
        let valid = empose_eval::every_sensor_present(&seq.mask, sensors_used);
        let paper = evaluate(&model, &sets, &poses, &truth, &valid, synthesis.fps);
        let all = evaluate(&model, &sets, &poses, &truth, &vec![true; frames], synthesis.fps);
        let filtered = PoseSmoother::smooth(OneEuro::default(), synthesis.fps, &poses);
        let mut smoothed = evaluate(&model, &sets, &filtered, &truth, &valid, synthesis.fps);
        smoothed.jitter = evaluate(&model, &sets, &filtered, &truth, &vec![true; frames], synthesis.fps).jitter;
        rows.push(Row {
            sensors: sensors_used,
            paper,
            all,
            smoothed,
            fps: frames as f64 / seconds,
            latency_ms: seconds * 1e3 / frames as f64,
            poses,
        });
    }
    let truth_jitter = evaluate(&model, &sets, &truth, &truth, &vec![true; frames], synthesis.fps).jitter;
    let present = rec.mask.iter().filter(|&&m| m).count() as f64 / rec.mask.len() as f64;
    if let Some((dir, force)) = &obj_dir {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        // Every output is checked before the first is written: a refusal leaves no partial set.
        for f in (0..frames).step_by(10) {
            for kind in ["estimate", "truth"] {
                empose_io::check_output(&dir.join(format!("{kind}_{f:04}.obj")), *force)?;
            }
        }
        for f in (0..frames).step_by(10) {
            let readings = &rec.readings[f * 12..(f + 1) * 12];
            crate::body_cmd::write_posed_obj(
                &model,
                &rows[0].poses[f],
                &sensors.rig,
                readings,
                &dir.join(format!("estimate_{f:04}.obj")),
            )?;
            crate::body_cmd::write_posed_obj(
                &model,
                &truth[f],
                &sensors.rig,
                readings,
                &dir.join(format!("truth_{f:04}.obj")),
            )?;
        }
        eprintln!("wrote {} estimated and true OBJ frames to {}", frames.div_ceil(10), dir.display());
    }
    if json_out {
        let results: Vec<_> = rows
            .iter()
            .map(|r| {
                json!({"sensors": r.sensors, "mpjpe_mm": r.paper.mpjpe_mm, "pa_mpjpe_mm": r.paper.pa_mpjpe_mm,
                       "mpjae_deg": r.paper.mpjae_deg, "jitter": r.all.jitter, "frames": r.paper.frames, "fps": r.fps,
                       "latency_ms": r.latency_ms, "causal": true,
                       "smoothed": {"mpjpe_mm": r.smoothed.mpjpe_mm, "pa_mpjpe_mm": r.smoothed.pa_mpjpe_mm, "mpjae_deg": r.smoothed.mpjae_deg, "jitter": r.smoothed.jitter},
                       "all_frames": {"mpjpe_mm": r.all.mpjpe_mm, "pa_mpjpe_mm": r.all.pa_mpjpe_mm, "mpjae_deg": r.all.mpjae_deg, "frames": r.all.frames}})
            })
            .collect();
        return crate::print_json(&json!({
            "motion": clip.source, "body_model": model.id, "frames": frames, "fps": synthesis.fps,
            "seed": seed, "sensor_samples_present": present, "truth_jitter": truth_jitter, "results": results,
        }));
    }
    println!(
        "empose demo: {} ({:.1} s), worn by a random subject (seed {seed}) with 12 EM sensors;",
        clip.source,
        frames as f64 / synthesis.fps
    );
    println!(
        "EM tracker simulated (physics, noise, drops: {:.1}% of samples present); sensor offsets removed by a",
        present * 100.0
    );
    println!("simulated calibration (3 mm / 1.1 deg error). Shipped LGD-RNN models, causal, one frame at a time.");
    println!("motion: Bandai Namco Research Motion Dataset 2 (CC BY-NC 4.0), see assets/motion/ATTRIBUTION.md");
    println!();
    println!(
        "{:>20} {:>8} {:>11} {:>10} {:>13} {:>10} {:>12}",
        "model", "MPJPE", "PA-MPJPE", "MPJAE", "jitter", "frames/s", "latency"
    );
    for r in &rows {
        println!(
            "{:>20} {:>5.1} mm {:>8.1} mm {:>8.1}° {:>7.0} m/s³ {:>10.0} {:>9.3} ms",
            format!("LGD-RNN {}", r.sensors),
            r.paper.mpjpe_mm,
            r.paper.pa_mpjpe_mm,
            r.paper.mpjae_deg,
            r.all.jitter,
            r.fps,
            r.latency_ms
        );
        let s = &r.smoothed;
        println!(
            "{:>20} {:>5.1} mm {:>8.1} mm {:>8.1}° {:>7.0} m/s³",
            "  + One-Euro filter", s.mpjpe_mm, s.pa_mpjpe_mm, s.mpjae_deg, s.jitter
        );
    }
    println!();
    println!(
        "paper protocol: frames with every sensor present ({} of {frames} for 12 sensors); all frames: MPJPE {:.1} / {:.1} mm (12 / 6)",
        rows[0].paper.frames, rows[0].all.mpjpe_mm, rows[1].all.mpjpe_mm
    );
    println!("jitter of the true motion: {truth_jitter:.0} m/s³. Latency: one frame in, one pose out, one thread.");
    Ok(())
}
