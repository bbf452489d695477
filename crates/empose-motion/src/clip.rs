//! Canonical motion clips (`.npz`): local joint rotations (axis-angle) of a body
//! model's skeleton, root translation, shape, frame rate, joint names, source.

use std::path::Path;

use empose_math::{flatten3, vec3s, Vec3};
use empose_npz::{NpzError, NpzOut, NpzReader};

/// A motion on a body model's skeleton (the layout in docs/motion.md).
#[derive(Debug, Clone, PartialEq)]
pub struct MotionClip {
    /// Joint names of the target skeleton, in its order.
    pub joint_names: Vec<String>,
    /// Local axis-angle rotations, frame-major: `frames x joints`.
    pub poses: Vec<Vec3>,
    /// Root translation per frame, metres.
    pub trans: Vec<Vec3>,
    /// Shape coefficients (may be empty: the mean shape).
    pub betas: Vec<f64>,
    /// Frames per second.
    pub fps: f64,
    /// Where the motion came from (file name, dataset, licence note).
    pub source: String,
    /// Mean and max retarget bone-direction error in degrees, for retargeted clips.
    pub retarget_deg: Option<[f64; 2]>,
    /// For retargeted clips checked against anatomical limits: the reference
    /// pose's largest rotation away from the T-pose (degrees) and the fraction of
    /// frames outside the limits.
    pub retarget_check: Option<[f64; 2]>,
}

fn flat(v: &[Vec3]) -> Vec<f32> {
    flatten3(v).into_iter().map(|x| x as f32).collect()
}

/// The frame rates a clip may have: those of BVH frame times from
/// [`MAX_FRAME_TIME_S`](crate::bvh::MAX_FRAME_TIME_S) down to
/// [`MIN_FRAME_TIME_S`](crate::bvh::MIN_FRAME_TIME_S).
pub const FPS_RANGE: std::ops::RangeInclusive<f64> =
    1.0 / crate::bvh::MAX_FRAME_TIME_S..=1.0 / crate::bvh::MIN_FRAME_TIME_S;

/// The one rate stored under `key`, within [`FPS_RANGE`].
pub(crate) fn check_fps(r: &NpzReader, key: &str, data: &[f64]) -> Result<f64, NpzError> {
    match data {
        [v] if FPS_RANGE.contains(v) => Ok(*v),
        _ => Err(r.invalid(
            key,
            format!("expected one rate in {:.4}..={} frames/s, found {data:?}", FPS_RANGE.start(), FPS_RANGE.end()),
        )),
    }
}

impl MotionClip {
    /// Number of frames.
    pub fn frames(&self) -> usize {
        self.trans.len()
    }

    /// Number of joints.
    pub fn joints(&self) -> usize {
        self.joint_names.len()
    }

    /// Rotations of frame `f`.
    pub fn frame(&self, f: usize) -> &[Vec3] {
        let j = self.joints();
        &self.poses[f * j..(f + 1) * j]
    }

    /// Duration in seconds.
    pub fn duration_s(&self) -> f64 {
        self.frames() as f64 / self.fps
    }

    /// Frames when sampled at `fps` from the first frame to the last (times
    /// `k / fps` up to `(frames - 1) / self.fps`): `frames()` at the clip's own rate.
    pub fn frames_at(&self, fps: f64) -> usize {
        match self.frames() {
            0 => 0,
            n => (((n - 1) as f64 / self.fps * fps + 1e-9).floor() as usize).saturating_add(1),
        }
    }

    /// Writes the clip atomically (temporary file, then rename).
    pub fn write(&self, path: &Path) -> Result<(), NpzError> {
        self.to_npz().write_atomic(path)
    }

    /// The clip as the arrays [`Self::write`] stores.
    pub fn to_npz(&self) -> NpzOut {
        let (f, j) = (self.frames(), self.joints());
        let mut out = NpzOut::new();
        out.f32("poses", &[f, j, 3], flat(&self.poses))
            .f32("trans", &[f, 3], flat(&self.trans))
            .f64("betas", &[self.betas.len()], self.betas.clone())
            .f64("fps", &[], vec![self.fps])
            .strings("joint_names", &[j], self.joint_names.clone())
            .string("source", &self.source);
        if let Some(q) = self.retarget_deg {
            out.f64("retarget_deg", &[2], q.to_vec());
        }
        if let Some(q) = self.retarget_check {
            out.f64("retarget_check", &[2], q.to_vec());
        }
        out
    }

