//! Synthetic data for training and evaluation: clips of one split from an
//! imported motion directory, and synthetic sensor sequences read off them (paper Sec. 5.3: virtual sensors on
//! real motion capture, per-sequence subject offsets, optionally the EM
//! tracker's physics, noise and drops), normalised exactly as inference does.

use std::path::Path;

use anyhow::{bail, Context, Result};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;

use crate::gradient::{joint_positions, Scratch};
use crate::{Normalised, Normaliser, ParamLayout};
use empose_body::{rotation, BodyModel, Mat3, Pose, Vec3};
use empose_em::EmConfig;
use empose_motion::MotionClip;
use empose_sensors::{Placement, RigState, SensorOffset, SensorReading, SensorRig, SensorSpec, Subject};

/// The clips of one split, as listed in `manifest.json` of `empose motion import`.
pub struct Clips {
    /// The clips.
    pub clips: Vec<MotionClip>,
    /// Their file names.
    pub names: Vec<String>,
    /// Training sampling weight per frame of each clip (the manifest's `weight`, default 1).
    pub weights: Vec<f64>,
}

impl Clips {
    /// Loads every clip of `split` ("train", "validation", "test") listed in
    /// `DIR/manifest.json`, at most `limit` of them (in manifest order). Training
    /// leaves out clips the import quarantined (motion outside the anatomical
    /// limits); validation and test keep every clip.
    pub fn load(dir: &Path, split: &str, limit: Option<usize>) -> Result<Self> {
        let path = dir.join("manifest.json");
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("{}: no manifest; make one with `empose motion import`", path.display()))?;
        let manifest: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("{}: not JSON", path.display()))?;
        let entries = manifest["clips"].as_array().with_context(|| format!("{}: no 'clips' list", path.display()))?;
        let listed: Vec<(String, f64)> = entries
            .iter()
            .filter(|c| c["split"] == split)
            .filter(|c| split != "train" || c["quarantined"] != true)
            .filter_map(|c| Some((c["file"].as_str()?.to_string(), c["weight"].as_f64().unwrap_or(1.0))))
            .take(limit.unwrap_or(usize::MAX))
            .collect();
        if let Some((f, w)) = listed.iter().find(|(_, w)| !(w.is_finite() && *w > 0.0)) {
            bail!("{}: clip '{f}' has weight {w}; weights must be positive", path.display());
        }
        let (files, weights): (Vec<String>, Vec<f64>) = listed.into_iter().unzip();
        if files.is_empty() {
            bail!("{}: no clips in split '{split}'", path.display());
        }
        let clips = files
            .par_iter()
            .map(|f| MotionClip::read(&dir.join(f)).map_err(anyhow::Error::from))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self { clips, names: files, weights })
    }

    /// Clips of equal weight.
    pub fn new(clips: Vec<MotionClip>, names: Vec<String>) -> Self {
        let weights = vec![1.0; clips.len()];
        Self { clips, names, weights }
    }

    /// Total frames.
    pub fn frames(&self) -> usize {
        self.clips.iter().map(|c| c.frames()).sum()
    }
}

/// How synthetic windows are made.
#[derive(Debug, Clone)]
pub struct Synthesis {
    /// Frame rate, Hz.
    pub fps: f64,
    /// Random subject offsets per sequence (off: sensors on the skin).
    pub offsets: bool,
    /// The EM tracker model; `None` for ideal virtual sensors.
    pub em: Option<EmConfig>,
    /// Calibration error of the offsets removed before estimation: translation (m)
    /// and rotation (rad) standard deviations per axis.
    pub calibration_sigma: (f64, f64),
    /// Standard deviation of the random shape coefficients.
    pub shape_sigma: f64,
}

impl Default for Synthesis {
    fn default() -> Self {
        Self { fps: 60.0, offsets: true, em: None, calibration_sigma: (0.003, 0.02), shape_sigma: 1.0 }
    }
}

/// One synthetic sequence: calibrated readings (subject's estimated mean offsets
/// removed), presence, and the true world poses.
#[derive(Debug, Clone)]
pub struct Sequence {
    /// frames x sensors.
    pub readings: Vec<SensorReading>,
    /// Presence, frames x sensors.
    pub mask: Vec<bool>,
    /// True poses (world).
    pub truth: Vec<Pose>,
}

/// The sensors of a checkpoint, plus the emitter for EM simulation.
pub struct Sensors {
    /// Sensors in input order.
    pub rig: SensorRig,
    /// The same sensors with the emitter as one more, last.
    with_emitter: SensorRig,
}

impl Sensors {
    /// The built-in placement's `names` on `model`, with its emitter.
    pub fn new(model: &BodyModel, names: &[String]) -> Result<Self> {
        let rig = crate::rig_for(model, names)?;
        let placement = Placement::builtin(&model.id)?;
        let emitter =
            placement.emitter.clone().with_context(|| format!("no [emitter] in the placement of '{}'", model.id))?;
        let mut specs: Vec<SensorSpec> =
            names.iter().filter_map(|n| placement.sensors.iter().find(|s| &s.name == n).cloned()).collect();
        specs.push(SensorSpec { name: "emitter".into(), vertex: emitter.vertex, neighbor: emitter.neighbor });
        let with_emitter = SensorRig::new(model, &Placement { sensors: specs, ..placement })?;
        Ok(Self { rig, with_emitter })
    }
}

