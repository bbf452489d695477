//! glTF 2.0 binary (`.glb`) export: the body model as a skinned mesh over its
//! skeleton, still or with a clip of poses as one animation. A glTF skin is
//! linear blend skinning, so a joint node's rest transform is the model's rest
//! offset to its parent, its rotation the pose's local rotation, and its inverse
//! bind matrix the translation by `-J_j(beta)`: glTF's skinning then gives back
//! the model's posed mesh (less its pose correctives, which glTF cannot hold,
//! and with at most four weights per vertex, the rest renormalised away).

use nalgebra::UnitQuaternion;
use serde_json::{json, Value};

use crate::mesh::incident_faces;
use crate::model::{BodyModel, UpAxis};
use crate::{Pose, Vec3};

/// A clip of poses to write as a glTF animation.
#[derive(Debug, Clone, Copy)]
pub struct Animation<'a> {
    /// The animation's name.
    pub name: &'a str,
    /// One pose per frame (their shape is ignored: the mesh has one shape).
    pub poses: &'a [Pose],
    /// Frames per second.
    pub fps: f64,
}

/// Influences per vertex a glTF skin holds in one `JOINTS_0`/`WEIGHTS_0` pair.
pub const MAX_INFLUENCES: usize = 4;

/// A vertex's skin weights cut to the [`MAX_INFLUENCES`] largest, renormalised
/// to sum to 1; unused slots are joint 0 with weight 0.
pub fn top_influences(weights: &[(u32, f64)]) -> ([u16; MAX_INFLUENCES], [f32; MAX_INFLUENCES]) {
    let mut w: Vec<(u32, f64)> = weights.iter().copied().filter(|&(_, x)| x > 0.0).collect();
    w.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    w.truncate(MAX_INFLUENCES);
    let sum: f64 = w.iter().map(|&(_, x)| x).sum();
    let (mut joints, mut out) = ([0u16; MAX_INFLUENCES], [0f32; MAX_INFLUENCES]);
    for (i, &(j, x)) in w.iter().enumerate() {
        joints[i] = j as u16;
        out[i] = (x / sum) as f32;
    }
    // Rounding to f32 can leave the sum a few ulps off 1; the largest weight takes the rest.
    let rest = 1.0 - out.iter().skip(1).sum::<f32>();
    out[0] = if w.is_empty() { 1.0 } else { rest };
    (joints, out)
}

/// The binary buffer and its views and accessors, built up together.
#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;

impl Builder {
    /// Appends one view of `bytes` and one accessor over it; the accessor's index.
    fn add(
        &mut self,
        bytes: &[u8],
        count: usize,
        component: u32,
        kind: &str,
        target: Option<u32>,
        extra: Value,
    ) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut view = json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() });
        if let Some(t) = target {
            view["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(view);
        let mut acc =
            json!({ "bufferView": self.views.len() - 1, "componentType": component, "count": count, "type": kind });
        if let (Value::Object(a), Value::Object(e)) = (&mut acc, extra) {
            a.extend(e);
        }
        self.accessors.push(acc);
        self.accessors.len() - 1
    }

    fn floats(&mut self, values: &[f32], kind: &str, width: usize, target: Option<u32>, bounds: bool) -> usize {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        let extra = if bounds {
            let (mut lo, mut hi) = (vec![f32::INFINITY; width], vec![f32::NEG_INFINITY; width]);
            for c in values.chunks(width) {
                for i in 0..width {
                    lo[i] = lo[i].min(c[i]);
                    hi[i] = hi[i].max(c[i]);
                }
            }
            json!({ "min": lo, "max": hi })
        } else {
            json!({})
        };
        self.add(&bytes, values.len() / width, FLOAT, kind, target, extra)
    }
}

fn flat(points: &[Vec3]) -> Vec<f32> {
    points.iter().flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]).collect()
}

