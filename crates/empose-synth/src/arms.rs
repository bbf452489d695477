//! Arms from another window (issue 11, item 6: motion beyond the training
//! clips'). A training window may move its collars and everything below them as
//! another training window does, at the same time offsets, while the pelvis,
//! spine, head and legs keep their own motion. Both halves are real motion, so
//! every joint stays within what some person did; what is new is the pairing,
//! the kind of combination (a climber's reach over a walk, a dancer's arms over
//! a squat) that the held-out CMU clips hold and the training clips rarely do.

use anyhow::{bail, Result};

use empose_body::{BodyModel, Vec3};
use empose_motion::MotionClip;

/// The roots of the two arm chains: the collar joints, under either naming.
const COLLARS: [[&str; 2]; 2] = [["LeftShoulder", "left_collar"], ["RightShoulder", "right_collar"]];

/// Another clip's arms for one sequence: `clip` sampled from `start` seconds at
/// the sequence's speed gives the local rotations of `joints`.
#[derive(Debug, Clone, Copy)]
pub struct Arms<'a> {
    /// The donor motion (on the same skeleton as the sequence's own clip).
    pub clip: &'a MotionClip,
    /// Where in the donor the sequence's first frame lies, seconds.
    pub start: f64,
    /// The joints whose rotations come from the donor ([`arm_joints`]).
    pub joints: &'a [usize],
}

/// Both collars of `model` and every joint below them, in skeleton order.
pub fn arm_joints(model: &BodyModel) -> Result<Vec<usize>> {
    let mut inside = vec![false; model.num_joints()];
    for names in COLLARS {
        match names.iter().find_map(|n| model.joint(n)) {
            Some(j) => inside[j] = true,
            None => bail!("arms from another window need a collar joint named {} or {}", names[0], names[1]),
        }
    }
    // Parents come before their children in `order`, so one pass marks every subtree.
    for &j in &model.order {
        if let Some(p) = model.parents[j] {
            inside[j] |= inside[p];
        }
    }
    Ok((0..inside.len()).filter(|&j| inside[j]).collect())
}

impl Arms<'_> {
    /// `rot`, the sequence's own local rotations at `t` seconds into it, with the
    /// arm joints' replaced by the donor's at the same offset.
    pub fn apply(&self, t: f64, rot: &mut [Vec3]) {
        let (donor, _) = self.clip.sample(self.start + t);
        for &j in self.joints {
            rot[j] = donor[j];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_arm_chains_are_the_collars_and_all_below_them() {
        let model = BodyModel::open_default();
        let arms = arm_joints(&model).unwrap();
        let name = |j: usize| model.joint_names[j].as_str();
        let names: Vec<&str> = arms.iter().map(|&j| name(j)).collect();
        for n in ["LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand", "RightShoulder", "RightForeArm", "RightHand"] {
            assert!(names.contains(&n), "{n} missing from {names:?}");
        }
        for n in ["Hips", "Spine", "Neck", "Head", "LeftUpLeg", "RightFoot"] {
            assert!(!names.contains(&n), "{n} is not an arm joint: {names:?}");
        }
        // Closed under children: every joint whose parent is an arm joint is one.
        for j in 0..model.num_joints() {
            if let Some(p) = model.parents[j] {
                assert!(!arms.contains(&p) || arms.contains(&j), "{} below {} left out", name(j), name(p));
            }
        }
        // Left and right: the same number of joints each.
        let left = names.iter().filter(|n| n.starts_with("Left") || n.starts_with("LThumb")).count();
        assert_eq!(2 * left, names.len(), "{names:?}");
    }

    #[test]
    fn a_model_without_collars_is_an_error_that_names_them() {
        let mut model = BodyModel::open_default();
        let j = model.joint("LeftShoulder").unwrap();
        model.joint_names[j] = "Clavicle_L".into();
        let e = arm_joints(&model).unwrap_err().to_string();
        assert!(e.contains("LeftShoulder") && e.contains("left_collar"), "{e}");
    }
}
