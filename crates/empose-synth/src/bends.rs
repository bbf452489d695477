//! Poses beyond the motion's own (training augmentation): every joint that
//! moves a sensor turned by a random rotation that drifts slowly over the
//! sequence, then moved back into its anatomical limits.
//!
//! Why: a studio's motion covers a small part of what bodies do. A leg raised
//! to the side in a ballet take, an arm over the head while climbing: motion
//! the training clips hold rarely or never, on which the learned steps were
//! measured to stay far from the sensors (docs/estimator.md, "Poses beyond the
//! training motion"). Turning joints at random within the limits shows the
//! network bodies in those poses, with the sensors they give, while every pose
//! stays one a body can take. Joints that move no sensor (hands, feet, toes)
//! are left as the motion has them: turned, they would only teach the network
//! that what it cannot see is random, and cost it the correlations it can learn.

use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use empose_body::{rotation, BodyModel, Pose, Vec3};
use empose_motion::JointLimits;
use empose_sensors::{RigState, SensorOffset, SensorRig};

/// The joints a sequence may turn, and the limits it turns them within.
#[derive(Debug, Clone)]
pub struct Turnable {
    /// The body model's anatomical limits.
    pub limits: JointLimits,
    /// Articulated, limited joints whose turn moves a sensor of the rig, in model order.
    pub joints: Vec<usize>,
}

impl Turnable {
    /// The articulated joints with limits whose turn turns a sensor of `rig`
    /// with it: turned by 0.5 rad about each axis at the T-pose, some sensor turns
    /// by more than half of that. A joint on a sensor's chain turns the sensor by
    /// all of it; one below a sensor (a foot under a shin sensor whose vertices
    /// are skinned a few percent to the foot) by a few percent.
    pub fn new(model: &BodyModel, rig: &SensorRig, limits: JointLimits) -> Self {
        let base = Pose::base(model);
        let zero = vec![SensorOffset::default(); rig.len()];
        let mut state = RigState::default();
        rig.read(model, &base, &zero, &mut state);
        let rest = state.readings.clone();
        let joints = (0..model.num_joints())
            .filter(|&j| model.articulated[j] && limits.is_limited(j))
            .filter(|&j| {
                (0..3).any(|axis| {
                    let mut p = base.clone();
                    let mut d = Vec3::zeros();
                    d[axis] = 0.5;
                    p.rotations[j] = rotation::log(&(rotation::exp(&p.rotations[j]) * rotation::exp(&d)));
                    rig.read(model, &p, &zero, &mut state);
                    state
                        .readings
                        .iter()
                        .zip(&rest)
                        .any(|(now, was)| rotation::angle_between(&was.rotation, &now.rotation) > 0.25)
                })
            })
            .collect();
        Self { limits, joints }
    }
}

/// The turns of one sequence: per joint, the rotation vector at its start and at its end.
#[derive(Debug, Clone, Default)]
pub struct Bends {
    turns: Vec<(usize, Vec3, Vec3)>,
}

impl Bends {
    /// Draws the turns of one sequence: each of `turnable`'s joints turns by
    /// `sigma * u` radians per axis (standard deviation; `u` uniform in [0, 1]
    /// once per sequence, so that a share of the sequences stays near the
    /// motion as it was), at its start and again at its end. `sigma <= 0`
    /// draws nothing and gives no turns.
    pub fn draw(turnable: &Turnable, sigma: f64, rng: &mut impl Rng) -> Self {
        if sigma <= 0.0 {
            return Self::default();
        }
        let scale = sigma * rng.random::<f64>();
        let mut turns = Vec::with_capacity(turnable.joints.len());
        for &j in &turnable.joints {
            let start = gaussian3(rng) * scale;
            turns.push((j, start, gaussian3(rng) * scale));
        }
        Self { turns }
    }

    /// Whether there is nothing to turn.
    pub fn is_empty(&self) -> bool {
        self.turns.is_empty()
    }

    /// Turns `pose`'s joints as they are the fraction `a` (0 to 1) through the
    /// sequence, each about its own frame (`R_j exp(d_j)`), then into its limits.
    pub fn apply(&self, turnable: &Turnable, pose: &mut Pose, a: f64) {
        let limits = &turnable.limits;
        for &(j, start, end) in &self.turns {
            let d = start + (end - start) * a;
            let turned = rotation::exp(&pose.rotations[j]) * rotation::exp(&d);
            let inside = limits.clamp(j, &turned).unwrap_or(turned);
            pose.rotations[j] = rotation::log(&inside);
        }
    }
}

