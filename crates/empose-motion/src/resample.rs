//! Resampling clips in time (quaternion SLERP for rotations, linear for the root)
//! and left/right mirroring as augmentation.

use empose_math::{rotation, Vec3};

use crate::clip::MotionClip;

impl MotionClip {
    /// The clip at `fps`: frame k samples time k / fps over the source's span;
    /// rotations by SLERP along the shorter arc, translation linearly.
    pub fn resample(&self, fps: f64) -> MotionClip {
        if self.frames() == 0 || fps.is_nan() || fps <= 0.0 || (fps - self.fps).abs() < 1e-9 {
            return MotionClip { fps: if fps > 0.0 { fps } else { self.fps }, ..self.clone() };
        }
        let count = self.frames_at(fps);
        let mut poses = Vec::with_capacity(count * self.joints());
        let mut trans = Vec::with_capacity(count);
        for k in 0..count {
            let (r, t) = self.sample(k as f64 / fps);
            poses.extend(r);
            trans.push(t);
        }
        MotionClip { poses, trans, fps, ..self.clone() }
    }

    /// Rotations and translation at time `t` seconds (clamped to the clip):
    /// SLERP between the neighbouring frames, linear for the translation.
    pub fn sample(&self, t: f64) -> (Vec<Vec3>, Vec3) {
        if self.frames() == 0 {
            return (vec![Vec3::zeros(); self.joints()], Vec3::zeros());
        }
        let last = self.frames().saturating_sub(1);
        let u = (t * self.fps).clamp(0.0, last as f64);
        let i = (u.floor() as usize).min(last);
        let i1 = (i + 1).min(last);
        let a = u - i as f64;
        let rot = self.frame(i).iter().zip(self.frame(i1)).map(|(p, q)| rotation::slerp(p, q, a)).collect();
        (rot, self.trans[i] * (1.0 - a) + self.trans[i1] * a)
    }

    /// The clip mirrored through the body's sagittal plane (x -> -x): left and
    /// right joints swap (names with Left/Right, left_/right_, L/R prefixes or
    /// _L/_R suffixes), rotations reflect (rx, ry, rz) -> (rx, -ry, -rz). Exact for
    /// a left/right-symmetric skeleton.
    pub fn mirrored(&self) -> MotionClip {
        let n = self.joints();
        let partner: Vec<usize> = (0..n)
            .map(|j| {
                mirror_name(&self.joint_names[j])
                    .and_then(|m| self.joint_names.iter().position(|x| *x == m))
                    .unwrap_or(j)
            })
            .collect();
        let reflect = |r: &Vec3| Vec3::new(r.x, -r.y, -r.z);
        let mut poses = Vec::with_capacity(self.poses.len());
        for f in 0..self.frames() {
            let frame = self.frame(f);
            poses.extend((0..n).map(|j| reflect(&frame[partner[j]])));
        }
        let trans = self.trans.iter().map(|t| Vec3::new(-t.x, t.y, t.z)).collect();
        MotionClip { poses, trans, source: format!("{} (mirrored)", self.source), ..self.clone() }
    }
}

/// The joint on the other side: "LeftArm" <-> "RightArm", "left_hip" <->
/// "right_hip", "LHipJoint" <-> "RHipJoint", "Hand_L" <-> "Hand_R".
pub fn mirror_name(name: &str) -> Option<String> {
    let swaps = [("Left", "Right"), ("left", "right"), ("_L", "_R"), ("_l", "_r")];
    for (a, b) in swaps {
        if name.contains(a) {
            return Some(name.replacen(a, b, 1));
        }
        if name.contains(b) {
            return Some(name.replacen(b, a, 1));
        }
    }
    let mut c = name.chars();
    match (c.next(), c.next()) {
        (Some('L'), Some(n)) if n.is_uppercase() => Some(format!("R{}", &name[1..])),
        (Some('R'), Some(n)) if n.is_uppercase() => Some(format!("L{}", &name[1..])),
        _ => None,
    }
}
