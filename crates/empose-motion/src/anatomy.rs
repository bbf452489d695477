//! Anatomical reading of a pose on the target skeleton: each joint's rotation
//! relative to its T-pose, with the parent held at its T-pose, split into a
//! swing of the bone and a twist about it, and per-joint limits on both.
//!
//! Why this form: twist about a bone is invisible in joint positions and bone
//! directions, which is how a retarget can be wrong by 90° and still lay every
//! bone exactly. Measured against the T-pose in the T-pose's world axes (+X the
//! body's left, +Y up, +Z forward for the open model), the numbers read as
//! goniometry does: knee flexion is a swing about X, forearm pronation a twist.

use std::collections::BTreeMap;
use std::path::Path;

use serde::Deserialize;

use empose_math::{Mat3, Vec3};

use crate::retarget::TargetSkeleton;

/// One joint's rotation away from its T-pose: `delta = swing * twist`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SwingTwist {
    /// Swing as a rotation vector (radians) in the T-pose world axes; perpendicular to the bone.
    pub swing: Vec3,
    /// Signed twist about the bone's T-pose direction, radians in (-pi, pi].
    pub twist: f64,
}

impl SwingTwist {
    /// The whole rotation's angle, radians.
    pub fn angle(&self) -> f64 {
        let (s, t) = (self.swing.norm(), self.twist.abs());
        // cos(total/2) = cos(s/2) cos(t/2) for a swing perpendicular to the twist axis.
        2.0 * ((s / 2.0).cos() * (t / 2.0).cos()).clamp(-1.0, 1.0).acos()
    }
}

/// Per-joint T-pose frames of a target skeleton, for [`SwingTwist`] readings.
#[derive(Debug, Clone)]
pub struct JointFrames {
    /// T-pose world rotation of each joint's parent (identity for the root).
    parent_ref: Vec<Mat3>,
    /// T-pose local rotation of each joint.
    local_ref: Vec<Mat3>,
    /// T-pose world direction of each joint's bone.
    axis: Vec<Vec3>,
}

impl JointFrames {
    /// The bone of joint `j` runs to `axis_child[j]` if named, else to its only
    /// child, else (several children) to the first; a leaf continues its parent's bone.
    pub fn new(target: &TargetSkeleton, axis_child: &BTreeMap<usize, usize>) -> Self {
        let n = target.names.len();
        let root = target.parents.iter().position(Option::is_none).unwrap_or(0);
        let (world, pos) = target.pose(&target.reference, target.rest_joints[root]);
        let axis = (0..n)
            .map(|j| {
                let child = axis_child.get(&j).copied().or_else(|| target.parents.iter().position(|p| *p == Some(j)));
                let dir = match (child, target.parents[j]) {
                    (Some(c), _) => pos[c] - pos[j],
                    (None, Some(p)) => pos[j] - pos[p],
                    (None, None) => Vec3::y(),
                };
                dir.try_normalize(1e-9).unwrap_or_else(Vec3::y)
            })
            .collect();
        let parent_ref = (0..n).map(|j| target.parents[j].map_or_else(Mat3::identity, |p| world[p])).collect();
        Self { parent_ref, local_ref: target.reference.clone(), axis }
    }

    /// Joint `j` with local rotation `local`, read against its T-pose.
    pub fn read(&self, j: usize, local: &Mat3) -> SwingTwist {
        let g = &self.parent_ref[j];
        let delta = g * local * self.local_ref[j].transpose() * g.transpose();
        swing_twist(&delta, &self.axis[j])
    }

    /// The local rotation of joint `j` that reads as `st`: the inverse of [`Self::read`].
    pub fn compose(&self, j: usize, st: &SwingTwist) -> Mat3 {
        let g = &self.parent_ref[j];
        let delta = empose_math::rotation::exp(&st.swing) * empose_math::rotation::exp(&(self.axis[j] * st.twist));
        g.transpose() * delta * g * self.local_ref[j]
    }
}

