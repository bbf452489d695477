//! A whole clip as a sensor recording: what `empose simulate` writes and what
//! `eval`, the demo and `bench infer` score when given motion instead of a
//! recording, so that every command measures the same thing.

use anyhow::{bail, Result};
use rand::SeedableRng;

use crate::synthesis::{pose_at, Draw, SensorTrack, Sensors, Synthesis, Wearer};
use empose_body::BodyModel;
use empose_motion::MotionClip;
use empose_sensors::{GroundTruth, Recording, SensorOffset, SubjectOffsets};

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
        let draw = self.draw(model, names, clip, &mut rng)?;
        let timestamps: Vec<f64> = (0..frames).map(|f| f as f64 / self.fps).collect();
        let pose = |t: f64| pose_at(model, clip, t, &draw.betas);
        let SensorTrack { truth, readings, mask, em } =
            self.read_sensors(model, sensors, self.em.as_ref(), &draw, pose, frames, seed);
        let (clean, flags) = match em {
            Some((clean, flags)) => (clean, Some(flags)),
            None => (readings.clone(), None),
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
