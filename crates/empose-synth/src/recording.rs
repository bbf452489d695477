//! A whole clip as a sensor recording: what `empose simulate` writes and what
//! `eval`, the demo and `bench infer` score when given motion instead of a
//! recording, so that every command measures the same thing.

use anyhow::{bail, Result};
use rand::SeedableRng;

use crate::synthesis::{pose_at, Draw, Sensors, Synthesis, Wearer};
use empose_body::{BodyModel, Mat3, Pose, Vec3};
use empose_motion::MotionClip;
use empose_sensors::{GroundTruth, Recording, RigState, SensorOffset, SensorReading, SubjectOffsets};

impl Synthesis {
    /// `clip` read by `sensors` as a recording at this rate ([`MotionClip::frames_at`]
    /// frames from its start): the delivered readings (worn offsets, and through the
    /// EM tracker when `em` is set), the truth, the calibration the estimator is to
    /// be given (`offsets`: the subject's mean with the calibration error), the
    /// offsets as worn (`worn_offsets`), the clean sensors and the tracker's flags.
    /// Drawn as [`Synthesis::sequence`] draws (one seed, one subject).
    pub fn recording(&self, model: &BodyModel, sensors: &Sensors, clip: &MotionClip, seed: u64) -> Result<Recording> {
        if clip.joint_names != model.joint_names {
            bail!("the clip is not on the skeleton of body model '{}'", model.id);
        }
        let frames = clip.frames_at(self.fps);
        if frames < 2 {
            bail!("a recording needs at least 2 frames; the clip gives {frames} at {} frames/s", self.fps);
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
        let names = &sensors.rig.names;
        let s = names.len();
        let draw = self.draw(model, names, clip, &mut rng)?;
        let timestamps: Vec<f64> = (0..frames).map(|f| f as f64 / self.fps).collect();
        let truth: Vec<Pose> = timestamps.iter().map(|&t| pose_at(model, clip, t, &draw.betas)).collect();
        let (readings, clean, mask, flags) = match &self.em {
            None => {
                let mut state = RigState::default();
                let mut readings = Vec::with_capacity(frames * s);
                for p in &truth {
                    sensors.rig.read(model, p, &draw.worn, &mut state);
                    readings.extend_from_slice(&state.readings);
                }
                (readings.clone(), readings, vec![true; frames * s], None)
            }
            Some(config) => {
                let mut full = draw.worn.clone();
                full.push(SensorOffset::default());
                let duration = (frames - 1) as f64 / self.fps;
                let prior = sensors.emitter_prior(model, &draw.worn);
                let mut sim = sensors.through_em(config, &prior, duration, self.fps, seed, |t, rig, st| {
                    rig.read(model, &pose_at(model, clip, t, &draw.betas), &full, st)
                });
                let absent = SensorReading { position: Vec3::zeros(), rotation: Mat3::identity() };
                sim.readings.resize(frames * s, absent);
                sim.clean.resize(frames * s, absent);
                sim.mask.resize(frames * s, false);
                sim.flags.resize(frames * s, empose_em::simulate::flags::DROPPED);
                (sim.readings, sim.clean, sim.mask, Some(sim.flags))
            }
        };
        let offsets = |o: &[SensorOffset]| SubjectOffsets {
            means: o.iter().map(|o| o.translation).collect(),
            covs: draw.covs.clone(),
            rotations: o.iter().map(|o| o.rotation).collect(),
        };
        let worn = !matches!(self.wearer, Wearer::Skin);
        let Draw { calibrated, worn: worn_offsets, .. } = &draw;
        Ok(Recording {
            sensor_names: names.clone(),
            timestamps,
            readings,
            mask,
            truth: Some(GroundTruth {
                joints: model.num_joints(),
                poses: truth.iter().flat_map(|p| p.rotations.iter().copied()).collect(),
                betas: draw.betas.clone(),
                trans: truth.iter().map(|p| p.trans).collect(),
            }),
            offsets: worn.then(|| offsets(calibrated)),
            worn_offsets: worn.then(|| offsets(worn_offsets)),
            clean: Some(clean),
            flags,
            source: format!(
                "simulated from {} ({}, seed {seed})",
                clip.source,
                if self.em.is_some() { "EM physics" } else { "ideal" }
            ),
        })
    }
}
