//! Virtual sensors read off the posed mesh (paper Eq. 3-4) and the reverse-mode
//! derivative of their poses, through only the vertices they need.

use std::collections::HashMap;

use empose_body::mesh::incident_faces;
use empose_body::{BodyModel, Mat3, Pose, SubsetState, Vec3, VertexSubset};

use crate::placement::Placement;
use crate::{SensorError, SensorOffset, SensorReading};

/// One sensor's mesh neighbourhood, in subset-local vertex indices.
#[derive(Debug, Clone)]
struct SensorTopology {
    vertex: usize,
    neighbor: usize,
    /// This sensor's incident faces: `SensorRig::faces[faces.clone()]`.
    faces: std::ops::Range<usize>,
}

/// The sensors of a placement table bound to a body model: which vertices to pose
/// (each sensor vertex and its one-ring) and how to read a frame off them.
#[derive(Debug, Clone)]
pub struct SensorRig {
    /// Sensor names in input order.
    pub names: Vec<String>,
    /// Model vertex id of each sensor.
    pub vertices: Vec<usize>,
    /// Model vertex id of each sensor's edge neighbour.
    pub neighbors: Vec<usize>,
    subset: VertexSubset,
    sensors: Vec<SensorTopology>,
    /// The incident faces of all sensors back to back, in subset-local indices.
    faces: Vec<[usize; 3]>,
}

/// Reusable scratch for reading sensors and their gradients.
#[derive(Debug, Clone, Default)]
pub struct RigState {
    /// Posed subset (skeleton and vertices).
    pub body: SubsetState,
    /// Sensor poses without offsets (R~, p~), per sensor.
    pub raw: Vec<SensorReading>,
    /// Sensor poses with offsets (R_v, p_v), per sensor.
    pub readings: Vec<SensorReading>,
    pub(crate) grad_vertices: Vec<Vec3>,
    frames: Vec<Frame>,
    /// Unit normal of every face in `SensorRig::faces`, and the inverse length
    /// of its unnormalised normal.
    face_normals: Vec<(Vec3, f64)>,
    pub(crate) reading_grads: Vec<(Mat3, Vec3)>,
}

/// Intermediate values of Eq. 3 for one sensor: `n = m / |m|` (m the sum of unit
/// face normals), `y = u / |u|` with `u = n x e` (e the edge), `x = y x n`. `m`
/// and `u` carry `read` from one pass to the next; the rest is for the backward
/// pass.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Frame {
    m: Vec3,
    inv_m: f64,
    n: Vec3,
    e: Vec3,
    u: Vec3,
    inv_u: f64,
    y: Vec3,
}

/// Unnormalised face normal `(b - a) x (c - a)`.
#[inline]
fn face_cross(v: &[Vec3], f: &[usize; 3]) -> Vec3 {
    (v[f[1]] - v[f[0]]).cross(&(v[f[2]] - v[f[0]]))
}

/// `1 / |v|`, or 0 for a zero vector (whose direction is then taken as zero).
fn inverse_norm(v: &Vec3) -> f64 {
    let len = v.norm();
    if len > 0.0 {
        1.0 / len
    } else {
        0.0
    }
}

/// Backward of y = v / |v|: dL/dv from dL/dy, given `1 / |v|`.
fn normalize_backward(y: &Vec3, inv_len: f64, gy: &Vec3) -> Vec3 {
    (gy - y * y.dot(gy)) * inv_len
}

