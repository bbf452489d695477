//! Retargeting BVH motion onto a body model's skeleton so that the model's bone
//! *frames* (direction and twist) follow the source's.
//!
//! Calibration: the map declares the source's reference pose, the pose that is
//! the target's T-pose (a T-pose frame, the zero pose, or the zero pose turned
//! by declared per-joint rotations). For a T-pose found in the file (its rest or
//! a frame), every mapped source joint is turned, in the target's world frame,
//! by the smallest rotation (one mapped child) or a chain-first fit (several)
//! that lays its bones onto the target's T-pose bones; with a true T-pose these
//! turns are small and twist-free. Declared rotations are taken as they are. That gives,
//! per joint, the source frame F_s^ref that corresponds to the target's T-pose
//! world rotation W_t^ref. Each frame then sets `W_t = F_s(f) (F_s^ref)^T W_t^ref`
//! for mapped joints: the target joint turns in the world exactly as the source
//! joint turns away from its reference, twist included. Unmapped target joints
//! keep their T-pose local rotation. The root follows the source root, scaled by
//! units and the leg-length ratio. How far the retargeted reference pose is from
//! the T-pose ([`ReferenceCheck`]) tells whether the declared reference is one.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use empose_math::{chain, rotation, Mat3, Vec3};

use crate::anatomy::{JointFrames, JointLimits, LimitsReport, LimitsTally};
use crate::bvh::Bvh;
use crate::clip::MotionClip;

/// The skeleton motion is retargeted onto.
#[derive(Debug, Clone)]
pub struct TargetSkeleton {
    /// Joint names.
    pub names: Vec<String>,
    /// Parent of each joint.
    pub parents: Vec<Option<usize>>,
    /// Rest joint positions in metres (the rest pose of the local rotations).
    pub rest_joints: Vec<Vec3>,
    /// Reference pose (a T-pose) as local rotations relative to the rest pose.
    pub reference: Vec<Mat3>,
    /// Index of the up axis (1 = Y, 2 = Z).
    pub up_axis: usize,
}

/// The source pose that corresponds to the target's T-pose (a map's `[reference]`).
///
/// Twist about a bone cannot be seen from where the bones point, so the only
/// way to carry it over is a pose of the source whose every joint frame is
/// declared to match the target's T-pose frame.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReferencePose {
    /// Which pose: `rest`, `frame`, `rotations` or `model-tpose`.
    pub pose: ReferenceKind,
    /// With `pose = "frame"`: the frame of the file that is a T-pose.
    pub frame: Option<usize>,
    /// With `pose = "rotations"`: Euler order of the angles, as BVH channels ("ZXY" = Rz Rx Ry).
    pub order: Option<String>,
    /// With `pose = "rotations"`: local rotation (degrees) per source joint, applied
    /// to the zero pose; joints not named stay at zero.
    #[serde(default)]
    pub rotations: BTreeMap<String, [f64; 3]>,
}

/// The kinds of reference pose a map can declare.
#[derive(Debug, Clone, Copy, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceKind {
    /// The zero pose (every rotation channel zero) is a T-pose, as in CMU-style BVH.
    Rest,
    /// A frame of the file is a T-pose.
    Frame,
    /// The zero pose turned by declared per-joint rotations is a T-pose (rigs whose
    /// zero pose is degenerate, such as Bandai Namco's or Character Creator's).
    Rotations,
    /// The source is the body model's own skeleton (an empose BVH export): its
    /// reference is the model's own T-pose.
    ModelTpose,
}

/// A joint map (TOML): source units and up axis, the reference pose, and source
/// joint -> target joint.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointMap {
    /// Name of the source skeleton.
    pub name: String,
    /// Metres per source unit (0.01 for centimetres).
    pub units: f64,
    /// The source's up axis: "y" or "z".
    pub up: String,
    /// The source pose that matches the target's T-pose.
    pub reference: ReferencePose,
    /// Source joint name -> target joint name; every one must be in the file.
    pub joints: BTreeMap<String, String>,
    /// Source joint name -> target joint name, used where the file has the joint.
    #[serde(default)]
    pub optional_joints: BTreeMap<String, String>,
}

