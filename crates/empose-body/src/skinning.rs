//! Linear blend skinning of the whole mesh or of a chosen vertex subset, and the
//! reverse-mode derivative of the subset path (what the sensors need).

use rayon::prelude::*;

use crate::kinematics::{Kinematics, Pose, PoseGradient};
use crate::model::{pose_feature, shaped, BodyModel};
use crate::shape::ShapeSpace;
use crate::wide::{apply, avx2_where_present, axpy, Affine, Lanes};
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
    /// Rest vertices and their shape basis.
    shape: ShapeSpace,
    posedirs: Option<Vec<f64>>,
    /// Skin weights by vertex: (vertex, joint) for those that follow one joint,
    /// and (vertex, range of `blend_weights`) for the others.
    rigid: Vec<(usize, usize)>,
    blended: Vec<(usize, std::ops::Range<usize>)>,
    blend_weights: Vec<(usize, f64)>,
    /// The same weights grouped by joint, for the backward pass.
    influences: JointInfluences,
    /// The joints these vertices depend on, with their ancestors, parents first
    /// (all joints when pose correctives couple every joint to every vertex).
    joints: Vec<usize>,
    shape_dims: usize,
}

/// Skin weights grouped by joint: joint `starts[k].0` moves subset vertices
/// `pairs[starts[k].1..starts[k + 1].1]` (vertex, weight); the last entry closes
/// the list. Accumulating each joint's load in registers, rather than scattering
/// every vertex's into per-joint memory, avoids store-to-load chains.
#[derive(Debug, Clone)]
struct JointInfluences {
    starts: Vec<(usize, usize)>,
    pairs: Vec<(u32, f64)>,
}

impl JointInfluences {
    fn new(model: &BodyModel, ids: &[usize]) -> Self {
        let mut by_joint = vec![Vec::new(); model.num_joints()];
        for (i, &v) in ids.iter().enumerate() {
            for &(j, w) in &model.weights[v] {
                by_joint[j as usize].push((i as u32, w));
            }
        }
        let (mut starts, mut pairs) = (Vec::new(), Vec::new());
        for (j, list) in by_joint.into_iter().enumerate().filter(|(_, l)| !l.is_empty()) {
            starts.push((j, pairs.len()));
            pairs.extend(list);
        }
        starts.push((usize::MAX, pairs.len()));
        Self { starts, pairs }
    }
}

