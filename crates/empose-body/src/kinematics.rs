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

    /// The pose estimated parameters are written into: the articulated joints at
    /// zero, the fixed (not estimated) ones at the model's T-pose rotations, which
    /// is where motion data holds them, zero translation, the mean shape. Writing an
    /// estimate into [`Self::rest`] instead would bend every fixed joint away from
    /// the bodies the estimator learned and the sensors saw (the open model's hip
    /// joints by 10°).
    pub fn base(model: &BodyModel) -> Self {
        let mut pose = Self::rest(model);
        if let Some(tpose) = &model.tpose {
            for (j, r) in pose.rotations.iter_mut().enumerate() {
                if !model.articulated[j] {
                    *r = tpose[j];
                }
            }
        }
        pose
    }

    /// A pose from stored arrays (a clip frame, a recording's ground truth): one
    /// rotation per joint; betas beyond the model's are dropped, missing ones are 0.
    pub fn from_parts(model: &BodyModel, rotations: &[Vec3], trans: Vec3, betas: &[f64]) -> Self {
        let mut p = Self::rest(model);
        p.rotations.copy_from_slice(rotations);
        p.trans = trans;
        let n = betas.len().min(model.shape_dims);
        p.betas[..n].copy_from_slice(&betas[..n]);
        p
    }

    /// Local rotation matrices `exp(r_j)`.
    pub fn local_matrices(&self) -> Vec<Mat3> {
        self.rotations.iter().map(rotation::exp).collect()
    }
}

