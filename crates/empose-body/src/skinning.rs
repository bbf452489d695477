//! Linear blend skinning of the whole mesh or of a chosen vertex subset, and the
//! reverse-mode derivative of the subset path (what the sensors need).

use rayon::prelude::*;

use crate::kinematics::{Kinematics, Pose, PoseGradient};
use crate::model::{pose_feature, shaped, BodyModel};
use crate::{Mat3, Vec3};

/// The SMPL pose-corrective feature of a posed skeleton: `R_j - I` of every
/// non-root joint in file order, row-major, concatenated.
pub fn pose_features(model: &BodyModel, kin: &Kinematics) -> Vec<f64> {
    let root = model.order[0];
    let mut f = Vec::with_capacity(model.pose_feature_len());
    for j in (0..model.num_joints()).filter(|&j| j != root) {
        f.extend_from_slice(&pose_feature(&kin.local[j]));
    }
    f
}

/// Dot product with four independent accumulators, so it pipelines (and
/// vectorises) although float addition is not associative.
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    acc[0] + acc[1] + acc[2] + acc[3] + tail
}

/// A posed body: all skinned vertices and the posed joints.
#[derive(Debug, Clone)]
pub struct PosedBody {
    /// Skinned vertex positions.
    pub vertices: Vec<Vec3>,
    /// Posed joint positions.
    pub joints: Vec<Vec3>,
    /// Global joint rotations.
    pub rotations: Vec<Mat3>,
}

fn skin_point(weights: &[(u32, f64)], kin: &Kinematics, rest: &Vec3) -> Vec3 {
    let mut out = Vec3::zeros();
    for &(j, w) in weights {
        let j = j as usize;
        out += (kin.global[j] * rest + kin.offsets[j]) * w;
    }
    out
}

fn add_posedirs(rest: &mut Vec3, posedirs: &[f64], feat: &[f64]) {
    let p = feat.len();
    for d in 0..3 {
        rest[d] += posedirs[d * p..(d + 1) * p].iter().zip(feat).map(|(a, b)| a * b).sum::<f64>();
    }
}

/// Poses the whole mesh (shape, pose correctives, LBS).
pub fn pose_body(model: &BodyModel, pose: &Pose) -> PosedBody {
    let kin = Kinematics::new(model, pose);
    let feat = model.posedirs.as_ref().map(|_| pose_features(model, &kin));
    let b = model.shape_dims;
    let p = model.pose_feature_len();
    let vertices = (0..model.num_vertices())
        .map(|v| {
            let mut rest = shaped(&model.v_template[v], &model.shapedirs[v * 3 * b..(v + 1) * 3 * b], &pose.betas);
            if let (Some(pd), Some(f)) = (&model.posedirs, &feat) {
                add_posedirs(&mut rest, &pd[v * 3 * p..(v + 1) * 3 * p], f);
            }
            skin_point(&model.weights[v], &kin, &rest)
        })
        .collect();
    PosedBody { vertices, joints: kin.positions.clone(), rotations: kin.global }
}

/// Poses many frames in parallel.
pub fn pose_bodies(model: &BodyModel, poses: &[Pose]) -> Vec<PosedBody> {
    poses.par_iter().map(|p| pose_body(model, p)).collect()
}

/// The data of a few vertices, copied out of the model so that posing them touches
/// nothing else: the sensor path skins ~7 vertices per sensor, not 13k.
#[derive(Debug, Clone)]
pub struct VertexSubset {
    /// Model vertex ids, in subset order.
    pub ids: Vec<usize>,
    /// Rest vertices at the mean shape, flat (3n).
    template: Vec<f64>,
    /// Shape basis by coefficient, flat (B, 3n): one contiguous axpy per beta.
    shape_basis: Vec<f64>,
    posedirs: Option<Vec<f64>>,
    /// Skin weights of all subset vertices back to back; vertex i owns
    /// `weights[weight_start[i]..weight_start[i + 1]]`.
    weights: Vec<(u32, f64)>,
    weight_start: Vec<usize>,
    /// The joints these vertices depend on, with their ancestors, parents first
    /// (all joints when pose correctives couple every joint to every vertex).
    joints: Vec<usize>,
    shape_dims: usize,
}

