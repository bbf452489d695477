//! Recovering a sensor's 6-DoF pose from its 3x3 voltage matrix: a closed-form
//! start from the field's eigenstructure, then Levenberg-Marquardt on Eq. 2 with
//! the analytic Jacobian, warm-started from the previous frame.
//!
//! The dipole field is even in p, so (p, R) and (-p, R) give the same voltages:
//! the hemisphere is chosen by continuity with the previous frame, else by a
//! body-worn prior direction, and reported as ambiguous when neither decides.

use empose_math::rotation::nearest_rotation;
use empose_math::{rotation, Mat3, Vec3};
use nalgebra::{SMatrix, SVector};

use crate::field::{coupling, Profile, MU0_OVER_4PI};

/// How the p / -p ambiguity was resolved.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Hemisphere {
    /// The side nearer the previous frame's position.
    Continuity,
    /// The side of the body-worn prior direction.
    Prior,
    /// Neither decided; the solution may be mirrored through the source.
    Ambiguous,
}

/// A solved sensor pose in the emitter frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution {
    /// Position, metres.
    pub position: Vec3,
    /// Orientation (columns = sensor coil axes).
    pub rotation: Mat3,
    /// How the hemisphere was chosen.
    pub hemisphere: Hemisphere,
    /// Final residual ||V - V(p, R)||_F / ||V||_F.
    pub relative_residual: f64,
    /// Levenberg-Marquardt iterations used.
    pub iterations: usize,
}

/// Why no pose could be solved.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum SolveError {
    /// The voltages hold NaN or infinity.
    #[error("voltages are not finite")]
    NonFinite,
    /// No measurable field (sensor far away, or switched off).
    #[error("no field measured (voltages are zero)")]
    NoSignal,
}

/// Where to start and which side to prefer.
#[derive(Debug, Clone, Copy, Default)]
pub struct SolveHint {
    /// The previous frame's pose, for warm start and continuity.
    pub previous: Option<(Vec3, Mat3)>,
    /// A direction the sensor is known to lie towards (emitter frame), e.g. from
    /// where it is worn relative to the source.
    pub prior: Option<Vec3>,
}

/// U = diag(s)^-1 V diag(g)^-1 = A(p) R: the voltages with the gains taken out.
fn normalised(profile: &Profile, v: &Mat3) -> Mat3 {
    let s = profile.emitter_scale();
    let g = Vec3::from(profile.gains);
    Mat3::from_fn(|k, l| v[(k, l)] / (s[k] * g[l]))
}

/// Closed form: U U^T = A^2 = c^2 (I + 3 p^ p^T) with c = mu/|p|^3, so its top
/// eigenvector is +-p^, tr = 6 c^2, and R = A^-1 U.
fn closed_form(u: &Mat3) -> Option<(Vec3, Mat3)> {
    let a2 = u * u.transpose();
    let c = (a2.trace() / 6.0).sqrt();
    if c.is_nan() || c <= 0.0 {
        return None;
    }
    let r = (MU0_OVER_4PI / c).cbrt();
    let eig = a2.symmetric_eigen();
    let top = (0..3).max_by(|&i, &j| eig.eigenvalues[i].total_cmp(&eig.eigenvalues[j]))?;
    let dir = eig.eigenvectors.column(top).into_owned();
    let p = dir * r;
    let a = coupling(&p);
    let rot = nearest_rotation(&(a.try_inverse()? * u));
    Some((p, rot))
}

/// dA/dp_i.
pub fn coupling_derivative(p: &Vec3, i: usize) -> Mat3 {
    let r2 = p.norm_squared();
    let r = r2.sqrt();
    let (r5, r7) = (r2 * r2 * r, r2 * r2 * r2 * r);
    let mut e = Vec3::zeros();
    e[i] = 1.0;
    let pp = p * p.transpose();
    ((e * p.transpose() + p * e.transpose()) * (3.0 / r5) - pp * (15.0 * p[i] / r7)
        + Mat3::identity() * (3.0 * p[i] / r5))
        * MU0_OVER_4PI
}

