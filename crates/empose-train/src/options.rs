//! Everything a training run is a function of ([`TrainOptions`], the authors'
//! settings by default), and which of it may change when a run is resumed.

use serde::{Deserialize, Serialize};

use empose_model::{Arch, Inputs, OffsetModel, Reference, Sizes};
use empose_motion::manifest::Quarantine;
use empose_sensors::Subject;
use empose_synth::Augment;

/// Weights of the training loss terms (the authors' published 6-sensor values).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LossWeights {
    /// L1 on pose parameters.
    pub pose: f64,
    /// L1 on shape.
    pub shape: f64,
    /// Sum of joint position errors.
    pub fk: f64,
    /// Reconstruction loss L_r.
    pub r: f64,
    /// Joint acceleration against the truth's over each window (not in the
    /// paper; 0 = the authors' loss): `sum_t sum_j ||A_tj - A*_tj||`, with
    /// `A_t = J_{t+1} - 2 J_t + J_{t-1}`. It penalises frame-to-frame noise the
    /// truth does not have while leaving real accelerations free. On every
    /// estimate, or with the temporal gate on the gated output only.
    #[serde(default)]
    pub acc: f64,
}

impl Default for LossWeights {
    fn default() -> Self {
        Self { pose: 10.0, shape: 1.0, fk: 0.1, r: 0.01, acc: 0.0 }
    }
}

/// Everything a training run is a function of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainOptions {
    /// Architecture.
    pub arch: Arch,
    /// Sensor names (input order).
    pub sensors: Vec<String>,
    /// Network sizes.
    pub sizes: Sizes,
    /// Input rotation reference.
    pub reference: Reference,
    /// Sensor quantities used.
    pub inputs: Inputs,
    /// Windows per batch.
    pub batch: usize,
    /// Window length, frames (at 60 fps).
    pub window: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Loss weights.
    pub weights: LossWeights,
    /// Optimiser steps in all.
    pub steps: usize,
    /// Seed of initialisation and batches.
    pub seed: u64,
    /// Simulate the EM tracker (noise, drops) instead of ideal sensors.
    pub em: bool,
    /// Random subject offsets per sequence.
    pub offsets: bool,
    /// Validate every this many steps (0: only at the end).
    pub validate_every: usize,
    /// Validation clips used (first ones of the validation split).
    pub validation_clips: usize,
    /// Store the inference weights as f16.
    pub f16: bool,
    /// Standard deviation of the random shape coefficients per sequence.
    #[serde(default = "unit")]
    pub shape_sigma: f64,
    /// Motion and sensor augmentation (off: the paper's synthesis).
    #[serde(default)]
    pub augment: Augment,
    /// The manifest's datasets trained and validated on (empty: all).
    #[serde(default)]
    pub datasets: Vec<String>,
    /// What the training data and the checkpoint model of the offsets (Table 3's
    /// "no t" and "no [R|t]" ablations model less).
    #[serde(default)]
    pub offset_model: OffsetModel,
    /// The participants whose offsets training draws, one per sequence (Table 4's
    /// known subjects); empty: a new random subject for every sequence.
    #[serde(default)]
    pub subjects: Vec<Subject>,
    /// What training leaves out of the motion outside the anatomical limits
    /// (runs from before it was an option: the quarantined clips whole).
    #[serde(default = "Quarantine::before_frames")]
    pub quarantine: Quarantine,
    /// Joints moved into their anatomical limits on the frames training would
    /// leave out (`Clips::clamp_into_limits`); empty: none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub clamp_joints: Vec<String>,
    /// The checkpoint whose weights the run started from (a fine-tune; none:
    /// initialised from the seed), as given on the command line.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init_from: Option<String>,
    /// Far-off starts for the learned steps: half the windows begin the
    /// refinement from Omega^(0) with every joint turned by a random axis-angle
    /// offset of up to this standard deviation per axis (radians; scaled per
    /// window by a uniform draw in [0, 1], the same over the window; the RNN
    /// is not trained through those windows), so that the steps learn to
    /// follow dL_r/dOmega from far (0: off).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub init_noise: f64,
}