/// Scratch and results of posing a [`VertexSubset`]; reuse it across frames.
#[derive(Debug, Clone, Default)]
pub struct SubsetState {
    /// The posed skeleton.
    pub kin: Kinematics,
    /// Posed subset vertices.
    pub vertices: Vec<Vec3>,
    rest: Vec<Vec3>,
    /// Shaped rest vertices and their gradient, flat (3n).
    shaped: Vec<f64>,
    g_shaped: Vec<f64>,
    /// Blended rotation part sum_j w_j G_j of each subset vertex.
    blend: Vec<Mat3>,
    feat: Vec<f64>,
    /// Per joint: force sum_i w_ij g_i and moment sum_i w_ij p_ij x g_i.
    force: Vec<Vec3>,
    moment: Vec<Vec3>,
    /// Body-frame rotation gradients from pose correctives.
    local_extra: Vec<Vec3>,
}

impl VertexSubset {
    /// Copies the data of vertices `ids` out of `model`.
    pub fn new(model: &BodyModel, ids: &[usize]) -> Self {
        let b = model.shape_dims;
        let mut needed = vec![model.posedirs.is_some(); model.num_joints()];
        for &v in ids {
            for &(j, _) in &model.weights[v] {
                let mut j = Some(j as usize);
                while let Some(k) = j {
                    needed[k] = true;
                    j = model.parents[k];
                }
            }
        }
        let p = model.pose_feature_len();
        Self {
            ids: ids.to_vec(),
            template: ids.iter().flat_map(|&v| model.v_template[v].iter().copied().collect::<Vec<_>>()).collect(),
            shape_basis: (0..b)
                .flat_map(|k| ids.iter().flat_map(move |&v| (0..3).map(move |d| model.shapedirs[(v * 3 + d) * b + k])))
                .collect(),
            posedirs: model
                .posedirs
                .as_ref()
                .map(|pd| ids.iter().flat_map(|&v| pd[v * 3 * p..(v + 1) * 3 * p].iter().copied()).collect()),
            weights: ids.iter().flat_map(|&v| model.weights[v].iter().copied()).collect(),
            weight_start: std::iter::once(0)
                .chain(ids.iter().scan(0, |acc, &v| {
                    *acc += model.weights[v].len();
                    Some(*acc)
                }))
                .collect(),
            shape_dims: b,
            joints: model.order.iter().copied().filter(|&j| needed[j]).collect(),
        }
    }

    /// Number of vertices in the subset.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether the subset is empty.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Poses the subset for `pose`, filling `state`.
    pub fn forward(&self, model: &BodyModel, pose: &Pose, state: &mut SubsetState) {
        state.kin.update_joints(model, pose, &self.joints);
        self.skin(model, &pose.betas, state);
    }

    /// Poses the subset from local rotation matrices (6D or matrix parameterisations).
    pub fn forward_matrices(
        &self,
        model: &BodyModel,
        local: &[Mat3],
        trans: &Vec3,
        betas: &[f64],
        state: &mut SubsetState,
    ) {
        state.kin = Kinematics::from_matrices(model, local, trans, betas);
        self.skin(model, betas, state);
    }

