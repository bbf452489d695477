//! Poses out as the VMC protocol (Virtual Motion Capture over OSC, the
//! convention VTuber and avatar apps read): per pose one OSC bundle of
//! `/VMC/Ext/Root/Pos`, one `/VMC/Ext/Bone/Pos` per Unity humanoid bone, `/VMC/Ext/OK`
//! and `/VMC/Ext/T`. A receiver sets each bone's local rotation on an avatar
//! whose T-pose has every bone unrotated (as VRM's normalised bones), in Unity's
//! left-handed, +Y-up, +Z-forward coordinates. So a bone's VMC rotation is its
//! rotation away from the model's own T-pose, `U_k = G_k T_k^-1` (`G` the posed
//! global rotation, `T` the T-posed one), taken relative to its Unity parent
//! and mirrored in x (right-handed to left-handed: `M U M`, `M = diag(-1, 1, 1)`).
//! A model joint without a Unity bone (a second neck joint, the fingers) lends
//! its rotation to the next mapped bone below it.

use std::net::{SocketAddr, UdpSocket};

use empose_body::{BodyModel, Kinematics, Mat3, Pose, UpAxis, Vec3};
use nalgebra::{Rotation3, UnitQuaternion};
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};

/// Model joint name to Unity `HumanBodyBones` name, for the open model (CMU names) and SMPL.
pub const UNITY_BONES: &[(&str, &str)] = &[
    ("Hips", "Hips"),
    ("LeftUpLeg", "LeftUpperLeg"),
    ("LeftLeg", "LeftLowerLeg"),
    ("LeftFoot", "LeftFoot"),
    ("LeftToeBase", "LeftToes"),
    ("RightUpLeg", "RightUpperLeg"),
    ("RightLeg", "RightLowerLeg"),
    ("RightFoot", "RightFoot"),
    ("RightToeBase", "RightToes"),
    ("LowerBack", "Spine"),
    ("Spine", "Chest"),
    ("Spine1", "UpperChest"),
    ("Neck", "Neck"),
    ("Head", "Head"),
    ("LeftShoulder", "LeftShoulder"),
    ("LeftArm", "LeftUpperArm"),
    ("LeftForeArm", "LeftLowerArm"),
    ("LeftHand", "LeftHand"),
    ("RightShoulder", "RightShoulder"),
    ("RightArm", "RightUpperArm"),
    ("RightForeArm", "RightLowerArm"),
    ("RightHand", "RightHand"),
    ("pelvis", "Hips"),
    ("left_hip", "LeftUpperLeg"),
    ("left_knee", "LeftLowerLeg"),
    ("left_ankle", "LeftFoot"),
    ("left_foot", "LeftToes"),
    ("right_hip", "RightUpperLeg"),
    ("right_knee", "RightLowerLeg"),
    ("right_ankle", "RightFoot"),
    ("right_foot", "RightToes"),
    ("spine1", "Spine"),
    ("spine2", "Chest"),
    ("spine3", "UpperChest"),
    ("neck", "Neck"),
    ("head", "Head"),
    ("left_collar", "LeftShoulder"),
    ("left_shoulder", "LeftUpperArm"),
    ("left_elbow", "LeftLowerArm"),
    ("left_wrist", "LeftHand"),
    ("right_collar", "RightShoulder"),
    ("right_shoulder", "RightUpperArm"),
    ("right_elbow", "RightLowerArm"),
    ("right_wrist", "RightHand"),
];

/// One Unity bone of the model.
#[derive(Debug, Clone)]
pub struct VmcBone {
    /// Unity's name.
    pub name: &'static str,
    /// The model joint it follows.
    pub joint: usize,
    /// Its Unity parent, an index into the rig's bones (`None` for Hips).
    pub parent: Option<usize>,
    /// Its offset from the parent in the T-pose, Unity coordinates (for Hips: unused).
    pub offset: Vec3,
}

/// A bone as sent: Unity local position and rotation (x, y, z, w), left-handed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoneTransform {
    /// Local position, metres.
    pub position: [f32; 3],
    /// Local rotation, quaternion x, y, z, w.
    pub rotation: [f32; 4],
}

/// The model's joints mapped onto Unity's humanoid bones, with its T-pose.
#[derive(Debug, Clone)]
pub struct VmcRig {
    /// Bones, every parent before its children.
    pub bones: Vec<VmcBone>,
    /// Model coordinates to a right-handed +Y-up frame where the body faces +Z.
    to_upright: Mat3,
    /// T-pose global rotation of each model joint.
    tpose: Vec<Mat3>,
}

const MIRROR: Mat3 = Mat3::new(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);

