//! Network inputs from sensor frames (the authors' normalisation, made causal):
//! translation removed by the anchor sensor's position in each frame, rotation
//! by the anchor's orientation (of this frame or of the first one), then all
//! positions followed by all orientations, row-major, missing sensors as zeros.
//! Ground truth is never used, so the same code serves training and a live stream.

use empose_body::{BodyModel, Mat3, Pose, Vec3};
use empose_sensors::{loss::usable, RigState, SensorReading, SensorRig};

use crate::config::{Inputs, Reference, SMOOTHING_TAU_S};
use empose_body::rotation;

/// One frame made ready for the estimator.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Normalised {
    /// Network input: S x 3 positions, then S x 9 orientations.
    pub x: Vec<f32>,
    /// The readings in the normalised frame (what L_r compares against).
    pub measured: Vec<SensorReading>,
    /// Which sensors count in L_r.
    pub mask: Vec<bool>,
    /// Rotation of the normalised frame in the world: world = rotation * local + origin.
    pub rotation: Mat3,
    /// Origin of the normalised frame in the world.
    pub origin: Vec3,
}

impl Normalised {
    /// A world point from the normalised frame.
    pub fn to_world(&self, p: &Vec3) -> Vec3 {
        self.rotation * p + self.origin
    }
}

/// Stateful normaliser of a stream of frames (state: the last anchor seen and
/// the reference rotation).
#[derive(Debug, Clone)]
pub struct Normaliser {
    anchor: usize,
    alignment: Mat3,
    reference: Reference,
    inputs: Inputs,
    held: Option<SensorReading>,
    first: Option<Mat3>,
    /// Blend factor per frame of the smoothed reference.
    blend: f64,
}

impl Normaliser {
    /// A normaliser anchored at sensor index `anchor`. `alignment` is the anchor's
    /// orientation on the body at rest: the frame is rotated by `R_anchor
    /// alignment^T`, so the root orientation the network sees stays near identity
    /// (no axis-angle wrap-around, whatever the sensor's own axes are).
    /// Frames come at `fps`.
    pub fn new(anchor: usize, alignment: Mat3, reference: Reference, inputs: Inputs, fps: f64) -> Self {
        let blend = 1.0 - (-1.0 / (fps * SMOOTHING_TAU_S)).exp();
        Self { anchor, alignment, reference, inputs, held: None, first: None, blend }
    }

    /// The normaliser of a checkpoint's sensors on `model`.
    pub fn for_rig(
        model: &BodyModel,
        rig: &SensorRig,
        anchor: usize,
        reference: Reference,
        inputs: Inputs,
        fps: f64,
    ) -> Self {
        let mut st = RigState::default();
        rig.read(model, &Pose::rest(model), &[], &mut st);
        Self::new(anchor, st.readings[anchor].rotation, reference, inputs, fps)
    }

    /// Forgets the stream (a new window or recording starts).
    pub fn reset(&mut self) {
        self.held = None;
        self.first = None;
    }

    /// Normalises one frame. A missing anchor is replaced by its last reading; before
    /// any anchor has been seen the frame is centred on the mean present sensor.
    pub fn push(&mut self, readings: &[SensorReading], mask: &[bool]) -> Normalised {
        let mut out = Normalised::default();
        self.push_into(readings, mask, &mut out);
        out
    }

