//! Motion data for empose: BVH files (any hierarchy and channel layout, plain or
//! gzip) and their world-space forward kinematics, retargeting onto a body
//! model's skeleton through a joint map, canonical motion clips (`.npz`) with
//! resampling and mirroring, and BVH output. It sits left of the body model in the
//! data flow: it takes the target skeleton as plain data and knows nothing about
//! meshes or sensors.

pub mod amass;
pub mod bvh;
pub mod clip;
pub mod resample;
pub mod retarget;
pub mod split;

pub use bvh::{Bvh, BvhError, BvhFileError, BvhJoint, Channel};
pub use clip::{bvh_from_clip, MotionClip};
pub use retarget::{JointMap, RetargetError, RetargetQuality, Retargeter, TargetSkeleton};
