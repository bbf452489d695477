//! The wearer's shape pooled over a sequence. The networks estimate the shape
//! coefficients beta afresh in every frame (paper Sec. 5), but one person wears
//! the sensors throughout, so beta is a constant of the sequence. In poses far
//! from the training motion the per-frame beta wanders, and with it every bone
//! length and the root joint J_root(beta) (on the CMU test clips the root joint
//! alone is 29-37 mm off, against 10 mm on Bandai; docs/estimator.md).
//! Pooling is causal: frame t reports the mean of the per-frame estimates up to
//! t, each weighted by the share of sensors it saw, so a stream, a whole
//! recording and many streams report the same shape.

/// How the estimator reports the shape coefficients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ShapeMode {
    /// Each frame's own estimate, as the paper's models output it.
    PerFrame,
    /// The causal mean over the sequence so far (the default).
    #[default]
    Pooled,
}

/// Running state of [`ShapeMode::Pooled`] for one sequence.
#[derive(Debug, Clone, Default)]
pub struct ShapePool {
    sum: Vec<f64>,
    weight: f64,
}

impl ShapePool {
    /// Adds this frame's estimate `shape` (seen with sensor presence `mask`) to
    /// the pool and replaces it by the pooled mean. A frame with no sensor adds
    /// nothing; before any frame has counted the frame keeps its own estimate.
    pub fn apply(&mut self, mask: &[bool], shape: &mut [f32]) {
        let seen = mask.iter().filter(|&&m| m).count() as f64 / mask.len().max(1) as f64;
        if self.sum.len() != shape.len() {
            self.sum = vec![0.0; shape.len()];
            self.weight = 0.0;
        }
        // A non-finite estimate is data to report, not to pool: it would stay in the mean for good.
        if seen > 0.0 && shape.iter().all(|b| b.is_finite()) {
            for (s, &b) in self.sum.iter_mut().zip(shape.iter()) {
                *s += seen * b as f64;
            }
            self.weight += seen;
        }
        if self.weight > 0.0 {
            for (b, s) in shape.iter_mut().zip(&self.sum) {
                *b = (s / self.weight) as f32;
            }
        }
    }

    /// Forgets the sequence (a new wearer).
    pub fn reset(&mut self) {
        self.sum.clear();
        self.weight = 0.0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_pool_is_the_running_mean_weighted_by_the_sensors_seen() {
        let mut pool = ShapePool::default();
        let mut a = [1.0f32, -2.0];
        pool.apply(&[true, true], &mut a);
        assert_eq!(a, [1.0, -2.0]);
        // Half the sensors: half the weight of the first frame.
        let mut b = [4.0f32, 1.0];
        pool.apply(&[true, false], &mut b);
        assert!((b[0] - 2.0).abs() < 1e-6 && (b[1] + 1.0).abs() < 1e-6, "{b:?}");
        // No sensor, or a NaN estimate: the pool is reported and not moved.
        let mut c = [100.0f32, 100.0];
        pool.apply(&[false, false], &mut c);
        assert_eq!(c, b);
        let mut d = [f32::NAN, 0.0];
        pool.apply(&[true, true], &mut d);
        assert_eq!(d, b);
        pool.reset();
        let mut e = [7.0f32, 8.0];
        pool.apply(&[true, true], &mut e);
        assert_eq!(e, [7.0, 8.0]);
    }

    #[test]
    fn before_any_frame_counts_a_frame_keeps_its_own_shape() {
        let mut pool = ShapePool::default();
        let mut a = [3.0f32];
        pool.apply(&[false], &mut a);
        assert_eq!(a, [3.0]);
    }
}
