//! The glTF export read back by the `gltf` crate (an independent reader): the
//! skeleton's node transforms give the model's posed joints, glTF's skinning of
//! the exported mesh gives the model's posed vertices, and the animation holds
//! each frame's rotations.

use empose_body::gltf::{skinned_glb, top_influences, Animation, MAX_INFLUENCES};
use empose_body::{pose_body, BodyModel, Kinematics, Pose, Vec3};
use nalgebra::{Matrix4, UnitQuaternion, Vector4};
use rand::{Rng, SeedableRng};

fn random_pose(m: &BodyModel, rng: &mut rand::rngs::StdRng) -> Pose {
    let mut p = Pose::rest(m);
    for (j, r) in p.rotations.iter_mut().enumerate() {
        if m.articulated[j] {
            *r = Vec3::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
        }
    }
    p.trans = Vec3::new(0.3, -0.1, 1.2);
    p.betas = (0..m.shape_dims).map(|_| rng.random_range(-1.5..1.5)).collect();
    p
}

fn mat(m: [[f32; 4]; 4]) -> Matrix4<f64> {
    Matrix4::from_fn(|r, c| m[c][r] as f64)
}

/// World matrix of every node, by walking the scene from its roots.
fn world_matrices(doc: &gltf::Document) -> Vec<Matrix4<f64>> {
    let mut out = vec![Matrix4::identity(); doc.nodes().len()];
    fn walk(n: gltf::Node, parent: Matrix4<f64>, out: &mut [Matrix4<f64>]) {
        let w = parent * mat(n.transform().matrix());
        out[n.index()] = w;
        for c in n.children() {
            walk(c, w, out);
        }
    }
    for n in doc.default_scene().expect("a default scene").nodes() {
        walk(n, Matrix4::identity(), &mut out);
    }
    out
}

#[test]
fn skeleton_and_skin_read_back_give_the_posed_model() {
    let m = BodyModel::open_default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let pose = random_pose(&m, &mut rng);
    let bytes = skinned_glb(&m, &pose.betas, Some(&pose), None);
    let g = gltf::Gltf::from_slice(&bytes).expect("a readable glb");
    let blob = g.blob.as_deref().expect("a BIN chunk");
    let kin = Kinematics::new(&m, &pose);
    let worlds = world_matrices(&g.document);
    let skin = g.document.skins().next().expect("a skin");
    let joints: Vec<gltf::Node> = skin.joints().collect();
    assert_eq!(joints.len(), m.num_joints());
    for (j, node) in joints.iter().enumerate() {
        assert_eq!(node.name(), Some(m.joint_names[j].as_str()));
        let w = worlds[node.index()];
        let at = Vec3::new(w[(0, 3)], w[(1, 3)], w[(2, 3)]);
        assert!((at - kin.positions[j]).norm() < 1e-5, "joint {}: {at} against {}", m.joint_names[j], kin.positions[j]);
        let r = w.fixed_view::<3, 3>(0, 0).into_owned();
        assert!((r - kin.global[j]).abs().max() < 1e-5, "joint {} rotation", m.joint_names[j]);
    }

    // glTF skinning: v' = sum_i w_i (World_j IBM_j) v, with the file's own arrays.
    let reader_skin = skin.reader(|_| Some(blob));
    let ibm: Vec<Matrix4<f64>> = reader_skin.read_inverse_bind_matrices().expect("IBMs").map(mat).collect();
    let prim = g.document.meshes().next().unwrap().primitives().next().unwrap();
    let reader = prim.reader(|_| Some(blob));
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let js: Vec<[u16; 4]> = reader.read_joints(0).unwrap().into_u16().collect();
    let ws: Vec<[f32; 4]> = reader.read_weights(0).unwrap().into_f32().collect();
    let normals: Vec<[f32; 3]> = reader.read_normals().unwrap().collect();
    assert_eq!(positions.len(), m.num_vertices());
    let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
    assert_eq!(indices.len(), 3 * m.faces.len());
    let body = pose_body(&m, &pose);
    let mut worst_full: f64 = 0.0;
    for v in 0..m.num_vertices() {
        let rest = Vector4::new(positions[v][0] as f64, positions[v][1] as f64, positions[v][2] as f64, 1.0);
        let mut got = Vector4::zeros();
        for i in 0..MAX_INFLUENCES {
            let j = js[v][i] as usize;
            got += (worlds[joints[j].index()] * ibm[j] * rest) * ws[v][i] as f64;
        }
        let got = Vec3::new(got.x, got.y, got.z);
        // Against LBS with the same four weights: only f32 rounding may differ.
        let (tj, tw) = top_influences(&m.weights[v]);
        let rest3 = m.shaped_vertex(v, &pose.betas);
        let want: Vec3 = (0..MAX_INFLUENCES)
            .map(|i| (kin.global[tj[i] as usize] * rest3 + kin.offsets[tj[i] as usize]) * tw[i] as f64)
            .sum();
        assert!((got - want).norm() < 1e-4, "vertex {v}: {got} against {want}");
        worst_full = worst_full.max((got - body.vertices[v]).norm());
        let n = Vec3::new(normals[v][0] as f64, normals[v][1] as f64, normals[v][2] as f64);
        assert!((n.norm() - 1.0).abs() < 1e-5, "vertex {v}: normal not unit");
    }
    // The four-weight cut against the model's full weights, for this pose.
    assert!(worst_full < 0.01, "four weights move a vertex {worst_full} m from the model's skinning");
}

