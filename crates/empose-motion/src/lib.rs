//! Motion data for empose: BVH files (any hierarchy and channel layout, plain or
//! gzip) and their world-space forward kinematics, retargeting onto a body
//! model's skeleton through a joint map (bone frames and twist, from a declared
//! reference pose) with anatomical plausibility checks, canonical motion clips (`.npz`) with
//! resampling and mirroring, and BVH output. It sits left of the body model in the
//! data flow: it takes the target skeleton as plain data and knows nothing about
//! meshes or sensors.
#![forbid(unsafe_code)]

pub mod amass;
pub mod anatomy;
pub mod bvh;
pub mod clip;
pub mod derive;
pub mod manifest;
pub mod resample;
pub mod retarget;
pub mod split;
pub mod symmetry;
pub mod twist_repair;

pub use anatomy::{JointLimits, LimitsReport, Reading, SwingTwist};
pub use bvh::{Bvh, BvhError, BvhFileError, BvhJoint, Channel};
pub use clip::{bvh_from_clip, MotionClip};
pub use derive::{align_hinges, mean_rotations, reference_of, standing_frame, standing_rotations, HingeFit};
pub use manifest::{Manifest, ManifestClip};
pub use retarget::{
    JointAngleCheck, JointMap, ReferenceCheck, ReferenceKind, ReferencePose, RetargetError, RetargetQuality,
    Retargeter, TargetSkeleton,
};
pub use symmetry::RigMirror;
pub use twist_repair::{RepairReport, TwistRepair};