fn gaussian(rng: &mut impl Rng) -> f64 {
    StandardNormal.sample(rng)
}

/// A clip frame at time t, with shape `betas`.
fn pose_at(model: &BodyModel, clip: &MotionClip, t: f64, betas: &[f64]) -> Pose {
    let (rot, trans) = clip.sample(t);
    Pose::from_parts(model, &rot, trans, betas)
}

impl Synthesis {
    /// A sequence of `frames` frames from `clip` starting at `start` seconds.
    pub fn sequence(
        &self,
        model: &BodyModel,
        sensors: &Sensors,
        clip: &MotionClip,
        start: f64,
        frames: usize,
        seed: u64,
    ) -> Sequence {
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let s = sensors.rig.len();
        let betas: Vec<f64> =
            (0..model.shape_dims).map(|_| (self.shape_sigma * gaussian(&mut rng)).clamp(-3.0, 3.0)).collect();
        let (drawn, mean) = if self.offsets {
            let subject = Subject::random(&sensors.rig.names, &mut rng);
            let drawn = subject.sample_offsets(&sensors.rig.names, &mut rng).expect("subject of these sensors");
            let mean = subject.mean_offsets(&sensors.rig.names).expect("subject of these sensors");
            (drawn, mean)
        } else {
            (vec![SensorOffset::default(); s], vec![SensorOffset::default(); s])
        };
        // What a calibration would give: the subject's mean, slightly wrong.
        let (st, sr) = self.calibration_sigma;
        let calibrated: Vec<SensorOffset> = mean
            .iter()
            .map(|o| {
                if !self.offsets {
                    return *o;
                }
                let dt = Vec3::new(gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)) * st;
                let dr = Vec3::new(gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng)) * sr;
                SensorOffset { translation: o.translation + dt, rotation: o.rotation * rotation::exp(&dr) }
            })
            .collect();
        let times: Vec<f64> = (0..frames).map(|f| start + f as f64 / self.fps).collect();
        let truth: Vec<Pose> = times.iter().map(|&t| pose_at(model, clip, t, &betas)).collect();
        let (raw, mask) = match &self.em {
            None => {
                let mut state = RigState::default();
                let mut out = Vec::with_capacity(frames * s);
                for p in &truth {
                    sensors.rig.read(model, p, &drawn, &mut state);
                    out.extend_from_slice(&state.readings);
                }
                (out, vec![true; frames * s])
            }
            Some(config) => {
                let mut full = drawn.clone();
                full.push(SensorOffset::default());
                let rig = &sensors.with_emitter;
                let mut st = RigState::default();
                rig.read(model, &Pose::rest(model), &full, &mut st);
                let e0 = st.readings[s];
                let prior: Vec<Vec3> =
                    st.readings[..s].iter().map(|r| e0.rotation.transpose() * (r.position - e0.position)).collect();
                let mut clean = |t: f64| {
                    rig.read(model, &pose_at(model, clip, start + t, &betas), &full, &mut st);
                    (st.readings[s], st.readings[..s].to_vec())
                };
                let duration = (frames - 1) as f64 / self.fps;
                let sim = empose_em::simulate(config, duration, self.fps, &prior, seed, &mut clean);
                let mut readings = sim.readings;
                let mut mask = sim.mask;
                readings.resize(frames * s, SensorReading { position: Vec3::zeros(), rotation: Mat3::identity() });
                mask.resize(frames * s, false);
                (readings, mask)
            }
        };
        let readings = raw.iter().enumerate().map(|(i, r)| calibrated[i % s].remove(r)).collect();
        Sequence { readings, mask, truth }
    }
}

/// One sequence made ready for the network: inputs, normalised frames (for the
/// gradient input and L_r), and the targets in the normalised frame.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// frames x D network input.
    pub x: Vec<f32>,
    /// Normalised frames.
    pub frames: Vec<Normalised>,
    /// frames x |Omega| targets.
    pub targets: Vec<f32>,
    /// Target joint positions per frame (layout joints, zero translation).
    pub joints: Vec<Vec<Vec3>>,
}

/// Normalises a sequence and expresses its truth in the normalised frames.
pub fn prepare(model: &BodyModel, layout: &ParamLayout, normaliser: &Normaliser, seq: &Sequence, s: usize) -> Prepared {
    let mut norm = normaliser.clone();
    norm.reset();
    let root = model.order[0];
    let mut scratch = Scratch::default();
    let (mut x, mut frames, mut targets, mut joints) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (f, truth) in seq.truth.iter().enumerate() {
        let n = norm.push(&seq.readings[f * s..(f + 1) * s], &seq.mask[f * s..(f + 1) * s]);
        let mut local = truth.clone();
        local.rotations[root] = rotation::log(&(n.rotation.transpose() * rotation::exp(&truth.rotations[root])));
        let t = layout.from_pose(&local);
        joints.push(joint_positions(model, layout, &t, &mut scratch));
        x.extend_from_slice(&n.x);
        targets.extend_from_slice(&t);
        frames.push(n);
    }
    Prepared { x, frames, targets, joints }
}