#[test]
fn animation_holds_every_frame() {
    let m = BodyModel::open_default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let poses: Vec<Pose> = (0..7).map(|_| random_pose(&m, &mut rng)).collect();
    let anim = Animation { name: "clip", poses: &poses, fps: 30.0 };
    let bytes = skinned_glb(&m, &poses[0].betas, None, Some(&anim));
    let g = gltf::Gltf::from_slice(&bytes).unwrap();
    let blob = g.blob.as_deref().unwrap();
    let a = g.document.animations().next().expect("an animation");
    assert_eq!(a.name(), Some("clip"));
    let joints = m.shaped_joints(&poses[0].betas);
    let mut rotated = 0;
    for ch in a.channels() {
        let node = ch.target().node();
        let j = m.joint(node.name().unwrap()).expect("a joint node");
        let r = ch.reader(|_| Some(blob));
        let times: Vec<f32> = r.read_inputs().unwrap().collect();
        assert_eq!(times.len(), poses.len());
        assert!((times[6] - 0.2).abs() < 1e-6);
        match r.read_outputs().unwrap() {
            gltf::animation::util::ReadOutputs::Rotations(q) => {
                rotated += 1;
                for (f, q) in q.into_f32().enumerate() {
                    let got = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                        q[3] as f64,
                        q[0] as f64,
                        q[1] as f64,
                        q[2] as f64,
                    ));
                    let want = UnitQuaternion::from_scaled_axis(poses[f].rotations[j]);
                    assert!(got.angle_to(&want) < 1e-5, "{} frame {f}", m.joint_names[j]);
                }
            }
            gltf::animation::util::ReadOutputs::Translations(t) => {
                for (f, t) in t.enumerate() {
                    let want = joints[j] + poses[f].trans;
                    let got = Vec3::new(t[0] as f64, t[1] as f64, t[2] as f64);
                    assert!((got - want).norm() < 1e-5, "root translation, frame {f}");
                }
            }
            _ => panic!("unexpected channel"),
        }
    }
    assert_eq!(rotated, m.articulated.iter().filter(|&&a| a).count() + usize::from(!m.articulated[m.order[0]]));
}

#[test]
fn influences_are_the_largest_four_summing_to_one() {
    let (j, w) = top_influences(&[(3, 0.1), (7, 0.4), (1, 0.05), (2, 0.3), (9, 0.15)]);
    assert_eq!(j, [7, 2, 9, 3]);
    assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-7);
    assert!((w[0] / w[1] - 4.0 / 3.0).abs() < 1e-5);
    let (j, w) = top_influences(&[(5, 1.0)]);
    assert_eq!((j, w), ([5, 0, 0, 0], [1.0, 0.0, 0.0, 0.0]));
}