    fn skin(&self, model: &BodyModel, betas: &[f64], state: &mut SubsetState) {
        let n = self.len();
        let b = self.shape_dims;
        if self.posedirs.is_some() {
            state.feat = pose_features(model, &state.kin);
        }
        state.rest.resize(n, Vec3::zeros());
        state.blend.resize(n, Mat3::zeros());
        state.vertices.resize(n, Vec3::zeros());
        state.shaped.clear();
        state.shaped.extend_from_slice(&self.template);
        for (basis, &beta) in self.shape_basis.chunks_exact((3 * n).max(1)).zip(&betas[..b.min(betas.len())]) {
            for (x, d) in state.shaped.iter_mut().zip(basis) {
                *x += d * beta;
            }
        }
        let p = state.feat.len();
        let kin = &state.kin;
        for i in 0..n {
            let mut rest = Vec3::new(state.shaped[3 * i], state.shaped[3 * i + 1], state.shaped[3 * i + 2]);
            if let Some(pd) = &self.posedirs {
                add_posedirs(&mut rest, &pd[i * 3 * p..(i + 1) * 3 * p], &state.feat);
            }
            // v = (sum_j w_j G_j) x + sum_j w_j c_j; most vertices follow one joint.
            let (m, t) = match &self.weights[self.weight_start[i]..self.weight_start[i + 1]] {
                [(j, _)] => (kin.global[*j as usize], kin.offsets[*j as usize]),
                many => many.iter().fold((Mat3::zeros(), Vec3::zeros()), |(m, t), &(j, w)| {
                    (m + kin.global[j as usize] * w, t + kin.offsets[j as usize] * w)
                }),
            };
            state.rest[i] = rest;
            state.blend[i] = m;
            state.vertices[i] = m * rest + t;
        }
    }

    /// Reverse mode: given dL/dv for each posed subset vertex, writes dL/dOmega into
    /// `grad` (cleared first). `rotations` are the axis-angle parameters used in
    /// [`Self::forward`], or `None` after [`Self::forward_matrices`].
    pub fn backward(
        &self,
        model: &BodyModel,
        rotations: Option<&[Vec3]>,
        state: &mut SubsetState,
        grad_vertices: &[Vec3],
        grad: &mut PoseGradient,
    ) {
        grad.clear();
        let nj = model.num_joints();
        for buf in [&mut state.force, &mut state.moment] {
            buf.clear();
            buf.resize(nj, Vec3::zeros());
        }
        state.local_extra.clear();
        let p = state.feat.len();
        state.g_shaped.clear();
        state.g_shaped.resize(3 * self.len(), 0.0);
        let mut g_feat = vec![0.0; if self.posedirs.is_some() { p } else { 0 }];
        let kin = &state.kin;
        for (i, gv) in grad_vertices.iter().enumerate() {
            if gv.x == 0.0 && gv.y == 0.0 && gv.z == 0.0 {
                continue;
            }
            match &self.weights[self.weight_start[i]..self.weight_start[i + 1]] {
                [(j, _)] => {
                    state.force[*j as usize] += gv;
                    state.moment[*j as usize] += state.vertices[i].cross(gv);
                }
                many => {
                    let rest = state.rest[i];
                    for &(j, w) in many {
                        let j = j as usize;
                        let wg = gv * w;
                        let moved = kin.global[j] * rest + kin.offsets[j];
                        state.force[j] += wg;
                        state.moment[j] += moved.cross(&wg);
                    }
                }
            }
            let g_rest_vertex = state.blend[i].tr_mul(gv);
            state.g_shaped[3 * i..3 * i + 3].copy_from_slice(g_rest_vertex.as_slice());
            if let Some(pd) = &self.posedirs {
                let pd = &pd[i * 3 * p..(i + 1) * 3 * p];
                for d in 0..3 {
                    for (gf, a) in g_feat.iter_mut().zip(&pd[d * p..(d + 1) * p]) {
                        *gf += a * g_rest_vertex[d];
                    }
                }
            }
        }
        for (g, basis) in grad.betas.iter_mut().zip(self.shape_basis.chunks_exact((3 * self.len()).max(1))) {
            *g += dot(basis, &state.g_shaped);
        }
        if self.posedirs.is_some() {
            let root = model.order[0];
            state.local_extra.resize(nj, Vec3::zeros());
            for (slot, j) in (0..nj).filter(|&j| j != root).enumerate() {
                let g = Mat3::from_row_slice(&g_feat[slot * 9..slot * 9 + 9]);
                state.local_extra[j] = crate::rotation::local_gradient(&kin.local[j], &g);
            }
        }
        state.kin.backward(model, rotations, &mut state.force, &mut state.moment, &state.local_extra, grad);
    }
}
