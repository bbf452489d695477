//! Deriving a map's reference rotations from a frame in which the actor stands
//! naturally, for rigs whose zero pose is no T-pose (Bandai Namco, Character
//! Creator) and whose files have no T-pose frame.
//!
//! The heading is removed first, so that the pelvis faces the target's forward.
//! The limbs (upper and lower arms and legs) keep the frame they have while
//! standing and are swung by the smallest rotation (twist-free about the bone)
//! that lays their bones onto the target's T-pose bones; hands follow their
//! forearm; the trunk, head and feet keep their standing frames (standing
//! upright is their neutral); unmapped joints between them keep their standing
//! local rotation. A standing person's bone frames carry a real body's twists
//! (face forward, kneecaps and feet forward, palms against the thighs), and
//! lifting the arms sideways by the smallest rotation turns the palms down, as
//! in the T-pose.

use std::collections::BTreeMap;

use empose_math::{rotation, Mat3, Vec3};

use crate::bvh::Bvh;
use crate::retarget::{
    align, axis_change, world_of_locals, JointMap, Mapping, ReferenceKind, ReferencePose, RetargetError, TargetSkeleton,
};
use crate::symmetry::RigMirror;

/// The limbs whose T-pose differs from standing at ease: they are swung onto the
/// target's T-pose bones. Everything else (hips, spine, neck, head, clavicles,
/// feet) keeps its standing frame, because standing upright *is* its neutral
/// and because rigs place those joints differently (a Character Creator spine
/// segment points 36° away from the open model's when both stand upright):
/// laying those bones onto the target's would bend a standing body.
const SWUNG: [&str; 8] =
    ["LeftArm", "LeftForeArm", "RightArm", "RightForeArm", "LeftUpLeg", "LeftLeg", "RightUpLeg", "RightLeg"];

/// Local rotations (by source joint name) that turn the zero pose of `bvh`'s
/// skeleton into a T-pose, taken from standing frame `frame`.
pub fn standing_rotations(
    bvh: &Bvh,
    map: &JointMap,
    target: &TargetSkeleton,
    frame: usize,
) -> Result<BTreeMap<String, Mat3>, RetargetError> {
    if frame >= bvh.frames() {
        return Err(RetargetError::ReferenceFrame { map: map.name.clone(), frame, frames: bvh.frames() });
    }
    // The limbs to swing are named for the open model's rig; on another skeleton
    // nothing would be swung and the "reference" would keep the arms down.
    if let Some(missing) = SWUNG.iter().find(|n| target.index(n).is_none()) {
        return Err(RetargetError::UnknownJoint {
            map: map.name.clone(),
            side: "target (reference derivation knows the open model's limbs)",
            joint: missing.to_string(),
        });
    }
    let mapping = Mapping::new(bvh, map, target)?;
    let axes = axis_change(&map.up, target.up_axis);
    let (s_rot, s_pos) = bvh.world(frame);
    let (_, p_ref) = target.pose(&target.reference, target.rest_joints[target.root()]);
    let heading = heading(target, &mapping, &p_ref, &s_pos, &axes);

    let n = bvh.joints.len();
    let children = mapping.children(bvh);
    // New world rotations in target axes; q per mapped joint.
    let mut world = vec![Mat3::identity(); n];
    let mut turn = vec![Mat3::identity(); n];
    for s in 0..n {
        let standing = heading * axes * s_rot[s];
        world[s] = match mapping.target_of[s] {
            Some(t) => {
                let view = heading * axes;
                let swung = SWUNG.contains(&target.names[t].as_str());
                turn[s] = match mapping.bone_turn(bvh, &children, (s, t), &s_pos, &view, &p_ref) {
                    Some((q, _)) if swung => q,
                    // The trunk, head, feet and toes stand as they are: that is their neutral.
                    Some(_) => Mat3::identity(),
                    // A leaf (a hand) keeps its pose relative to the limb above it.
                    None => mapping.mapped_parent(bvh, s).map_or_else(Mat3::identity, |p| turn[p]),
                };
                turn[s] * standing
            }
            None => match bvh.joints[s].parent {
                Some(p) => world[p] * bvh.local_rotation(frame, s),
                // An unmapped root (Bandai's ground projection) stays unturned.
                None => axes,
            },
        };
    }
    let needed = mapping.needed(bvh);
    Ok((0..n)
        .filter(|&s| needed[s])
        .map(|s| {
            let parent = bvh.joints[s].parent.map_or_else(|| axes, |p| world[p]);
            (bvh.joints[s].name.clone(), parent.transpose() * world[s])
        })
        .collect())
}

/// The chordal L2 mean of several takes' [`standing_rotations`] (per joint, the
/// rotation nearest the sum of matrices), so that no one take's head turn or
/// wrist bend becomes the neutral.
pub fn mean_rotations(takes: &[BTreeMap<String, Mat3>]) -> BTreeMap<String, Mat3> {
    let mut sums: BTreeMap<String, Mat3> = BTreeMap::new();
    for take in takes {
        for (name, r) in take {
            *sums.entry(name.clone()).or_insert_with(Mat3::zeros) += r;
        }
    }
    sums.into_iter().map(|(name, sum)| (name, rotation::nearest_rotation(&sum))).collect()
}

