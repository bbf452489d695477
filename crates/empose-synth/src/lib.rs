//! Synthetic sensor data for empose, between the estimator and motion data below
//! and training and the command line above: the clips of a split, synthetic
//! sensor sequences read off real motion (paper Sec. 5.3: virtual sensors on
//! motion capture, per-sequence subject offsets, optionally the EM tracker's
//! physics, noise and drops) normalised exactly as inference does, and a body
//! model's skeleton as a retarget target. A clip simulated as a recording
//! ([`Synthesis::recording`]) and a recording from disk become the same
//! [`EvalSequence`], estimated and scored one way ([`evaluate`]). Training,
//! evaluation, the demo and the benchmarks all draw their data from here, so
//! they measure one thing.
#![forbid(unsafe_code)]

pub mod arms;
pub mod bends;
pub mod calibration;
pub mod evaluation;
pub mod rate;
pub mod recording;
pub mod skeleton;
pub mod subsets;
pub mod synthesis;

pub use arms::{arm_joints, Arms};
pub use calibration::calibration_motion;
pub use evaluation::{
    calibrated_offsets, estimate, evaluate, score_poses, sensor_inputs, EvalSequence, PoseMethod, Refined, Report,
    SensorInputs,
};
pub use rate::{at_rate, recorded_fps, AtRate, RateChange};
pub use skeleton::target_skeleton;
pub use synthesis::{pose_at, prepare, Augment, Clips, Prepared, Sensors, Sequence, Synthesis, Wearer};
