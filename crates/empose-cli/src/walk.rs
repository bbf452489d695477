//! A built-in procedural walk on the open body model (a stand-in until a real
//! motion clip is shipped): hips, knees, ankles, arms and elbows on a gait cycle.

use empose_body::{rotation, BodyModel, Pose, Vec3};

/// Gait cycle frequency (strides per second) and walking speed (m/s).
const STRIDE_HZ: f64 = 0.9;
const SPEED: f64 = 1.2;

fn set(model: &BodyModel, pose: &mut Pose, joint: &str, r: Vec3) {
    if let Some(j) = model.joint(joint) {
        pose.rotations[j] = r;
    }
}

/// Composes `a` after `b` as one axis-angle rotation.
fn then(a: Vec3, b: Vec3) -> Vec3 {
    rotation::log(&(rotation::exp(&a) * rotation::exp(&b)))
}

/// `frames` frames of walking at `fps` along +Z. Joints the model lacks are skipped.
pub fn walk(model: &BodyModel, frames: usize, fps: f64) -> Vec<Pose> {
    (0..frames)
        .map(|i| {
            let t = i as f64 / fps;
            let phi = 2.0 * std::f64::consts::PI * STRIDE_HZ * t;
            let mut p = Pose::rest(model);
            p.trans = Vec3::new(0.0, 0.015 * (2.0 * phi).cos(), SPEED * t);
            set(model, &mut p, "Hips", Vec3::new(0.0, 0.08 * phi.sin(), 0.0));
            for (side, sign, ph) in [("Left", 1.0, phi), ("Right", -1.0, phi + std::f64::consts::PI)] {
                // Rotation about -X swings a limb forward (+Z).
                set(model, &mut p, &format!("{side}UpLeg"), Vec3::new(-0.4 * ph.sin(), 0.0, 0.0));
                set(model, &mut p, &format!("{side}Leg"), Vec3::new(0.1 + 0.65 * ph.cos().max(0.0), 0.0, 0.0));
                set(model, &mut p, &format!("{side}Foot"), Vec3::new(-0.15 * ph.sin(), 0.0, 0.0));
                // The rest mesh is an A-pose: lower the arms to hang, then swing them against the legs.
                let hang = Vec3::new(0.0, 0.0, -0.75 * sign);
                set(model, &mut p, &format!("{side}Arm"), then(Vec3::new(0.35 * ph.sin(), 0.0, 0.0), hang));
                set(model, &mut p, &format!("{side}ForeArm"), Vec3::new(-0.05 - 0.2 * (-ph.sin()).max(0.0), 0.0, 0.0));
            }
            set(model, &mut p, "Spine", Vec3::new(0.05, -0.06 * phi.sin(), 0.0));
            p
        })
        .collect()
}
