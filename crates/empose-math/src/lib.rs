//! Small shared math for empose: 3-vectors and 3x3 matrices in f64, and rotations
//! (axis-angle exponential map and its right Jacobian, the continuous 6D
//! representation, quaternion interpolation, Euler angles), each with the
//! derivatives the rest of the system needs. Every stage uses this one copy.

pub mod chain;
pub mod procrustes;
pub mod rotation;
pub mod skeletons;

/// 3-vector in f64.
pub type Vec3 = nalgebra::Vector3<f64>;
/// 3x3 matrix in f64.
pub type Mat3 = nalgebra::Matrix3<f64>;
