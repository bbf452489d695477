//! `empose demo`: the main job on embedded defaults, end to end. The demo clip
//! (a Bandai Namco walk) is worn by a random subject with 12 EM sensors, the EM
//! tracker is simulated (physics, noise, drops), and the shipped LGD-RNN models
//! for 12 and for 6 sensors estimate pose and shape causally, frame by frame;
//! the EM-POSE metrics against the motion's ground truth are printed.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use serde_json::json;

use empose_body::{BodyModel, Pose};
use empose_eval::Evaluation;
use empose_model::{Estimator, ModelConfig, OneEuro};
use empose_motion::MotionClip;
use empose_nn::Weights;
use empose_sensors::{Recording, PRESET_12};
use empose_synth::{EvalSequence, Report, Sensors, Synthesis};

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

/// The estimator in `checkpoint`, or the shipped lgd-rnn-12 without one: what `stream` and the
/// benchmarks serve by default.
pub fn checkpoint_or_shipped_12(checkpoint: Option<&std::path::Path>, model: BodyModel) -> Result<Estimator> {
    match checkpoint {
        Some(dir) => Ok(Estimator::load(dir, model)?),
        None => shipped("lgd-rnn-12", model),
    }
}

/// One shipped model's results on the demo recording.
struct Row {
    sensors: usize,
    report: Report,
}

impl Row {
    fn paper(&self) -> Result<&Evaluation> {
        self.report.scores.paper.as_ref().context("no demo frame has every sensor present")
    }

    fn smoothed(&self) -> Result<&Evaluation> {
        let s = self.report.smoothed.as_ref().and_then(|s| s.paper.as_ref());
        s.context("no demo frame has every sensor present")
    }

    fn latency_ms(&self) -> f64 {
        1e3 / self.report.frames_per_s()
    }
}

/// What the demo measured, for printing.
struct Demo {
    clip: MotionClip,
    model: BodyModel,
    sensors: Sensors,
    recording: Recording,
    truth: Vec<Pose>,
    fps: f64,
    rows: Vec<Row>,
}

/// The demo's recording: the demo walk worn by a random subject (`seed`) with
/// the 12 preset sensors, through the EM tracker simulation.
fn demo_synthesis(model: &BodyModel, clip: &MotionClip, seed: u64) -> Result<(Sensors, Synthesis, Recording)> {
    let names: Vec<String> = PRESET_12.iter().map(|s| s.to_string()).collect();
    let sensors = Sensors::new(model, &names)?;
    let synthesis = Synthesis { em: Some(empose_em::EmConfig::default()), ..Synthesis::default() };
    let recording = synthesis.recording(model, &sensors, clip, seed)?;
    Ok((sensors, synthesis, recording))
}

/// The recording `empose demo --seed SEED` estimates, and its frames per second.
pub fn demo_recording(seed: u64) -> Result<(Recording, f64)> {
    let (_, synthesis, recording) = demo_synthesis(&BodyModel::open_default(), &demo_clip(), seed)?;
    Ok((recording, synthesis.fps))
}

/// The demo protocol: one simulated recording of all 12 sensors, read by each
/// shipped model (its sensors of it), estimated causally as `eval` runs it (with
/// its refit) and scored, also through the One-Euro filter.
fn measure(seed: u64) -> Result<Demo> {
    let model = BodyModel::open_default();
    let clip = demo_clip();
    let (sensors, synthesis, recording) = demo_synthesis(&model, &clip, seed)?;
    let mut rows = Vec::new();
    let mut truth = Vec::new();
    for (name, _, _) in MODELS {
        let est = shipped(name, model.clone())?;
        let seq = EvalSequence::from_recording(&recording, &est.config.sensors, &model, synthesis.fps, false)?;
        let seqs = std::slice::from_ref(&seq);
        let refit = crate::fit_cmd::CheckpointRefit::of(&est)?;
        let method = crate::fit_cmd::AsRun::new(&est, refit.as_ref());
        let report = empose_synth::evaluate(&method, seqs, true, Some(OneEuro::default()))?;
        truth = seq.truth;
        rows.push(Row { sensors: est.rig.len(), report });
    }
    Ok(Demo { clip, model, sensors, recording, truth, fps: synthesis.fps, rows })
}

/// Every tenth frame of the 12-sensor estimate and of the truth as OBJ meshes
/// with the sensors; every output is checked before the first is written, so a
/// refusal leaves no partial set.
fn write_objs(d: &Demo, dir: &Path, force: bool) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let frames = d.recording.frames();
    let path = |kind: &str, f: usize| dir.join(format!("{kind}_{f:04}.obj"));
    for f in (0..frames).step_by(10) {
        for kind in ["estimate", "truth"] {
            empose_io::check_output(&path(kind, f), force)?;
        }
    }
    let s = d.recording.sensors();
    for f in (0..frames).step_by(10) {
        let readings = &d.recording.readings[f * s..(f + 1) * s];
        let estimate = &d.rows[0].report.poses[0][f];
        for (kind, pose) in [("estimate", estimate), ("truth", &d.truth[f])] {
            crate::body_cmd::write_posed_obj(&d.model, pose, &d.sensors.rig, readings, &path(kind, f))?;
        }
    }
    eprintln!("wrote {} estimated and true OBJ frames to {}", frames.div_ceil(10), dir.display());
    Ok(())
}

