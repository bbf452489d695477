//! A causal One-Euro filter (Casiez et al., CHI 2012) for pose streams: the
//! cutoff rises with speed, so slow motion is smoothed hard and fast motion lags
//! little. Per-frame estimators follow the EM noise frame by frame; this trades
//! a little lag for much less jitter. Rotations are filtered on SO(3) (a step
//! along the geodesic towards the new rotation), translation and shape per
//! component.

use empose_body::{rotation, Pose, Vec3};

/// Filter parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneEuro {
    /// Cutoff at rest, Hz.
    pub min_cutoff: f64,
    /// Cutoff increase per unit of speed (per rad/s for rotations, per m/s for translation).
    pub beta: f64,
    /// Cutoff of the speed estimate, Hz.
    pub d_cutoff: f64,
}

impl Default for OneEuro {
    /// Tuned on the validation split (docs/estimator.md).
    fn default() -> Self {
        Self { min_cutoff: 2.0, beta: 2.0, d_cutoff: 1.0 }
    }
}

fn alpha(cutoff: f64, rate: f64) -> f64 {
    let tau = 1.0 / (2.0 * std::f64::consts::PI * cutoff);
    1.0 / (1.0 + tau * rate)
}

/// A causal smoother of one pose stream at a fixed frame rate.
#[derive(Debug, Clone)]
pub struct PoseSmoother {
    params: OneEuro,
    rate: f64,
    last: Option<Pose>,
    /// Filtered speed per joint rotation, then translation, then per shape coefficient.
    speed: Vec<f64>,
}

impl PoseSmoother {
    /// A smoother for frames at `rate` Hz.
    pub fn new(params: OneEuro, rate: f64) -> Self {
        Self { params, rate, last: None, speed: Vec::new() }
    }

    /// Starts over.
    pub fn reset(&mut self) {
        self.last = None;
        self.speed.clear();
    }

    /// One speed-adaptive blend factor for a step of size `delta` of signal `k`.
    fn blend(&mut self, k: usize, delta: f64) -> f64 {
        let a_d = alpha(self.params.d_cutoff, self.rate);
        let s = &mut self.speed[k];
        *s += a_d * (delta * self.rate - *s);
        alpha(self.params.min_cutoff + self.params.beta * s.abs(), self.rate)
    }

    /// The filtered pose of the next frame.
    pub fn push(&mut self, pose: &Pose) -> Pose {
        let Some(prev) = self.last.take() else {
            self.speed = vec![0.0; pose.rotations.len() + 1 + pose.betas.len()];
            self.last = Some(pose.clone());
            return pose.clone();
        };
        let mut out = pose.clone();
        let nj = pose.rotations.len();
        for j in 0..nj {
            let (r0, r1) = (rotation::exp(&prev.rotations[j]), rotation::exp(&pose.rotations[j]));
            let step = rotation::log(&(r0.transpose() * r1));
            let a = self.blend(j, step.norm());
            out.rotations[j] = rotation::log(&(r0 * rotation::exp(&(step * a))));
        }
        let dt: Vec3 = pose.trans - prev.trans;
        let a = self.blend(nj, dt.norm());
        out.trans = prev.trans + dt * a;
        for b in 0..pose.betas.len() {
            let d = pose.betas[b] - prev.betas[b];
            let a = self.blend(nj + 1 + b, d.abs());
            out.betas[b] = prev.betas[b] + d * a;
        }
        self.last = Some(out.clone());
        out
    }

    /// A whole sequence, causally (each output depends only on earlier frames).
    pub fn smooth(params: OneEuro, rate: f64, poses: &[Pose]) -> Vec<Pose> {
        let mut s = Self::new(params, rate);
        poses.iter().map(|p| s.push(p)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(angle: f64, x: f64) -> Pose {
        Pose { rotations: vec![Vec3::new(0.0, angle, 0.0); 2], trans: Vec3::new(x, 0.0, 0.0), betas: vec![x] }
    }

    #[test]
    fn constant_input_passes_unchanged_and_noise_is_damped() {
        let f = OneEuro::default();
        let still: Vec<Pose> = (0..50).map(|_| pose(0.3, 1.0)).collect();
        for p in PoseSmoother::smooth(f, 60.0, &still) {
            assert!((p.rotations[0].y - 0.3).abs() < 1e-12 && (p.trans.x - 1.0).abs() < 1e-12);
        }
        // Alternating noise of +-0.05 rad around 0.3: the output varies far less.
        let noisy: Vec<Pose> = (0..200).map(|i| pose(0.3 + if i % 2 == 0 { 0.05 } else { -0.05 }, 0.0)).collect();
        let out = PoseSmoother::smooth(f, 60.0, &noisy);
        let spread = out[100..].iter().map(|p| (p.rotations[0].y - 0.3).abs()).fold(0.0, f64::max);
        assert!(spread < 0.02, "{spread}");
    }

    #[test]
    fn a_steady_rotation_is_followed_with_bounded_lag() {
        // 3 rad/s about y: the filter tracks it within a few frames' worth.
        let moving: Vec<Pose> = (0..120).map(|i| pose(i as f64 * 0.05, 0.0)).collect();
        let out = PoseSmoother::smooth(OneEuro::default(), 60.0, &moving);
        let d = rotation::exp(&moving[119].rotations[0]).transpose() * rotation::exp(&out[119].rotations[0]);
        let lag = rotation::log(&d).norm();
        assert!(lag < 0.2, "lag {lag} rad");
        // Rotations cross +-pi without jumping: angles stay on the geodesic.
        assert!(out.windows(2).all(|w| {
            let d = rotation::exp(&w[0].rotations[0]).transpose() * rotation::exp(&w[1].rotations[0]);
            rotation::log(&d).norm() < 0.06
        }));
    }
}
