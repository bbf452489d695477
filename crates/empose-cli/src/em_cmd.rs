//! `empose simulate` and `empose accuracy`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use rand::SeedableRng;
use serde_json::json;

use empose_body::{BodyModel, Mat3, Pose, Vec3};
use empose_em::accuracy::{align, median};
use empose_em::EmConfig;
use empose_motion::MotionClip;
use empose_sensors::{
    GroundTruth, Placement, Recording, RigState, SensorReading, SensorRig, SensorSpec, Subject, SubjectOffsets,
};

#[derive(Args)]
pub struct SimulateArgs {
    /// Motion clip (.npz) on the body model.
    #[arg(long)]
    motion: PathBuf,
    /// 6, 12 or a placement TOML file.
    #[arg(long, default_value = "12")]
    sensors: String,
    /// `random` (seeded) or a subject TOML file; default: sensors on the skin.
    #[arg(long)]
    subject: Option<String>,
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
    #[arg(long)]
    json: bool,
}

/// A clip frame at time t as a body pose.
fn pose_at(m: &BodyModel, clip: &MotionClip, t: f64) -> Pose {
    let (rot, trans) = clip.sample(t);
    Pose::from_parts(m, &rot, trans, &clip.betas)
}

pub fn simulate(a: &SimulateArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    if !(a.fps > 0.0 && a.fps <= empose_em::simulate::MAX_RATE_HZ) {
        bail!("--fps {}: expected a rate in (0, {}] frames/s", a.fps, empose_em::simulate::MAX_RATE_HZ);
    }
    let m = BodyModel::load_or_default(a.model.as_deref())?;
    let clip = MotionClip::read(&a.motion)?;
    if clip.joint_names != m.joint_names {
        bail!("{}: the clip is not on this body model's skeleton", a.motion.display());
    }
    if clip.frames() < 2 {
        bail!("{}: a simulation needs at least 2 frames, the clip has {}", a.motion.display(), clip.frames());
    }
    let placement = Placement::preset(&a.sensors, &m)?;
    let names = placement.names();
    let mut rng = rand::rngs::StdRng::seed_from_u64(a.seed);
    let subject = match a.subject.as_deref() {
        None => None,
        Some("random") => Some(Subject::random(&names, &mut rng)),
        Some(path) => Some(Subject::from_file(Path::new(path))?),
    };
    let offsets = match &subject {
        Some(s) => s.sample_offsets(&names, &mut rng)?,
        None => Vec::new(),
    };
    // The emitter is read like one more sensor, without offsets.
    let emitter = placement
        .emitter
        .clone()
        .with_context(|| format!("the placement for '{}' names no [emitter] location", m.id))?;
    let mut with_emitter = placement.clone();
    with_emitter.sensors.push(SensorSpec {
        name: "emitter".into(),
        vertex: emitter.vertex,
        neighbor: emitter.neighbor,
    });
    let rig = SensorRig::new(&m, &with_emitter)?;
    let s = names.len();
    let mut full_offsets = offsets.clone();
    full_offsets.resize(s + 1, Default::default());
    let mut st = RigState::default();
    let mut clean = |t: f64| -> (SensorReading, Vec<SensorReading>) {
        rig.read(&m, &pose_at(&m, &clip, t), &full_offsets, &mut st);
        (st.readings[s], st.readings[..s].to_vec())
    };
    let duration = (clip.frames().saturating_sub(1)) as f64 / clip.fps;
    let (timestamps, readings, clean_readings, mask, flags) = if a.em {
        let config = match &a.profile {
            Some(p) => EmConfig::parse(
                &std::fs::read_to_string(p).with_context(|| p.display().to_string())?,
                &p.display().to_string(),
            )
            .map_err(anyhow::Error::msg)?,
            None => EmConfig::default(),
        };
        // Body-worn prior: where each sensor sits relative to the emitter at rest.
        let (e0, s0) = {
            let mut st0 = RigState::default();
            rig.read(&m, &Pose::rest(&m), &full_offsets, &mut st0);
            (st0.readings[s], st0.readings[..s].to_vec())
        };
        let prior: Vec<Vec3> = s0.iter().map(|r| e0.rotation.transpose() * (r.position - e0.position)).collect();
        let sim = empose_em::simulate(&config, duration, a.fps, &prior, a.seed, &mut clean);
        (sim.timestamps, sim.readings, sim.clean, sim.mask, Some(sim.flags))
    } else {
        let count = (duration * a.fps).floor() as usize + 1;
        let times: Vec<f64> = (0..count).map(|i| i as f64 / a.fps).collect();
        let readings: Vec<SensorReading> = times.iter().flat_map(|&t| clean(t).1).collect();
        let n = readings.len();
        (times, readings.clone(), readings, vec![true; n], None)
    };
    let truth_poses: Vec<Pose> = timestamps.iter().map(|&t| pose_at(&m, &clip, t)).collect();
    let recording = Recording {
        sensor_names: names.clone(),
        timestamps: timestamps.clone(),
        readings,
        mask,
        truth: Some(GroundTruth {
            poses: truth_poses.iter().flat_map(|p| p.rotations.clone()).collect(),
            joints: m.num_joints(),
            betas: truth_poses.first().map(|p| p.betas.clone()).unwrap_or_default(),
            trans: truth_poses.iter().map(|p| p.trans).collect(),
        }),
        // The offsets that made this recording: this sequence's draw of the translations.
        offsets: (!offsets.is_empty()).then(|| SubjectOffsets {
            means: offsets.iter().map(|o| o.translation).collect(),
            covs: subject
                .as_ref()
                .map(|sub| sub.sensors.iter().map(|x| Mat3::from_fn(|r, c| x.translation_cov[r][c])).collect())
                .unwrap_or_default(),
            rotations: offsets.iter().map(|o| o.rotation).collect(),
        }),
        clean: Some(clean_readings),
        flags,
        source: format!(
            "simulated from {} ({}, seed {})",
            clip.source,
            if a.em { "EM physics" } else { "ideal" },
            a.seed
        ),
    };
    recording.write(&a.out)?;
    report(
        &recording,
        a.json,
        &format!("wrote {} ({} frames at {} Hz, {} sensors)", a.out.display(), recording.frames(), a.fps, s),
    )
}

