//! Orthogonal Procrustes alignment of point sets: rigid, or similarity with a
//! scale (Umeyama 1991), as used by the sensor accuracy analysis and PA-MPJPE.

use crate::rotation::nearest_rotation;
use crate::{Mat3, Vec3};

/// x -> s R x + t.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Rotation.
    pub rotation: Mat3,
    /// Translation.
    pub translation: Vec3,
    /// Scale (1 for a rigid fit).
    pub scale: f64,
}

impl Similarity {
    /// Applies the transform.
    pub fn apply(&self, x: &Vec3) -> Vec3 {
        self.rotation * x * self.scale + self.translation
    }
}

/// The transform minimising sum |b_i - (s R a_i + t)|^2, with s = 1 unless
/// `with_scale`.
pub fn procrustes(a: &[Vec3], b: &[Vec3], with_scale: bool) -> Similarity {
    let n = a.len().max(1) as f64;
    let ca = a.iter().sum::<Vec3>() / n;
    let cb = b.iter().sum::<Vec3>() / n;
    let h = a.iter().zip(b).fold(Mat3::zeros(), |h, (x, y)| h + (y - cb) * (x - ca).transpose());
    let r = nearest_rotation(&h);
    let scale = if with_scale {
        let var_a: f64 = a.iter().map(|x| (x - ca).norm_squared()).sum();
        // trace(R^T H) / var(a): the optimal scale for the optimal rotation.
        if var_a > 0.0 {
            (r.transpose() * h).trace() / var_a
        } else {
            1.0
        }
    } else {
        1.0
    };
    Similarity { rotation: r, translation: cb - r * ca * scale, scale }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation;

    #[test]
    fn recovers_rigid_and_similarity_transforms() {
        let r = rotation::exp(&Vec3::new(0.3, -1.1, 0.7));
        let t = Vec3::new(0.5, -2.0, 1.0);
        let pts: Vec<Vec3> =
            (0..12).map(|i| Vec3::new((i as f64).sin(), (i * i) as f64 * 0.05, 1.0 - 0.3 * i as f64)).collect();
        let moved: Vec<Vec3> = pts.iter().map(|p| r * p * 1.7 + t).collect();
        let sim = procrustes(&pts, &moved, true);
        assert!(
            (sim.rotation - r).norm() < 1e-9 && (sim.translation - t).norm() < 1e-9 && (sim.scale - 1.7).abs() < 1e-9
        );
        let rigid: Vec<Vec3> = pts.iter().map(|p| r * p + t).collect();
        let fit = procrustes(&pts, &rigid, false);
        assert!((fit.rotation - r).norm() < 1e-9 && (fit.translation - t).norm() < 1e-9 && fit.scale == 1.0);
        assert!((fit.apply(&pts[3]) - rigid[3]).norm() < 1e-9);
    }
}