/// Swing-twist decomposition of `r` about the unit axis `b` (`r = swing * twist`).
pub fn swing_twist(r: &Mat3, b: &Vec3) -> SwingTwist {
    // `r` is a product of rotations, orthonormal to rounding: the direct
    // conversion, not nalgebra's iterative `from_matrix` (a tenth of the
    // training step's time once the pose augmentation clamps every frame).
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(*r));
    let (w, v) = (q.w, q.imag());
    let along = v.dot(b);
    let twist = 2.0 * along.atan2(w);
    let twist = if twist > std::f64::consts::PI { twist - 2.0 * std::f64::consts::PI } else { twist };
    let twist = if twist <= -std::f64::consts::PI { twist + 2.0 * std::f64::consts::PI } else { twist };
    let twist_rot = empose_math::rotation::exp(&(b * twist));
    let swing = empose_math::rotation::log(&(r * twist_rot.transpose()));
    SwingTwist { swing, twist }
}

/// One joint of a pose read against its limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reading {
    /// The joint.
    pub joint: usize,
    /// Its rotation away from the T-pose.
    pub st: SwingTwist,
    /// Whether the twist is inside its range.
    pub twist_ok: bool,
    /// Whether the swing is inside its cone and component ranges.
    pub swing_ok: bool,
}

/// Range of one reading, degrees.
pub type Range = [f64; 2];

/// Limits of one joint (left side; the right side is its mirror image).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimit {
    /// The child joint the bone runs to (needed where a joint has several children).
    pub axis: Option<String>,
    /// Twist about the bone, degrees.
    pub twist: Range,
    /// Largest swing angle, degrees.
    pub swing: f64,
    /// Swing components about the world X, Y, Z axes, degrees (each optional).
    pub swing_x: Option<Range>,
    pub swing_y: Option<Range>,
    pub swing_z: Option<Range>,
}

/// A limits file (TOML): the body model it is for, its sources, and per-joint limits.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct LimitsFile {
    model: String,
    #[allow(dead_code)]
    sources: Vec<String>,
    /// Parent-to-child chains (left side) along which twist may be moved: see `twist_repair`.
    #[serde(default)]
    twist_chains: Vec<Vec<String>>,
    joints: BTreeMap<String, JointLimit>,
}

/// The open model's limits, built in.
pub const OPEN_MODEL_LIMITS: &str = include_str!("../../../assets/limits/empose-open.toml");

/// An error reading a limits table.
#[derive(Debug, thiserror::Error)]
#[error("{origin}: {message}")]
pub struct LimitsError {
    origin: String,
    message: String,
}

/// How far a joint read as `st` is outside limit `l` narrowed by `margin`
/// degrees on every side ([`JointLimits::excess_deg`]).
fn excess_of(l: &JointLimit, st: &SwingTwist, margin: f64) -> f64 {
    let past = |v: f64, r: &Range| (r[0] + margin - v).max(v - r[1] + margin).max(0.0);
    let s = st.swing.map(f64::to_degrees);
    past(st.twist.to_degrees(), &l.twist)
        + (s.norm() - l.swing + margin).max(0.0)
        + l.swing_x.map_or(0.0, |r| past(s.x, &r))
        + l.swing_y.map_or(0.0, |r| past(s.y, &r))
        + l.swing_z.map_or(0.0, |r| past(s.z, &r))
}

/// Anatomical joint limits bound to a target skeleton.
#[derive(Debug, Clone)]
pub struct JointLimits {
    /// The body-model id the table is written for.
    pub model: String,
    frames: JointFrames,
    /// (joint, limit in degrees, mirrored) for every limited joint.
    limits: Vec<(usize, JointLimit, bool)>,
    /// Index into `limits` per joint.
    by_joint: Vec<Option<usize>>,
    /// Twist chains, both sides, as joint indices from parent to child.
    chains: Vec<Vec<usize>>,
    names: Vec<String>,
}

/// A limits table's TOML, parsed.
fn read_table(text: &str, origin: &str) -> Result<LimitsFile, LimitsError> {
    toml::from_str(text).map_err(|e| LimitsError { origin: origin.into(), message: e.to_string() })
}

/// The right-side name of a left-side joint (`LeftArm` -> `RightArm`, `LThumb` ->
/// `RThumb`, `left_hip` -> `right_hip`); `None` for right-side and central joints.
fn mirror_name(name: &str) -> Option<String> {
    crate::resample::mirror_name(name).filter(|m| m.starts_with('R') || m.starts_with("right"))
}

