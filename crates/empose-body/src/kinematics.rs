//! Pose parameters and forward kinematics along the kinematic tree, with the
//! reverse-mode derivative of the chain.

use crate::model::BodyModel;
use crate::{rotation, Mat3, Vec3};

/// One frame's body parameters Omega: local joint rotations (axis-angle, index 0 =
/// root orientation, each relative to its parent in the rest frame's axes, as in
/// SMPL), root translation and shape.
#[derive(Debug, Clone, PartialEq)]
pub struct Pose {
    /// Axis-angle rotation per joint; `rotations[root]` is the global orientation.
    pub rotations: Vec<Vec3>,
    /// Root translation: the root joint sits at `J_root(beta) + trans`.
    pub trans: Vec3,
    /// Shape coefficients beta.
    pub betas: Vec<f64>,
}

impl Pose {
    /// The rest pose at the mean shape.
    pub fn rest(model: &BodyModel) -> Self {
        Self {
            rotations: vec![Vec3::zeros(); model.num_joints()],
            trans: Vec3::zeros(),
            betas: vec![0.0; model.shape_dims],
        }
    }

    /// Local rotation matrices `exp(r_j)`.
    pub fn local_matrices(&self) -> Vec<Mat3> {
        self.rotations.iter().map(rotation::exp).collect()
    }
}

/// Gradient of a scalar loss with respect to a [`Pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct PoseGradient {
    /// dL/dR for each local rotation matrix (for matrix or 6D parameterisations).
    pub local: Vec<Mat3>,
    /// dL/dr for each axis-angle rotation.
    pub rotations: Vec<Vec3>,
    /// dL/dtrans.
    pub trans: Vec3,
    /// dL/dbeta.
    pub betas: Vec<f64>,
}

impl PoseGradient {
    /// A zero gradient sized for `model`.
    pub fn zeros(model: &BodyModel) -> Self {
        let nj = model.num_joints();
        Self {
            local: vec![Mat3::zeros(); nj],
            rotations: vec![Vec3::zeros(); nj],
            trans: Vec3::zeros(),
            betas: vec![0.0; model.shape_dims],
        }
    }

    /// Sets every entry to zero, keeping the allocations.
    pub fn clear(&mut self) {
        self.local.iter_mut().for_each(|m| *m = Mat3::zeros());
        self.rotations.iter_mut().for_each(|r| *r = Vec3::zeros());
        self.trans = Vec3::zeros();
        self.betas.iter_mut().for_each(|b| *b = 0.0);
    }
}

/// The posed skeleton: global joint rotations G_j and positions t_j, and the rest
/// joints J_j(beta) they were posed from.
#[derive(Debug, Clone, Default)]
pub struct Kinematics {
    /// Local rotation matrices used.
    pub local: Vec<Mat3>,
    /// Global rotation of each joint, G_j = G_parent R_j.
    pub global: Vec<Mat3>,
    /// Posed position of each joint.
    pub positions: Vec<Vec3>,
    /// Rest joint positions J(beta).
    pub rest_joints: Vec<Vec3>,
    /// Skinning offset c_j = t_j - G_j J_j, so a rest point x maps to G_j x + c_j.
    pub offsets: Vec<Vec3>,
    /// Right-Jacobian coefficients of each local rotation (axis-angle input only).
    coeffs: Vec<rotation::JacobianCoeffs>,
}

impl Kinematics {
    /// Forward kinematics for axis-angle `pose`.
    pub fn new(model: &BodyModel, pose: &Pose) -> Self {
        let mut k = Self::default();
        k.update(model, pose);
        k
    }

    /// Recomputes in place for axis-angle `pose` (no allocation after the first call).
    pub fn update(&mut self, model: &BodyModel, pose: &Pose) {
        self.local.resize(model.num_joints(), Mat3::identity());
        self.coeffs.resize(model.num_joints(), Default::default());
        for ((m, c), r) in self.local.iter_mut().zip(self.coeffs.iter_mut()).zip(&pose.rotations) {
            (*m, *c) = rotation::exp_map(r);
        }
        self.run(model, &pose.trans, &pose.betas);
    }

    /// Forward kinematics from local rotation matrices.
    pub fn from_matrices(model: &BodyModel, local: &[Mat3], trans: &Vec3, betas: &[f64]) -> Self {
        let mut k = Self { local: local.to_vec(), coeffs: Vec::new(), ..Self::default() };
        k.run(model, trans, betas);
        k
    }

    fn run(&mut self, model: &BodyModel, trans: &Vec3, betas: &[f64]) {
        let nj = model.num_joints();
        self.rest_joints.resize(nj, Vec3::zeros());
        for j in 0..nj {
            self.rest_joints[j] = model.shaped_joint(j, betas);
        }
        self.global.resize(nj, Mat3::identity());
        self.positions.resize(nj, Vec3::zeros());
        self.offsets.resize(nj, Vec3::zeros());
        for &j in &model.order {
            match model.parents[j] {
                None => {
                    self.global[j] = self.local[j];
                    self.positions[j] = self.rest_joints[j] + trans;
                }
                Some(p) => {
                    self.global[j] = self.global[p] * self.local[j];
                    self.positions[j] =
                        self.positions[p] + self.global[p] * (self.rest_joints[j] - self.rest_joints[p]);
                }
            }
            self.offsets[j] = self.positions[j] - self.global[j] * self.rest_joints[j];
        }
    }

    /// Backpropagates gradients on the global rotations, positions and rest joints
    /// through the chain into `grad` (local matrices, trans, betas), then to axis-angle.
    ///
    /// `g_global`, `g_pos` and `g_rest` are consumed (used as scratch).
    pub fn backward(
        &self,
        model: &BodyModel,
        pose_rotations: Option<&[Vec3]>,
        g_global: &mut [Mat3],
        g_pos: &mut [Vec3],
        g_rest: &mut [Vec3],
        grad: &mut PoseGradient,
    ) {
        for &j in model.order.iter().rev() {
            match model.parents[j] {
                None => {
                    grad.local[j] += g_global[j];
                    g_rest[j] += g_pos[j];
                    grad.trans += g_pos[j];
                }
                Some(p) => {
                    let gg = g_global[j];
                    let gt = g_pos[j];
                    // Subtrees no loss term reaches (fingers, toes for most sensors) cost nothing.
                    if gg == Mat3::zeros() && gt == Vec3::zeros() {
                        continue;
                    }
                    let bone = self.rest_joints[j] - self.rest_joints[p];
                    let gp_t = self.global[p].transpose();
                    g_global[p] += gg * self.local[j].transpose() + gt * bone.transpose();
                    grad.local[j] += gp_t * gg;
                    g_pos[p] += gt;
                    let moved = gp_t * gt;
                    g_rest[j] += moved;
                    g_rest[p] -= moved;
                }
            }
        }
        let b = model.shape_dims;
        for (j, g) in g_rest.iter().enumerate().filter(|(_, g)| **g != Vec3::zeros()) {
            crate::model::shaped_backward(&model.joint_shapedirs[j * 3 * b..(j + 1) * 3 * b], g, &mut grad.betas);
        }
        if let Some(rots) = pose_rotations {
            for (j, r) in rots.iter().enumerate() {
                grad.rotations[j] = if grad.local[j] == Mat3::zeros() {
                    Vec3::zeros()
                } else {
                    let coeffs = self.coeffs.get(j).copied().unwrap_or_else(|| rotation::exp_map(r).1);
                    rotation::exp_backward_with(r, &self.local[j], coeffs, &grad.local[j])
                };
            }
        }
    }
}
