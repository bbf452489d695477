//! Retargeting BVH motion onto a body model's skeleton so that the model's bones
//! point where the source's bones point.
//!
//! Calibration: the source is taken in a start pose (its zero pose, or a chosen
//! frame); every mapped source joint is turned, in the target's world frame, by
//! the smallest rotation (one mapped child) or the best-fit rotation (several)
//! that lays its bones onto the target's bones in the target's reference pose
//! (its T-pose). That gives, per joint, the source frame F_s^ref that corresponds
//! to the target's reference world rotation W_t^ref. Each frame then sets
//! `W_t = F_s(f) (F_s^ref)^T W_t^ref` for mapped joints, which carries every mapped
//! source bone direction over exactly (up to the best fit where a joint has several
//! children); unmapped target joints keep their reference local rotation. The
//! root follows the source root, scaled by units and the leg-length ratio.

use std::collections::HashMap;
use std::path::Path;

use serde::Deserialize;

use empose_math::{chain, rotation, Mat3, Vec3};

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

/// A joint map (TOML): source units and up axis, and source joint -> target joint.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointMap {
    /// Name of the source skeleton.
    pub name: String,
    /// Metres per source unit (0.01 for centimetres).
    pub units: f64,
    /// The source's up axis: "y" or "z".
    pub up: String,
    /// Frame whose pose is the source's calibration pose; the zero pose if absent.
    pub calibration_frame: Option<usize>,
    /// Source joint name -> target joint name. Joints absent here are held.
    pub joints: HashMap<String, String>,
}

/// Built-in joint maps.
pub const BUILTIN_MAPS: [(&str, &str); 3] = [
    ("bandai-namco", include_str!("../../../assets/maps/bandai-namco.toml")),
    ("cmu-bvh", include_str!("../../../assets/maps/cmu-bvh.toml")),
    ("cmu-asf", include_str!("../../../assets/maps/cmu-asf.toml")),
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
}

impl JointMap {
    /// Parses a map; `origin` names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, RetargetError> {
        let map: Self =
            toml::from_str(text).map_err(|e| RetargetError::Map { origin: origin.into(), message: e.to_string() })?;
        if !(map.units.is_finite() && map.units > 0.0) {
            return Err(RetargetError::Map {
                origin: origin.into(),
                message: format!("units must be positive, found {}", map.units),
            });
        }
        if map.up != "y" && map.up != "z" {
            return Err(RetargetError::Map {
                origin: origin.into(),
                message: format!("up must be \"y\" or \"z\", found \"{}\"", map.up),
            });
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

    /// The built-in map whose source joints best cover the file's joints.
    pub fn detect(bvh: &Bvh) -> Option<Self> {
        BUILTIN_MAPS
            .iter()
            .filter_map(|(name, text)| Self::parse(text, name).ok())
            .map(|m| (m.joints.keys().filter(|k| bvh.joint(k).is_some()).count(), m))
            .filter(|(n, m)| *n * 2 > m.joints.len())
            .max_by_key(|(n, _)| *n)
            .map(|(_, m)| m)
    }
}

/// How well a retarget laid the target's bones along the source's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetargetQuality {
    /// Mean angle between mapped source and target bone directions, degrees.
    pub mean_deg: f64,
    /// Largest such angle over all bones and frames, degrees.
    pub max_deg: f64,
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
}

/// Rotation matrix taking the source's up axis to the target's (both right-handed).
fn axis_change(source_up: &str, target_up: usize) -> Mat3 {
    let z_to_y = Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0);
    match (source_up, target_up) {
        ("z", 1) => z_to_y,
        ("y", 2) => z_to_y.transpose(),
        _ => Mat3::identity(),
    }
}

/// Best rotation R with R u_i ~ v_i (unit vectors): the smallest rotation for one
/// pair, Kabsch for several.
fn align(pairs: &[(Vec3, Vec3)]) -> Mat3 {
    match pairs {
        [] => Mat3::identity(),
        [(u, v)] => {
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
        many => rotation::nearest_rotation(&many.iter().fold(Mat3::zeros(), |acc, (u, v)| acc + v * u.transpose())),
    }
}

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

    fn root(&self) -> usize {
        self.parents.iter().position(Option::is_none).unwrap_or(0)
    }
}

fn leg_length(names: &[&str], pos: impl Fn(&str) -> Option<Vec3>) -> Option<f64> {
    let p: Vec<Vec3> = names.iter().map(|n| pos(n)).collect::<Option<_>>()?;
    Some(p.windows(2).map(|w| (w[1] - w[0]).norm()).sum())
}

