//! Changing a recording's frame rate by a whole factor, so that a recording
//! made at another rate than an estimator was trained at can be run at its
//! rate (the EM-POSE real data is at 30 frames/s, the models at 60).
//!
//! Only whole factors: upsampling keeps every input frame exactly where it was
//! (so that estimates and scores can be taken at the input's own frames), and
//! decimation keeps every k-th frame. A sample between two frames is present
//! only where both are: a dropped reading is not invented.

use empose_math::rotation;

use crate::recording::{GroundTruth, Recording};
use crate::SensorReading;

fn lerp_reading(a: &SensorReading, b: &SensorReading, t: f64) -> SensorReading {
    SensorReading {
        position: a.position * (1.0 - t) + b.position * t,
        rotation: rotation::slerp_matrices(&a.rotation, &b.rotation, t),
    }
}

/// Frame `i` of an upsampled sequence: the input frames it lies between and where.
fn between(i: usize, k: usize, frames: usize) -> (usize, usize, f64) {
    let a = (i / k).min(frames - 1);
    let b = (a + 1).min(frames - 1);
    (a, b, (i % k) as f64 / k as f64)
}

/// Rows `keep` of a frame-major table with `s` entries per frame.
fn rows<T: Copy>(v: &[T], keep: &[usize], s: usize) -> Vec<T> {
    keep.iter().flat_map(|&i| v[i * s..(i + 1) * s].iter().copied()).collect()
}

impl Recording {
    /// The recording at `k` times its rate: every input frame kept exactly (frame
    /// `k i` is input frame `i`), `k - 1` frames interpolated between each pair
    /// (positions linearly, rotations and true joint rotations by SLERP, the
    /// root translation linearly). Fault flags and clean readings are dropped
    /// (they describe the input's samples only).
    pub fn upsampled(&self, k: usize) -> Recording {
        let (f, s) = (self.frames(), self.sensors());
        if k <= 1 || f < 2 {
            return self.clone();
        }
        let n = (f - 1) * k + 1;
        let mut readings = Vec::with_capacity(n * s);
        let mut mask = Vec::with_capacity(n * s);
        let mut timestamps = Vec::with_capacity(n);
        for i in 0..n {
            let (a, b, t) = between(i, k, f);
            timestamps.push(self.timestamps[a] * (1.0 - t) + self.timestamps[b] * t);
            for j in 0..s {
                let (ra, rb) = (&self.readings[a * s + j], &self.readings[b * s + j]);
                let (ma, mb) = (self.mask[a * s + j], self.mask[b * s + j]);
                readings.push(if t == 0.0 { *ra } else { lerp_reading(ra, rb, t) });
                mask.push(if t == 0.0 { ma } else { ma && mb });
            }
        }
        let truth = self.truth.as_ref().map(|g| {
            let joints = g.joints;
            let mut poses = Vec::with_capacity(n * joints);
            let mut trans = Vec::with_capacity(n);
            for i in 0..n {
                let (a, b, t) = between(i, k, f);
                let (pa, pb) = (&g.poses[a * joints..(a + 1) * joints], &g.poses[b * joints..(b + 1) * joints]);
                poses.extend(pa.iter().zip(pb).map(|(x, y)| if t == 0.0 { *x } else { rotation::slerp(x, y, t) }));
                trans.push(g.trans[a] * (1.0 - t) + g.trans[b] * t);
            }
            GroundTruth { poses, joints: g.joints, betas: g.betas.clone(), trans }
        });
        Recording { timestamps, readings, mask, truth, clean: None, flags: None, ..self.clone() }
    }

    /// Every `k`-th frame of the recording (frame 0 first): `1 / k` of its rate.
    pub fn decimated(&self, k: usize) -> Recording {
        let (f, s) = (self.frames(), self.sensors());
        if k <= 1 {
            return self.clone();
        }
        let keep: Vec<usize> = (0..f).step_by(k).collect();
        let truth = self.truth.as_ref().map(|g| {
            let joints = g.joints;
            GroundTruth {
                poses: keep.iter().flat_map(|&i| g.poses[i * joints..(i + 1) * joints].iter().copied()).collect(),
                joints,
                betas: g.betas.clone(),
                trans: keep.iter().map(|&i| g.trans[i]).collect(),
            }
        });
        Recording {
            timestamps: keep.iter().map(|&i| self.timestamps[i]).collect(),
            readings: rows(&self.readings, &keep, s),
            mask: rows(&self.mask, &keep, s),
            truth,
            clean: self.clean.as_deref().map(|c| rows(c, &keep, s)),
            flags: self.flags.as_deref().map(|c| rows(c, &keep, s)),
            ..self.clone()
        }
    }
}
