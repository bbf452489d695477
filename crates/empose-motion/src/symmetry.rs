//! The left-right reflection of a source rig, so that a derived reference pose
//! can be made symmetric.
//!
//! A person's neutral is symmetric; one take's standing frame is not (weight on
//! one leg, a foot turned out, a head tilt), and averaging takes only shrinks
//! that if the asymmetries happen to cancel. Adding every take's mirror image to
//! the mean makes the reference symmetric by construction. The mirror of a pose
//! is defined on the rig's zero pose: with every rotation zero all joint frames
//! are the source's world frame, so if the rig is mirror-symmetric there (its
//! left joints' offsets are its right joints' reflected), reflecting a local
//! rotation is `M R M` for the rig's reflection `M`, applied to the partner
//! joint. The root's rotation is read in the target's world (the derivation
//! removes the heading there), so the rig's zero pose must face the target's
//! forward for the same `M` to reflect it; a rig that does not is refused.

use std::collections::BTreeMap;

use empose_math::{Mat3, Vec3};

use crate::bvh::Bvh;
use crate::retarget::{axis_change, source_pose, JointMap, Mapping, RetargetError, TargetSkeleton};

/// Largest offset, as a share of the leg length, between a joint's zero-pose
/// position and its partner's reflected one for the rig to count as symmetric.
const SYMMETRY_TOLERANCE: f64 = 0.02;

/// Largest angle between the rig's lateral axis in its zero pose and the target's.
const MAX_FACING_DEG: f64 = 5.0;

/// A source rig's left-right reflection.
#[derive(Debug, Clone)]
pub struct RigMirror {
    /// The reflection of the rig's zero pose (source coordinates).
    rig: Mat3,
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
        let axes = axis_change(&map.up, target.up_axis);
        let (_, p_ref) = target.pose(&target.reference, target.rest_joints[target.root()]);
        let (tl, tr) = (target.index("LeftUpLeg").expect("mapped"), target.index("RightUpLeg").expect("mapped"));
        let t_lateral = axes.transpose() * (p_ref[tl] - p_ref[tr]).normalize();
        let off = lateral.dot(&t_lateral).clamp(-1.0, 1.0).acos().to_degrees();
        if off > MAX_FACING_DEG {
            return Err(asymmetric(format!(
                "the zero pose's hips lie {off:.0}° from the target's (the rig must face the target's forward)"
            )));
        }
        let scale = (p[l] - p[root]).norm() + (p[r] - p[root]).norm() + 1e-9;
        let leg = (0..n).map(|s| (p[s] - p[l]).norm()).fold(scale, f64::max);
        // Only the mapped joints and the joints above them shape a derived reference.
        let mut needed = vec![false; n];
        for s in (0..n).filter(|&s| mapping.target_of[s].is_some()) {
            let mut j = Some(s);
            while let Some(k) = j {
                needed[k] = true;
                j = bvh.joints[k].parent;
            }
        }
        for s in (0..n).filter(|&s| needed[s]) {
            let miss = (rig * (p[s] - p[root]) - (p[partner[s]] - p[root])).norm();
            if miss > SYMMETRY_TOLERANCE * leg {
                return Err(asymmetric(format!(
                    "in the zero pose '{}' mirrored lies {miss:.3} units from '{}'",
                    bvh.joints[s].name, bvh.joints[partner[s]].name
                )));
            }
        }
        Ok(Self { rig, partner })
    }

    /// The mirror image of a pose given as local rotations by source joint name.
    pub fn mirrored(&self, bvh: &Bvh, locals: &BTreeMap<String, Mat3>) -> BTreeMap<String, Mat3> {
        locals
            .iter()
            .filter_map(|(name, r)| {
                let s = bvh.joint(name)?;
                Some((bvh.joints[self.partner[s]].name.clone(), self.reflect(r)))
            })
            .collect()
    }

    /// The partner of source joint `s`.
    pub fn partner(&self, s: usize) -> usize {
        self.partner[s]
    }

    /// A rotation relative to a joint's frame, reflected (`M R M`).
    pub fn reflect(&self, r: &Mat3) -> Mat3 {
        self.rig * r * self.rig
    }
}