/// glTF's quaternion order: x, y, z, w.
fn quat_xyzw(r: &Vec3) -> [f32; 4] {
    let q = UnitQuaternion::from_scaled_axis(*r);
    [q.i as f32, q.j as f32, q.k as f32, q.w as f32]
}

/// Unit vertex normals, each the area-weighted mean of its faces' (+Y where a vertex has none).
pub fn vertex_normals(vertices: &[Vec3], faces: &[[u32; 3]]) -> Vec<Vec3> {
    let incident = incident_faces(faces, vertices.len());
    incident
        .iter()
        .map(|fs| {
            let n: Vec3 = fs
                .iter()
                .map(|&f| {
                    let [a, b, c] = faces[f].map(|i| vertices[i as usize]);
                    (b - a).cross(&(c - a))
                })
                .sum();
            n.try_normalize(1e-20).unwrap_or_else(Vec3::y)
        })
        .collect()
}

/// The model at shape `betas` as a glTF binary: a skinned mesh, its skeleton
/// (one node per joint, named as the model's joints) posed at `pose` (rest when
/// `None`), and `animation` when given. A +Z-up model hangs under a node that
/// turns it to glTF's +Y up.
pub fn skinned_glb(model: &BodyModel, betas: &[f64], pose: Option<&Pose>, animation: Option<&Animation>) -> Vec<u8> {
    let nj = model.num_joints();
    let joints = model.shaped_joints(betas);
    let vertices: Vec<Vec3> = (0..model.num_vertices()).map(|v| model.shaped_vertex(v, betas)).collect();
    let normals = vertex_normals(&vertices, &model.faces);
    let mut b = Builder::default();
    let position = b.floats(&flat(&vertices), "VEC3", 3, Some(ARRAY_BUFFER), true);
    let normal = b.floats(&flat(&normals), "VEC3", 3, Some(ARRAY_BUFFER), false);
    let (mut joint_bytes, mut weights) = (Vec::new(), Vec::new());
    for w in &model.weights {
        let (j, x) = top_influences(w);
        joint_bytes.extend(j.iter().flat_map(|v| v.to_le_bytes()));
        weights.extend_from_slice(&x);
    }
    let joint_acc = b.add(&joint_bytes, model.num_vertices(), UNSIGNED_SHORT, "VEC4", Some(ARRAY_BUFFER), json!({}));
    let weight_acc = b.floats(&weights, "VEC4", 4, Some(ARRAY_BUFFER), false);
    let index_bytes: Vec<u8> = model.faces.iter().flatten().flat_map(|i| i.to_le_bytes()).collect();
    let indices =
        b.add(&index_bytes, model.faces.len() * 3, UNSIGNED_INT, "SCALAR", Some(ELEMENT_ARRAY_BUFFER), json!({}));
    // Column-major translation by -J_j.
    let ibm: Vec<f32> = joints
        .iter()
        .flat_map(|j| {
            let mut m = [0f32; 16];
            m[0] = 1.0;
            m[5] = 1.0;
            m[10] = 1.0;
            m[15] = 1.0;
            m[12] = -j.x as f32;
            m[13] = -j.y as f32;
            m[14] = -j.z as f32;
            m
        })
        .collect();
    let inverse_bind = b.floats(&ibm, "MAT4", 16, None, false);

    let root = model.order[0];
    let trans = pose.map_or_else(Vec3::zeros, |p| p.trans);
    let mut nodes: Vec<Value> = (0..nj)
        .map(|j| {
            let t = match model.parents[j] {
                Some(p) => joints[j] - joints[p],
                None => joints[j] + trans,
            };
            let mut node = json!({ "name": model.joint_names[j], "translation": [t.x as f32, t.y as f32, t.z as f32] });
            if let Some(p) = pose {
                node["rotation"] = json!(quat_xyzw(&p.rotations[j]));
            }
            let children: Vec<usize> = (0..nj).filter(|&c| model.parents[c] == Some(j)).collect();
            if !children.is_empty() {
                node["children"] = json!(children);
            }
            node
        })
        .collect();
    nodes.push(json!({ "name": "body", "mesh": 0, "skin": 0 }));
    let mut scene_nodes = vec![nj];
    match model.up_axis {
        UpAxis::Y => scene_nodes.push(root),
        UpAxis::Z => {
            let h = std::f32::consts::FRAC_1_SQRT_2;
            nodes.push(json!({ "name": "z-up to y-up", "rotation": [-h, 0.0, 0.0, h], "children": [root] }));
            scene_nodes.push(nodes.len() - 1);
        }
    }

    let mut doc = json!({
        "asset": { "version": "2.0", "generator": concat!("empose ", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [{ "name": model.id, "nodes": scene_nodes }],
        "nodes": nodes,
        "meshes": [{
            "name": model.id,
            "primitives": [{
                "attributes": { "POSITION": position, "NORMAL": normal, "JOINTS_0": joint_acc, "WEIGHTS_0": weight_acc },
                "indices": indices,
                "material": 0,
            }],
        }],
        "materials": [{
            "name": "skin",
            "pbrMetallicRoughness": { "baseColorFactor": [0.80, 0.62, 0.52, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.7 },
        }],
        "skins": [{ "name": "skeleton", "joints": (0..nj).collect::<Vec<_>>(), "inverseBindMatrices": inverse_bind, "skeleton": root }],
    });
    if let Some(a) = animation.filter(|a| !a.poses.is_empty()) {
        doc["animations"] = json!([animation_json(&mut b, model, &joints, a)]);
    }
    while !b.bin.len().is_multiple_of(4) {
        b.bin.push(0);
    }
    doc["buffers"] = json!([{ "byteLength": b.bin.len() }]);
    doc["bufferViews"] = json!(b.views);
    doc["accessors"] = json!(b.accessors);
    glb(&doc, b.bin)
}

fn animation_json(b: &mut Builder, model: &BodyModel, joints: &[Vec3], a: &Animation) -> Value {
    let times: Vec<f32> = (0..a.poses.len()).map(|f| (f as f64 / a.fps) as f32).collect();
    let input = b.floats(&times, "SCALAR", 1, None, true);
    let (mut samplers, mut channels) = (Vec::new(), Vec::new());
    let mut channel = |output: usize, node: usize, path: &str| {
        samplers.push(json!({ "input": input, "output": output, "interpolation": "LINEAR" }));
        channels.push(json!({ "sampler": samplers.len() - 1, "target": { "node": node, "path": path } }));
    };
    let root = model.order[0];
    let root_t: Vec<Vec3> = a.poses.iter().map(|p| joints[root] + p.trans).collect();
    let out = b.floats(&flat(&root_t), "VEC3", 3, None, false);
    channel(out, root, "translation");
    for j in (0..model.num_joints()).filter(|&j| model.articulated[j] || j == root) {
        // Neighbouring quaternions on one hemisphere, so that LINEAR (slerp) takes the short way.
        let mut prev = [0f32, 0.0, 0.0, 1.0];
        let q: Vec<f32> = a
            .poses
            .iter()
            .flat_map(|p| {
                let mut q = quat_xyzw(&p.rotations[j]);
                if q.iter().zip(&prev).map(|(a, b)| a * b).sum::<f32>() < 0.0 {
                    q = q.map(|v| -v);
                }
                prev = q;
                q
            })
            .collect();
        let out = b.floats(&q, "VEC4", 4, None, false);
        channel(out, j, "rotation");
    }
    json!({ "name": a.name, "samplers": samplers, "channels": channels })
}

/// The GLB container (the `gltf` crate's writer pads both chunks and sets the length).
fn glb(doc: &Value, bin: Vec<u8>) -> Vec<u8> {
    let json = serde_json::to_vec(doc).unwrap_or_default();
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header { magic: *b"glTF", version: 2, length: 0 },
        json: json.into(),
        bin: Some(bin.into()),
    };
    glb.to_vec().unwrap_or_default()
}