/// Built-in joint maps.
pub const BUILTIN_MAPS: [(&str, &str); 6] = [
    ("amass-smpl", include_str!("../../../assets/maps/amass-smpl.toml")),
    ("bandai-namco", include_str!("../../../assets/maps/bandai-namco.toml")),
    ("cc-base", include_str!("../../../assets/maps/cc-base.toml")),
    ("cmu-bvh", include_str!("../../../assets/maps/cmu-bvh.toml")),
    ("cmu-asf", include_str!("../../../assets/maps/cmu-asf.toml")),
    ("empose-open", include_str!("../../../assets/maps/empose-open.toml")),
];

/// An error setting up a retarget.
#[derive(Debug, thiserror::Error)]
pub enum RetargetError {
    /// The map file could not be read or parsed.
    #[error("{origin}: {message}")]
    Map { origin: String, message: String },
    /// The map names a joint the skeleton does not have.
    #[error("joint map '{map}': {side} joint '{joint}' not found")]
    UnknownJoint { map: String, side: &'static str, joint: String },
    /// Nothing maps onto the target's root.
    #[error("joint map '{map}': no source joint maps to the target root '{root}'")]
    NoRoot { map: String, root: String },
    /// The declared reference frame is not in the file.
    #[error("joint map '{map}': reference frame {frame} is past the end of the file ({frames} frames)")]
    ReferenceFrame { map: String, frame: usize, frames: usize },
    /// A symmetric reference was asked of a rig that is not mirror-symmetric.
    #[error("joint map '{map}': the rig cannot be mirrored: {message}")]
    Asymmetric { map: String, message: String },
}

impl JointMap {
    /// Parses a map; `origin` names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, RetargetError> {
        let err = |message: String| RetargetError::Map { origin: origin.into(), message };
        let map: Self = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        if !(map.units.is_finite() && map.units > 0.0) {
            return Err(err(format!("units must be positive, found {}", map.units)));
        }
        if map.up != "y" && map.up != "z" {
            return Err(err(format!("up must be \"y\" or \"z\", found \"{}\"", map.up)));
        }
        let r = &map.reference;
        let wants = |frame: bool, rotations: bool| -> Result<(), RetargetError> {
            if r.frame.is_some() != frame {
                return Err(err(format!(
                    "reference: `frame` goes with pose = \"frame\" only{}",
                    if frame { " (and is required there)" } else { "" }
                )));
            }
            if (r.order.is_some() || !r.rotations.is_empty()) != rotations {
                return Err(err("reference: `order` and `rotations` go with pose = \"rotations\" only".into()));
            }
            Ok(())
        };
        match r.pose {
            ReferenceKind::Rest | ReferenceKind::ModelTpose => wants(false, false)?,
            ReferenceKind::Frame => wants(true, false)?,
            ReferenceKind::Rotations => {
                wants(false, true)?;
                let order = r.order.as_deref().unwrap_or_default();
                if euler_axes(order).is_none() {
                    return Err(err(format!(
                        "reference.order must be three distinct axes such as \"ZXY\", found \"{order}\""
                    )));
                }
                if let Some((j, v)) = r.rotations.iter().find(|(_, v)| v.iter().any(|a| !a.is_finite())) {
                    return Err(err(format!("reference.rotations.{j}: angles must be finite, found {v:?}")));
                }
            }
        }
        if let Some(j) = map.joints.keys().find(|j| map.optional_joints.contains_key(*j)) {
            return Err(err(format!("joint '{j}' is both required and optional")));
        }
        // One source joint per target joint: two would both set its rotation.
        let mut seen: BTreeMap<&str, &str> = BTreeMap::new();
        for (source, target) in map.joints.iter().chain(&map.optional_joints) {
            if let Some(first) = seen.insert(target, source) {
                return Err(err(format!("source joints '{first}' and '{source}' are both mapped to '{target}'")));
            }
        }
        Ok(map)
    }

