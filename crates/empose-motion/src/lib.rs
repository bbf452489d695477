//! Motion data for empose: BVH files (any hierarchy and channel layout, plain or
//! gzip) read into joint hierarchies with per-frame channel values, world-space
//! forward kinematics of those skeletons, and BVH output. It sits left of the
//! body model in the data flow and knows nothing about meshes or sensors.

pub mod bvh;

pub use bvh::{Bvh, BvhError, BvhFileError, BvhJoint, Channel};
