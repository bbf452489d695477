//! The EM-POSE evaluation protocol (as the authors' code computes it): MPJPE over
//! 20 joints with translation removed, PA-MPJPE after a per-frame similarity
//! Procrustes over 22 joints, MPJAE over 15 joints' global orientations with the
//! root set to identity, averages pooled over frames; frames with a missing
//! sensor excluded for the paper protocol, kept for the all-frames variant, each
//! with its per-frame standard deviation. Plus jitter within each sequence and
//! per-joint errors under the model's joint names. Joint sets are named per body
//! model.
#![forbid(unsafe_code)]

pub mod joints;
pub mod metrics;

pub use joints::JointSets;
pub use metrics::{every_sensor_present, jitter, score, Evaluation, JointError, ScoreError, ScoredSequence, Scores};