    /// Reads a clip written by [`Self::write`].
    pub fn read(path: &Path) -> Result<Self, NpzError> {
        Self::from_reader(NpzReader::open(path)?)
    }

    /// Reads a clip from an open archive (a file or embedded bytes).
    pub fn from_reader(mut r: NpzReader) -> Result<Self, NpzError> {
        let names = r.strings("joint_names")?.ok_or_else(|| r.missing("joint_names"))?;
        r.check_shape("joint_names", &names.shape, &[None])?;
        let j = names.data.len();
        let poses = r.require_floats("poses")?;
        r.check_shape("poses", &poses.shape, &[None, Some(j), Some(3)])?;
        let f = poses.shape[0];
        let trans = r.require_floats("trans")?;
        r.check_shape("trans", &trans.shape, &[Some(f), Some(3)])?;
        let betas = r.floats("betas")?.map(|b| b.data).unwrap_or_default();
        let fps = r.require_floats("fps")?;
        let fps = check_fps(&r, "fps", &fps.data)?;
        let source = r.string("source")?.unwrap_or_default();
        let retarget_deg = match r.floats("retarget_deg")? {
            Some(q) if q.data.len() == 2 => Some([q.data[0], q.data[1]]),
            Some(q) => return Err(r.shape_error("retarget_deg", &q.shape, &[Some(2)])),
            None => None,
        };
        let retarget_check = match r.floats("retarget_check")? {
            Some(q) if q.data.len() == 2 => Some([q.data[0], q.data[1]]),
            Some(q) => return Err(r.shape_error("retarget_check", &q.shape, &[Some(2)])),
            None => None,
        };
        Ok(Self {
            joint_names: names.data,
            poses: vec3s(&poses.data),
            trans: vec3s(&trans.data),
            betas,
            fps,
            source,
            retarget_deg,
            retarget_check,
        })
    }
}

/// A clip as BVH on its own skeleton: joint offsets from the rest joints (metres),
/// the root with 6 channels (position, then ZXY rotation) and the others with 3
/// rotation channels, angles in degrees. `parents[j]` must precede `j`.
pub fn bvh_from_clip(clip: &MotionClip, parents: &[Option<usize>], rest_joints: &[Vec3]) -> crate::Bvh {
    use crate::bvh::{BvhJoint, Channel};
    use empose_math::rotation;
    let n = clip.joints();
    let mut joints = Vec::with_capacity(n);
    let mut start = 0;
    let has_child: Vec<bool> = (0..n).map(|j| parents.contains(&Some(j))).collect();
    for j in 0..n {
        let rot = [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];
        let channels: Vec<Channel> = match parents[j] {
            None => [Channel::Xposition, Channel::Yposition, Channel::Zposition].into_iter().chain(rot).collect(),
            Some(_) => rot.to_vec(),
        };
        let offset = match parents[j] {
            None => rest_joints[j],
            Some(p) => rest_joints[j] - rest_joints[p],
        };
        let end_site = (!has_child[j]).then(|| Vec3::new(0.0, 0.0, 0.0));
        joints.push(BvhJoint {
            name: clip.joint_names[j].clone(),
            parent: parents[j],
            offset,
            channels: channels.clone(),
            channel_start: start,
            end_site,
        });
        start += channels.len();
    }
    let mut values = Vec::with_capacity(clip.frames() * start);
    for f in 0..clip.frames() {
        for (j, r) in clip.frame(f).iter().enumerate() {
            if parents[j].is_none() {
                let p = rest_joints[j] + clip.trans[f];
                values.extend([p.x, p.y, p.z]);
            }
            let (z, x, y) = rotation::to_euler_zxy(&rotation::exp(r));
            values.extend([z.to_degrees(), x.to_degrees(), y.to_degrees()]);
        }
    }
    crate::Bvh { joints, frame_time: 1.0 / clip.fps, values }
}