fn gaussian3(rng: &mut impl Rng) -> Vec3 {
    let mut g = || -> f64 { StandardNormal.sample(rng) };
    Vec3::new(g(), g(), g())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn setup() -> (BodyModel, Turnable) {
        let model = BodyModel::open_default();
        let target = crate::target_skeleton(&model);
        let limits = JointLimits::built_in(&model.id, &target).unwrap().unwrap();
        let names: Vec<String> =
            empose_sensors::Placement::builtin(&model.id).unwrap().sensors.iter().map(|s| s.name.clone()).collect();
        let sensors = crate::Sensors::new(&model, &names).unwrap();
        let turnable = Turnable::new(&model, &sensors.rig, limits);
        (model, turnable)
    }

    #[test]
    fn the_joints_turned_are_those_that_move_a_sensor() {
        let (model, turnable) = setup();
        let name = |j: &usize| model.joint_names[*j].as_str();
        let turned: Vec<&str> = turnable.joints.iter().map(name).collect();
        for j in ["LeftUpLeg", "RightLeg", "LeftArm", "RightForeArm", "Spine1"] {
            assert!(turned.contains(&j), "{j} moves a sensor: {turned:?}");
        }
        for j in ["LeftFoot", "RightToeBase", "LeftHand"] {
            assert!(!turned.contains(&j), "{j} moves no sensor: {turned:?}");
        }
        // The paper's presets sit on the same chains: the 6 sensors on the back,
        // head, forearms and shins turn what all of them do.
        for preset in [&empose_sensors::PRESET_6[..], &empose_sensors::PRESET_12[..]] {
            let names: Vec<String> = preset.iter().map(|s| s.to_string()).collect();
            let rig = crate::Sensors::new(&model, &names).unwrap().rig;
            let joints = Turnable::new(&model, &rig, turnable.limits.clone()).joints;
            assert_eq!(joints, turnable.joints, "{names:?}");
        }
    }

    #[test]
    fn turned_poses_stay_inside_the_limits_and_move_far_from_the_motion() {
        let (model, turnable) = setup();
        let limits = &turnable.limits;
        let base = Pose::base(&model);
        assert!(limits.violations(&base.local_matrices()).is_empty(), "the T-pose is inside the limits");
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut largest: f64 = 0.0;
        for _ in 0..20 {
            let bends = Bends::draw(&turnable, 0.6, &mut rng);
            assert!(!bends.is_empty());
            for a in [0.0, 0.5, 1.0] {
                let mut p = base.clone();
                bends.apply(&turnable, &mut p, a);
                let outside = limits.violations(&p.local_matrices());
                assert!(outside.is_empty(), "joints {outside:?} outside their limits");
                for (j, (r, r0)) in p.rotations.iter().zip(&base.rotations).enumerate() {
                    if !model.articulated[j] {
                        assert_eq!(r, r0, "fixed joint {j} moved");
                    }
                    let m = rotation::exp(r0).transpose() * rotation::exp(r);
                    largest = largest.max(rotation::log(&m).norm());
                }
            }
        }
        // Turns of tens of degrees, not a rounding of the motion.
        assert!(largest.to_degrees() > 45.0, "largest turn {:.1} deg", largest.to_degrees());
    }

    #[test]
    fn the_turn_drifts_from_its_start_to_its_end_and_none_draws_nothing() {
        let (model, turnable) = setup();
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let before = rng.clone().random::<u64>();
        assert!(Bends::draw(&turnable, 0.0, &mut rng).is_empty());
        assert_eq!(rng.random::<u64>(), before, "no turns: no draws");
        let base = Pose::base(&model);
        let mut widest: f64 = 0.0;
        for _ in 0..10 {
            let bends = Bends::draw(&turnable, 0.3, &mut rng);
            let at = |a: f64| {
                let mut p = base.clone();
                bends.apply(&turnable, &mut p, a);
                p
            };
            let (p0, p1, half) = (at(0.0), at(1.0), at(0.5));
            let apart = |x: &Pose, y: &Pose| {
                x.rotations.iter().zip(&y.rotations).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max)
            };
            let whole = apart(&p0, &p1);
            assert!(apart(&half, &p0) <= whole + 1e-12 && apart(&half, &p1) <= whole + 1e-12, "half way is between");
            widest = widest.max(whole);
        }
        assert!(widest > 0.1, "start and end differ: {widest}");
    }
}