/// Gradient of a scalar loss with respect to a [`Pose`].
#[derive(Debug, Clone, PartialEq)]
pub struct PoseGradient {
    /// Body-frame rotation gradient of each joint: the `w_j` with `dL = w_j . d`
    /// for the perturbation `R_j exp([d]x)`, whatever parameterises `R_j`
    /// ([`Self::matrix`] turns it into dL/dR_j).
    pub body: Vec<Vec3>,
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
            body: vec![Vec3::zeros(); nj],
            rotations: vec![Vec3::zeros(); nj],
            trans: Vec3::zeros(),
            betas: vec![0.0; model.shape_dims],
        }
    }

    /// dL/dR_j for local rotation matrix `local` of joint `j`, projected on the
    /// rotation manifold's tangent space (`R [w]x / 2`): exact for any
    /// parameterisation that stays on it (matrices kept orthonormal, 6D via
    /// `rotation::from_6d_backward`).
    pub fn matrix(&self, j: usize, local: &Mat3) -> Mat3 {
        local * rotation::skew(&self.body[j]) * 0.5
    }

    /// Sets every entry to zero, keeping the allocations.
    pub fn clear(&mut self) {
        self.body.iter_mut().for_each(|w| *w = Vec3::zeros());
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
    /// Rest joints J(beta) and, in the backward pass, dL/dJ, flat (padded).
    rest_flat: Vec<f64>,
    g_rest_flat: Vec<f64>,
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
        self.update_joints(model, pose, &model.order);
    }

    /// Like [`Self::update`], but only for `joints` (parents before children, each
    /// joint's ancestors included); the entries of other joints are left stale.
    pub fn update_joints(&mut self, model: &BodyModel, pose: &Pose, joints: &[usize]) {
        let nj = model.num_joints();
        self.local.resize(nj, Mat3::identity());
        self.coeffs.resize(nj, Default::default());
        for &j in joints {
            (self.local[j], self.coeffs[j]) = rotation::exp_map(&pose.rotations[j]);
        }
        self.run(model, &pose.trans, &pose.betas, joints);
    }

    /// Forward kinematics from local rotation matrices.
    pub fn from_matrices(model: &BodyModel, local: &[Mat3], trans: &Vec3, betas: &[f64]) -> Self {
        let mut k = Self { local: local.to_vec(), coeffs: Vec::new(), ..Self::default() };
        k.run(model, trans, betas, &model.order);
        k
    }

    fn run(&mut self, model: &BodyModel, trans: &Vec3, betas: &[f64], joints: &[usize]) {
        let nj = model.num_joints();
        self.rest_joints.resize(nj, Vec3::zeros());
        self.global.resize(nj, Mat3::identity());
        self.positions.resize(nj, Vec3::zeros());
        self.offsets.resize(nj, Vec3::zeros());
        model.joint_space.blend(betas, &mut self.rest_flat);
        for &j in joints {
            self.rest_joints[j] = crate::shape::point(&self.rest_flat, j);
        }
        let rest = &self.rest_joints;
        empose_math::chain::forward(
            joints,
            &model.parents,
            &self.local,
            |j| rest[j] - model.parents[j].map_or_else(Vec3::zeros, |p| rest[p]),
            |j| rest[j] + trans,
            &mut self.global,
            &mut self.positions,
        );
        for &j in joints {
            self.offsets[j] = self.positions[j] - self.global[j] * self.rest_joints[j];
        }
    }

    /// Reverse mode through the kinematic chain from the loads on each joint's
    /// skinned points: `force[k] = sum_i w_ik dL/dv_i` and `moment[k] = sum_i w_ik
    /// p_ik x dL/dv_i` (about the origin, p_ik the point as moved by joint k alone).
    ///
    /// Rotating joint j by `R_j exp([d]x)` turns its whole subtree rigidly about
    /// `t_j` by the world vector `G_j d`, so `dL/dd = G_j^T (M_sub - t_j x F_sub)`
    /// with the subtree sums of moments and forces; moving the rest joint J_j
    /// translates the subtree by `(G_parent - G_j) dJ_j`. `local_extra[j]` adds a
    /// body-frame rotation gradient (pose correctives). `force` and `moment` are
    /// consumed: they end as subtree sums.
    pub fn backward(
        &mut self,
        model: &BodyModel,
        pose_rotations: Option<&[Vec3]>,
        force: &mut [Vec3],
        moment: &mut [Vec3],
        local_extra: &[Vec3],
        grad: &mut PoseGradient,
    ) {
        self.g_rest_flat.clear();
        self.g_rest_flat.resize(model.joint_space.stride(), 0.0);
        for &j in model.order.iter().rev() {
            let (f, m) = (force[j], moment[j]);
            if let Some(p) = model.parents[j] {
                force[p] += f;
                moment[p] += m;
            } else {
                grad.trans += f;
            }
            let extra = local_extra.get(j).copied().unwrap_or_else(Vec3::zeros);
            if f == Vec3::zeros() && m == Vec3::zeros() && extra == Vec3::zeros() {
                continue; // subtrees no loss term reaches (fingers, toes) cost nothing
            }
            let torque = m - self.positions[j].cross(&f);
            let w = self.global[j].tr_mul(&torque) + extra;
            grad.body[j] = w;
            if let Some(rots) = pose_rotations {
                let coeffs = self.coeffs.get(j).copied().unwrap_or_else(|| rotation::exp_map(&rots[j]).1);
                grad.rotations[j] = rotation::right_jacobian_transpose_mul(&rots[j], coeffs, &w);
            }
            let parent_rot = model.parents[j].map_or_else(Mat3::identity, |p| self.global[p]);
            let g_joint = (parent_rot - self.global[j]).tr_mul(&f);
            self.g_rest_flat[3 * j..3 * j + 3].copy_from_slice(g_joint.as_slice());
        }
        model.joint_space.backward(&self.g_rest_flat, &mut grad.betas);
    }

    /// Reverse mode for a loss on the posed joint positions, `joint_grads[j] =
    /// dL/dt_j`. Unlike skin points, a joint's own rest position J_j moves it by
    /// `G_parent` (its subtree moves by `G_parent - G_j`), hence the extra term.
    pub fn backward_joints(
        &mut self,
        model: &BodyModel,
        pose_rotations: Option<&[Vec3]>,
        joint_grads: &[Vec3],
        grad: &mut PoseGradient,
    ) {
        let mut force = joint_grads.to_vec();
        let mut moment: Vec<Vec3> = joint_grads.iter().zip(&self.positions).map(|(g, t)| t.cross(g)).collect();
        self.backward(model, pose_rotations, &mut force, &mut moment, &[], grad);
        // The joints' own term, through the joint shape basis once more.
        self.g_rest_flat.fill(0.0);
        for (j, g) in joint_grads.iter().enumerate() {
            self.g_rest_flat[3 * j..3 * j + 3].copy_from_slice(self.global[j].tr_mul(g).as_slice());
        }
        model.joint_space.backward(&self.g_rest_flat, &mut grad.betas);
    }
}
