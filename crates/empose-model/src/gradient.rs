//! The LGD gradient input dL_r/dOmega (Eq. 6 differentiated analytically,
//! docs/architecture.md decision 1) in the normalised frame, and the joint loss used in training.
//!
//! The networks do not estimate translation, and the inputs are centred on the
//! anchor sensor, so L_r is taken at the translation that best aligns the virtual
//! with the measured positions (their mean difference over present sensors).
//! For the squared form that translation is optimal, so by the envelope theorem
//! the gradient at it is the exact total derivative w.r.t. Omega.

use empose_body::{BodyModel, Kinematics, Pose, PoseGradient, Vec3};
use empose_sensors::loss::usable;
use empose_sensors::{LossConfig, Objective, RigState, SensorReading, SensorRig};

use crate::layout::ParamLayout;

/// Reusable per-thread buffers of one estimate: the body and sensor state of
/// [`LgdGradient::evaluate`] and [`joint_loss`], and the networks' activations
/// and LGD step vectors, so that a streamed frame allocates only its pose.
#[derive(Debug, Clone, Default)]
pub struct Scratch {
    /// The networks' buffers: the heads' and MLPs' activations, the LGD steps'
    /// inputs and updates.
    pub(crate) step: crate::estimator::StepBuffers,
    pose: Option<Pose>,
    rig: RigState,
    grad: Option<PoseGradient>,
    shifted: Vec<SensorReading>,
    kin: Kinematics,
    force: Vec<Vec3>,
    /// A backtracking step's L_r per row, trial Omega and trial gradient
    /// (`Estimator::backtracking`).
    pub(crate) losses: Vec<f64>,
    pub(crate) trial: Vec<f32>,
    pub(crate) trial_grad: Vec<f32>,
}

impl Scratch {
    /// Writes Omega = `params` (zero translation) into the scratch pose and makes
    /// sure a gradient buffer exists.
    fn set_pose(&mut self, model: &BodyModel, layout: &ParamLayout, params: &[f32]) {
        let pose = self.pose.get_or_insert_with(|| Pose::base(model));
        layout.write_pose(params, pose);
        pose.trans = Vec3::zeros();
        self.grad.get_or_insert_with(|| PoseGradient::zeros(model));
    }
}

/// L_r of one subject's sensors, as the estimator's gradient input: the
/// objective on skin-frame sensors (the estimator takes the calibrated offsets
/// out of the readings first, Eq. 4 inverted) over Omega's layout.
#[derive(Debug, Clone, Copy)]
pub struct LgdGradient<'a> {
    /// L_r (Eq. 6) on the sensors in the network's input order, no offsets.
    pub objective: Objective<'a>,
    /// Omega's layout.
    pub layout: &'a ParamLayout,
}

/// The translation that best aligns virtual with measured positions (mean
/// difference over usable sensors; zero when none is usable).
fn best_translation(virtual_readings: &[SensorReading], measured: &[SensorReading], mask: &[bool]) -> Vec3 {
    let (mut sum, mut n) = (Vec3::zeros(), 0usize);
    for (i, (v, m)) in virtual_readings.iter().zip(measured).enumerate() {
        if usable(m, mask.get(i).copied().unwrap_or(true)) {
            sum += m.position - v.position;
            n += 1;
        }
    }
    if n == 0 {
        sum
    } else {
        sum / n as f64
    }
}

impl<'a> LgdGradient<'a> {
    /// The gradient input of `rig` on `model` with residual form `config`.
    pub fn new(model: &'a BodyModel, rig: &'a SensorRig, config: LossConfig, layout: &'a ParamLayout) -> Self {
        Self { objective: Objective { model, rig, offsets: &[], config }, layout }
    }

    /// L_r at Omega = `params` against normalised `measured`, its gradient
    /// dL_r/dOmega into `out`, and the aligning translation.
    pub fn evaluate(
        &self,
        params: &[f32],
        measured: &[SensorReading],
        mask: &[bool],
        scratch: &mut Scratch,
        out: &mut [f32],
    ) -> (f64, Vec3) {
        let o = &self.objective;
        scratch.set_pose(o.model, self.layout, params);
        let pose = scratch.pose.as_ref().expect("set above");
        o.rig.read(o.model, pose, o.offsets, &mut scratch.rig);
        let t = best_translation(&scratch.rig.readings, measured, mask);
        // Moving the measurements by -t is moving the body by +t: same residuals.
        scratch.shifted.clear();
        scratch
            .shifted
            .extend(measured.iter().map(|m| SensorReading { position: m.position - t, rotation: m.rotation }));
        let loss = o.residual(&scratch.shifted, mask, &mut scratch.rig);
        // The skinning's reverse mode clears the gradient before it writes it.
        let grad = scratch.grad.as_mut().expect("set above");
        o.backward(pose, &mut scratch.rig, grad);
        self.layout.gradient(grad, out);
        (loss, t)
    }

    /// The aligning translation alone (for the final estimate).
    pub fn translation(
        &self,
        params: &[f32],
        measured: &[SensorReading],
        mask: &[bool],
        scratch: &mut Scratch,
    ) -> Vec3 {
        let o = &self.objective;
        scratch.set_pose(o.model, self.layout, params);
        let pose = scratch.pose.as_ref().expect("set above");
        o.rig.read(o.model, pose, o.offsets, &mut scratch.rig);
        best_translation(&scratch.rig.readings, measured, mask)
    }
}

/// The layout's joint positions at zero translation, as [`joint_loss`] sees them.
pub fn joint_positions(model: &BodyModel, layout: &ParamLayout, params: &[f32], scratch: &mut Scratch) -> Vec<Vec3> {
    scratch.set_pose(model, layout, params);
    let pose = scratch.pose.as_ref().expect("set above");
    scratch.kin.update(model, pose);
    layout.joints.iter().map(|&j| scratch.kin.positions[j]).collect()
}

/// The joint term of the training loss: `sum_j ||J_j(Omega) - target_j||` over the
/// layout's joints at zero translation, with the gradient of `weight` times it,
/// plus `sum_j extra_j . J_j` (other terms' dL/dJ, e.g. temporal ones; empty for
/// none), w.r.t. Omega into `out`.
pub fn joint_loss(
    model: &BodyModel,
    layout: &ParamLayout,
    params: &[f32],
    target: &[Vec3],
    (weight, extra): (f64, &[Vec3]),
    scratch: &mut Scratch,
    out: &mut [f32],
) -> f64 {
    scratch.set_pose(model, layout, params);
    let pose = scratch.pose.as_ref().expect("set above");
    scratch.kin.update(model, pose);
    scratch.force.clear();
    scratch.force.resize(model.num_joints(), Vec3::zeros());
    let mut loss = 0.0;
    for (k, &j) in layout.joints.iter().enumerate() {
        let d = scratch.kin.positions[j] - target[k];
        let len = d.norm();
        loss += len;
        if len > 0.0 {
            scratch.force[j] = d * (weight / len);
        }
        if let Some(e) = extra.get(k) {
            scratch.force[j] += e;
        }
    }
    let grad = scratch.grad.as_mut().expect("set above");
    grad.clear();
    scratch.kin.backward_joints(model, Some(&pose.rotations), &scratch.force, grad);
    layout.gradient(grad, out);
    loss
}