/// The hinges whose flexion axis fixes the twist of the limb above them (target
/// joints of the open model's rig), with the T-pose world axis each hinge turns
/// about: the elbow's is vertical (palms down), the knee's lateral. Anatomy
/// defines humeral and femoral rotation the same way, by the transepicondylar
/// axis (ISB, Wu et al. 2005).
const HINGES: [(&str, &str, usize); 4] = [
    ("LeftArm", "LeftForeArm", 1),
    ("RightArm", "RightForeArm", 1),
    ("LeftUpLeg", "LeftLeg", 0),
    ("RightUpLeg", "RightLeg", 0),
];

/// One hinge of [`align_hinges`]: its joints and the scatter of its rotations.
struct Hinge {
    upper: &'static str,
    axis: usize,
    target: (usize, usize),
    source: (usize, usize),
    scatter: Mat3,
    frames: usize,
}

/// What [`align_hinges`] found for one hinge.
#[derive(Debug, Clone)]
pub struct HingeFit {
    /// The target joint above the hinge (its twist was set).
    pub joint: String,
    /// Twist applied to that limb, degrees.
    pub twist_deg: f64,
    /// Share of the hinge's rotation about its fitted axis (1 = a perfect hinge).
    pub planarity: f64,
    /// RMS flexion seen, degrees (a hinge that hardly moved cannot be fitted: below 10, left alone).
    pub rms_flexion_deg: f64,
}

/// Turns each limb of a reference pose (local rotations by source joint) about
/// its bone so that the hinge below it (elbow, knee) flexes about the anatomical
/// axis, the axis fitted to the hinge's rotations over every frame of `motion`.
/// The hand and foot keep their world rotation. A standing take sets limb twist
/// only to within the way a person lets the arms hang (about 20° here); the
/// hinge's own motion sets it exactly. With `mirror`, each side's fit pools its
/// own frames with the other side's reflected, so a symmetric reference stays so.
pub fn align_hinges(
    locals: &mut BTreeMap<String, Mat3>,
    bvh: &Bvh,
    map: &JointMap,
    target: &TargetSkeleton,
    motion: &[Bvh],
    mirror: Option<&RigMirror>,
) -> Result<Vec<HingeFit>, RetargetError> {
    let mapping = Mapping::new(bvh, map, target)?;
    let axes = axis_change(&map.up, target.up_axis);
    let n = bvh.joints.len();
    let world_of = |locals: &BTreeMap<String, Mat3>| world_of_locals(bvh, locals, &axes);
    // Each hinge's scatter of rotation vectors (relative to the reference), over every frame.
    let world = world_of(locals);
    let mut hinges = Vec::new();
    for (upper, lower, axis) in HINGES {
        let (Some(tu), Some(tl)) = (target.index(upper), target.index(lower)) else { continue };
        let (Some(su), Some(sl)) = (mapping.source_of[tu], mapping.source_of[tl]) else { continue };
        let rel0 = world[su].transpose() * world[sl];
        let (mut scatter, mut frames) = (Mat3::zeros(), 0usize);
        for take in motion {
            let (Some(a), Some(b)) = (take.joint(&bvh.joints[su].name), take.joint(&bvh.joints[sl].name)) else {
                continue;
            };
            for f in 0..take.frames() {
                let (rot, _) = take.world(f);
                let r = rotation::log(&(rel0.transpose() * rot[a].transpose() * rot[b]));
                scatter += r * r.transpose();
                frames += 1;
            }
        }
        hinges.push(Hinge { upper, axis, target: (tu, tl), source: (su, sl), scatter, frames });
    }
    // A rotation vector is a pseudovector: reflected, r -> -M r; its scatter M m M.
    let pooled: Vec<(Mat3, usize)> = hinges
        .iter()
        .map(|h| {
            let other = mirror.and_then(|mr| {
                let partner = mr.partner(h.source.0);
                hinges.iter().find(|o| o.source.0 == partner && partner != h.source.0).map(|o| (mr, o))
            });
            match other {
                Some((mr, o)) => (h.scatter + mr.reflect(&o.scatter), h.frames + o.frames),
                None => (h.scatter, h.frames),
            }
        })
        .collect();
    let (_, p_ref) = target.pose(&target.reference, target.rest_joints[target.root()]);
    let mut fits = Vec::new();
    for (h, (m, frames)) in hinges.into_iter().zip(pooled) {
        let Hinge { upper, axis, target: (tu, tl), source: (su, sl), .. } = h;
        if frames == 0 {
            continue;
        }
        let world = world_of(locals);
        let eig = m.symmetric_eigen();
        let k = eig.eigenvalues.imax();
        let rms = (eig.eigenvalues.sum() / frames as f64).sqrt().to_degrees();
        let planarity = eig.eigenvalues[k] / eig.eigenvalues.sum().max(1e-12);
        let bone = (p_ref[tl] - p_ref[tu]).normalize();
        let mut twist_deg = 0.0;
        if rms >= 10.0 {
            let hinge = world[sl] * eig.eigenvectors.column(k).into_owned();
            let want = Vec3::ith(axis, 1.0);
            let flat = |v: Vec3| v - bone * bone.dot(&v);
            let (h, w) = (flat(hinge), flat(want));
            let h = if h.dot(&w) < 0.0 { -h } else { h };
            let theta = h.cross(&w).dot(&bone).atan2(h.dot(&w));
            twist_deg = theta.to_degrees();
            let turn = rotation::exp(&(bone * theta));
            // Twist the upper and lower limb (and any joint between them); keep every other world rotation.
            let mut twisted = vec![false; n];
            let mut j = Some(sl);
            while let Some(k) = j {
                twisted[k] = true;
                if k == su {
                    break;
                }
                j = bvh.joints[k].parent;
            }
            let new_world: Vec<Mat3> = (0..n).map(|s| if twisted[s] { turn * world[s] } else { world[s] }).collect();
            for s in 0..n {
                let name = &bvh.joints[s].name;
                if locals.contains_key(name) || twisted[s] {
                    let parent = bvh.joints[s].parent.map_or(axes, |p| new_world[p]);
                    locals.insert(name.clone(), parent.transpose() * new_world[s]);
                }
            }
        }
        fits.push(HingeFit { joint: upper.to_string(), twist_deg, planarity, rms_flexion_deg: rms });
    }
    Ok(fits)
}