impl SensorRig {
    /// Binds a placement table to a body model, checking every vertex id.
    pub fn new(model: &BodyModel, placement: &Placement) -> Result<Self, SensorError> {
        if let Some(id) = &placement.model {
            if id != &model.id && !(id == "smpl" && model.id.starts_with("smpl")) {
                return Err(SensorError::Mismatch { table: id.clone(), model: model.id.clone() });
            }
        }
        let incident = incident_faces(&model.faces, model.num_vertices());
        let mut seen = std::collections::HashSet::new();
        let mut ids: Vec<usize> = Vec::new();
        let mut local: HashMap<usize, usize> = HashMap::new();
        let mut add = |v: usize, ids: &mut Vec<usize>| {
            *local.entry(v).or_insert_with(|| {
                ids.push(v);
                ids.len() - 1
            })
        };
        let mut sensors = Vec::new();
        let mut all_faces = Vec::new();
        let mut neighbors = Vec::new();
        for s in &placement.sensors {
            let bad = |message: String| SensorError::Sensor { name: s.name.clone(), message };
            if !seen.insert(s.name.clone()) {
                return Err(bad("appears twice in the table".into()));
            }
            if s.vertex >= model.num_vertices() {
                return Err(bad(format!(
                    "vertex {} out of range: the model has {} vertices",
                    s.vertex,
                    model.num_vertices()
                )));
            }
            let faces = &incident[s.vertex];
            if faces.is_empty() {
                return Err(bad(format!("vertex {} is not used by any face, so it has no normal", s.vertex)));
            }
            let ring: Vec<usize> = faces.iter().flat_map(|&f| model.faces[f].iter().map(|&v| v as usize)).collect();
            let neighbor = match s.neighbor {
                Some(n) if ring.contains(&n) && n != s.vertex => n,
                Some(n) => return Err(bad(format!("neighbor {n} does not share a face with vertex {}", s.vertex))),
                None => {
                    let f = model.faces[faces[0]];
                    let k = f.iter().position(|&v| v as usize == s.vertex).unwrap_or(0);
                    f[(k + 1) % 3] as usize
                }
            };
            let vertex = add(s.vertex, &mut ids);
            let nb = add(neighbor, &mut ids);
            let start = all_faces.len();
            // Each face turned (keeping its winding) to start at the sensor vertex,
            // so the backward pass can sum that vertex's gradient in a register.
            all_faces.extend(faces.iter().map(|&f| {
                let mut tri = model.faces[f];
                while tri[0] as usize != s.vertex {
                    tri.rotate_left(1);
                }
                tri.map(|v| add(v as usize, &mut ids))
            }));
            sensors.push(SensorTopology { vertex, neighbor: nb, faces: start..all_faces.len() });
            neighbors.push(neighbor);
        }
        Ok(Self {
            names: placement.names(),
            vertices: placement.sensors.iter().map(|s| s.vertex).collect(),
            neighbors,
            subset: VertexSubset::new(model, &ids),
            sensors,
            faces: all_faces,
        })
    }

    /// Number of sensors S.
    pub fn len(&self) -> usize {
        self.sensors.len()
    }

    /// Whether the rig has no sensors.
    pub fn is_empty(&self) -> bool {
        self.sensors.is_empty()
    }

    /// Number of mesh vertices posed per frame.
    pub fn posed_vertex_count(&self) -> usize {
        self.subset.len()
    }

    /// Sensor poses for `pose` (Eq. 3) with subject offsets applied (Eq. 4):
    /// `R_v = R~ R_off`, `p_v = p~ + R~ t_off`. Results land in `state.readings`.
    pub fn read(&self, model: &BodyModel, pose: &Pose, offsets: &[SensorOffset], state: &mut RigState) {
        self.subset.forward(model, pose, &mut state.body);
        let v = &state.body.vertices;
        // Eq. 3 in passes over all sensors rather than one sensor at a time: the
        // ~100 square roots and divisions are then independent of each other and
        // overlap in the pipeline instead of waiting on one another.
        state.face_normals.clear();
        state.face_normals.extend(self.faces.iter().map(|f| {
            let c = face_cross(v, f);
            let inv = inverse_norm(&c);
            (c * inv, inv)
        }));
        state.frames.clear();
        state.frames.extend(self.sensors.iter().map(|s| {
            let m = state.face_normals[s.faces.clone()].iter().fold(Vec3::zeros(), |m, (unit, _)| m + unit);
            Frame { m, inv_m: inverse_norm(&m), e: v[s.neighbor] - v[s.vertex], ..Frame::default() }
        }));
        for f in &mut state.frames {
            f.n = f.m * f.inv_m;
            f.u = f.n.cross(&f.e);
            f.inv_u = inverse_norm(&f.u);
        }
        state.raw.clear();
        state.readings.clear();
        for (i, (s, f)) in self.sensors.iter().zip(&mut state.frames).enumerate() {
            f.y = f.u * f.inv_u;
            let x = f.y.cross(&f.n);
            let raw = SensorReading { position: v[s.vertex], rotation: Mat3::from_columns(&[x, f.y, f.n]) };
            state.readings.push(offsets.get(i).map_or(raw, |off| off.apply(&raw)));
            state.raw.push(raw);
        }
    }