    /// Reads a map file.
    pub fn from_file(path: &Path) -> Result<Self, RetargetError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| RetargetError::Map { origin: origin.clone(), message: e.to_string() })?;
        Self::parse(&text, &origin)
    }

    /// The built-in maps.
    pub fn builtin() -> Vec<Self> {
        BUILTIN_MAPS.iter().map(|(name, text)| Self::parse(text, name).expect("built-in joint map")).collect()
    }

    /// How many of the map's joints the file has, if it has every required one.
    pub fn coverage(&self, bvh: &Bvh) -> Option<usize> {
        let has = |k: &String| bvh.joint(k).is_some();
        self.joints.keys().all(has).then(|| self.joints.len() + self.optional_joints.keys().filter(|k| has(k)).count())
    }

    /// Of `maps`, the one that covers the file: every required joint present, then the most joints.
    pub fn choose<'m>(maps: &'m [Self], bvh: &Bvh) -> Option<&'m Self> {
        maps.iter().filter_map(|m| m.coverage(bvh).map(|n| (n, m))).max_by_key(|(n, _)| *n).map(|(_, m)| m)
    }

    /// Source -> target joint pairs that apply to this file.
    fn pairs<'m>(&'m self, bvh: &'m Bvh) -> impl Iterator<Item = (&'m String, &'m String)> + 'm {
        self.joints.iter().chain(self.optional_joints.iter().filter(|(s, _)| bvh.joint(s).is_some()))
    }
}

/// The axes of an Euler order such as "ZXY".
fn euler_axes(order: &str) -> Option<[usize; 3]> {
    let axes: Vec<usize> = order
        .chars()
        .map(|c| match c.to_ascii_uppercase() {
            'X' => Some(0),
            'Y' => Some(1),
            'Z' => Some(2),
            _ => None,
        })
        .collect::<Option<_>>()?;
    match axes.as_slice() {
        [a, b, c] if a != b && b != c && a != c => Some([*a, *b, *c]),
        _ => None,
    }
}

/// The rotation of Euler angles (degrees) in `order`, composed as BVH channels are.
fn euler(order: [usize; 3], deg: &[f64; 3]) -> Mat3 {
    order.iter().zip(deg).fold(Mat3::identity(), |r, (&axis, d)| {
        let mut v = Vec3::zeros();
        v[axis] = d.to_radians();
        r * rotation::exp(&v)
    })
}

/// How far the retargeted reference pose is from the target's T-pose: the
/// largest rotation of any mapped joint, read as swing and twist about its bone.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReferenceCheck {
    /// Largest rotation angle of a mapped joint away from its T-pose, degrees.
    pub max_deg: f64,
    /// That joint.
    pub joint: String,
    /// Its swing and (signed) twist, degrees.
    pub swing_deg: f64,
    pub twist_deg: f64,
}

/// How far the retargeted joint angles move away from the source's over a clip.
///
/// At each mapped joint between two mapped bones, the angle the bones make
/// (from joint positions), target minus source, less the same difference in
/// the reference pose (where the rigs' own geometry sets it). A correct
/// retarget turns each bone as its source bone turns, so this stays near zero
/// on every frame; a bone whose correction lays it off its source bone (a
/// wrong reference for it) bends differently from the source as the joint
/// moves, which the per-map bone-direction figure cannot show: that one is
/// the same constant on every frame of every clip.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointAngleCheck {
    /// Mean over joints and frames of the angle difference, degrees.
    pub mean_deg: f64,
    /// Largest difference, degrees.
    pub max_deg: f64,
    /// The target joint where it is largest.
    pub joint: String,
}

/// How well a retarget carried the source over.
#[derive(Debug, Clone, PartialEq)]
pub struct RetargetQuality {
    /// Mean angle between mapped source and target bone directions, degrees:
    /// fixed by the map (the rigs' geometry), the same on every frame.
    pub mean_deg: f64,
    /// Largest such angle over all bones and frames, degrees.
    pub max_deg: f64,
    /// Joint angles of the clip against the source's, frame by frame.
    pub joint_angles: JointAngleCheck,
    /// The reference pose against the T-pose.
    pub reference: ReferenceCheck,
    /// Frames outside the anatomical limits (when limits were given).
    pub limits: Option<LimitsReport>,
}

/// A prepared retarget from one source skeleton to one target skeleton.
pub struct Retargeter<'a> {
    target: &'a TargetSkeleton,
    /// Source joint index per target joint.
    source_of: Vec<Option<usize>>,
    /// F_s^ref (T)^T W_t^ref per mapped target joint.
    correction: Vec<Mat3>,
    /// Source axes -> target axes.
    axes: Mat3,
    /// Source units -> target metres, including the leg-length ratio.
    scale: f64,
    /// Bones (source joint, source child, target joint, target child) to score.
    bones: Vec<(usize, usize, usize, usize)>,
    /// Joint angles to follow: (source parent, joint, child), their target joints,
    /// and the target-minus-source angle in the reference pose (radians).
    angles: Vec<([usize; 3], [usize; 3], f64)>,
    /// The retargeted reference pose against the T-pose.
    reference: ReferenceCheck,
    /// The source's reference pose: world rotations and positions.
    source_reference: (Vec<Mat3>, Vec<Vec3>),
}

