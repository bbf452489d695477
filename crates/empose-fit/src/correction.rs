//! What a refinement adds to a learned estimate, as a quantity of its own: per
//! joint the local rotation `C_j = R_estimate^T R_refined`, and the
//! differences of root translation and shape. Carried from frame to frame it
//! is the refinement's prediction ([`predict`](crate::fitter::predict)); eased
//! ([`Easing`]) it reaches the output through two first-order lags, so that a
//! correction the refit takes in one frame enters the pose over several,
//! while the learned estimate's own motion passes through untouched.

use empose_body::{rotation, Mat3, Pose, Vec3};

/// A refined pose relative to the learned estimate it refines.
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    /// Per joint, `R_estimate^T R_refined` (applied on the right, in the joint's frame).
    pub rotations: Vec<Mat3>,
    /// Root translation, refined minus estimate, metres.
    pub trans: Vec3,
    /// Shape coefficients, refined minus estimate.
    pub betas: Vec<f64>,
}

impl Correction {
    /// No correction, for poses shaped as `like`.
    pub fn none(like: &Pose) -> Self {
        Self {
            rotations: vec![Mat3::identity(); like.rotations.len()],
            trans: Vec3::zeros(),
            betas: vec![0.0; like.betas.len()],
        }
    }

    /// What takes `estimate` to `refined`.
    pub fn between(estimate: &Pose, refined: &Pose) -> Self {
        let rotations = estimate
            .rotations
            .iter()
            .zip(&refined.rotations)
            .map(|(e, r)| rotation::exp(e).transpose() * rotation::exp(r))
            .collect();
        let betas = refined.betas.iter().zip(&estimate.betas).map(|(r, e)| r - e).collect();
        Self { rotations, trans: refined.trans - estimate.trans, betas }
    }

    /// Moves this correction the share `s` of the way to `target` (per joint
    /// along the geodesic, `C exp(s log(C^T C_target))`; linearly elsewhere).
    /// The whole way is `target` itself: a refinement that keeps all of its
    /// correction (memory 1, the shipped refit) takes no log and exp per joint.
    pub fn approach(&mut self, target: &Correction, s: f64) {
        if s == 1.0 {
            self.clone_from(target);
            return;
        }
        for (c, t) in self.rotations.iter_mut().zip(&target.rotations) {
            *c = rotation::slerp_matrices(c, t, s);
        }
        self.trans += s * (target.trans - self.trans);
        for (b, t) in self.betas.iter_mut().zip(&target.betas) {
            *b += s * (t - *b);
        }
    }

    /// `estimate` corrected: each joint `R_estimate C_j`, translation and shape shifted.
    pub fn apply(&self, estimate: &Pose) -> Pose {
        let mut p = estimate.clone();
        for (r, c) in p.rotations.iter_mut().zip(&self.rotations) {
            *r = rotation::log(&(rotation::exp(r) * c));
        }
        p.trans += self.trans;
        for (b, c) in p.betas.iter_mut().zip(&self.betas) {
            *b += c;
        }
        p
    }
}

/// A correction eased into the output: two first-order lags in series, each
/// with time constant tau frames (a critically damped response, no
/// overshoot). A correction that steps by d moves the output by `alpha^2 d`
/// on its first frame, `alpha = 1 - e^(-1/tau)` (0.05 d at tau = 4), and by
/// half of d after about 1.7 tau frames, where taken at once it would move
/// it by d in one frame: a step in position, and a burst of jerk.
#[derive(Debug, Clone)]
pub struct Easing {
    alpha: f64,
    lagged: Correction,
    eased: Correction,
}

impl Easing {
    /// Easing with time constant `tau_frames` (> 0), at rest at `start`.
    pub fn new(tau_frames: f64, start: Correction) -> Self {
        Self { alpha: 1.0 - (-1.0 / tau_frames).exp(), lagged: start.clone(), eased: start }
    }

    /// One frame toward `target`: the correction the output takes now.
    pub fn step(&mut self, target: &Correction) -> &Correction {
        self.lagged.approach(target, self.alpha);
        self.eased.approach(&self.lagged, self.alpha);
        &self.eased
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(rotations: Vec<Vec3>, trans: Vec3, betas: Vec<f64>) -> Pose {
        Pose { rotations, trans, betas }
    }

    #[test]
    fn a_correction_applied_gives_back_the_refined_pose() {
        let estimate =
            pose(vec![Vec3::new(0.3, -0.2, 0.1), Vec3::new(0.0, 1.0, 0.2)], Vec3::new(0.1, 0.9, 0.0), vec![0.5]);
        let refined =
            pose(vec![Vec3::new(-0.1, 0.4, 0.0), Vec3::new(0.2, 0.7, -0.3)], Vec3::new(0.0, 1.0, 0.1), vec![-0.2]);
        let back = Correction::between(&estimate, &refined).apply(&estimate);
        for (a, b) in back.rotations.iter().zip(&refined.rotations) {
            assert!(rotation::angle_between(&rotation::exp(a), &rotation::exp(b)) < 1e-12);
        }
        assert!((back.trans - refined.trans).norm() < 1e-15 && (back.betas[0] - refined.betas[0]).abs() < 1e-15);
        let none = Correction::none(&estimate).apply(&estimate);
        assert!(none.rotations.iter().zip(&estimate.rotations).all(|(a, b)| (a - b).norm() < 1e-12));
    }

    #[test]
    fn an_eased_step_enters_by_alpha_squared_and_settles_without_overshoot() {
        let at = pose(vec![Vec3::zeros()], Vec3::zeros(), vec![0.0]);
        let moved = pose(vec![Vec3::new(0.0, 0.0, 0.4)], Vec3::new(0.05, 0.0, 0.0), vec![1.0]);
        let target = Correction::between(&at, &moved);
        let tau = 4.0;
        let alpha: f64 = 1.0 - (-1.0f64 / tau).exp();
        let mut easing = Easing::new(tau, Correction::none(&at));
        let (mut angles, mut shifts) = (Vec::new(), Vec::new());
        for _ in 0..80 {
            let c = easing.step(&target);
            angles.push(rotation::log(&c.rotations[0]).norm());
            shifts.push(c.trans.x);
        }
        assert!((angles[0] - alpha * alpha * 0.4).abs() < 1e-12, "{} vs {}", angles[0], alpha * alpha * 0.4);
        assert!((shifts[0] - alpha * alpha * 0.05).abs() < 1e-15);
        // Monotone, never past the target, and there within 0.1% after 20 tau.
        assert!(angles.windows(2).all(|w| w[1] >= w[0] && w[1] <= 0.4 + 1e-12), "{angles:?}");
        assert!((angles[79] - 0.4).abs() < 4e-4 && (shifts[79] - 0.05).abs() < 5e-5, "{} {}", angles[79], shifts[79]);
        // Half of the step after about 1.7 tau frames.
        let half = angles.iter().position(|&a| a >= 0.2).unwrap() + 1;
        assert!((6..=8).contains(&half), "half the step after {half} frames");
        // At rest on its target it stays there exactly.
        let mut resting = Easing::new(tau, target.clone());
        assert_eq!(resting.step(&target).trans, target.trans);
    }
}