/// A left limit seen in the mirror (x -> -x): rotation vectors map (x, y, z) -> (x, -y, -z),
/// and a twist about the mirrored bone changes sign.
fn mirrored(l: &JointLimit) -> JointLimit {
    let neg = |r: Range| [-r[1], -r[0]];
    JointLimit {
        axis: l.axis.as_deref().and_then(mirror_name),
        twist: neg(l.twist),
        swing: l.swing,
        swing_x: l.swing_x,
        swing_y: l.swing_y.map(neg),
        swing_z: l.swing_z.map(neg),
    }
}

impl JointLimits {
    /// Parses a limits table for `target`; every joint it names must exist.
    pub fn parse(text: &str, origin: &str, target: &TargetSkeleton) -> Result<Self, LimitsError> {
        Self::from_table(read_table(text, origin)?, origin, target)
    }

    /// A parsed limits table bound to `target`.
    fn from_table(file: LimitsFile, origin: &str, target: &TargetSkeleton) -> Result<Self, LimitsError> {
        let err = |message: String| LimitsError { origin: origin.into(), message };
        let index = |n: &str| target.names.iter().position(|x| x == n);
        let mut limits = Vec::new();
        let mut axis_child = BTreeMap::new();
        for (name, limit) in &file.joints {
            let sides = std::iter::once((name.clone(), limit.clone(), false))
                .chain(mirror_name(name).map(|m| (m, mirrored(limit), true)));
            for (n, l, mirror) in sides {
                let j = index(&n).ok_or_else(|| err(format!("joint '{n}' is not in the skeleton")))?;
                if l.twist[0] > l.twist[1] || l.swing.is_nan() || l.swing <= 0.0 {
                    return Err(err(format!("joint '{n}': twist must be [min, max] and swing positive")));
                }
                if let Some(a) = &l.axis {
                    let c =
                        index(a).ok_or_else(|| err(format!("joint '{n}': axis joint '{a}' is not in the skeleton")))?;
                    axis_child.insert(j, c);
                }
                limits.push((j, l, mirror));
            }
        }
        limits.sort_by_key(|(j, _, _)| *j);
        let mut by_joint = vec![None; target.names.len()];
        for (k, (j, _, _)) in limits.iter().enumerate() {
            by_joint[*j] = Some(k);
        }
        let mut chains = Vec::new();
        for chain in &file.twist_chains {
            let mirror: Option<Vec<String>> = chain.iter().map(|n| mirror_name(n)).collect();
            for names in std::iter::once(chain.clone()).chain(mirror) {
                let joints = names
                    .iter()
                    .map(|n| index(n).filter(|j| by_joint[*j].is_some()))
                    .collect::<Option<Vec<usize>>>()
                    .ok_or_else(|| err(format!("twist chain {names:?}: every joint must be limited")))?;
                if joints.len() < 2 || joints.windows(2).any(|w| target.parents[w[1]] != Some(w[0])) {
                    return Err(err(format!(
                        "twist chain {names:?}: needs two or more joints, each the child of the one before"
                    )));
                }
                chains.push(joints);
            }
        }
        Ok(Self {
            model: file.model,
            frames: JointFrames::new(target, &axis_child),
            limits,
            by_joint,
            chains,
            names: target.names.clone(),
        })
    }

    /// The built-in table for the open model.
    pub fn open_model(target: &TargetSkeleton) -> Result<Self, LimitsError> {
        Self::parse(OPEN_MODEL_LIMITS, "assets/limits/empose-open.toml", target)
    }

    /// The built-in table for body model `model_id`, if there is one (the open model's).
    pub fn built_in(model_id: &str, target: &TargetSkeleton) -> Result<Option<Self>, LimitsError> {
        let origin = "assets/limits/empose-open.toml";
        let file = read_table(OPEN_MODEL_LIMITS, origin)?;
        if file.model != model_id {
            return Ok(None);
        }
        Self::from_table(file, origin, target).map(Some)
    }

