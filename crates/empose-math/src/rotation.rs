//! Rotation parameterisations and their derivatives: axis-angle (the exponential
//! map), rotation matrices and the continuous 6D representation.

use crate::{Mat3, Vec3};

/// Below this angle the closed forms lose precision; Taylor series take over.
const SMALL_ANGLE: f64 = 1e-4;

/// The cross-product matrix `[v]x`, so that `[v]x w = v x w`.
pub fn skew(v: &Vec3) -> Mat3 {
    Mat3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Axis-angle to rotation matrix (Rodrigues' formula, the exponential map).
pub fn exp(r: &Vec3) -> Mat3 {
    exp_map(r).0
}

/// The coefficients `(1 - cos t) / t^2` and `(t - sin t) / t^3` of the right
/// Jacobian, computed with the rotation so the backward pass needs no trigonometry.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct JacobianCoeffs(f64, f64);

/// `exp(r)` together with the coefficients of its right Jacobian.
pub fn exp_map(r: &Vec3) -> (Mat3, JacobianCoeffs) {
    let t2 = r.norm_squared();
    let (a, b, c) = if t2 < SMALL_ANGLE * SMALL_ANGLE {
        (1.0 - t2 / 6.0, 0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        let t = t2.sqrt();
        let (s, co) = t.sin_cos();
        let inv = 1.0 / t;
        (s * inv, (1.0 - co) * inv * inv, (t - s) * (inv * inv * inv))
    };
    // R = I + a [r]x + b [r]x^2, with [r]x^2 = r r^T - |r|^2 I.
    let d = 1.0 - b * t2;
    let (x, y, z) = (r.x, r.y, r.z);
    let rot = Mat3::new(
        d + b * x * x,
        b * x * y - a * z,
        b * x * z + a * y,
        b * x * y + a * z,
        d + b * y * y,
        b * y * z - a * x,
        b * x * z - a * y,
        b * y * z + a * x,
        d + b * z * z,
    );
    (rot, JacobianCoeffs(b, c))
}

/// Rotation matrix to axis-angle (the logarithm), with angle in [0, pi].
pub fn log(m: &Mat3) -> Vec3 {
    let c = ((m.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let v = Vec3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]);
    // v = 2 sin(angle) axis: atan2 keeps the angle accurate near 0 and pi,
    // where acos(c) is ill-conditioned.
    let angle = (0.5 * v.norm()).atan2(c);
    if angle < SMALL_ANGLE {
        return v * 0.5;
    }
    if angle > std::f64::consts::PI - 1e-3 {
        // sin(angle) ~ 0: recover the axis from the symmetric part, R + R^T = 2cI + 2(1-c) a a^T.
        let s = (m + m.transpose()) * 0.5 - Mat3::identity() * c;
        let col = (0..3).max_by(|&i, &j| s[(i, i)].total_cmp(&s[(j, j)])).unwrap_or(0);
        let mut axis = Vec3::new(s[(0, col)], s[(1, col)], s[(2, col)]);
        axis /= axis.norm().max(f64::MIN_POSITIVE);
        if axis.dot(&v) < 0.0 {
            axis = -axis;
        }
        return axis * angle;
    }
    v * (angle / (2.0 * angle.sin()))
}

/// Right Jacobian of the exponential map: `exp(r + d) ~ exp(r) exp([J_r(r) d]x)`.
pub fn right_jacobian(r: &Vec3) -> Mat3 {
    right_jacobian_with(r, exp_map(r).1)
}

/// [`right_jacobian`] from coefficients computed by [`exp_map`].
pub fn right_jacobian_with(r: &Vec3, JacobianCoeffs(a, b): JacobianCoeffs) -> Mat3 {
    let k = skew(r);
    Mat3::identity() - k * a + k * k * b
}

/// The body-frame rotation gradient of a matrix gradient: with `dL/dR = g`, the
/// vector `w` such that `dL = w . d` for the perturbation `R exp([d]x)`.
pub fn local_gradient(r: &Mat3, g: &Mat3) -> Vec3 {
    let m = r.transpose() * g;
    Vec3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)])
}

/// Chain rule from `dL/dR` (R = exp(r)) to `dL/dr`.
pub fn exp_backward(r: &Vec3, rot: &Mat3, g: &Mat3) -> Vec3 {
    exp_backward_with(r, rot, exp_map(r).1, g)
}

/// [`exp_backward`] with the coefficients from [`exp_map`].
pub fn exp_backward_with(r: &Vec3, rot: &Mat3, coeffs: JacobianCoeffs, g: &Mat3) -> Vec3 {
    right_jacobian_transpose_mul(r, coeffs, &local_gradient(rot, g))
}