/// Fraction of sensor samples the simulated tracker delivered.
fn present(d: &Demo) -> f64 {
    d.recording.mask.iter().filter(|&&m| m).count() as f64 / d.recording.mask.len() as f64
}

fn print_json(d: &Demo, seed: u64) -> Result<()> {
    let mut results = Vec::new();
    for r in &d.rows {
        let (p, s, all) = (r.paper()?, r.smoothed()?, &r.report.scores.all);
        results.push(json!({"sensors": r.sensors, "mpjpe_mm": p.mpjpe_mm, "pa_mpjpe_mm": p.pa_mpjpe_mm,
               "mpjae_deg": p.mpjae_deg, "jitter": p.jitter, "frames": p.frames, "fps": r.report.frames_per_s(),
               "latency_ms": r.latency_ms(), "causal": true,
               "std": {"mpjpe_mm": p.mpjpe_std_mm, "pa_mpjpe_mm": p.pa_mpjpe_std_mm, "mpjae_deg": p.mpjae_std_deg},
               "smoothed": {"mpjpe_mm": s.mpjpe_mm, "pa_mpjpe_mm": s.pa_mpjpe_mm, "mpjae_deg": s.mpjae_deg, "jitter": s.jitter},
               "all_frames": {"mpjpe_mm": all.mpjpe_mm, "pa_mpjpe_mm": all.pa_mpjpe_mm, "mpjae_deg": all.mpjae_deg, "frames": all.frames}}));
    }
    crate::print_json(&json!({
        "motion": d.clip.source, "body_model": d.model.id, "frames": d.recording.frames(), "fps": d.fps,
        "seed": seed, "sensor_samples_present": present(d), "truth_jitter": d.rows[0].report.scores.truth_jitter,
        "results": results,
    }))
}

fn print_text(d: &Demo, seed: u64) -> Result<()> {
    let frames = d.recording.frames();
    println!(
        "empose demo: {} ({:.1} s), worn by a random subject (seed {seed}) with 12 EM sensors;",
        d.clip.source,
        frames as f64 / d.fps
    );
    println!(
        "EM tracker simulated (physics, noise, drops: {:.1}% of samples present); sensor offsets removed by a",
        present(d) * 100.0
    );
    println!("simulated calibration (3 mm / 1.1 deg error). Shipped LGD-RNN models, causal, one frame at a time.");
    println!("motion: Bandai Namco Research Motion Dataset 2 (CC BY-NC 4.0), see assets/motion/ATTRIBUTION.md");
    println!();
    println!(
        "{:>20} {:>8} {:>11} {:>10} {:>13} {:>10} {:>12}",
        "model", "MPJPE", "PA-MPJPE", "MPJAE", "jitter", "frames/s", "latency"
    );
    for r in &d.rows {
        let (p, s) = (r.paper()?, r.smoothed()?);
        println!(
            "{:>20} {:>5.1} mm {:>8.1} mm {:>8.1}° {:>7.0} m/s³ {:>10.0} {:>9.3} ms",
            format!("LGD-RNN {}", r.sensors),
            p.mpjpe_mm,
            p.pa_mpjpe_mm,
            p.mpjae_deg,
            p.jitter,
            r.report.frames_per_s(),
            r.latency_ms()
        );
        println!(
            "{:>20} {:>5.1} mm {:>8.1} mm {:>8.1}° {:>7.0} m/s³",
            "  + One-Euro filter", s.mpjpe_mm, s.pa_mpjpe_mm, s.mpjae_deg, s.jitter
        );
    }
    println!();
    println!(
        "paper protocol: frames with every sensor present ({} of {frames} for 12 sensors); all frames: MPJPE {:.1} / {:.1} mm (12 / 6)",
        d.rows[0].paper()?.frames,
        d.rows[0].report.scores.all.mpjpe_mm,
        d.rows[1].report.scores.all.mpjpe_mm
    );
    println!(
        "jitter of the true motion: {:.0} m/s³. Latency: one frame in, one pose out, one thread.",
        d.rows[0].report.scores.truth_jitter
    );
    Ok(())
}

/// `empose demo`; `obj_dir`: the folder for OBJ frames and whether files there may be overwritten.
pub fn run(json_out: bool, obj_dir: Option<(PathBuf, bool)>, seed: u64) -> Result<()> {
    let demo = measure(seed)?;
    if let Some((dir, force)) = &obj_dir {
        write_objs(&demo, dir, *force)?;
    }
    if json_out {
        print_json(&demo, seed)
    } else {
        print_text(&demo, seed)
    }
}
