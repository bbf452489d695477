//! The left-right reflection of a source rig, so that a derived reference pose
//! can be made symmetric.
//!
//! A person's neutral is symmetric; one take's standing frame is not (weight on
//! one leg, a foot turned out, a head tilt), and averaging takes only shrinks
//! that if the asymmetries happen to cancel. Adding every take's mirror image to
//! the mean makes the reference symmetric by construction. A pose's mirror
//! image reflects each joint's world frame through the target's sagittal plane
//! (`M_t`, on the left) and through the rig's own plane of symmetry (`M_rig`, on
//! the right, in the joint's local axes) and gives it to the partner joint: with
//! every rotation zero all joint frames are the source's world frame, so if the
//! rig is mirror-symmetric there (its left joints' offsets are its right joints'
//! reflected), `M_rig` carries a left joint's frame onto its right partner's.
//! For joints below another posed joint this is `M_rig R M_rig` on the local
//! rotation. An unmapped root (Bandai's ground projection) is no body part and
//! stays as it is.

use std::collections::BTreeMap;

use empose_math::{Mat3, Vec3};

use crate::bvh::Bvh;
use crate::retarget::{axis_change, source_pose, world_of_locals, JointMap, Mapping, RetargetError, TargetSkeleton};

/// Largest offset, as a share of the rig's size, between a joint's zero-pose
/// position and its partner's reflected one for the rig to count as symmetric.
const SYMMETRY_TOLERANCE: f64 = 0.02;

/// A source rig's left-right reflection.
#[derive(Debug, Clone)]
pub struct RigMirror {
    /// The reflection of the rig's zero pose (source coordinates).
    rig: Mat3,
    /// The target's sagittal reflection (target coordinates).
    world: Mat3,
    /// Source axes -> target axes.
    axes: Mat3,
    /// An unmapped root, which keeps its rotation.
    fixed_root: Option<usize>,
    /// The partner of each source joint (itself for joints on the midline).
    partner: Vec<usize>,
}

/// Reflection through the plane with unit normal `n`.
fn reflection(n: &Vec3) -> Mat3 {
    Mat3::identity() - n * n.transpose() * 2.0
}

/// The name of a joint's other side ("LeftArm" <-> "RightArm", "CC_Base_L_Foot" <-> "CC_Base_R_Foot").
fn other_side(name: &str) -> Option<String> {
    const PAIRS: [(&str, &str); 6] =
        [("Left", "Right"), ("left", "right"), ("_L_", "_R_"), ("L_", "R_"), ("_l_", "_r_"), (".L", ".R")];
    PAIRS.iter().find_map(|(l, r)| {
        if name.contains(l) {
            Some(name.replacen(l, r, 1))
        } else if name.contains(r) {
            Some(name.replacen(r, l, 1))
        } else {
            None
        }
    })
}

impl RigMirror {
    /// The reflection of `bvh`'s rig; an error when its zero pose is not
    /// mirror-symmetric (then a mirrored pose would be no pose of this rig).
    pub fn new(bvh: &Bvh, map: &JointMap, target: &TargetSkeleton) -> Result<Self, RetargetError> {
        let mapping = Mapping::new(bvh, map, target)?;
        let n = bvh.joints.len();
        let asymmetric = |message: String| RetargetError::Asymmetric { map: map.name.clone(), message };
        // Partners: mapped joints through the target's names, the others by their own.
        let partner: Vec<usize> = (0..n)
            .map(|s| {
                let by_target = mapping.target_of[s]
                    .and_then(|t| other_side(&target.names[t]))
                    .and_then(|name| target.index(&name))
                    .and_then(|t| mapping.source_of[t]);
                let by_name = || other_side(&bvh.joints[s].name).and_then(|name| bvh.joint(&name));
                by_target.or_else(by_name).unwrap_or(s)
            })
            .collect();
        let side = |t: &str| target.index(t).and_then(|t| mapping.source_of[t]);
        let (Some(l), Some(r)) = (side("LeftUpLeg"), side("RightUpLeg")) else {
            return Err(asymmetric("the map has no LeftUpLeg and RightUpLeg to find the rig's lateral axis".into()));
        };
        let (_, p) = source_pose(bvh, &vec![Mat3::identity(); n]);
        let root = bvh.joints.iter().position(|j| j.parent.is_none()).unwrap_or(0);
        let Some(lateral) = (p[l] - p[r]).try_normalize(1e-9) else {
            return Err(asymmetric("the hips coincide in the zero pose".into()));
        };
        let rig = reflection(&lateral);
        let scale = (p[l] - p[root]).norm() + (p[r] - p[root]).norm() + 1e-9;
        let size = (0..n).map(|s| (p[s] - p[l]).norm()).fold(scale, f64::max);
        // Only the mapped joints and the joints above them shape a derived reference.
        let needed = mapping.needed(bvh);
        for s in (0..n).filter(|&s| needed[s]) {
            let miss = (rig * (p[s] - p[root]) - (p[partner[s]] - p[root])).norm();
            if miss > SYMMETRY_TOLERANCE * size {
                return Err(asymmetric(format!(
                    "its zero pose is not mirror-symmetric ('{}' mirrored lies {miss:.3} units from '{}')",
                    bvh.joints[s].name, bvh.joints[partner[s]].name
                )));
            }
        }
        let axes = axis_change(&map.up, target.up_axis);
        let (_, p_ref) = target.pose(&target.reference, target.rest_joints[target.root()]);
        let (tl, tr) = (target.index("LeftUpLeg").expect("mapped"), target.index("RightUpLeg").expect("mapped"));
        let world = reflection(&(p_ref[tl] - p_ref[tr]).normalize());
        let fixed_root = Some(root).filter(|&r| mapping.target_of[r].is_none());
        Ok(Self { rig, world, axes, fixed_root, partner })
    }

    /// The mirror image of a pose given as local rotations by source joint name
    /// (joints not named are at zero); the result names the same joints' partners.
    pub fn mirrored(&self, bvh: &Bvh, locals: &BTreeMap<String, Mat3>) -> BTreeMap<String, Mat3> {
        let n = bvh.joints.len();
        // World frames in target axes, as the derivation poses them (the root's parent is `axes`).
        let world = world_of_locals(bvh, locals, &self.axes);
        let mut mirrored = world.clone();
        for s in (0..n).filter(|&s| Some(s) != self.fixed_root) {
            mirrored[self.partner[s]] = self.world * world[s] * self.rig;
        }
        locals
            .keys()
            .filter_map(|name| {
                let s = self.partner[bvh.joint(name)?];
                let parent = bvh.joints[s].parent.map_or(self.axes, |p| mirrored[p]);
                Some((bvh.joints[s].name.clone(), parent.transpose() * mirrored[s]))
            })
            .collect()
    }

    /// The partner of source joint `s`.
    pub fn partner(&self, s: usize) -> usize {
        self.partner[s]
    }

    /// A rotation between two joints' frames below the root, reflected (`M_rig R M_rig`).
    pub fn reflect(&self, r: &Mat3) -> Mat3 {
        self.rig * r * self.rig
    }
}