/// `J_r(r)^T w`: a body-frame rotation gradient `w` as an axis-angle gradient.
pub fn right_jacobian_transpose_mul(r: &Vec3, JacobianCoeffs(a, b): JacobianCoeffs, w: &Vec3) -> Vec3 {
    // J_r^T w = w + a [r]x w + b [r]x^2 w, as [r]x^T = -[r]x.
    let rw = r.cross(w);
    w + rw * a + r.cross(&rw) * b
}

/// The rotation nearest to `m` in the Frobenius norm (the polar factor, det +1):
/// projects noisy or averaged matrices back onto SO(3).
pub fn nearest_rotation(m: &Mat3) -> Mat3 {
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u.unwrap_or_else(Mat3::identity), svd.v_t.unwrap_or_else(Mat3::identity));
    let d = (u * vt).determinant().signum();
    u * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, d)) * vt
}

/// Spherical linear interpolation between rotations `a` and `b` (axis-angle)
/// along the shorter arc: `t = 0` gives `a`, `t = 1` gives `b`.
pub fn slerp(a: &Vec3, b: &Vec3, t: f64) -> Vec3 {
    let qa = nalgebra::UnitQuaternion::from_scaled_axis(*a);
    let mut qb = nalgebra::UnitQuaternion::from_scaled_axis(*b);
    if qa.coords.dot(&qb.coords) < 0.0 {
        qb = nalgebra::UnitQuaternion::new_unchecked(-qb.into_inner());
    }
    qa.try_slerp(&qb, t, 1e-12).unwrap_or(qa).scaled_axis()
}

/// The geodesic angle between rotations `a` and `b`, radians in [0, pi]: the
/// angle of `a^T b`.
pub fn angle_between(a: &Mat3, b: &Mat3) -> f64 {
    log(&(a.transpose() * b)).norm()
}

/// [`slerp`] between rotation matrices.
pub fn slerp_matrices(a: &Mat3, b: &Mat3, t: f64) -> Mat3 {
    // a * exp(t log(a^T b)): the geodesic, which is the shorter arc.
    a * exp(&(log(&(a.transpose() * b)) * t))
}

/// Angles (z, x, y) in radians with `m = Rz(z) Rx(x) Ry(y)` (BVH's common
/// `Zrotation Xrotation Yrotation` order); x in [-pi/2, pi/2].
pub fn to_euler_zxy(m: &Mat3) -> (f64, f64, f64) {
    // Rz Rx Ry has m[2][1] = sin x, m[0][1] = -sin z cos x, m[1][1] = cos z cos x,
    // m[2][0] = -cos x sin y, m[2][2] = cos x cos y.
    let x = m[(2, 1)].clamp(-1.0, 1.0).asin();
    if m[(2, 1)].abs() < 1.0 - 1e-12 {
        (f64::atan2(-m[(0, 1)], m[(1, 1)]), x, f64::atan2(-m[(2, 0)], m[(2, 2)]))
    } else {
        // Gimbal lock: only z + y (or z - y) is determined; put it all in z.
        (f64::atan2(m[(1, 0)], m[(0, 0)]), x, 0.0)
    }
}

/// Continuous 6D representation (Zhou et al. 2019) to a rotation matrix: the two
/// 3-vectors are Gram-Schmidt orthonormalised into the first two columns.
pub fn from_6d(a: &[f64; 6]) -> Mat3 {
    let (b1, b2, _, _) = gram_schmidt(a);
    Mat3::from_columns(&[b1, b2, b1.cross(&b2)])
}

/// A rotation matrix's 6D representation: its first two columns.
pub fn to_6d(m: &Mat3) -> [f64; 6] {
    [m[(0, 0)], m[(1, 0)], m[(2, 0)], m[(0, 1)], m[(1, 1)], m[(2, 1)]]
}

fn gram_schmidt(a: &[f64; 6]) -> (Vec3, Vec3, f64, f64) {
    let a1 = Vec3::new(a[0], a[1], a[2]);
    let a2 = Vec3::new(a[3], a[4], a[5]);
    let n1 = a1.norm();
    let b1 = a1 / n1;
    let u2 = a2 - b1 * b1.dot(&a2);
    let n2 = u2.norm();
    (b1, u2 / n2, n1, n2)
}

