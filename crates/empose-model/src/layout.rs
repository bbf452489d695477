//! The parameter vector Omega of one frame: axis-angle rotations of the estimated
//! joints (root first) followed by the shape coefficients, as the networks see it.

use empose_body::{BodyModel, Pose, PoseGradient, Vec3};

use crate::ModelError;

/// Where each entry of Omega lives in a body-model [`Pose`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParamLayout {
    /// Model joint index of each estimated joint, in parameter order.
    pub joints: Vec<usize>,
    /// Shape coefficients in Omega.
    pub shape_dims: usize,
}

impl ParamLayout {
    /// The model's articulated joints and its shape space, in model order.
    pub fn articulated(model: &BodyModel) -> Self {
        let joints = (0..model.num_joints()).filter(|&j| model.articulated[j]).collect();
        Self { joints, shape_dims: model.shape_dims }
    }

    /// A layout of named joints; errors name a joint the model lacks.
    pub fn named(model: &BodyModel, names: &[String], shape_dims: usize) -> Result<Self, ModelError> {
        let joints = names
            .iter()
            .map(|n| {
                model.joint(n).ok_or_else(|| {
                    ModelError::Input(format!("body model '{}' has no joint '{n}' the checkpoint estimates", model.id))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        if shape_dims > model.shape_dims {
            return Err(ModelError::Input(format!(
                "the checkpoint estimates {shape_dims} shape coefficients, body model '{}' has {}",
                model.id, model.shape_dims
            )));
        }
        Ok(Self { joints, shape_dims })
    }

    /// Length of the pose part.
    pub fn pose_len(&self) -> usize {
        3 * self.joints.len()
    }

    /// Length of Omega.
    pub fn len(&self) -> usize {
        self.pose_len() + self.shape_dims
    }

    /// Whether Omega is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Writes Omega into `pose` (other joints and translation untouched).
    pub fn write_pose(&self, params: &[f32], pose: &mut Pose) {
        for (k, &j) in self.joints.iter().enumerate() {
            pose.rotations[j] = Vec3::new(params[3 * k] as f64, params[3 * k + 1] as f64, params[3 * k + 2] as f64);
        }
        let p = self.pose_len();
        for b in 0..self.shape_dims {
            pose.betas[b] = params[p + b] as f64;
        }
    }

    /// A pose from Omega at zero translation, the joints Omega leaves out as in
    /// [`Pose::base`].
    pub fn to_pose(&self, model: &BodyModel, params: &[f32]) -> Pose {
        let mut pose = Pose::base(model);
        self.write_pose(params, &mut pose);
        pose
    }

    /// Omega of a pose.
    pub fn from_pose(&self, pose: &Pose) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.len());
        for &j in &self.joints {
            out.extend(pose.rotations[j].iter().map(|&v| v as f32));
        }
        out.extend(pose.betas.iter().take(self.shape_dims).map(|&v| v as f32));
        out
    }

    /// dL/dOmega from a body-model gradient, into `out`.
    pub fn gradient(&self, grad: &PoseGradient, out: &mut [f32]) {
        for (k, &j) in self.joints.iter().enumerate() {
            for c in 0..3 {
                out[3 * k + c] = grad.rotations[j][c] as f32;
            }
        }
        let p = self.pose_len();
        for b in 0..self.shape_dims {
            out[p + b] = grad.betas[b] as f32;
        }
    }
}