    /// Reads a limits file.
    pub fn from_file(path: &Path, target: &TargetSkeleton) -> Result<Self, LimitsError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| LimitsError { origin: origin.clone(), message: e.to_string() })?;
        Self::parse(&text, &origin, target)
    }

    /// The limited joints of a pose (local rotations) that are outside their limits.
    pub fn violations(&self, local: &[Mat3]) -> Vec<usize> {
        self.readings(local).filter(|r| !r.twist_ok || !r.swing_ok).map(|r| r.joint).collect()
    }

    /// Every limited joint of a pose read against its limits.
    pub fn readings<'s>(&'s self, local: &'s [Mat3]) -> impl Iterator<Item = Reading> + 's {
        let inside = |v: f64, r: &Range| v >= r[0] && v <= r[1];
        self.limits.iter().map(move |(j, l, _)| {
            let st = self.frames.read(*j, &local[*j]);
            let s = st.swing.map(f64::to_degrees);
            let swing_ok = s.norm() <= l.swing
                && l.swing_x.is_none_or(|r| inside(s.x, &r))
                && l.swing_y.is_none_or(|r| inside(s.y, &r))
                && l.swing_z.is_none_or(|r| inside(s.z, &r));
            Reading { joint: *j, st, twist_ok: inside(st.twist.to_degrees(), &l.twist), swing_ok }
        })
    }

    /// How far joint `j` with local rotation `local` is outside its limits narrowed
    /// by `margin` degrees on every side: degrees past the twist range, the swing cone
    /// and each swing component, summed; `None` for a joint without limits.
    pub fn excess_deg(&self, j: usize, local: &Mat3, margin: f64) -> Option<f64> {
        let (_, l, _) = &self.limits[self.by_joint.get(j).copied().flatten()?];
        Some(excess_of(l, &self.frames.read(j, local), margin))
    }

    /// Joint `j`'s rotation moved into its limits: the twist into its range, the
    /// swing into its component ranges and its cone (each kept 0.01° inside), the
    /// rest of the rotation as it was. `None` when the joint is inside already, has
    /// no limits, or its ranges leave no room (fewer than 0.02° wide).
    pub fn clamp(&self, j: usize, local: &Mat3) -> Option<Mat3> {
        const MARGIN: f64 = 0.01;
        let (_, l, _) = &self.limits[self.by_joint.get(j).copied().flatten()?];
        let st = self.frames.read(j, local);
        if excess_of(l, &st, 0.0) == 0.0 {
            return None;
        }
        let into = |v: f64, r: &Range| v.clamp(r[0] + MARGIN, r[1] - MARGIN);
        let ranges = [l.swing_x, l.swing_y, l.swing_z];
        if l.twist[1] - l.twist[0] < 2.0 * MARGIN || ranges.iter().flatten().any(|r| r[1] - r[0] < 2.0 * MARGIN) {
            return None;
        }
        let b = self.frames.axis[j];
        let twist = into(st.twist.to_degrees(), &l.twist).to_radians();
        // Clamping a component can leave the plane perpendicular to the bone and
        // projecting back can leave a range: alternate until both hold.
        let mut s = st.swing.map(f64::to_degrees);
        for _ in 0..64 {
            for (k, r) in ranges.iter().enumerate() {
                if let Some(r) = r {
                    s[k] = into(s[k], r);
                }
            }
            s -= b * s.dot(&b);
            let cone = l.swing - MARGIN;
            if s.norm() > cone {
                s *= cone / s.norm();
            }
            let inside = |k: usize| ranges[k].is_none_or(|r| s[k] >= r[0] && s[k] <= r[1]);
            if (0..3).all(inside) {
                break;
            }
        }
        let clamped = self.frames.compose(j, &SwingTwist { swing: s.map(f64::to_radians), twist });
        (self.excess_deg(j, &clamped, 0.0)? == 0.0).then_some(clamped)
    }

    /// The twist chains (joint indices, parent to child), both sides.
    pub fn twist_chains(&self) -> &[Vec<usize>] {
        &self.chains
    }

    /// Frames of a clip (local axis-angle poses, frame-major) outside the limits.
    pub fn report_poses(&self, poses: &[Vec3], joints: usize) -> LimitsReport {
        let mut tally = LimitsTally::default();
        for frame in poses.chunks_exact(joints.max(1)) {
            let local: Vec<Mat3> = frame.iter().map(empose_math::rotation::exp).collect();
            tally.add(self, &local);
        }
        tally.report(self)
    }

    /// Whether joint `j` has limits.
    pub fn is_limited(&self, j: usize) -> bool {
        self.by_joint.get(j).is_some_and(Option::is_some)
    }

    /// Name of joint `j`.
    pub fn joint_name(&self, j: usize) -> &str {
        &self.names[j]
    }

    /// Number of limited joints.
    pub fn len(&self) -> usize {
        self.limits.len()
    }

    /// Whether no joint is limited.
    pub fn is_empty(&self) -> bool {
        self.limits.is_empty()
    }
}