/// Rotation matrix taking the source's up axis to the target's (both right-handed).
pub(crate) fn axis_change(source_up: &str, target_up: usize) -> Mat3 {
    let z_to_y = Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
    match (source_up, target_up) {
        ("z", 1) => z_to_y,
        ("y", 2) => z_to_y.transpose(),
        _ => Mat3::identity(),
    }
}

/// Best rotation R with R u_i ~ v_i (unit vectors, weights w_i): the smallest
/// rotation for one pair (it has no twist about the bone), weighted Kabsch for several.
pub fn align(pairs: &[(Vec3, Vec3, f64)]) -> Mat3 {
    match pairs {
        [] => Mat3::identity(),
        [(u, v, _)] => {
            let axis = u.cross(v);
            let s = axis.norm();
            let c = u.dot(v);
            if s < 1e-12 {
                if c > 0.0 {
                    return Mat3::identity();
                }
                // Opposite: half a turn about any axis perpendicular to u.
                let perp = if u.x.abs() < 0.9 { Vec3::x() } else { Vec3::y() };
                return rotation::exp(&(u.cross(&perp).normalize() * std::f64::consts::PI));
            }
            rotation::exp(&(axis / s * s.atan2(c)))
        }
        many => {
            rotation::nearest_rotation(&many.iter().fold(Mat3::zeros(), |acc, (u, v, w)| acc + v * u.transpose() * *w))
        }
    }
}

/// Weight of the bone that continues a chain in [`Mapping::bone_turn`]: large
/// enough that it is laid (within 0.1°) and the others only set the twist about it.
const CHAIN_WEIGHT: f64 = 1e4;

impl TargetSkeleton {
    /// World rotations and positions of the skeleton for local rotations `local`
    /// and root position `root`.
    pub fn pose(&self, local: &[Mat3], root: Vec3) -> (Vec<Mat3>, Vec<Vec3>) {
        let n = self.names.len();
        let order = chain::topological_order(&self.parents);
        let (mut g, mut p) = (vec![Mat3::identity(); n], vec![Vec3::zeros(); n]);
        let rest = &self.rest_joints;
        chain::forward(
            &order,
            &self.parents,
            local,
            |j| rest[j] - self.parents[j].map_or_else(Vec3::zeros, |q| rest[q]),
            |_| root,
            &mut g,
            &mut p,
        );
        (g, p)
    }

    /// The root joint.
    pub fn root(&self) -> usize {
        self.parents.iter().position(Option::is_none).unwrap_or(0)
    }

    /// Index of a joint by name.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| n == name)
    }
}

fn leg_length(names: &[&str], pos: impl Fn(&str) -> Option<Vec3>) -> Option<f64> {
    let p: Vec<Vec3> = names.iter().map(|n| pos(n)).collect::<Option<_>>()?;
    Some(p.windows(2).map(|w| (w[1] - w[0]).norm()).sum())
}

/// World rotations and positions of the source skeleton for local rotations
/// `local`, every joint at its offset.
pub(crate) fn source_pose(bvh: &Bvh, local: &[Mat3]) -> (Vec<Mat3>, Vec<Vec3>) {
    let n = bvh.joints.len();
    let parents: Vec<Option<usize>> = bvh.joints.iter().map(|j| j.parent).collect();
    let order: Vec<usize> = (0..n).collect();
    let (mut g, mut p) = (vec![Mat3::identity(); n], vec![Vec3::zeros(); n]);
    chain::forward(&order, &parents, local, |j| bvh.joints[j].offset, |j| bvh.joints[j].offset, &mut g, &mut p);
    (g, p)
}

/// World rotations, in target axes (`axes` above the root), of the source pose
/// with local rotations `locals` by joint name (joints not named at zero).
pub(crate) fn world_of_locals(bvh: &Bvh, locals: &BTreeMap<String, Mat3>, axes: &Mat3) -> Vec<Mat3> {
    let local: Vec<Mat3> =
        bvh.joints.iter().map(|j| locals.get(&j.name).copied().unwrap_or_else(Mat3::identity)).collect();
    source_pose(bvh, &local).0.iter().map(|g| axes * g).collect()
}

