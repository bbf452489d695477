//! The designated calibration sequence of paper Sec. 4.1 (a T-pose, then head
//! and limb rotations), as a motion clip on the body model, so that a simulated
//! subject can be calibrated (`empose calibrate`, blind or against its truth)
//! the way a real one would be before a session.

use anyhow::{Context, Result};
use empose_body::{rotation, BodyModel, Vec3};
use empose_motion::MotionClip;

/// Seconds held in the T-pose before the range of motion starts.
const HOLD_S: f64 = 0.5;

/// A T-pose held for half a second, then `seconds` in all of arms raised and
/// lowered, elbows and knees bent, hips swung, spine and neck turned, at 60 fps.
pub fn calibration_motion(model: &BodyModel, seconds: f64) -> Result<MotionClip> {
    let t = model.tpose.clone().context("the calibration sequence starts in a T-pose, and this body model has none")?;
    let joint = |n: &str| {
        model.joint(n).with_context(|| format!("the calibration sequence turns '{n}', not in the body model"))
    };
    let turns = [
        ("LeftArm", [0.0, 0.6, 0.8], false),
        ("RightArm", [0.0, -0.6, -0.8], false),
        ("LeftForeArm", [0.0, 0.9, 0.0], true),
        ("RightForeArm", [0.0, -0.9, 0.0], true),
        ("Spine", [0.2, 0.3, 0.0], false),
        ("Neck", [0.3, 0.4, 0.0], false),
    ];
    let legs = [("LeftUpLeg", "LeftLeg", 1.0), ("RightUpLeg", "RightLeg", -1.0)];
    let turns: Vec<(usize, Vec3, bool)> =
        turns.iter().map(|(n, v, abs)| Ok((joint(n)?, Vec3::from(*v), *abs))).collect::<Result<_>>()?;
    let legs: Vec<(usize, usize, f64)> =
        legs.iter().map(|(u, l, side)| Ok((joint(u)?, joint(l)?, *side))).collect::<Result<_>>()?;
    let frames = (seconds.clamp(1.0, 600.0) * 60.0).round() as usize;
    let (mut poses, mut trans) = (Vec::with_capacity(frames * t.len()), Vec::with_capacity(frames));
    for f in 0..frames {
        let time = f as f64 / 60.0;
        let a = if time < HOLD_S { 0.0 } else { ((time - HOLD_S) * 1.5).sin() };
        let mut p = t.clone();
        let mut turn = |j: usize, v: Vec3| p[j] = rotation::log(&(rotation::exp(&p[j]) * rotation::exp(&v)));
        for &(j, v, abs) in &turns {
            turn(j, v * if abs { a.abs() } else { a });
        }
        for &(up, low, side) in &legs {
            // Each leg lifts forward on its own half of the swing, the knee bending with it.
            let lift = if side > 0.0 { a.max(0.0) } else { a.min(0.0) };
            turn(up, Vec3::new(-0.7 * lift * side, 0.0, 0.2 * a * side));
            turn(low, Vec3::new(0.9 * lift * side, 0.0, 0.0));
        }
        poses.extend(p);
        trans.push(Vec3::new(0.0, 0.9, 0.0));
    }
    Ok(MotionClip {
        joint_names: model.joint_names.clone(),
        poses,
        trans,
        betas: vec![],
        fps: 60.0,
        source: "calibration sequence: T-pose and range of motion".into(),
        retarget_deg: None,
        retarget_check: None,
    })
}