/// Levenberg-Marquardt on U - A(p) R over (p, rotation increment), scaled by ||U||.
fn refine(u: &Mat3, mut p: Vec3, mut rot: Mat3) -> (Vec3, Mat3, f64, usize) {
    let scale = 1.0 / u.norm();
    let residual = |p: &Vec3, rot: &Mat3| (u - coupling(p) * rot) * scale;
    let mut res = residual(&p, &rot);
    let mut cost = res.norm_squared();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for it in 0..100 {
        iterations = it + 1;
        let a = coupling(&p);
        let mut jac = SMatrix::<f64, 9, 6>::zeros();
        for i in 0..3 {
            let dp = coupling_derivative(&p, i) * rot * scale;
            let mut e = Vec3::zeros();
            e[i] = 1.0;
            let dr = a * rot * rotation::skew(&e) * scale;
            for (k, (x, y)) in dp.iter().zip(dr.iter()).enumerate() {
                jac[(k, i)] = *x;
                jac[(k, 3 + i)] = *y;
            }
        }
        let rvec = SVector::<f64, 9>::from_iterator(res.iter().copied());
        let jtj = jac.transpose() * jac;
        let jtr = jac.transpose() * rvec;
        let mut improved = false;
        for _ in 0..10 {
            let mut h = jtj;
            for d in 0..6 {
                h[(d, d)] += lambda * jtj[(d, d)].max(1e-12);
            }
            let Some(step) = h.cholesky().map(|c| c.solve(&jtr)) else { break };
            let np = p + Vec3::new(step[0], step[1], step[2]);
            let nr = rot * rotation::exp(&Vec3::new(step[3], step[4], step[5]));
            let nres = residual(&np, &nr);
            let ncost = nres.norm_squared();
            if ncost < cost {
                let gain = cost - ncost;
                (p, rot, res, cost) = (np, nr, nres, ncost);
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                // Converged: a sub-nanometre step, or no relative progress left.
                if step.norm() < 1e-10 || gain <= 1e-14 * cost {
                    return (p, rot, cost.sqrt(), iterations);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved || cost < 1e-30 {
            break;
        }
    }
    (p, rot, cost.sqrt(), iterations)
}

/// Solves the sensor pose from its voltages `v` (Eq. 2 inverted).
pub fn solve(profile: &Profile, v: &Mat3, hint: &SolveHint) -> Result<Solution, SolveError> {
    if v.iter().any(|x| !x.is_finite()) {
        return Err(SolveError::NonFinite);
    }
    let u = normalised(profile, v);
    if u.iter().any(|x| !x.is_finite()) || u.norm() == 0.0 {
        return Err(SolveError::NoSignal);
    }
    // Warm start: from the previous frame's pose when it still explains the data
    // (a tracked sensor moves little between samples); the closed form otherwise.
    if let Some((prev_p, prev_r)) = hint.previous.filter(|(p, _)| p.norm() > 0.0) {
        let (p, rot, residual, iterations) = refine(&u, prev_p, prev_r);
        if residual < 0.05 && p.dot(&prev_p) > 0.0 {
            return Ok(Solution {
                position: p,
                rotation: rot,
                hemisphere: Hemisphere::Continuity,
                relative_residual: residual,
                iterations,
            });
        }
    }
    let (mut p, rot) = closed_form(&u).ok_or(SolveError::NoSignal)?;
    let hemisphere = match (hint.previous, hint.prior) {
        (Some((prev, _)), _) if prev.norm() > 0.0 => {
            if p.dot(&prev) < 0.0 {
                p = -p;
            }
            Hemisphere::Continuity
        }
        (_, Some(dir)) if p.normalize().dot(&dir.normalize()).abs() > 0.1 => {
            if p.dot(&dir) < 0.0 {
                p = -p;
            }
            Hemisphere::Prior
        }
        _ => Hemisphere::Ambiguous,
    };
    let (p, rot, residual, iterations) = refine(&u, p, rot);
    Ok(Solution { position: p, rotation: rot, hemisphere, relative_residual: residual, iterations })
}
