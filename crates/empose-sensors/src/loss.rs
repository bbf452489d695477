//! The reconstruction loss L_r (paper Eq. 6) between measured and virtual sensors,
//! with a per-sensor mask, and its gradient w.r.t. pose and shape.

use empose_body::{BodyModel, Mat3, Pose, PoseGradient, Vec3};

use crate::rig::{RigState, SensorRig};
use crate::{SensorOffset, SensorReading};

/// How each sensor's residual enters L_r.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Norm {
    /// `||p_m - p_v||^2 + ||R_m - R_v||_F^2`, as Eq. 6 of the paper writes it.
    Squared,
    /// `||p_m - p_v|| + ||R_m - R_v||_F`, as the authors' code computes it.
    Euclidean,
}

/// Weights and form of the reconstruction loss.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossConfig {
    /// Residual form.
    pub norm: Norm,
    /// Weight of the position term (0 = orientations only).
    pub position_weight: f64,
    /// Weight of the orientation term (0 = positions only).
    pub orientation_weight: f64,
}

impl Default for LossConfig {
    /// Eq. 6: squared norms, positions and orientations weighted equally.
    fn default() -> Self {
        Self { norm: Norm::Squared, position_weight: 1.0, orientation_weight: 1.0 }
    }
}

impl LossConfig {
    /// The variant of the authors' code: unsquared Euclidean and Frobenius norms.
    pub fn authors() -> Self {
        Self { norm: Norm::Euclidean, ..Self::default() }
    }
}

/// Whether a measured sensor counts: present in the mask and entirely finite.
/// NaN or infinite readings are missing data, not errors.
pub fn usable(reading: &SensorReading, present: bool) -> bool {
    present && reading.position.iter().all(|v| v.is_finite()) && reading.rotation.iter().all(|v| v.is_finite())
}

/// L_r and its gradient w.r.t. the virtual sensor poses, given those poses.
pub fn residual_loss(
    virtual_readings: &[SensorReading],
    measured: &[SensorReading],
    mask: &[bool],
    config: &LossConfig,
    grads: &mut Vec<(Mat3, Vec3)>,
) -> f64 {
    grads.clear();
    let mut total = 0.0;
    for (i, v) in virtual_readings.iter().enumerate() {
        let m = &measured[i];
        if !usable(m, mask.get(i).copied().unwrap_or(true)) {
            grads.push((Mat3::zeros(), Vec3::zeros()));
            continue;
        }
        let dp = v.position - m.position;
        let dr = v.rotation - m.rotation;
        let (wp, wo) = (config.position_weight, config.orientation_weight);
        match config.norm {
            Norm::Squared => {
                total += wp * dp.norm_squared() + wo * dr.norm_squared();
                grads.push((dr * (2.0 * wo), dp * (2.0 * wp)));
            }
            Norm::Euclidean => {
                let (lp, lr) = (dp.norm(), dr.norm());
                total += wp * lp + wo * lr;
                // The norm is not differentiable at 0; its subgradient 0 is used there.
                let gp = if lp > 0.0 { dp * (wp / lp) } else { Vec3::zeros() };
                let gr = if lr > 0.0 { dr * (wo / lr) } else { Mat3::zeros() };
                grads.push((gr, gp));
            }
        }
    }
    total
}

/// The reconstruction objective L_r (Eq. 6) of one subject: the sensors, their
/// offsets and the form of the loss, for any pose and measured frame.
#[derive(Debug, Clone, Copy)]
pub struct Objective<'a> {
    /// The body model.
    pub model: &'a BodyModel,
    /// The sensors worn.
    pub rig: &'a SensorRig,
    /// The subject's offsets (Eq. 4), one per sensor; missing ones are zero.
    pub offsets: &'a [SensorOffset],
    /// Residual form and weights.
    pub config: LossConfig,
}

impl Objective<'_> {
    /// L_r of `pose` against `measured`, counting only sensors present in `mask`.
    pub fn loss(&self, pose: &Pose, measured: &[SensorReading], mask: &[bool], state: &mut RigState) -> f64 {
        self.rig.read(self.model, pose, self.offsets, state);
        self.residual(measured, mask, state)
    }

    /// L_r of the readings last read into `state` (by `self.rig.read`) against
    /// `measured`; keeps dL_r/dreading in `state` for [`Self::backward`].
    pub fn residual(&self, measured: &[SensorReading], mask: &[bool], state: &mut RigState) -> f64 {
        let mut g = std::mem::take(&mut state.reading_grads);
        let loss = residual_loss(&state.readings, measured, mask, &self.config, &mut g);
        state.reading_grads = g;
        loss
    }

    /// dL_r/dOmega at `pose` of the residual last computed in `state`, written to
    /// `grad` (which it overwrites).
    pub fn backward(&self, pose: &Pose, state: &mut RigState, grad: &mut PoseGradient) {
        let g = std::mem::take(&mut state.reading_grads);
        self.rig.backward(self.model, pose, self.offsets, &g, state, grad);
        state.reading_grads = g;
    }

    /// L_r of `pose` and its gradient dL_r/dOmega (root orientation, every joint,
    /// translation, shape), written to `grad`.
    pub fn loss_and_gradient(
        &self,
        pose: &Pose,
        measured: &[SensorReading],
        mask: &[bool],
        state: &mut RigState,
        grad: &mut PoseGradient,
    ) -> f64 {
        let loss = self.loss(pose, measured, mask, state);
        self.backward(pose, state, grad);
        loss
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn usable_refuses_every_non_finite_value_and_only_those() {
        let good = SensorReading { position: Vec3::new(1e300, -0.0, 3.0), rotation: Mat3::identity() * -1e-300 };
        assert!(usable(&good, true));
        assert!(!usable(&good, false));
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for k in 0..12 {
                let mut r = good;
                if k < 3 {
                    r.position[k] = bad;
                } else {
                    r.rotation[k - 3] = bad;
                }
                assert!(!usable(&r, true), "{bad} at {k}");
            }
        }
    }
}