    /// [`Self::push`] into `out`, reusing its buffers (a stream allocates nothing per frame).
    pub fn push_into(&mut self, readings: &[SensorReading], mask: &[bool], out: &mut Normalised) {
        let s = readings.len();
        out.mask.clear();
        out.mask.extend((0..s).map(|i| usable(&readings[i], mask.get(i).copied().unwrap_or(true))));
        let present = &out.mask;
        if present.get(self.anchor).copied().unwrap_or(false) {
            self.held = Some(readings[self.anchor]);
        }
        let (rotation, origin) = match self.held {
            Some(a) => {
                let here = a.rotation * self.alignment.transpose();
                let r = match self.reference {
                    Reference::EveryFrame => here,
                    Reference::FirstFrame => *self.first.get_or_insert(here),
                    Reference::Smoothed => {
                        let r = match self.first {
                            None => here,
                            Some(prev) => {
                                let step = rotation::log(&(prev.transpose() * here)) * self.blend;
                                prev * rotation::exp(&step)
                            }
                        };
                        // Re-orthonormalise so rounding never accumulates.
                        let r = rotation::nearest_rotation(&r);
                        self.first = Some(r);
                        r
                    }
                };
                (r, a.position)
            }
            None => {
                let n = present.iter().filter(|&&p| p).count().max(1) as f64;
                let mean = (0..s).filter(|&i| present[i]).map(|i| readings[i].position).sum::<Vec3>() / n;
                (Mat3::identity(), mean)
            }
        };
        let (x, measured) = (&mut out.x, &mut out.measured);
        x.clear();
        x.resize(12 * s, 0.0);
        measured.clear();
        for i in 0..s {
            if !present[i] {
                measured.push(SensorReading::absent());
                continue;
            }
            let m = SensorReading {
                position: rotation.tr_mul(&(readings[i].position - origin)),
                rotation: rotation.tr_mul(&readings[i].rotation),
            };
            if self.inputs.positions {
                for c in 0..3 {
                    x[3 * i + c] = m.position[c] as f32;
                }
            }
            if self.inputs.orientations {
                for r in 0..3 {
                    for c in 0..3 {
                        x[3 * s + 9 * i + 3 * r + c] = m.rotation[(r, c)] as f32;
                    }
                }
            }
            measured.push(m);
        }
        out.rotation = rotation;
        out.origin = origin;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(p: [f64; 3], r: Vec3) -> SensorReading {
        SensorReading { position: Vec3::from(p), rotation: rotation::exp(&r) }
    }

    #[test]
    fn frames_are_centred_and_rotated_by_the_anchor() {
        let yaw = Vec3::new(0.0, 0.7, 0.0);
        let frame = [reading([1.0, 1.0, 2.0], yaw), reading([1.0, 1.5, 2.0], yaw)];
        for reference in [Reference::EveryFrame, Reference::FirstFrame, Reference::Smoothed] {
            let mut n = Normaliser::new(0, Mat3::identity(), reference, Inputs::default(), 60.0);
            let out = n.push(&frame, &[true, true]);
            // Anchor at the origin with identity orientation; the other 0.5 m above it.
            assert!(out.measured[0].position.norm() < 1e-12);
            assert!((out.measured[0].rotation - Mat3::identity()).norm() < 1e-12);
            assert!((out.measured[1].position - Vec3::new(0.0, 0.5, 0.0)).norm() < 1e-12);
            // Layout: positions first, then row-major orientations.
            assert_eq!(out.x.len(), 24);
            assert!((out.x[4] - 0.5).abs() < 1e-6);
            assert!((out.x[6] - 1.0).abs() < 1e-6 && (out.x[10] - 1.0).abs() < 1e-6);
            assert!((out.to_world(&out.measured[1].position) - frame[1].position).norm() < 1e-12);
        }
    }

    #[test]
    fn smoothed_reference_follows_a_turn_with_lag_and_missing_sensors_are_zero() {
        let mut n = Normaliser::new(0, Mat3::identity(), Reference::Smoothed, Inputs::default(), 60.0);
        let still = [reading([0.0; 3], Vec3::zeros()), reading([0.0, 1.0, 0.0], Vec3::zeros())];
        n.push(&still, &[true, true]);
        let turned = [reading([0.0; 3], Vec3::new(0.0, 1.0, 0.0)), reading([0.0, 1.0, 0.0], Vec3::zeros())];
        let first = n.push(&turned, &[true, false]);
        let angle = rotation::log(&first.rotation).norm();
        assert!(angle > 0.05 && angle < 0.5, "one frame after a 1 rad turn the reference moved {angle} rad");
        assert!(first.x[3..6].iter().all(|&v| v == 0.0) && !first.mask[1]);
        let mut last = first;
        for _ in 0..120 {
            last = n.push(&turned, &[true, true]);
        }
        assert!((rotation::log(&last.rotation).norm() - 1.0).abs() < 1e-3, "it converges to the anchor");
        // A missing anchor holds its last reading.
        let held = n.push(&[reading([5.0, 5.0, 5.0], Vec3::zeros()), still[1]], &[false, true]);
        assert!(held.origin.norm() < 1e-12);
    }
}