/// Mapped source joints and their target joints, both ways.
pub(crate) struct Mapping {
    pub(crate) source_of: Vec<Option<usize>>,
    pub(crate) target_of: Vec<Option<usize>>,
}

impl Mapping {
    pub(crate) fn new(bvh: &Bvh, map: &JointMap, target: &TargetSkeleton) -> Result<Self, RetargetError> {
        let mut source_of = vec![None; target.names.len()];
        let mut target_of = vec![None; bvh.joints.len()];
        for (src, tgt) in map.pairs(bvh) {
            let unknown = |side, joint: &String| RetargetError::UnknownJoint {
                map: map.name.clone(),
                side,
                joint: joint.clone(),
            };
            let s = bvh.joint(src).ok_or_else(|| unknown("source", src))?;
            let t = target.index(tgt).ok_or_else(|| unknown("target", tgt))?;
            source_of[t] = Some(s);
            target_of[s] = Some(t);
        }
        let root = target.root();
        if source_of[root].is_none() {
            return Err(RetargetError::NoRoot { map: map.name.clone(), root: target.names[root].clone() });
        }
        Ok(Self { source_of, target_of })
    }

    /// Nearest mapped ancestor of source joint `s`.
    pub(crate) fn mapped_parent(&self, bvh: &Bvh, mut s: usize) -> Option<usize> {
        while let Some(p) = bvh.joints[s].parent {
            if self.target_of[p].is_some() {
                return Some(p);
            }
            s = p;
        }
        None
    }

    /// The turn (target world axes) that lays mapped source joint `s`'s bones, at
    /// positions `pos` seen through `view` (source -> target world), onto target
    /// joint `t`'s T-pose bones (positions `p_ref`), and the mapped children used;
    /// `None` for a leaf. With one child it is the smallest rotation. With several
    /// (hips, chest) the bone that continues the chain (the one nearest the
    /// parent's bone; at the root, the one leading to the most joints) is laid
    /// exactly and the others only set the twist about it: the rigs' rest
    /// geometry differs most in the short side bones (clavicles, hip offsets),
    /// and an equal-weight fit tilted the Bandai chest by about 10°.
    pub(crate) fn bone_turn(
        &self,
        bvh: &Bvh,
        children: &[Vec<usize>],
        (s, t): (usize, usize),
        pos: &[Vec3],
        view: &Mat3,
        p_ref: &[Vec3],
    ) -> Option<(Mat3, Vec<usize>)> {
        let bones: Vec<(usize, Vec3, Vec3)> = children[s]
            .iter()
            .filter_map(|&c| {
                let tc = self.target_of[c]?;
                let u = (view * (pos[c] - pos[s])).try_normalize(1e-9)?;
                let v = (p_ref[tc] - p_ref[t]).try_normalize(1e-9)?;
                Some((c, u, v))
            })
            .collect();
        if bones.is_empty() {
            return None;
        }
        let primary = match self.mapped_parent(bvh, s) {
            Some(p) => {
                let d = (pos[s] - pos[p]).try_normalize(1e-9).unwrap_or_else(Vec3::zeros);
                let along = |c: usize| (pos[c] - pos[s]).try_normalize(1e-9).map_or(-2.0, |b| b.dot(&d));
                bones.iter().map(|b| b.0).max_by(|a, b| along(*a).total_cmp(&along(*b)))
            }
            None => bones.iter().map(|b| b.0).max_by_key(|&c| Self::mapped_descendants(children, c)),
        };
        let pairs: Vec<(Vec3, Vec3, f64)> =
            bones.iter().map(|&(c, u, v)| (u, v, if Some(c) == primary { CHAIN_WEIGHT } else { 1.0 })).collect();
        Some((align(&pairs), bones.iter().map(|b| b.0).collect()))
    }

    fn mapped_descendants(children: &[Vec<usize>], s: usize) -> usize {
        children[s].iter().map(|&c| 1 + Self::mapped_descendants(children, c)).sum()
    }

    /// Which source joints shape the mapped bones: the mapped ones and every joint above them.
    pub(crate) fn needed(&self, bvh: &Bvh) -> Vec<bool> {
        let mut needed = vec![false; bvh.joints.len()];
        for s in (0..bvh.joints.len()).filter(|&s| self.target_of[s].is_some()) {
            let mut j = Some(s);
            while let Some(k) = j {
                needed[k] = true;
                j = bvh.joints[k].parent;
            }
        }
        needed
    }

