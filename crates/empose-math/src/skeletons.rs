//! Joint names of the SMPL family, in their kinematic-tree order.

/// SMPL's 24 joints.
pub const SMPL_JOINT_NAMES: [&str; 24] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
];

/// SMPL-H's 52 joints: SMPL's first 22, then 15 per hand (left, then right).
pub fn smplh_joint_names() -> Vec<String> {
    let mut names: Vec<String> = SMPL_JOINT_NAMES[..22].iter().map(|s| s.to_string()).collect();
    for side in ["left", "right"] {
        for finger in ["index", "middle", "pinky", "ring", "thumb"] {
            for k in 1..=3 {
                names.push(format!("{side}_{finger}{k}"));
            }
        }
    }
    names
}