/// Scratch and results of posing a [`VertexSubset`]; reuse it across frames.
#[derive(Debug, Clone, Default)]
pub struct SubsetState {
    /// The posed skeleton.
    pub kin: Kinematics,
    /// Posed subset vertices.
    pub vertices: Vec<Vec3>,
    /// Rest vertices as skinned (shape and pose correctives applied).
    rest: Vec<Lanes>,
    /// Shaped rest vertices and their gradient, flat (3n, padded).
    shaped: Vec<f64>,
    g_shaped: Vec<f64>,
    /// Each joint's skinning map `x -> G_j x + c_j`.
    transforms: Vec<Affine>,
    /// Each subset vertex's blended map `sum_j w_j (G_j, c_j)`.
    blend: Vec<Affine>,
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
            shape: ShapeSpace::new(
                ids.iter().map(|&v| (model.v_template[v], &model.shapedirs[v * 3 * b..(v + 1) * 3 * b])),
                b,
            ),
            posedirs: model
                .posedirs
                .as_ref()
                .map(|pd| ids.iter().flat_map(|&v| pd[v * 3 * p..(v + 1) * 3 * p].iter().copied()).collect()),
            rigid: ids
                .iter()
                .enumerate()
                .filter_map(|(i, &v)| match model.weights[v][..] {
                    [(j, _)] => Some((i, j as usize)),
                    _ => None,
                })
                .collect(),
            blended: ids
                .iter()
                .enumerate()
                .filter(|(_, &v)| model.weights[v].len() > 1)
                .scan(0, |start, (i, &v)| {
                    let range = *start..*start + model.weights[v].len();
                    *start = range.end;
                    Some((i, range))
                })
                .collect(),
            blend_weights: ids
                .iter()
                .filter(|&&v| model.weights[v].len() > 1)
                .flat_map(|&v| model.weights[v].iter().map(|&(j, w)| (j as usize, w)))
                .collect(),
            influences: JointInfluences::new(model, ids),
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
        state.rest.resize(n, [0.0; 4]);
        state.blend.resize(n, [[0.0; 4]; 4]);
        state.vertices.resize(n, Vec3::zeros());
        self.shape.blend(&betas[..b.min(betas.len())], &mut state.shaped);
        let p = state.feat.len();
        for (i, (rest, x)) in state.rest.iter_mut().zip(state.shaped.chunks_exact(3)).enumerate() {
            let mut x = Vec3::new(x[0], x[1], x[2]);
            if let Some(pd) = &self.posedirs {
                add_posedirs(&mut x, &pd[i * 3 * p..(i + 1) * 3 * p], &state.feat);
            }
            *rest = lanes(&x);
        }
        let kin = &state.kin;
        state.transforms.resize(model.num_joints(), [[0.0; 4]; 4]);
        for &j in &self.joints {
            let g = &kin.global[j];
            state.transforms[j] = [
                lanes(&g.column(0).into_owned()),
                lanes(&g.column(1).into_owned()),
                lanes(&g.column(2).into_owned()),
                lanes(&kin.offsets[j]),
            ];
        }
        skin_subset(self, state);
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
        state.g_shaped.resize(self.shape.stride(), 0.0);
        let mut g_feat = vec![0.0; if self.posedirs.is_some() { p } else { 0 }];
        skin_subset_backward(&self.influences, grad_vertices, state);
        if let Some(pd) = &self.posedirs {
            for (i, g_rest) in state.g_shaped[..3 * self.len()].chunks_exact(3).enumerate() {
                let pd = &pd[i * 3 * p..(i + 1) * 3 * p];
                for d in 0..3 {
                    for (gf, a) in g_feat.iter_mut().zip(&pd[d * p..(d + 1) * p]) {
                        *gf += a * g_rest[d];
                    }
                }
            }
        }
        self.shape.backward(&state.g_shaped, &mut grad.betas);
        let kin = &state.kin;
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

/// A point as lanes (x, y, z, 0).
fn lanes(v: &Vec3) -> Lanes {
    [v.x, v.y, v.z, 0.0]
}

avx2_where_present! {
    /// LBS of the subset's vertices: `v = (sum_j w_j G_j) x + sum_j w_j c_j`, the
    /// blended map kept for the backward pass. Most vertices follow one joint.
    fn skin_subset / skin_subset_avx2 / skin_subset_baseline(subset: &VertexSubset, state: &mut SubsetState) |madd| {
        let SubsetState { transforms, rest, blend, vertices, .. } = state;
        let point = |m: &Affine, x: &Lanes| {
            let p = apply(madd, m, x);
            Vec3::new(p[0], p[1], p[2])
        };
        for &(i, j) in &subset.rigid {
            blend[i] = transforms[j];
            vertices[i] = point(&transforms[j], &rest[i]);
        }
        for (i, range) in &subset.blended {
            let mut m = [[0.0; 4]; 4];
            for &(j, w) in &subset.blend_weights[range.clone()] {
                m = std::array::from_fn(|c| axpy(madd, &transforms[j][c], w, &m[c]));
            }
            blend[*i] = m;
            vertices[*i] = point(&m, &rest[*i]);
        }
    }
}

avx2_where_present! {
    /// Backward of [`skin_subset`]: dL/dx = M^T g per vertex (into `g_shaped`,
    /// flat), and for each joint the force F_j = sum_i w_ij g_i and the moment
    /// sum_i (G_j x_i + c_j) x w_ij g_i. The moment follows from F_j and the
    /// rank-1 sum X_j = sum_i x_i (w_ij g_i)^T by one product with G_j, so each
    /// joint's load stays in registers instead of being scattered per vertex.
    fn skin_subset_backward / skin_subset_backward_avx2 / skin_subset_backward_baseline(
        influences: &JointInfluences,
        grad_vertices: &[Vec3],
        state: &mut SubsetState
    ) |madd| {
        let SubsetState { transforms, rest, blend, g_shaped, force, moment, .. } = state;
        for ((g_rest, m), g) in g_shaped.chunks_exact_mut(3).zip(&*blend).zip(grad_vertices) {
            for (c, out) in g_rest.iter_mut().enumerate() {
                *out = madd(m[c][2], g.z, madd(m[c][1], g.y, m[c][0] * g.x));
            }
        }
        for group in influences.starts.windows(2) {
            let (j, range) = (group[0].0, group[0].1..group[1].1);
            let (mut f, mut x) = ([0.0; 4], [[0.0; 4]; 3]);
            for &(i, w) in &influences.pairs[range] {
                let g = grad_vertices[i as usize];
                let wg = [g.x * w, g.y * w, g.z * w, 0.0];
                f = std::array::from_fn(|k| f[k] + wg[k]);
                let p = &rest[i as usize];
                x = std::array::from_fn(|r| axpy(madd, &wg, p[r], &x[r]));
            }
            // Rows of A = G_j X_j; sum_i (G_j x_i) x g_i is the axial vector of A^T - A.
            let t = &transforms[j];
            let a: [Lanes; 3] = std::array::from_fn(|r| {
                let row = axpy(madd, &x[0], t[0][r], &[0.0; 4]);
                let row = axpy(madd, &x[1], t[1][r], &row);
                axpy(madd, &x[2], t[2][r], &row)
            });
            let rotated = Vec3::new(a[1][2] - a[2][1], a[2][0] - a[0][2], a[0][1] - a[1][0]);
            force[j] = Vec3::new(f[0], f[1], f[2]);
            moment[j] = rotated + Vec3::new(t[3][0], t[3][1], t[3][2]).cross(&force[j]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_and_baseline_skinning_agree() {
        if crate::wide::skip_without_avx2_fma() {
            return;
        }
        let model = BodyModel::open_default();
        let ids: Vec<usize> = (0..model.num_vertices()).step_by(37).collect();
        let subset = VertexSubset::new(&model, &ids);
        assert!(!subset.rigid.is_empty() && !subset.blended.is_empty(), "both kinds of vertex are covered");
        let mut pose = Pose::rest(&model);
        for (j, r) in pose.rotations.iter_mut().enumerate() {
            *r = Vec3::new(0.3, -0.2, 0.5) * ((j as f64 * 0.7).sin());
        }
        pose.betas.iter_mut().enumerate().for_each(|(k, b)| *b = 0.4 - 0.1 * k as f64);
        let mut wide = SubsetState::default();
        subset.forward(&model, &pose, &mut wide);
        let mut base = wide.clone();
        skin_subset_baseline(&subset, &mut base);
        // SAFETY: AVX2 and FMA were just detected.
        unsafe { skin_subset_avx2(&subset, &mut wide) };
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * (1.0 + a.abs());
        for (a, b) in base.vertices.iter().zip(&wide.vertices) {
            assert!(a.iter().zip(b.iter()).all(|(x, y)| close(*x, *y)), "{a} vs {b}");
        }
        let g: Vec<Vec3> = (0..ids.len()).map(|i| Vec3::new(1.0, -0.5, 0.25) * (i as f64 * 0.3).cos()).collect();
        for st in [&mut base, &mut wide] {
            st.g_shaped = vec![0.0; subset.shape.stride()];
            st.force = vec![Vec3::zeros(); model.num_joints()];
            st.moment = st.force.clone();
        }
        skin_subset_backward_baseline(&subset.influences, &g, &mut base);
        // SAFETY: as above.
        unsafe { skin_subset_backward_avx2(&subset.influences, &g, &mut wide) };
        assert!(base.g_shaped.iter().zip(&wide.g_shaped).all(|(x, y)| close(*x, *y)));
        for (a, b) in base.force.iter().chain(&base.moment).zip(wide.force.iter().chain(&wide.moment)) {
            assert!(a.iter().zip(b.iter()).all(|(x, y)| close(*x, *y)), "{a} vs {b}");
        }
        assert!(base.moment.iter().any(|m| m.norm() > 1e-3), "the loads are not trivially zero");
    }
}
