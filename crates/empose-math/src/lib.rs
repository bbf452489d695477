//! Small shared math for empose: 3-vectors and 3x3 matrices in f64, and rotations
//! (axis-angle exponential map and its right Jacobian, the continuous 6D
//! representation, quaternion interpolation, Euler angles), each with the
//! derivatives the rest of the system needs. Every stage uses this one copy.
#![forbid(unsafe_code)]

pub mod chain;
pub mod procrustes;
pub mod rotation;
pub mod skeletons;

/// 3-vector in f64.
pub type Vec3 = nalgebra::Vector3<f64>;
/// 3x3 matrix in f64.
pub type Mat3 = nalgebra::Matrix3<f64>;

/// Rows of three (a flat `(n, 3)` array) as vectors.
pub fn vec3s(flat: &[f64]) -> Vec<Vec3> {
    flat.chunks_exact(3).map(|c| Vec3::new(c[0], c[1], c[2])).collect()
}

/// Vectors as a flat `(n, 3)` array.
pub fn flatten3(v: &[Vec3]) -> Vec<f64> {
    v.iter().flat_map(|x| [x.x, x.y, x.z]).collect()
}