    /// Mapped children (through unmapped joints) of each source joint.
    pub(crate) fn children(&self, bvh: &Bvh) -> Vec<Vec<usize>> {
        let mut children = vec![Vec::new(); bvh.joints.len()];
        for s in (0..bvh.joints.len()).filter(|&s| self.target_of[s].is_some()) {
            if let Some(p) = self.mapped_parent(bvh, s) {
                children[p].push(s);
            }
        }
        children
    }
}

/// The source's reference pose (world rotations and positions) as the map declares it.
fn reference_pose(
    bvh: &Bvh,
    map: &JointMap,
    target: &TargetSkeleton,
    mapping: &Mapping,
) -> Result<(Vec<Mat3>, Vec<Vec3>), RetargetError> {
    let r = &map.reference;
    let mut local = vec![Mat3::identity(); bvh.joints.len()];
    match r.pose {
        ReferenceKind::Rest => {}
        ReferenceKind::Frame => {
            let frame = r.frame.unwrap_or_default();
            if frame >= bvh.frames() {
                return Err(RetargetError::ReferenceFrame { map: map.name.clone(), frame, frames: bvh.frames() });
            }
            return Ok(bvh.world(frame));
        }
        ReferenceKind::Rotations => {
            let order = euler_axes(r.order.as_deref().unwrap_or_default()).expect("checked at parse");
            for (name, deg) in &r.rotations {
                match bvh.joint(name) {
                    Some(j) => local[j] = euler(order, deg),
                    // A rotation for an optional joint this file lacks is no error.
                    None if map.optional_joints.contains_key(name) => {}
                    None => {
                        return Err(RetargetError::UnknownJoint {
                            map: map.name.clone(),
                            side: "reference rotation",
                            joint: name.clone(),
                        })
                    }
                }
            }
        }
        ReferenceKind::ModelTpose => {
            for (s, t) in mapping.target_of.iter().enumerate() {
                if let Some(t) = t {
                    local[s] = target.reference[*t];
                }
            }
        }
    }
    Ok(source_pose(bvh, &local))
}

impl<'a> Retargeter<'a> {
    /// Prepares a retarget of `bvh`'s skeleton onto `target` with `map`.
    pub fn new(bvh: &Bvh, map: &JointMap, target: &'a TargetSkeleton) -> Result<Self, RetargetError> {
        let nt = target.names.len();
        let mapping = Mapping::new(bvh, map, target)?;
        let troot = target.root();
        let axes = axis_change(&map.up, target.up_axis);

        // Target reference pose (T-pose) in its own world, and the source's.
        let (w_ref, p_ref) = target.pose(&target.reference, target.rest_joints[troot]);
        let (s_rot, s_pos) = reference_pose(bvh, map, target, &mapping)?;
        let children = mapping.children(bvh);
        // A T-pose taken from the file (its rest or a frame) is a real pose with
        // its own small differences from the target's (arms a little low): its
        // bones are laid onto the target's. Declared rotations were made for this
        // target and are taken as they are: laying trunk bones onto the target's
        // would bend the spine wherever the rigs place spine joints differently.
        let lay_bones = matches!(map.reference.pose, ReferenceKind::Rest | ReferenceKind::Frame);
        let mut frame_ref = vec![Mat3::identity(); bvh.joints.len()];
        let mut correction = vec![Mat3::identity(); nt];
        let mut bones = Vec::new();
        for (s, t) in mapping.target_of.iter().enumerate() {
            let Some(t) = *t else { continue };
            let start = axes * s_rot[s];
            let q = match mapping.bone_turn(bvh, &children, (s, t), &s_pos, &axes, &p_ref) {
                Some((q, used)) => {
                    bones.extend(used.into_iter().map(|c| (s, c, t, mapping.target_of[c].expect("mapped"))));
                    if lay_bones {
                        q
                    } else {
                        Mat3::identity()
                    }
                }
                // A leaf keeps its reference pose relative to its mapped parent's correction.
                None => mapping
                    .mapped_parent(bvh, s)
                    .map_or_else(Mat3::identity, |p| frame_ref[p] * (axes * s_rot[p]).transpose()),
            };
            frame_ref[s] = q * start;
            correction[t] = frame_ref[s].transpose() * w_ref[t];
        }
        // Scale: units, then the leg-length ratio (target leg / source leg).
        let tnames = ["LeftUpLeg", "LeftLeg", "LeftFoot"];
        let tpos = |n: &str| target.index(n).map(|j| target.rest_joints[j]);
        let snames: Option<Vec<&str>> =
            tnames.iter().map(|tn| mapping.source_of[target.index(tn)?].map(|s| bvh.joints[s].name.as_str())).collect();
        let ratio = match (leg_length(&tnames, tpos), snames) {
            (Some(lt), Some(sn)) => {
                let (_, zp) = source_pose(bvh, &vec![Mat3::identity(); bvh.joints.len()]);
                let spos = |n: &str| bvh.joint(n).map(|j| zp[j] * map.units);
                leg_length(&sn, spos).filter(|ls| *ls > 1e-6).map_or(1.0, |ls| lt / ls)
            }
            _ => 1.0,
        };
        let angles = joint_angles(&bones, &mapping, bvh, &s_pos, &axes, &p_ref);
        let mut me = Self {
            target,
            source_of: mapping.source_of,
            correction,
            axes,
            scale: map.units * ratio,
            angles,
            bones,
            reference: ReferenceCheck::default(),
            source_reference: (Vec::new(), Vec::new()),
        };
        me.reference = me.check_reference(&s_rot, &s_pos);
        me.source_reference = (s_rot, s_pos);
        Ok(me)
    }

