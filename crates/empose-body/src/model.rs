//! The body model: rest mesh, shape and pose blend shapes, joints, skin weights and
//! the kinematic tree, as read from an SMPL-layout `.npz` file.

use std::path::Path;

use empose_npz::{NpzError, NpzReader};

use crate::{Mat3, Vec3};

/// The open default body model, exported from the CC0 MakeHuman assets in anny.
pub const OPEN_MODEL_BYTES: &[u8] = include_bytes!("../../../assets/body/empose-open.npz");
/// The id of the open default body model.
pub const OPEN_MODEL_ID: &str = "empose-open-cmu_mb";

/// Which axis points up in the model's rest frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UpAxis {
    /// +Y up (SMPL, empose's open model).
    Y,
    /// +Z up.
    Z,
}

impl UpAxis {
    /// Index of the axis (1 for Y, 2 for Z).
    pub fn index(self) -> usize {
        match self {
            UpAxis::Y => 1,
            UpAxis::Z => 2,
        }
    }

    /// Lower-case name, as stored in files.
    pub fn name(self) -> &'static str {
        match self {
            UpAxis::Y => "y",
            UpAxis::Z => "z",
        }
    }
}

/// A parametric body model (SMPL family or empose's open model), in f64.
///
/// Shape `beta` acts linearly on the rest vertices (`shapedirs`) and on the rest
/// joints (`joint_shapedirs`); pose correctives (`posedirs`) act on the rest
/// vertices through the flattened `R_j - I` of every non-root joint (SMPL).
#[derive(Debug, Clone)]
pub struct BodyModel {
    /// Identifier used to pick sensor tables and joint sets (e.g. "smpl").
    pub id: String,
    /// Joint names in file order.
    pub joint_names: Vec<String>,
    /// Parent of each joint; `None` for the root.
    pub parents: Vec<Option<usize>>,
    /// Joints in an order where every parent precedes its children.
    pub order: Vec<usize>,
    /// Whether an estimator drives this joint's rotation (others stay at rest).
    pub articulated: Vec<bool>,
    /// Rest vertices at the mean shape, (V).
    pub v_template: Vec<Vec3>,
    /// Shape blend shapes, flat (V, 3, B).
    pub shapedirs: Vec<f64>,
    /// Pose blend shapes, flat (V, 3, 9 (J - 1)), when the file has them.
    pub posedirs: Option<Vec<f64>>,
    /// Rest joint positions at the mean shape, (J). Private with `joint_shapedirs`
    /// so that `joint_space`, built from both, cannot go stale.
    pub(crate) j_template: Vec<Vec3>,
    /// Joint shape basis, flat (J, 3, B): joints are exactly linear in shape.
    pub(crate) joint_shapedirs: Vec<f64>,
    /// `j_template` and `joint_shapedirs` laid out for posing all joints at once.
    pub(crate) joint_space: crate::shape::ShapeSpace,
    /// Skin weights per vertex, sparse: (joint, weight), weights summing to 1.
    pub weights: Vec<Vec<(u32, f64)>>,
    /// Triangles, counter-clockwise seen from outside.
    pub faces: Vec<[u32; 3]>,
    /// Number of shape coefficients B.
    pub shape_dims: usize,
    /// Which axis is up.
    pub up_axis: UpAxis,
    /// "A" or "T": the pose of the rest mesh, when the file says.
    pub rest_pose: Option<String>,
    /// A T-pose in this model's axis-angle parameters, when the file has one.
    pub tpose: Option<Vec<Vec3>>,
}

/// An error loading a body-model file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// A problem with an array of the file (missing, wrong shape or dtype, NaN, ...).
    #[error(transparent)]
    Npz(#[from] NpzError),
    /// The kinematic tree is not a tree.
    #[error("{path}: key 'kintree_table': {message}")]
    Tree { path: String, message: String },
}

pub use empose_math::skeletons::SMPL_JOINT_NAMES;

impl BodyModel {
    /// Rest joint positions at the mean shape, (J).
    pub fn j_template(&self) -> &[Vec3] {
        &self.j_template
    }

