//! `empose simulate` and `empose accuracy`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use serde_json::json;

use empose_body::{BodyModel, Mat3, Pose, Vec3};
use empose_em::accuracy::{align, median};
use empose_em::EmConfig;
use empose_motion::MotionClip;
use empose_sensors::{Placement, Recording, SensorReading, SensorRig, Subject};
use empose_synth::{Sensors, Synthesis, Wearer};

#[derive(Args)]
pub struct SimulateArgs {
    /// Motion clip (.npz) on the body model.
    #[arg(long)]
    motion: PathBuf,
    /// 6, 12 or a placement TOML file.
    #[arg(long, default_value = "12")]
    sensors: String,
    /// Who wears the sensors: `random` (a subject drawn from the seed, as `eval`
    /// draws for motion), a subject TOML file, or `none` (sensors on the skin).
    #[arg(long, default_value = "random")]
    subject: String,
    /// Simulate the EM tracker (physics, noise, drops); otherwise ideal virtual sensors.
    #[arg(long)]
    em: bool,
    /// EM profile TOML (emitter, noise, drops, timing); default: built-in.
    #[arg(long, requires = "em")]
    profile: Option<PathBuf>,
    /// Output rate, Hz.
    #[arg(long, default_value_t = 60.0)]
    fps: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Output recording (.npz).
    #[arg(long)]
    out: PathBuf,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

/// The EM tracker model asked for: the profile TOML when one is given, the
/// built-in one for `--em`, none (ideal virtual sensors) otherwise.
pub fn em_config(em: bool, profile: Option<&Path>) -> Result<Option<EmConfig>> {
    Ok(match (profile, em) {
        (Some(p), _) => Some(
            EmConfig::parse(
                &std::fs::read_to_string(p).with_context(|| p.display().to_string())?,
                &p.display().to_string(),
            )
            .map_err(anyhow::Error::msg)?,
        ),
        (None, true) => Some(EmConfig::default()),
        (None, false) => None,
    })
}

/// `empose simulate`: the clip through `empose_synth::Synthesis::recording`,
/// the one path `eval`, the demo and the benchmarks take for motion.
pub fn simulate(a: &SimulateArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    if !(a.fps > 0.0 && a.fps <= empose_em::simulate::MAX_RATE_HZ) {
        bail!("--fps {}: expected a rate in (0, {}] frames/s", a.fps, empose_em::simulate::MAX_RATE_HZ);
    }
    let m = BodyModel::load_or_default(a.model.as_deref())?;
    let clip = MotionClip::read(&a.motion)?;
    let placement = Placement::preset(&a.sensors, &m)?;
    let sensors = Sensors::from_placement(&m, &placement)?;
    let wearer = match a.subject.as_str() {
        "random" => Wearer::Random,
        "none" => Wearer::Skin,
        path => Wearer::OneOf(vec![Subject::from_file(Path::new(path))?]),
    };
    let em = em_config(a.em, a.profile.as_deref())?;
    let synthesis = Synthesis { fps: a.fps, em, wearer, ..Synthesis::default() };
    let recording = synthesis.recording(&m, &sensors, &clip, a.seed).with_context(|| a.motion.display().to_string())?;
    recording.write(&a.out)?;
    report(
        &recording,
        a.json,
        &format!(
            "wrote {} ({} frames at {} Hz, {} sensors)",
            a.out.display(),
            recording.frames(),
            a.fps,
            recording.sensors()
        ),
    )
}

fn report(rec: &Recording, json_out: bool, headline: &str) -> Result<()> {
    let clean = rec.clean.as_ref().context("the recording has no clean readings")?;
    let s = rec.sensors();
    let mut rows = Vec::new();
    for k in 0..s {
        let (mut pe, mut ae, mut dropped) = (Vec::new(), Vec::new(), 0usize);
        for f in 0..rec.frames() {
            let i = f * s + k;
            if rec.mask[i] {
                pe.push((rec.readings[i].position - clean[i].position).norm());
                ae.push(
                    empose_body::rotation::log(&(clean[i].rotation.transpose() * rec.readings[i].rotation))
                        .norm()
                        .to_degrees(),
                );
            } else {
                dropped += 1;
            }
        }
        rows.push((
            rec.sensor_names[k].clone(),
            median(&pe) * 1000.0,
            median(&ae),
            dropped as f64 / rec.frames().max(1) as f64,
        ));
    }
    if json_out {
        let sensors: Vec<_> = rows
            .iter()
            .map(|(n, p, a, d)| json!({"name": n, "median_pos_mm": p, "median_ang_deg": a, "dropped_frac": d}))
            .collect();
        return crate::print_json(&json!({"frames": rec.frames(), "sensors": sensors, "source": rec.source}));
    }
    eprintln!("{headline}");
    println!("{:18} {:>14} {:>15} {:>9}", "sensor", "median pos mm", "median ang deg", "dropped");
    for (n, p, a, d) in rows {
        println!("{n:18} {p:>14.2} {a:>15.2} {:>8.1}%", d * 100.0);
    }
    Ok(())
}

#[derive(Args)]
pub struct AccuracyArgs {
    /// Recording with the track to assess (e.g. EM).
    #[arg(long)]
    a: PathBuf,
    /// Reference recording (e.g. optical); default: the clean readings stored in --a.
    #[arg(long)]
    b: Option<PathBuf>,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

/// Sec. 6.1: per sensor, align the two tracks (Procrustes) and report errors.
pub fn accuracy(a: &AccuracyArgs) -> Result<()> {
    let ra = Recording::open(&a.a)?;
    let (reference, ref_mask): (Vec<SensorReading>, Vec<bool>) = match &a.b {
        Some(b) => {
            let rb = Recording::open(b)?;
            if rb.sensor_names != ra.sensor_names || rb.frames() != ra.frames() {
                bail!("{} and {} differ in sensors or frame count", a.a.display(), b.display());
            }
            (rb.readings, rb.mask)
        }
        None => {
            let c = ra.clean.clone().with_context(|| format!("{} holds no clean readings; pass --b", a.a.display()))?;
            let n = c.len();
            (c, vec![true; n])
        }
    };
    let s = ra.sensors();
    let mut rows = Vec::new();
    for k in 0..s {
        let track = |r: &[SensorReading], m: &[bool]| -> Vec<Option<(Vec3, Mat3)>> {
            (0..ra.frames()).map(|f| m[f * s + k].then(|| (r[f * s + k].position, r[f * s + k].rotation))).collect()
        };
        let al = align(&track(&ra.readings, &ra.mask), &track(&reference, &ref_mask));
        let (p, ang, n) = al
            .map(|x| (median(&x.position_errors) * 1000.0, median(&x.angle_errors), x.position_errors.len()))
            .unwrap_or((f64::NAN, f64::NAN, 0));
        rows.push((ra.sensor_names[k].clone(), p, ang, n));
    }
    if a.json {
        let sensors: Vec<_> = rows
            .iter()
            .map(|(name, p, ang, n)| json!({"name": name, "median_pos_mm": if p.is_finite() { json!(p) } else { json!(null) }, "median_ang_deg": if ang.is_finite() { json!(ang) } else { json!(null) }, "frames": n}))
            .collect();
        return crate::print_json(&json!({"sensors": sensors}));
    }
    println!("{:18} {:>14} {:>15} {:>8}", "sensor", "median pos mm", "median ang deg", "frames");
    for (name, p, ang, n) in rows {
        println!("{name:18} {p:>14.2} {ang:>15.2} {n:>8}");
    }
    Ok(())
}

#[derive(Args)]
pub struct CalibrateArgs {
    /// Calibration recording (.npz).
    #[arg(long)]
    recording: PathBuf,
    /// Reference body motion (clip .npz) at the recording's times; default: the
    /// recording's own ground truth.
    #[arg(long)]
    reference: Option<PathBuf>,
    /// Output subject TOML.
    #[arg(long)]
    out: PathBuf,
    /// Without reference poses: the recording starts in a T-pose followed by a
    /// range of motion; body poses and offsets are fitted in turn.
    #[arg(long, conflicts_with = "reference")]
    blind: bool,
    /// Rounds of pose fitting and offset re-estimation for --blind.
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Body-model .npz; default: the embedded open model.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Overwrite an existing output.
    #[arg(long)]
    force: bool,
    /// Print one JSON object on stdout (progress and logs go to stderr).
    #[arg(long)]
    json: bool,
}

/// The body poses at the recording's times: from `--reference`, which must
/// cover the recording (poses are not extrapolated), else its own ground truth.
fn reference_poses(a: &CalibrateArgs, m: &BodyModel, rec: &Recording) -> Result<Vec<Pose>> {
    let Some(path) = &a.reference else {
        let truth = rec.truth.as_ref().with_context(|| {
            format!("{} has no reference poses; pass --reference, or --blind", a.recording.display())
        })?;
        return truth.poses_on(m).map_err(|e| anyhow::anyhow!("{}: {e}", a.recording.display()));
    };
    let clip = MotionClip::read(path)?;
    let covers = clip.frames().saturating_sub(1) as f64 / clip.fps;
    let needs = rec.timestamps.last().copied().unwrap_or(0.0);
    if covers + 0.5 / clip.fps < needs {
        bail!(
            "{}: the reference covers {covers:.3} s ({} frames at {} fps), but {} runs to {needs:.3} s",
            path.display(),
            clip.frames(),
            clip.fps,
            a.recording.display()
        );
    }
    Ok(rec.timestamps.iter().map(|&t| empose_synth::pose_at(m, &clip, t, &clip.betas)).collect())
}

/// The subject's offsets fitted to the recording, blind or against reference poses.
fn fit_subject(a: &CalibrateArgs, m: &BodyModel, rec: &Recording) -> Result<Subject> {
    let placement = Placement { emitter: None, ..Placement::builtin(&m.id)?.select(&rec.sensor_names)? };
    let rig = SensorRig::new(m, &placement)?;
    let name = a.recording.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let (readings, mask, frames) = (&rec.readings, &rec.mask, rec.frames());
    if a.blind {
        let result = empose_sensors::calibrate::calibrate_blind(m, &rig, readings, mask, frames, a.rounds, &name)
            .with_context(|| format!("{}: --blind", a.recording.display()))?;
        eprintln!("mean L_r per sensor after each round: {:?}", result.loss_per_round);
        return Ok(result.subject);
    }
    let reference = reference_poses(a, m, rec)?;
    empose_sensors::calibrate::calibrate_with_reference(m, &rig, readings, mask, &reference, &name).with_context(|| {
        let reference = a.reference.as_ref().map_or("its own ground truth".into(), |p| p.display().to_string());
        format!("{}: calibration against {reference}", a.recording.display())
    })
}

/// Per sensor, the fitted offset's error (mm, degrees) against the offsets that
/// made a simulated recording, when it has them (else against the calibration
/// it carries; none without either).
fn offset_errors(rec: &Recording, subject: &Subject) -> Option<Vec<(f64, f64)>> {
    let truth = rec.worn_offsets.as_ref().or(rec.offsets.as_ref())?;
    let est = subject.mean_offsets(&rec.sensor_names).unwrap_or_default();
    let errors = est
        .iter()
        .zip(truth.means.iter().zip(&truth.rotations))
        .map(|(e, (t, r))| {
            let angle = empose_body::rotation::angle_between(r, &e.rotation);
            ((e.translation - t).norm() * 1000.0, angle.to_degrees())
        })
        .collect();
    Some(errors)
}

/// `empose calibrate`: subject offsets from a recording with reference poses.
pub fn calibrate(a: &CalibrateArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    let m = BodyModel::load_or_default(a.model.as_deref())?;
    let rec = Recording::open(&a.recording)?;
    let subject = fit_subject(a, &m, &rec)?;
    empose_io::write_bytes(&a.out, subject.to_toml().as_bytes())?;
    let errors = offset_errors(&rec, &subject);
    let rotation_deg = |s: &empose_sensors::subject::SubjectSensor| Vec3::from(s.rotation).norm().to_degrees();
    if a.json {
        let sensors: Vec<_> = subject
            .sensors
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let mut o = json!({"name": s.name, "translation_mm": s.translation_mean.map(|x| x * 1000.0), "rotation_deg": rotation_deg(s)});
                if let Some(e) = &errors {
                    o["translation_error_mm"] = json!(e[k].0);
                    o["rotation_error_deg"] = json!(e[k].1);
                }
                o
            })
            .collect();
        return crate::print_json(&json!({"subject": a.out.display().to_string(), "sensors": sensors}));
    }
    eprintln!("wrote {}", a.out.display());
    for (k, s) in subject.sensors.iter().enumerate() {
        let t = Vec3::from(s.translation_mean) * 1000.0;
        let err = errors.as_ref().map(|e| format!("  (error {:.2} mm, {:.2} deg)", e[k].0, e[k].1)).unwrap_or_default();
        println!("{:18} t = ({:6.1}, {:6.1}, {:6.1}) mm  R = {:6.1} deg{err}", s.name, t.x, t.y, t.z, rotation_deg(s));
    }
    Ok(())
}
