//! A body model's skeleton as the target of retargeting.

use empose_body::{rotation, BodyModel, Mat3};
use empose_motion::TargetSkeleton;

/// The body model's skeleton as a retarget target (mean shape, T-pose reference).
pub fn target_skeleton(m: &BodyModel) -> TargetSkeleton {
    let reference = match &m.tpose {
        Some(t) => t.iter().map(rotation::exp).collect(),
        // SMPL-family rest poses are T-poses already.
        None => vec![Mat3::identity(); m.num_joints()],
    };
    TargetSkeleton {
        names: m.joint_names.clone(),
        parents: m.parents.clone(),
        rest_joints: m.shaped_joints(&vec![0.0; m.shape_dims]),
        reference,
        up_axis: m.up_axis.index(),
    }
}