    /// Joint shape basis, flat (J, 3, B).
    pub fn joint_shapedirs(&self) -> &[f64] {
        &self.joint_shapedirs
    }

    /// Loads the open default body model embedded in the binary.
    pub fn open_default() -> Self {
        let reader = NpzReader::from_bytes("<embedded empose-open.npz>", OPEN_MODEL_BYTES)
            .expect("the embedded body model is a valid archive");
        crate::load::from_reader(reader).expect("the embedded body model is valid")
    }

    /// Loads a body model from `--model FILE`, or the embedded default when `None`.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self, ModelError> {
        match path {
            Some(p) => Self::load(p),
            None => Ok(Self::open_default()),
        }
    }

    /// Loads and validates an SMPL-layout `.npz` body model.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        Self::from_reader(NpzReader::open(path)?)
    }

    /// Loads and validates an SMPL-layout body model from an open archive.
    pub fn from_reader(reader: NpzReader) -> Result<Self, ModelError> {
        crate::load::from_reader(reader)
    }

    /// Number of vertices V.
    pub fn num_vertices(&self) -> usize {
        self.v_template.len()
    }

    /// Number of joints J.
    pub fn num_joints(&self) -> usize {
        self.joint_names.len()
    }

    /// Index of a joint by name.
    pub fn joint(&self, name: &str) -> Option<usize> {
        self.joint_names.iter().position(|n| n == name)
    }

    /// Rest vertex `v` for shape `betas` (without pose correctives).
    pub fn shaped_vertex(&self, v: usize, betas: &[f64]) -> Vec3 {
        shaped(&self.v_template[v], &self.shapedirs[v * 3 * self.shape_dims..(v + 1) * 3 * self.shape_dims], betas)
    }

    /// Rest joint `j` for shape `betas`.
    pub fn shaped_joint(&self, j: usize, betas: &[f64]) -> Vec3 {
        shaped(
            &self.j_template[j],
            &self.joint_shapedirs[j * 3 * self.shape_dims..(j + 1) * 3 * self.shape_dims],
            betas,
        )
    }

    /// All rest joints for shape `betas`.
    pub fn shaped_joints(&self, betas: &[f64]) -> Vec<Vec3> {
        (0..self.num_joints()).map(|j| self.shaped_joint(j, betas)).collect()
    }

    /// Height of the rest mesh (extent along the up axis) for shape `betas`.
    pub fn height(&self, betas: &[f64]) -> f64 {
        let axis = self.up_axis.index();
        let (lo, hi) = (0..self.num_vertices()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            let y = self.shaped_vertex(v, betas)[axis];
            (lo.min(y), hi.max(y))
        });
        hi - lo
    }

    /// Size of the pose-corrective feature: 9 per non-root joint.
    pub fn pose_feature_len(&self) -> usize {
        9 * (self.num_joints() - 1)
    }
}

/// `template + dirs . betas` for one point, `dirs` laid out (3, B); extra or missing
/// betas beyond the model's B are ignored / taken as zero.
pub(crate) fn shaped(template: &Vec3, dirs: &[f64], betas: &[f64]) -> Vec3 {
    let b = dirs.len() / 3;
    let n = b.min(betas.len());
    let (d0, rest) = dirs.split_at(b);
    let (d1, d2) = rest.split_at(b);
    let (mut x, mut y, mut z) = (template.x, template.y, template.z);
    for (((&c, &a0), &a1), &a2) in betas[..n].iter().zip(d0).zip(d1).zip(d2) {
        x += a0 * c;
        y += a1 * c;
        z += a2 * c;
    }
    Vec3::new(x, y, z)
}

/// The SMPL pose-corrective feature of one joint: `R - I`, row-major.
pub(crate) fn pose_feature(r: &Mat3) -> [f64; 9] {
    let mut f = [0.0; 9];
    for i in 0..3 {
        for k in 0..3 {
            f[i * 3 + k] = r[(i, k)] - if i == k { 1.0 } else { 0.0 };
        }
    }
    f
}