/// Per-sensor median errors of delivered against clean readings, and drop rates.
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
    #[arg(long)]
    json: bool,
}

/// `empose calibrate`: subject offsets from a recording with reference poses.
pub fn calibrate(a: &CalibrateArgs) -> Result<()> {
    empose_io::check_output(&a.out, a.force)?;
    let m = BodyModel::load_or_default(a.model.as_deref())?;
    let rec = Recording::open(&a.recording)?;
    let reference_poses = || -> Result<Vec<Pose>> {
        Ok(match &a.reference {
            Some(path) => {
                let clip = MotionClip::read(path)?;
                // The reference must cover the recording: poses are not extrapolated.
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
                rec.timestamps.iter().map(|&t| pose_at(&m, &clip, t)).collect()
            }
            None => {
                let truth = rec.truth.as_ref().with_context(|| {
                    format!("{} has no reference poses; pass --reference, or --blind", a.recording.display())
                })?;
                truth.poses_on(&m).map_err(|e| anyhow::anyhow!("{}: {e}", a.recording.display()))?
            }
        })
    };
    let full = Placement::builtin(&m.id)?;
    let sensors = rec
        .sensor_names
        .iter()
        .map(|n| {
            full.sensors
                .iter()
                .find(|s| &s.name == n)
                .cloned()
                .with_context(|| format!("sensor '{n}' is not in the placement table of '{}'", m.id))
        })
        .collect::<Result<Vec<_>>>()?;
    let rig = SensorRig::new(&m, &Placement { model: full.model.clone(), emitter: None, sensors })?;
    let name = a.recording.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let subject = if a.blind {
        let result = empose_sensors::calibrate::calibrate_blind(
            &m,
            &rig,
            &rec.readings,
            &rec.mask,
            rec.frames(),
            a.rounds,
            &name,
        )
        .with_context(|| format!("{}: --blind", a.recording.display()))?;
        eprintln!("mean L_r per sensor after each round: {:?}", result.loss_per_round);
        result.subject
    } else {
        empose_sensors::calibrate::calibrate_with_reference(
            &m,
            &rig,
            &rec.readings,
            &rec.mask,
            &reference_poses()?,
            &name,
        )
        .with_context(|| {
            let reference = a.reference.as_ref().map_or("its own ground truth".into(), |p| p.display().to_string());
            format!("{}: calibration against {reference}", a.recording.display())
        })?
    };
    empose_io::write_bytes(&a.out, subject.to_toml().as_bytes())?;
    // Against the offsets that made a simulated recording, when it has them.
    let errors: Option<Vec<(f64, f64)>> = rec.offsets.as_ref().map(|truth| {
        let est = subject.mean_offsets(&rec.sensor_names).unwrap_or_default();
        est.iter()
            .zip(truth.means.iter().zip(&truth.rotations))
            .map(|(e, (t, r))| {
                (
                    (e.translation - t).norm() * 1000.0,
                    empose_body::rotation::log(&(r.transpose() * e.rotation)).norm().to_degrees(),
                )
            })
            .collect()
    });
    if a.json {
        let sensors: Vec<_> = subject
            .sensors
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let mut o = json!({"name": s.name, "translation_mm": s.translation_mean.map(|x| x * 1000.0), "rotation_deg": Vec3::from(s.rotation).norm().to_degrees()});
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
        println!(
            "{:18} t = ({:6.1}, {:6.1}, {:6.1}) mm  R = {:6.1} deg{err}",
            s.name,
            t.x,
            t.y,
            t.z,
            Vec3::from(s.rotation).norm().to_degrees()
        );
    }
    Ok(())
}