/// Chain rule from `dL/dR` to the 6D representation `a` with `R = from_6d(a)`.
pub fn from_6d_backward(a: &[f64; 6], g: &Mat3) -> [f64; 6] {
    let (b1, b2, n1, n2) = gram_schmidt(a);
    let a2 = Vec3::new(a[3], a[4], a[5]);
    let (g1, g2, g3) = (g.column(0).into_owned(), g.column(1).into_owned(), g.column(2).into_owned());
    // b3 = b1 x b2
    let gb1 = g1 + b2.cross(&g3);
    let gb2 = g2 + g3.cross(&b1);
    // b2 = u2/|u2|, u2 = a2 - b1 (b1.a2)
    let gu2 = (gb2 - b2 * b2.dot(&gb2)) / n2;
    let ga2 = gu2 - b1 * b1.dot(&gu2);
    let gb1_total = gb1 - (gu2 * b1.dot(&a2) + a2 * b1.dot(&gu2));
    // b1 = a1/|a1|
    let ga1 = (gb1_total - b1 * b1.dot(&gb1_total)) / n1;
    [ga1.x, ga1.y, ga1.z, ga2.x, ga2.y, ga2.z]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_vec(rng: &mut impl Rng, scale: f64) -> Vec3 {
        Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * scale
    }

    fn test_angles() -> Vec<Vec3> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut v = vec![Vec3::zeros(), Vec3::new(1e-9, -2e-9, 0.0), Vec3::new(3e-5, 0.0, -1e-5)];
        for _ in 0..20 {
            v.push(random_vec(&mut rng, 2.0));
        }
        let axis = Vec3::new(0.3, -0.5, 0.8).normalize();
        v.push(axis * (std::f64::consts::PI - 1e-6));
        v.push(axis * (std::f64::consts::PI - 1e-3));
        v.push(axis * std::f64::consts::PI);
        v
    }

    #[test]
    fn the_angle_between_two_rotations_is_the_angle_of_their_difference() {
        let a = exp(&Vec3::new(0.3, -0.2, 0.5));
        let turn = Vec3::new(0.1, 0.4, -0.2);
        let b = a * exp(&turn);
        assert!((angle_between(&a, &b) - turn.norm()).abs() < 1e-12);
        assert!((angle_between(&b, &a) - turn.norm()).abs() < 1e-12);
        assert!(angle_between(&a, &a) < 1e-12);
        let half_turn = exp(&Vec3::new(0.0, 0.0, std::f64::consts::PI));
        assert!((angle_between(&Mat3::identity(), &half_turn) - std::f64::consts::PI).abs() < 1e-9);
    }

    #[test]
    fn euler_zxy_round_trip() {
        let ax = |k: usize, a: f64| {
            let mut v = Vec3::zeros();
            v[k] = a;
            exp(&v)
        };
        for r in test_angles() {
            let m = exp(&r);
            let (z, x, y) = to_euler_zxy(&m);
            let back = ax(2, z) * ax(0, x) * ax(1, y);
            assert!((back - m).norm() < 1e-9, "r = {r:?}");
        }
    }

    #[test]
    fn exp_is_a_rotation_and_log_inverts_it() {
        for r in test_angles() {
            let m = exp(&r);
            assert!((m.transpose() * m - Mat3::identity()).norm() < 1e-12);
            assert!((m.determinant() - 1.0).abs() < 1e-12);
            let back = exp(&log(&m));
            assert!((back - m).norm() < 1e-12, "r = {r:?}");
        }
    }

    #[test]
    fn exp_matches_nalgebra() {
        for r in test_angles() {
            let reference = nalgebra::Rotation3::new(r).into_inner();
            assert!((exp(&r) - reference).norm() < 1e-12);
        }
    }

    #[test]
    fn exp_backward_matches_finite_differences() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        for r in test_angles() {
            // L = <W, exp(r)> for a random W
            let w = Mat3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let g = exp_backward(&r, &exp(&r), &w);
            let h = 1e-6;
            for k in 0..3 {
                let mut rp = r;
                rp[k] += h;
                let mut rm = r;
                rm[k] -= h;
                let fd = (exp(&rp).dot(&w) - exp(&rm).dot(&w)) / (2.0 * h);
                assert!((fd - g[k]).abs() < 1e-6, "r = {r:?} k = {k}: fd {fd} analytic {}", g[k]);
            }
        }
    }

    #[test]
    fn six_d_round_trip_and_backward() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        for r in test_angles() {
            let m = exp(&r);
            assert!((from_6d(&to_6d(&m)) - m).norm() < 1e-12);
            let mut a = to_6d(&m);
            for x in a.iter_mut() {
                *x += rng.random_range(-0.2..0.2);
            }
            let w = Mat3::from_fn(|_, _| rng.random_range(-1.0..1.0));
            let g = from_6d_backward(&a, &w);
            let h = 1e-6;
            for k in 0..6 {
                let mut ap = a;
                ap[k] += h;
                let mut am = a;
                am[k] -= h;
                let fd = (from_6d(&ap).dot(&w) - from_6d(&am).dot(&w)) / (2.0 * h);
                assert!((fd - g[k]).abs() < 1e-6, "k = {k}: fd {fd} analytic {}", g[k]);
            }
        }
    }
}