impl<'a> Retargeter<'a> {
    /// Prepares a retarget of `bvh`'s skeleton onto `target` with `map`.
    pub fn new(bvh: &Bvh, map: &JointMap, target: &'a TargetSkeleton) -> Result<Self, RetargetError> {
        let nt = target.names.len();
        let mut source_of = vec![None; nt];
        let mut target_of = vec![None; bvh.joints.len()];
        for (src, tgt) in &map.joints {
            let s = bvh.joint(src).ok_or_else(|| RetargetError::UnknownJoint {
                map: map.name.clone(),
                side: "source",
                joint: src.clone(),
            })?;
            let t = target.names.iter().position(|n| n == tgt).ok_or_else(|| RetargetError::UnknownJoint {
                map: map.name.clone(),
                side: "target",
                joint: tgt.clone(),
            })?;
            source_of[t] = Some(s);
            target_of[s] = Some(t);
        }
        let troot = target.root();
        if source_of[troot].is_none() {
            return Err(RetargetError::NoRoot { map: map.name.clone(), root: target.names[troot].clone() });
        }
        let axes = axis_change(&map.up, target.up_axis);

        // Target reference pose (T-pose) in its own world.
        let (w_ref, p_ref) = target.pose(&target.reference, target.rest_joints[troot]);
        // Source start pose: its zero pose (offsets, no rotation) or a calibration frame.
        let (s_rot, s_pos) = match map.calibration_frame.filter(|&f| f < bvh.frames()) {
            Some(f) => bvh.world(f),
            None => zero_pose(bvh),
        };
        // Nearest mapped ancestor of each source joint (for the bones to lay down).
        let mapped_parent = |mut s: usize| -> Option<usize> {
            while let Some(p) = bvh.joints[s].parent {
                if target_of[p].is_some() {
                    return Some(p);
                }
                s = p;
            }
            None
        };
        let mut children: Vec<Vec<usize>> = vec![Vec::new(); bvh.joints.len()];
        for s in (0..bvh.joints.len()).filter(|&s| target_of[s].is_some()) {
            if let Some(p) = mapped_parent(s) {
                children[p].push(s);
            }
        }
        let mut frame_ref = vec![Mat3::identity(); bvh.joints.len()];
        let mut correction = vec![Mat3::identity(); nt];
        let mut bones = Vec::new();
        for (s, t) in target_of.iter().enumerate() {
            let Some(t) = *t else { continue };
            let pairs: Vec<(Vec3, Vec3)> = children[s]
                .iter()
                .filter_map(|&c| {
                    let tc = target_of[c]?;
                    let u = (axes * (s_pos[c] - s_pos[s])).try_normalize(1e-9)?;
                    let v = (p_ref[tc] - p_ref[t]).try_normalize(1e-9)?;
                    bones.push((s, c, t, tc));
                    Some((u, v))
                })
                .collect();
            let start = axes * s_rot[s];
            // A leaf keeps its start pose relative to its mapped parent's correction.
            let q = if pairs.is_empty() {
                mapped_parent(s).map_or_else(Mat3::identity, |p| frame_ref[p] * (axes * s_rot[p]).transpose())
            } else {
                align(&pairs)
            };
            frame_ref[s] = q * start;
            correction[t] = frame_ref[s].transpose() * w_ref[t];
        }
        // Scale: units, then the leg-length ratio (target leg / source leg).
        let tnames = ["LeftUpLeg", "LeftLeg", "LeftFoot"];
        let tpos = |n: &str| target.names.iter().position(|x| x == n).map(|j| target.rest_joints[j]);
        let snames: Vec<Option<&str>> = tnames
            .iter()
            .map(|tn| {
                let t = target.names.iter().position(|x| x == tn)?;
                source_of[t].map(|s| bvh.joints[s].name.as_str())
            })
            .collect();
        let ratio = match (leg_length(&tnames, tpos), snames.iter().copied().collect::<Option<Vec<&str>>>()) {
            (Some(lt), Some(sn)) => {
                let (_, zp) = zero_pose(bvh);
                let spos = |n: &str| bvh.joint(n).map(|j| zp[j] * map.units);
                leg_length(&sn, spos).filter(|ls| *ls > 1e-6).map_or(1.0, |ls| lt / ls)
            }
            _ => 1.0,
        };
        Ok(Self { target, source_of, correction, axes, scale: map.units * ratio, bones })
    }

    /// Target local rotations and root position for source frame `f`.
    pub fn frame(&self, bvh: &Bvh, f: usize) -> (Vec<Mat3>, Vec3) {
        let (s_rot, s_pos) = bvh.world(f);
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

    /// Retargets every frame into a motion clip (target translation = root
    /// position minus the rest root joint) and scores the bone directions.
    pub fn run(&self, bvh: &Bvh, source: &str) -> (MotionClip, RetargetQuality) {
        let t = self.target;
        let frames = bvh.frames();
        let n = t.names.len();
        let root_rest = t.rest_joints[t.root()];
        let mut poses = Vec::with_capacity(frames * n);
        let mut trans = Vec::with_capacity(frames);
        let (mut sum, mut count, mut max) = (0.0, 0usize, 0.0f64);
        for f in 0..frames {
            let (local, root) = self.frame(bvh, f);
            poses.extend(local.iter().map(rotation::log));
            trans.push(root - root_rest);
            let (_, tp) = t.pose(&local, root);
            let (_, sp) = bvh.world(f);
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
        let quality = RetargetQuality { mean_deg: if count > 0 { sum / count as f64 } else { 0.0 }, max_deg: max };
        let clip = MotionClip {
            joint_names: t.names.clone(),
            poses,
            trans,
            betas: Vec::new(),
            fps,
            source: source.to_string(),
            retarget_deg: Some([quality.mean_deg, quality.max_deg]),
        };
        (clip, quality)
    }
}

/// The source skeleton with every channel at zero except the offsets.
fn zero_pose(bvh: &Bvh) -> (Vec<Mat3>, Vec<Vec3>) {
    let n = bvh.joints.len();
    let parents: Vec<Option<usize>> = bvh.joints.iter().map(|j| j.parent).collect();
    let order: Vec<usize> = (0..n).collect();
    let local = vec![Mat3::identity(); n];
    let (mut g, mut p) = (vec![Mat3::identity(); n], vec![Vec3::zeros(); n]);
    chain::forward(&order, &parents, &local, |j| bvh.joints[j].offset, |j| bvh.joints[j].offset, &mut g, &mut p);
    (g, p)
}