    /// The retargeted reference pose read against the T-pose, over the mapped joints.
    fn check_reference(&self, s_rot: &[Mat3], s_pos: &[Vec3]) -> ReferenceCheck {
        let t = self.target;
        let (local, _) = self.retarget_world(s_rot, s_pos);
        let frames = JointFrames::new(t, &BTreeMap::new());
        (0..t.names.len())
            .filter(|&j| self.source_of[j].is_some() && t.parents[j].is_some())
            .map(|j| {
                let st = frames.read(j, &local[j]);
                ReferenceCheck {
                    max_deg: st.angle().to_degrees(),
                    joint: t.names[j].clone(),
                    swing_deg: st.swing.norm().to_degrees(),
                    twist_deg: st.twist.to_degrees(),
                }
            })
            .fold(ReferenceCheck::default(), |a, b| if b.max_deg > a.max_deg { b } else { a })
    }

    /// The source's reference pose retargeted, as a one-frame clip (to look at).
    pub fn reference_clip(&self, source: &str) -> MotionClip {
        let t = self.target;
        let (local, root) = self.retarget_world(&self.source_reference.0, &self.source_reference.1);
        MotionClip {
            joint_names: t.names.clone(),
            poses: local.iter().map(rotation::log).collect(),
            trans: vec![root - t.rest_joints[t.root()]],
            betas: Vec::new(),
            fps: 30.0,
            source: source.to_string(),
            retarget_deg: None,
            retarget_check: None,
        }
    }

    /// Target local rotations and root position for a source pose given as world
    /// rotations and positions.
    fn retarget_world(&self, s_rot: &[Mat3], s_pos: &[Vec3]) -> (Vec<Mat3>, Vec3) {
        let t = self.target;
        let n = t.names.len();
        let order = chain::topological_order(&t.parents);
        let mut world = vec![Mat3::identity(); n];
        let mut local = vec![Mat3::identity(); n];
        for &j in &order {
            let parent_world = t.parents[j].map_or_else(Mat3::identity, |p| world[p]);
            world[j] = match self.source_of[j] {
                Some(s) => self.axes * s_rot[s] * self.correction[j],
                None => parent_world * t.reference[j],
            };
            local[j] = parent_world.transpose() * world[j];
        }
        let root = self.source_of[t.root()].map_or_else(Vec3::zeros, |s| self.axes * s_pos[s] * self.scale);
        (local, root)
    }

    /// Target local rotations and root position for source frame `f`.
    pub fn frame(&self, bvh: &Bvh, f: usize) -> (Vec<Mat3>, Vec3) {
        let (s_rot, s_pos) = bvh.world(f);
        self.retarget_world(&s_rot, &s_pos)
    }

