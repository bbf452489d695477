//! VMC's bones: the model's T-pose sends every bone unrotated; composing the
//! sent local transforms down Unity's hierarchy lands every bone on the model's
//! posed joint, mirrored into Unity's left-handed frame; and the body faces
//! Unity's +Z with its left hand on -X.

use empose_body::{BodyModel, Kinematics, Pose, Vec3};
use empose_stream::vmc::{BoneTransform, VmcRig, UNITY_BONES};
use nalgebra::{Quaternion, UnitQuaternion};
use rand::{Rng, SeedableRng};

fn tpose(m: &BodyModel) -> Pose {
    let mut p = Pose::rest(m);
    p.rotations.copy_from_slice(m.tpose.as_ref().expect("the open model has a T-pose"));
    p
}

fn quat(t: &BoneTransform) -> UnitQuaternion<f64> {
    let r = t.rotation.map(f64::from);
    UnitQuaternion::from_quaternion(Quaternion::new(r[3], r[0], r[1], r[2]))
}

/// World position and rotation of every bone, Unity's way: parent * (local position, local rotation).
fn forward(rig: &VmcRig, ts: &[BoneTransform]) -> Vec<(Vec3, UnitQuaternion<f64>)> {
    let mut out: Vec<(Vec3, UnitQuaternion<f64>)> = Vec::new();
    for (b, t) in rig.bones.iter().zip(ts) {
        let p = Vec3::new(t.position[0] as f64, t.position[1] as f64, t.position[2] as f64);
        out.push(match b.parent {
            None => (p, quat(t)),
            Some(i) => (out[i].0 + out[i].1 * p, out[i].1 * quat(t)),
        });
    }
    out
}

fn unity_of(rig: &VmcRig, name: &str) -> usize {
    rig.bones.iter().position(|b| b.name == name).unwrap_or_else(|| panic!("no bone {name}"))
}

#[test]
fn the_open_model_maps_onto_unity_bones() {
    let m = BodyModel::open_default();
    let rig = VmcRig::new(&m, &[]).unwrap();
    assert_eq!(rig.bones.len(), 22, "{:?}", rig.bones.iter().map(|b| b.name).collect::<Vec<_>>());
    let parent = |n: &str| rig.bones[unity_of(&rig, n)].parent.map(|p| rig.bones[p].name);
    for (child, want) in [
        ("Hips", None),
        ("Spine", Some("Hips")),
        ("UpperChest", Some("Chest")),
        ("Neck", Some("UpperChest")),
        ("Head", Some("Neck")),
        ("LeftShoulder", Some("UpperChest")),
        ("LeftUpperArm", Some("LeftShoulder")),
        ("LeftUpperLeg", Some("Hips")),
        ("RightToes", Some("RightFoot")),
    ] {
        assert_eq!(parent(child), want, "{child}");
    }
    assert!(UNITY_BONES.iter().filter(|(j, _)| m.joint(j).is_some()).count() == 22);
}

#[test]
fn the_t_pose_sends_unrotated_bones_facing_plus_z() {
    let m = BodyModel::open_default();
    let rig = VmcRig::new(&m, &[]).unwrap();
    let kin = Kinematics::new(&m, &tpose(&m));
    let ts = rig.transforms(&kin);
    for (b, t) in rig.bones.iter().zip(&ts) {
        assert!(quat(t).angle() < 1e-5, "{}: rotated {} rad in the T-pose", b.name, quat(t).angle());
    }
    let world = forward(&rig, &ts);
    let at = |n: &str| world[unity_of(&rig, n)].0;
    // Left-handed Unity: the avatar looks along +Z, its left hand on -X, toes ahead of the ankles.
    assert!(at("LeftHand").x < -0.5 && at("RightHand").x > 0.5, "{} {}", at("LeftHand"), at("RightHand"));
    assert!(at("LeftToes").z > at("LeftFoot").z + 0.05 && at("RightToes").z > at("RightFoot").z + 0.05);
    assert!(at("Head").y > at("Hips").y + 0.4);
    // Arms straight out: the T-pose's hands level with the shoulders.
    assert!((at("LeftHand").y - at("LeftUpperArm").y).abs() < 0.05);
}

#[test]
fn composed_bones_land_on_the_mirrored_posed_joints() {
    let m = BodyModel::open_default();
    let rig = VmcRig::new(&m, &[0.5, -1.0]).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let mapped: Vec<usize> = rig.bones.iter().map(|b| b.joint).collect();
    for _ in 0..5 {
        // A joint without a Unity bone between two that have one folds into its parent;
        // positions only match when it stays at its T-pose, where the estimator holds the fixed ones.
        let mut pose = tpose(&m);
        pose.betas[0] = 0.5;
        pose.betas[1] = -1.0;
        for j in 0..m.num_joints() {
            if m.articulated[j] && mapped.contains(&j) {
                pose.rotations[j] =
                    Vec3::new(rng.random_range(-0.7..0.7), rng.random_range(-0.7..0.7), rng.random_range(-0.7..0.7));
            }
        }
        pose.trans = Vec3::new(0.4, 0.05, -1.1);
        let kin = Kinematics::new(&m, &pose);
        let world = forward(&rig, &rig.transforms(&kin));
        for (b, (p, _)) in rig.bones.iter().zip(&world) {
            let x = kin.positions[b.joint];
            let want = Vec3::new(-x.x, x.y, x.z);
            assert!((p - want).norm() < 1e-5, "{}: {p} against {want}", b.name);
        }
    }
}

#[test]
fn a_bundle_decodes_as_vmc() {
    let m = BodyModel::open_default();
    let rig = VmcRig::new(&m, &[]).unwrap();
    let kin = Kinematics::new(&m, &tpose(&m));
    let bytes = rosc::encoder::encode(&rig.bundle(&kin, 1.5)).unwrap();
    let (_, packet) = rosc::decoder::decode_udp(&bytes).unwrap();
    let rosc::OscPacket::Bundle(b) = packet else { panic!("not a bundle") };
    let addrs: Vec<&str> = b
        .content
        .iter()
        .map(|p| match p {
            rosc::OscPacket::Message(m) => m.addr.as_str(),
            _ => panic!("nested bundle"),
        })
        .collect();
    assert_eq!(addrs[0], "/VMC/Ext/Root/Pos");
    assert_eq!(addrs.iter().filter(|a| **a == "/VMC/Ext/Bone/Pos").count(), 22);
    assert_eq!(&addrs[addrs.len() - 2..], ["/VMC/Ext/OK", "/VMC/Ext/T"]);
    let rosc::OscPacket::Message(hips) = &b.content[1] else { unreachable!() };
    assert_eq!(hips.args[0], rosc::OscType::String("Hips".into()));
    assert_eq!(hips.args.len(), 8);
}