    /// Reads sensors for many frames in parallel (one offset set for all).
    pub fn read_batch(&self, model: &BodyModel, poses: &[Pose], offsets: &[SensorOffset]) -> Vec<Vec<SensorReading>> {
        use rayon::prelude::*;
        poses
            .par_iter()
            .map_init(RigState::default, |st, p| {
                self.read(model, p, offsets, st);
                st.readings.clone()
            })
            .collect()
    }

    /// Reverse mode of [`Self::read`]: from dL/dR_v and dL/dp_v per sensor to
    /// dL/dOmega. Call right after `read` with the same arguments (it reuses the
    /// frames `read` left in `state`).
    pub fn backward(
        &self,
        model: &BodyModel,
        pose: &Pose,
        offsets: &[SensorOffset],
        grad_readings: &[(Mat3, Vec3)],
        state: &mut RigState,
        grad: &mut empose_body::PoseGradient,
    ) {
        state.grad_vertices.clear();
        state.grad_vertices.resize(self.subset.len(), Vec3::zeros());
        for (i, s) in self.sensors.iter().enumerate() {
            let (g_rot, g_pos) = grad_readings[i];
            if g_rot == Mat3::zeros() && g_pos == Vec3::zeros() {
                continue;
            }
            // Eq. 4: R_v = R~ R_off, p_v = p~ + R~ t_off
            let g_raw_rot = match offsets.get(i) {
                Some(off) => g_rot * off.rotation.transpose() + g_pos * off.translation.transpose(),
                None => g_rot,
            };
            let v = &state.body.vertices;
            let f = state.frames[i];
            let gv = &mut state.grad_vertices;
            let (gx, gy0, gn0) =
                (g_raw_rot.column(0).into_owned(), g_raw_rot.column(1).into_owned(), g_raw_rot.column(2).into_owned());
            // x = y x n
            let gy = gy0 + f.n.cross(&gx);
            let mut gn = gn0 + gx.cross(&f.y);
            // y = u / |u|, u = n x e, e = v_neighbor - v_sensor
            let gu = normalize_backward(&f.y, f.inv_u, &gy);
            gn += f.e.cross(&gu);
            let ge = gu.cross(&f.n);
            gv[s.neighbor] += ge;
            let mut g_sensor_vertex = g_pos - ge;
            // n = m / |m|, m = sum_f c_f / |c_f|, c_f = (b - a) x (c - a), a = v_sensor
            let gm = normalize_backward(&f.n, f.inv_m, &gn);
            let a = v[s.vertex];
            for (tri, (unit, inv)) in self.faces[s.faces.clone()].iter().zip(&state.face_normals[s.faces.clone()]) {
                let gc = normalize_backward(unit, *inv, &gm);
                let (p, q) = (v[tri[1]] - a, v[tri[2]] - a);
                let gp = q.cross(&gc);
                let gq = gc.cross(&p);
                g_sensor_vertex -= gp + gq;
                gv[tri[1]] += gp;
                gv[tri[2]] += gq;
            }
            gv[s.vertex] += g_sensor_vertex;
        }
        let RigState { body, grad_vertices, .. } = state;
        self.subset.backward(model, Some(&pose.rotations), body, grad_vertices, grad);
    }
}