    /// Retargets every frame into a motion clip (target translation = root
    /// position minus the rest root joint), scores the bone directions and, with
    /// `limits`, counts the frames outside them.
    pub fn run(&self, bvh: &Bvh, source: &str, limits: Option<&JointLimits>) -> (MotionClip, RetargetQuality) {
        let t = self.target;
        let frames = bvh.frames();
        let n = t.names.len();
        let root_rest = t.rest_joints[t.root()];
        let mut poses = Vec::with_capacity(frames * n);
        let mut trans = Vec::with_capacity(frames);
        let (mut sum, mut count, mut max) = (0.0, 0usize, 0.0f64);
        let mut angles = AngleTally::default();
        let mut tally = LimitsTally::default();
        for f in 0..frames {
            let (s_rot, sp) = bvh.world(f);
            let (local, root) = self.retarget_world(&s_rot, &sp);
            poses.extend(local.iter().map(rotation::log));
            trans.push(root - root_rest);
            if let Some(l) = limits {
                tally.add(l, &local);
            }
            let (_, tp) = t.pose(&local, root);
            for (k, (src, tgt, offset)) in self.angles.iter().enumerate() {
                if let (Some(a), Some(b)) = (angle_at(&sp, src), angle_at(&tp, tgt)) {
                    angles.add(k, (b - a - offset).abs().to_degrees());
                }
            }
            for &(s, c, tj, tc) in &self.bones {
                let a = self.axes * (sp[c] - sp[s]);
                let b = tp[tc] - tp[tj];
                if let (Some(a), Some(b)) = (a.try_normalize(1e-9), b.try_normalize(1e-9)) {
                    let deg = a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees();
                    sum += deg;
                    count += 1;
                    max = max.max(deg);
                }
            }
        }
        // Frame times are printed with few digits (0.0333333): snap to the whole rate they mean.
        let fps = 1.0 / bvh.frame_time;
        let fps = if (fps - fps.round()).abs() < 1e-3 { fps.round() } else { fps };
        let quality = RetargetQuality {
            mean_deg: if count > 0 { sum / count as f64 } else { 0.0 },
            max_deg: max,
            joint_angles: angles.check(|k| t.names[self.angles[k].1[1]].clone()),
            reference: self.reference.clone(),
            limits: limits.map(|l| tally.report(l)),
        };
        let clip = MotionClip {
            joint_names: t.names.clone(),
            poses,
            trans,
            betas: Vec::new(),
            fps,
            source: source.to_string(),
            retarget_deg: Some([quality.mean_deg, quality.max_deg]),
            retarget_check: quality.limits.as_ref().map(|l| [quality.reference.max_deg, l.outside_frac]),
        };
        (clip, quality)
    }
}

/// The angle at joint `j[1]` between the bones to `j[0]` and `j[2]`, radians.
fn angle_at(pos: &[Vec3], j: &[usize; 3]) -> Option<f64> {
    let a = (pos[j[0]] - pos[j[1]]).try_normalize(1e-9)?;
    let b = (pos[j[2]] - pos[j[1]]).try_normalize(1e-9)?;
    Some(a.dot(&b).clamp(-1.0, 1.0).acos())
}

/// The joint angles a [`JointAngleCheck`] follows: every scored bone whose
/// source joint has a mapped parent, with its reference-pose difference.
fn joint_angles(
    bones: &[(usize, usize, usize, usize)],
    mapping: &Mapping,
    bvh: &Bvh,
    s_pos: &[Vec3],
    axes: &Mat3,
    p_ref: &[Vec3],
) -> Vec<([usize; 3], [usize; 3], f64)> {
    let view: Vec<Vec3> = s_pos.iter().map(|p| axes * p).collect();
    bones
        .iter()
        .filter_map(|&(s, c, t, tc)| {
            let sp = mapping.mapped_parent(bvh, s)?;
            let (src, tgt) = ([sp, s, c], [mapping.target_of[sp]?, t, tc]);
            Some((src, tgt, angle_at(p_ref, &tgt)? - angle_at(&view, &src)?))
        })
        .collect()
}

/// Running sums of a [`JointAngleCheck`].
#[derive(Default)]
struct AngleTally {
    sum: f64,
    count: usize,
    max: f64,
    worst: Option<usize>,
}

impl AngleTally {
    fn add(&mut self, k: usize, deg: f64) {
        self.sum += deg;
        self.count += 1;
        if deg > self.max || self.worst.is_none() {
            self.max = deg.max(self.max);
            self.worst = Some(k);
        }
    }

    fn check(&self, name: impl Fn(usize) -> String) -> JointAngleCheck {
        JointAngleCheck {
            mean_deg: if self.count > 0 { self.sum / self.count as f64 } else { 0.0 },
            max_deg: self.max,
            joint: self.worst.map(name).unwrap_or_default(),
        }
    }
}