impl VmcRig {
    /// The rig of `model` at shape `betas`; an error when it has no Hips (pelvis) joint.
    pub fn new(model: &BodyModel, betas: &[f64]) -> Result<Self, String> {
        let unity = |j: usize| UNITY_BONES.iter().find(|(m, _)| *m == model.joint_names[j]).map(|(_, u)| *u);
        let root = model.order[0];
        if unity(root) != Some("Hips") {
            return Err(format!("VMC: the model's root joint '{}' has no Unity bone", model.joint_names[root]));
        }
        let rest = Pose::rest(model).rotations;
        let pose = Pose::from_parts(model, model.tpose.as_deref().unwrap_or(&rest), Vec3::zeros(), betas);
        let t = Kinematics::new(model, &pose);
        let to_upright = upright(model, &t);
        let mut bones: Vec<VmcBone> = Vec::new();
        for &j in &model.order {
            let Some(name) = unity(j) else { continue };
            let mut up = model.parents[j];
            let parent = loop {
                match up {
                    None => break None,
                    Some(p) => match bones.iter().position(|b| b.joint == p) {
                        Some(i) => break Some(i),
                        None => up = model.parents[p],
                    },
                }
            };
            // The T-pose offset: joints between the two (fixed ones, a second neck joint) count
            // at their T-pose rotations, where the estimator holds the fixed ones (`Pose::base`).
            let offset = parent.map_or_else(Vec3::zeros, |p| {
                let pj = bones[p].joint;
                MIRROR * to_upright * (t.positions[j] - t.positions[pj])
            });
            bones.push(VmcBone { name, joint: j, parent, offset });
        }
        Ok(Self { bones, to_upright, tpose: t.global })
    }

    /// Each bone's local transform for a posed body (`kin` of the pose), in bone order.
    pub fn transforms(&self, kin: &Kinematics) -> Vec<BoneTransform> {
        let c = MIRROR * self.to_upright;
        // U_k in Unity coordinates: M C G_k T_k^T C^T M.
        let unity: Vec<Mat3> = self
            .bones
            .iter()
            .map(|b| c * kin.global[b.joint] * self.tpose[b.joint].transpose() * c.transpose())
            .collect();
        self.bones
            .iter()
            .enumerate()
            .map(|(i, b)| {
                let (local, position) = match b.parent {
                    Some(p) => (unity[p].transpose() * unity[i], b.offset),
                    None => (unity[i], c * kin.positions[b.joint]),
                };
                let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(local));
                BoneTransform {
                    position: [position.x as f32, position.y as f32, position.z as f32],
                    rotation: [q.i as f32, q.j as f32, q.k as f32, q.w as f32],
                }
            })
            .collect()
    }

    /// The OSC bundle of one pose, `time` seconds since the stream began.
    pub fn bundle(&self, kin: &Kinematics, time: f32) -> OscPacket {
        let msg = |addr: &str, args: Vec<OscType>| OscPacket::Message(OscMessage { addr: addr.to_string(), args });
        let pos_rot = |name: &str, t: &BoneTransform| {
            let mut args = vec![OscType::String(name.to_string())];
            args.extend(t.position.iter().chain(&t.rotation).map(|&v| OscType::Float(v)));
            args
        };
        let identity = BoneTransform { position: [0.0; 3], rotation: [0.0, 0.0, 0.0, 1.0] };
        let mut content = vec![msg("/VMC/Ext/Root/Pos", pos_rot("root", &identity))];
        for (b, t) in self.bones.iter().zip(self.transforms(kin)) {
            content.push(msg("/VMC/Ext/Bone/Pos", pos_rot(b.name, &t)));
        }
        content.push(msg("/VMC/Ext/OK", vec![OscType::Int(1)]));
        content.push(msg("/VMC/Ext/T", vec![OscType::Float(time)]));
        // Timetag 1: "immediately".
        OscPacket::Bundle(OscBundle { timetag: OscTime { seconds: 0, fractional: 1 }, content })
    }
}

/// The rotation from model coordinates to +Y up with the body facing +Z: the up
/// axis turned to +Y, then a turn about it so that the T-posed left hand lies
/// on +X (a body facing +Z has its left on +X in right-handed coordinates).
fn upright(model: &BodyModel, tpose: &Kinematics) -> Mat3 {
    let up = match model.up_axis {
        UpAxis::Y => Mat3::identity(),
        UpAxis::Z => Mat3::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0),
    };
    let side = |names: [&str; 2]| names.iter().find_map(|n| model.joint(n)).map(|j| up * tpose.positions[j]);
    match (side(["LeftHand", "left_wrist"]), side(["RightHand", "right_wrist"])) {
        (Some(l), Some(r)) if l.x - r.x < 0.0 => Mat3::new(-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0) * up,
        _ => up,
    }
}

/// Sends a rig's bundles over UDP without ever blocking the estimator.
#[derive(Debug)]
pub struct VmcSender {
    rig: VmcRig,
    socket: UdpSocket,
    to: SocketAddr,
    /// Bundles sent.
    pub sent: u64,
    /// Bundles the socket refused (full send buffer, no route).
    pub dropped: u64,
}

impl VmcSender {
    /// A sender from a free local port to `to`.
    pub fn new(rig: VmcRig, to: SocketAddr) -> Result<Self, String> {
        let local: SocketAddr =
            if to.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }.parse().map_err(|e| format!("{e}"))?;
        let socket = UdpSocket::bind(local).map_err(|e| format!("VMC socket: {e}"))?;
        socket.set_nonblocking(true).map_err(|e| format!("VMC socket: {e}"))?;
        Ok(Self { rig, socket, to, sent: 0, dropped: 0 })
    }

    /// Sends one pose.
    pub fn send(&mut self, kin: &Kinematics, time: f32) {
        let sent = rosc::encoder::encode(&self.rig.bundle(kin, time))
            .ok()
            .and_then(|bytes| self.socket.send_to(&bytes, self.to).ok());
        match sent {
            Some(_) => self.sent += 1,
            None => self.dropped += 1,
        }
    }
}
