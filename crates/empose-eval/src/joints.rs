//! The metric joint sets, by name, for SMPL and for the open model.

use empose_body::BodyModel;

/// SMPL's 22 body joints (hands excluded), the frame of the paper's metrics.
pub fn smpl_body() -> [&'static str; 22] {
    let mut out = [""; 22];
    out.copy_from_slice(&empose_math::skeletons::SMPL_JOINT_NAMES[..22]);
    out
}

/// The open model's joints matching [`smpl_body`] one to one (anatomically): hip
/// joints are the thigh heads, spine1-3 are LowerBack, Spine, Spine1, the
/// collars are the shoulder (clavicle) bones, the SMPL "foot" is the toe base.
pub const OPEN_BODY: [&str; 22] = [
    "Hips",
    "LeftUpLeg",
    "RightUpLeg",
    "LowerBack",
    "LeftLeg",
    "RightLeg",
    "Spine",
    "LeftFoot",
    "RightFoot",
    "Spine1",
    "LeftToeBase",
    "RightToeBase",
    "Neck",
    "LeftShoulder",
    "RightShoulder",
    "Head",
    "LeftArm",
    "RightArm",
    "LeftForeArm",
    "RightForeArm",
    "LeftHand",
    "RightHand",
];

/// MPJPE: the 22 body joints minus both feet (SMPL left_foot, right_foot).
const MPJPE_EXCLUDE: [usize; 2] = [10, 11];
/// MPJAE: both hips, spine1-3, both knees, neck, both collars, head, both
/// shoulders, both elbows (indices into the 22).
const MPJAE: [usize; 15] = [1, 2, 3, 6, 9, 4, 5, 12, 13, 14, 15, 16, 17, 18, 19];

/// Joint indices of a body model for each metric.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct JointSets {
    /// The 22 body joints (PA-MPJPE's Procrustes fit), model indices.
    pub body: Vec<usize>,
    /// MPJPE / PA-MPJPE joints (20).
    pub mpjpe: Vec<usize>,
    /// MPJAE joints (15).
    pub mpjae: Vec<usize>,
    /// The root joint.
    pub root: usize,
    /// SMPL names of `body`, for per-joint reports.
    pub names: Vec<&'static str>,
}

/// A body model without the joints a metric needs.
#[derive(Debug, thiserror::Error)]
#[error("body model '{model}' has no joint '{joint}' for the EM-POSE metrics")]
pub struct MissingJoint {
    /// Model id.
    pub model: String,
    /// The joint looked for.
    pub joint: String,
}

impl JointSets {
    /// The sets for `model`: SMPL names if it has them, else the open model's.
    pub fn for_model(model: &BodyModel) -> Result<Self, MissingJoint> {
        let smpl = smpl_body();
        let names: &[&str; 22] = if model.joint("pelvis").is_some() { &smpl } else { &OPEN_BODY };
        let body = names
            .iter()
            .map(|n| model.joint(n).ok_or_else(|| MissingJoint { model: model.id.clone(), joint: n.to_string() }))
            .collect::<Result<Vec<_>, _>>()?;
        let mpjpe = (0..22).filter(|i| !MPJPE_EXCLUDE.contains(i)).map(|i| body[i]).collect();
        let mpjae = MPJAE.iter().map(|&i| body[i]).collect();
        Ok(Self { root: body[0], body, mpjpe, mpjae, names: smpl.to_vec() })
    }
}
