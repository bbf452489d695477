//! The learned pose prior `E_prior(theta)` of the fits: a Gaussian mixture
//! (SMPLify's kind, [`MixturePrior`]) or a variational autoencoder (VPoser's
//! kind, [`VaePrior`]) over the body joints' axis-angle rotations, root
//! excluded. Both are read from one file type (safetensors, told apart by
//! their metadata `format`), so `fit --prior FILE` takes either.

use std::collections::HashMap;
use std::path::Path;

use empose_body::{BodyModel, Pose, Vec3};
use safetensors::{Dtype, SafeTensors};

pub use crate::mixture::{MixturePrior, PriorSettings};
pub use crate::vae::VaePrior;
use crate::FitError;

/// A pose prior: its energy `-log p(theta)` (or a bound on it) and gradient.
#[derive(Debug, Clone, PartialEq)]
pub enum PosePrior {
    /// A Gaussian mixture, exact negative log density.
    Mixture(MixturePrior),
    /// A VAE, its negative evidence lower bound at the posterior mean.
    Vae(VaePrior),
}

impl PosePrior {
    /// A mixture fitted to `poses` by EM ([`MixturePrior::learn`]).
    pub fn learn(model: &BodyModel, poses: &[Vec<Vec3>], settings: PriorSettings) -> Result<Self, FitError> {
        MixturePrior::learn(model, poses, settings).map(Self::Mixture)
    }

    /// What kind of prior this is: `mixture` or `vae`.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Mixture(_) => "mixture",
            Self::Vae(_) => "vae",
        }
    }

    /// Model joints the prior covers, by name, in the order of its feature vector.
    pub fn joints(&self) -> &[String] {
        match self {
            Self::Mixture(p) => &p.joints,
            Self::Vae(p) => &p.joints,
        }
    }

    /// The prior bound to `model`'s joints (by name); an error names a joint the model lacks.
    pub fn for_model(self, model: &BodyModel) -> Result<Self, FitError> {
        Ok(match self {
            Self::Mixture(p) => Self::Mixture(p.for_model(model)?),
            Self::Vae(p) => Self::Vae(p.for_model(model)?),
        })
    }

    /// The energy of `pose`; adds `scale` times its gradient w.r.t. each covered
    /// joint's axis-angle to `grad` (one per model joint).
    pub fn energy(&self, pose: &Pose, scale: f64, grad: &mut [Vec3]) -> f64 {
        match self {
            Self::Mixture(p) => p.energy(pose, scale, grad),
            Self::Vae(p) => p.energy(pose, scale, grad),
        }
    }

    /// The prior as safetensors bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        match self {
            Self::Mixture(p) => p.to_bytes(),
            Self::Vae(p) => p.to_bytes(),
        }
    }

    /// Reads a prior of either kind; `name` stands for the file in errors.
    pub fn from_bytes(name: &str, bytes: &[u8]) -> Result<Self, FitError> {
        let meta = metadata(name, bytes)?;
        match meta.get("format").map(String::as_str) {
            Some(crate::mixture::FORMAT) => MixturePrior::from_bytes(name, bytes).map(Self::Mixture),
            Some(crate::vae::FORMAT) => VaePrior::from_bytes(name, bytes).map(Self::Vae),
            other => Err(FitError::Prior(format!(
                "{name}: not an empose pose prior (metadata 'format' is {other:?}, expected '{}' or '{}')",
                crate::mixture::FORMAT,
                crate::vae::FORMAT
            ))),
        }
    }

    /// Reads a prior file.
    pub fn read(path: &Path) -> Result<Self, FitError> {
        let bytes = std::fs::read(path).map_err(|e| FitError::Prior(format!("{}: {e}", path.display())))?;
        Self::from_bytes(&path.display().to_string(), &bytes)
    }
}

/// The joints a prior covers on `model`: the articulated ones but the root (its rotation is the heading).
pub fn prior_joints(model: &BodyModel) -> Vec<usize> {
    (0..model.num_joints()).filter(|&j| model.articulated[j] && model.parents[j].is_some()).collect()
}

/// The feature vector of `pose`: the axis-angle rotations of the joints `indices`.
pub(crate) fn features(indices: &[usize], pose: &Pose) -> Vec<f64> {
    indices.iter().flat_map(|&j| pose.rotations[j].iter().copied()).collect()
}

/// The feature vectors of `poses` (one rotation per model joint each), checked
/// for their joint count and finiteness: what the priors learn from.
pub fn pose_features(model: &BodyModel, indices: &[usize], poses: &[Vec<Vec3>]) -> Result<Vec<Vec<f64>>, FitError> {
    poses
        .iter()
        .map(|pose| {
            if pose.len() != model.num_joints() {
                return Err(FitError::Prior(format!(
                    "a pose has {} joints, the model {}",
                    pose.len(),
                    model.num_joints()
                )));
            }
            let row: Vec<f64> = indices.iter().flat_map(|&j| pose[j].iter().copied()).collect();
            if row.iter().any(|v| !v.is_finite()) {
                return Err(FitError::Prior("a pose holds a non-finite rotation".into()));
            }
            Ok(row)
        })
        .collect()
}

/// The indices in `model` of the joints named `joints`.
pub(crate) fn bind_joints(joints: &[String], model: &BodyModel) -> Result<Vec<usize>, FitError> {
    joints
        .iter()
        .map(|n| {
            model
                .joint_names
                .iter()
                .position(|m| m == n)
                .ok_or_else(|| FitError::Prior(format!("the prior's joint '{n}' is not in body model '{}'", model.id)))
        })
        .collect()
}

/// A safetensors file's metadata; `name` stands for the file in errors.
pub(crate) fn metadata(name: &str, bytes: &[u8]) -> Result<HashMap<String, String>, FitError> {
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| FitError::Prior(format!("{name}: {e}")))?;
    Ok(meta.metadata().clone().unwrap_or_default())
}

/// The joint names in a prior file's metadata.
pub(crate) fn metadata_joints(name: &str, meta: &HashMap<String, String>) -> Result<Vec<String>, FitError> {
    serde_json::from_str(meta.get("joints").map(String::as_str).unwrap_or(""))
        .map_err(|e| FitError::Prior(format!("{name}: metadata 'joints': {e}")))
}

/// Tensor `key` of a prior file as f64 (stored as F32 or F64), with its shape;
/// a missing, mistyped or non-finite tensor is an error made by `bad`.
pub(crate) fn read_tensor(
    st: &SafeTensors,
    key: &str,
    bad: &dyn Fn(String) -> FitError,
) -> Result<(Vec<usize>, Vec<f64>), FitError> {
    let v = st.tensor(key).map_err(|_| bad(format!("missing tensor '{key}'")))?;
    let values: Vec<f64> = match v.dtype() {
        Dtype::F64 => v.data().chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8]))).collect(),
        Dtype::F32 => {
            v.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0; 4])) as f64).collect()
        }
        other => return Err(bad(format!("tensor '{key}' is {other:?}, expected F32 or F64"))),
    };
    if values.iter().any(|x| !x.is_finite()) {
        return Err(bad(format!("tensor '{key}' holds a non-finite value")));
    }
    Ok((v.shape().to_vec(), values))
}