/// How much of a clip lies outside the limits.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LimitsReport {
    /// Fraction of frames with at least one joint outside its limits.
    pub outside_frac: f64,
    /// The joint outside its limits in the most frames, and that fraction of frames.
    pub worst: Option<(String, f64)>,
    /// The frames outside, as half-open ranges `[start, end)` in order.
    pub outside_frames: Vec<[usize; 2]>,
}

/// Counts frames outside the limits.
#[derive(Debug, Clone, Default)]
pub struct LimitsTally {
    frames: usize,
    outside: usize,
    per_joint: BTreeMap<usize, usize>,
    ranges: Vec<[usize; 2]>,
}

impl LimitsTally {
    /// Adds one frame's local rotations.
    pub fn add(&mut self, limits: &JointLimits, local: &[Mat3]) {
        let bad = limits.violations(local);
        if !bad.is_empty() {
            match self.ranges.last_mut() {
                Some(last) if last[1] == self.frames => last[1] += 1,
                _ => self.ranges.push([self.frames, self.frames + 1]),
            }
        }
        self.frames += 1;
        self.outside += usize::from(!bad.is_empty());
        for j in bad {
            *self.per_joint.entry(j).or_default() += 1;
        }
    }

    /// The report so far.
    pub fn report(&self, limits: &JointLimits) -> LimitsReport {
        let n = self.frames.max(1) as f64;
        let worst = self
            .per_joint
            .iter()
            .max_by_key(|(j, c)| (**c, std::cmp::Reverse(**j)))
            .map(|(j, c)| (limits.joint_name(*j).to_string(), *c as f64 / n));
        LimitsReport { outside_frac: self.outside as f64 / n, worst, outside_frames: self.ranges.clone() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use empose_math::rotation;

    #[test]
    fn swing_twist_recomposes_and_separates() {
        let b = Vec3::new(1.0, 0.0, 0.0);
        for (twist, swing) in
            [(0.7, Vec3::new(0.0, 0.3, -0.5)), (-2.9, Vec3::new(0.0, -1.2, 0.1)), (0.0, Vec3::zeros())]
        {
            let r = rotation::exp(&swing) * rotation::exp(&(b * twist));
            let st = swing_twist(&r, &b);
            assert!((st.twist - twist).abs() < 1e-9, "{st:?}");
            assert!((st.swing - swing).norm() < 1e-9, "{st:?}");
            assert!(st.swing.dot(&b).abs() < 1e-9);
            let total = rotation::log(&r).norm();
            assert!((st.angle() - total).abs() < 1e-9, "{} vs {total}", st.angle());
        }
    }

    #[test]
    fn mirrored_limits_swap_and_negate() {
        let l = JointLimit {
            axis: Some("LeftFingerBase".into()),
            twist: [-10.0, 30.0],
            swing: 90.0,
            swing_x: Some([-5.0, 80.0]),
            swing_y: Some([-20.0, 40.0]),
            swing_z: None,
        };
        let m = mirrored(&l);
        assert_eq!(m.axis.as_deref(), Some("RightFingerBase"));
        assert_eq!(m.twist, [-30.0, 10.0]);
        assert_eq!(m.swing_x, Some([-5.0, 80.0]));
        assert_eq!(m.swing_y, Some([-40.0, 20.0]));
        assert_eq!(mirror_name("LThumb").as_deref(), Some("RThumb"));
        assert_eq!(mirror_name("LowerBack"), None);
    }
}