/// A `[reference]` of kind `rotations` from local rotations: ZXY Euler degrees
/// rounded to 0.01, identity rotations left out.
pub fn reference_of(locals: &BTreeMap<String, Mat3>) -> ReferencePose {
    let round = |a: f64| (a.to_degrees() * 100.0).round() / 100.0;
    let rotations = locals
        .iter()
        .filter(|(_, r)| rotation::log(r).norm() >= 1e-6)
        .map(|(name, r)| {
            let (z, x, y) = rotation::to_euler_zxy(r);
            (name.clone(), [round(z), round(x), round(y)])
        })
        .collect();
    ReferencePose { pose: ReferenceKind::Rotations, frame: None, order: Some("ZXY".into()), rotations }
}

/// The turn about the target's up axis that makes the source's hips (left hip
/// minus right hip, on the ground plane) lie as the target's do.
fn heading(target: &TargetSkeleton, mapping: &Mapping, p_ref: &[Vec3], s_pos: &[Vec3], axes: &Mat3) -> Mat3 {
    let up = Vec3::ith(target.up_axis, 1.0);
    let flat = |v: Vec3| (v - up * up.dot(&v)).try_normalize(1e-9);
    let lateral = |l: usize, r: usize| -> Option<(Vec3, Vec3)> {
        let (sl, sr) = (mapping.source_of[l]?, mapping.source_of[r]?);
        Some((flat(axes * (s_pos[sl] - s_pos[sr]))?, flat(p_ref[l] - p_ref[r])?))
    };
    let legs = target.index("LeftUpLeg").zip(target.index("RightUpLeg"));
    match legs.and_then(|(l, r)| lateral(l, r)) {
        Some((u, v)) => align(&[(u, v, 1.0)]),
        None => Mat3::identity(),
    }
}

/// The frame of `bvh` that looks most like a person standing at ease: legs and
/// arms hanging straight down, trunk upright. Returns the frame and its mean
/// angle (degrees) from that posture, over the bones the map has.
pub fn standing_frame(bvh: &Bvh, map: &JointMap, target: &TargetSkeleton) -> Result<(usize, f64), RetargetError> {
    let mapping = Mapping::new(bvh, map, target)?;
    let axes = axis_change(&map.up, target.up_axis);
    let up = Vec3::ith(target.up_axis, 1.0);
    let bones = [
        ("LeftUpLeg", "LeftLeg", -1.0),
        ("LeftLeg", "LeftFoot", -1.0),
        ("RightUpLeg", "RightLeg", -1.0),
        ("RightLeg", "RightFoot", -1.0),
        ("Hips", "Spine1", 1.0),
        ("LeftArm", "LeftForeArm", -1.0),
        ("LeftForeArm", "LeftHand", -1.0),
        ("RightArm", "RightForeArm", -1.0),
        ("RightForeArm", "RightHand", -1.0),
    ];
    let pairs: Vec<(usize, usize, f64)> = bones
        .iter()
        .filter_map(|(a, b, sign)| {
            let s = |n: &str| target.index(n).and_then(|t| mapping.source_of[t]);
            Some((s(a)?, s(b)?, *sign))
        })
        .collect();
    let mut best = (0, f64::INFINITY);
    for f in 0..bvh.frames() {
        let (_, pos) = bvh.world(f);
        let sum: f64 = pairs
            .iter()
            .map(|&(a, b, sign)| {
                let d = (axes * (pos[b] - pos[a])).try_normalize(1e-9).unwrap_or(up);
                (d.dot(&up) * sign).clamp(-1.0, 1.0).acos().to_degrees()
            })
            .sum();
        let mean = sum / pairs.len().max(1) as f64;
        if mean < best.1 {
            best = (f, mean);
        }
    }
    Ok(best)
}