fn unit() -> f64 {
    1.0
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl TrainOptions {
    /// The authors' settings for `arch` and `sensors`.
    pub fn authors(arch: Arch, sensors: Vec<String>) -> Self {
        let six = sensors.len() <= 6;
        let mut sizes = Sizes::default();
        if six {
            sizes.iterations = 2;
        }
        Self {
            arch,
            sensors,
            sizes,
            reference: Reference::Smoothed,
            inputs: Inputs::default(),
            batch: 16,
            window: 32,
            lr: if six { 5e-4 } else { 1e-3 },
            weights: LossWeights::default(),
            steps: 10_000,
            seed: 0,
            em: false,
            offsets: true,
            validate_every: 1000,
            validation_clips: 24,
            f16: false,
            shape_sigma: 1.0,
            augment: Augment::default(),
            datasets: Vec::new(),
            offset_model: OffsetModel::Full,
            subjects: Vec::new(),
            quarantine: Quarantine::default(),
            clamp_joints: Vec::new(),
            init_from: None,
            init_noise: 0.0,
        }
    }
}

/// What resuming a saved run with other options changes in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Resume {
    /// A temporal gate is added to a model trained without one (it starts nearly open).
    pub adds_gate: bool,
}

impl TrainOptions {
    /// Whether a run saved with `saved` may go on under these options. The step
    /// budget, the learning rate (a schedule by hand), the acceleration weight,
    /// the augmentation and the joints clamped into their limits (a fine-tune), the validation cadence and the weight
    /// storage may change, and a gate may be added; everything else must be the
    /// same run, so that the same sequence of commands gives the same weights.
    /// Else the options that differ, by name, with both values.
    pub fn resumes(&self, saved: &Self) -> Result<Resume, String> {
        let adds_gate = !saved.sizes.gate && self.sizes.gate;
        let comparable = Self {
            steps: self.steps,
            lr: self.lr,
            f16: self.f16,
            validate_every: self.validate_every,
            validation_clips: self.validation_clips,
            shape_sigma: self.shape_sigma,
            augment: self.augment,
            init_noise: self.init_noise,
            clamp_joints: self.clamp_joints.clone(),
            weights: LossWeights { acc: self.weights.acc, ..saved.weights },
            sizes: Sizes { gate: saved.sizes.gate || adds_gate, ..saved.sizes },
            ..saved.clone()
        };
        if &comparable == self {
            return Ok(Resume { adds_gate });
        }
        Err(differences(&comparable, self).join(", "))
    }
}

/// The fields (dotted paths) in which two option sets differ, with both values.
fn differences(saved: &TrainOptions, now: &TrainOptions) -> Vec<String> {
    fn walk(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
        match (a, b) {
            (serde_json::Value::Object(x), serde_json::Value::Object(y)) => {
                for (k, v) in x {
                    let sub = if path.is_empty() { k.clone() } else { format!("{path}.{k}") };
                    walk(&sub, v, y.get(k).unwrap_or(&serde_json::Value::Null), out);
                }
            }
            _ if a != b => out.push(format!("{path}: {a} then, {b} now")),
            _ => {}
        }
    }
    let mut out = Vec::new();
    let json = |o: &TrainOptions| serde_json::to_value(o).unwrap_or_default();
    walk("", &json(saved), &json(now), &mut out);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resume_may_change_the_schedule_and_add_a_gate_but_not_the_run() {
        let saved = TrainOptions::authors(Arch::LgdRnn, vec!["a".into(), "b".into()]);
        let mut now = saved.clone();
        now.steps = 99;
        now.lr = 1e-5;
        now.weights.acc = 2.0;
        now.augment.mirror = true;
        now.clamp_joints = vec!["LeftFoot".into()];
        now.init_noise = 0.2;
        now.f16 = true;
        assert_eq!(now.resumes(&saved), Ok(Resume { adds_gate: false }));
        now.sizes.gate = true;
        assert_eq!(now.resumes(&saved), Ok(Resume { adds_gate: true }));
        // A gate cannot be taken away, and the run itself cannot change.
        assert!(saved.resumes(&now).unwrap_err().contains("sizes.gate: true then, false now"));
        let mut other = saved.clone();
        other.seed = 7;
        other.weights.pose = 1.0;
        let err = other.resumes(&saved).unwrap_err();
        assert!(err.contains("seed: 0 then, 7 now") && err.contains("weights.pose"), "{err}");
        assert!(!err.contains("steps"), "{err}");
    }
}
