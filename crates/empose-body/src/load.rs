//! Reading and validating SMPL-layout body-model files.
//!
//! Keys (SMPL layout): `v_template` (V, 3), `shapedirs` (V, 3, B), `posedirs`
//! (V, 3, 9 (J-1)) optional, `J_regressor` (J, V) dense or as CSR triplets
//! `J_regressor_data` / `J_regressor_indices` / `J_regressor_indptr`, `weights`
//! (V, J), `kintree_table` (2, J), `f` (F, 3). Extensions: `joint_names` (J,),
//! `J_template` (J, 3) + `J_shapedirs` (J, 3, B) instead of a regressor,
//! `articulated` (J,), `up_axis` ("y" | "z"), `model_id`, `rest_pose`, `tpose` (J, 3).

use crate::shape::ShapeSpace;
use empose_npz::NpzReader;

use crate::model::{BodyModel, ModelError, UpAxis, SMPL_JOINT_NAMES};
use crate::Vec3;
use empose_math::vec3s;

/// Reads and validates a body model from an open archive.
pub(crate) fn from_reader(mut r: NpzReader) -> Result<BodyModel, ModelError> {
    let path = r.path().display().to_string();

    let vt = r.require_floats("v_template")?;
    r.check_shape("v_template", &vt.shape, &[None, Some(3)])?;
    bounded(&r, "v_template", &vt.data)?;
    let nv = vt.shape[0];
    if nv == 0 {
        return Err(r.invalid("v_template", "no vertices").into());
    }

    let kt = r.require_ints("kintree_table")?;
    r.check_shape("kintree_table", &kt.shape, &[Some(2), None])?;
    let nj = kt.shape[1];
    let parents = parse_tree(&kt.data, nj).map_err(|message| ModelError::Tree { path: path.clone(), message })?;
    let order = empose_math::chain::topological_order(&parents);

    let sd = r.require_floats("shapedirs")?;
    r.check_shape("shapedirs", &sd.shape, &[Some(nv), Some(3), None])?;
    bounded(&r, "shapedirs", &sd.data)?;
    let shape_dims = sd.shape[2];

    let posedirs = match r.floats("posedirs")? {
        Some(p) => {
            r.check_shape("posedirs", &p.shape, &[Some(nv), Some(3), Some(9 * (nj - 1))])?;
            bounded(&r, "posedirs", &p.data)?;
            Some(p.data)
        }
        None => None,
    };

    let w = r.require_floats("weights")?;
    r.check_shape("weights", &w.shape, &[Some(nv), Some(nj)])?;
    let weights = sparse_weights(&r, &w.data, nv, nj)?;

    let faces = faces(&mut r, nv)?;

    let (j_template, joint_shapedirs) = joints(&mut r, &vt.data, &sd.data, nv, nj, shape_dims)?;

    let Metadata { joint_names, articulated, up_axis, id, rest_pose, tpose } = metadata(&mut r, nj)?;

    Ok(BodyModel {
        id,
        joint_names,
        parents,
        order,
        articulated,
        v_template: vec3s(&vt.data),
        shapedirs: sd.data,
        posedirs,
        joint_space: ShapeSpace::new(
            j_template.iter().zip(joint_shapedirs.chunks_exact(3 * shape_dims.max(1))).map(|(t, d)| (*t, d)),
            shape_dims,
        ),
        j_template,
        joint_shapedirs,
        weights,
        faces,
        shape_dims,
        up_axis,
        rest_pose,
        tpose,
    })
}

/// The triangles (`f`), each vertex index within the `nv` vertices.
fn faces(r: &mut NpzReader, nv: usize) -> Result<Vec<[u32; 3]>, ModelError> {
    let f = r.require_ints("f")?;
    r.check_shape("f", &f.shape, &[None, Some(3)])?;
    if let Some((i, &bad)) = f.data.iter().enumerate().find(|(_, &i)| i < 0 || i as usize >= nv) {
        return Err(r
            .invalid("f", format!("face {} refers to vertex {bad}, but there are {nv} vertices", i / 3))
            .into());
    }
    Ok(f.data.chunks_exact(3).map(|c| [c[0] as u32, c[1] as u32, c[2] as u32]).collect())
}

/// What a body-model file says beside its arrays: joint names, the articulated
/// mask, up axis, id, rest-pose name and T-pose; SMPL and SMPL-H defaults by
/// joint count.
struct Metadata {
    joint_names: Vec<String>,
    articulated: Vec<bool>,
    up_axis: UpAxis,
    id: String,
    rest_pose: Option<String>,
    tpose: Option<Vec<Vec3>>,
}

fn metadata(r: &mut NpzReader, nj: usize) -> Result<Metadata, ModelError> {
    let joint_names = match r.strings("joint_names")? {
        Some(a) => {
            r.check_shape("joint_names", &a.shape, &[Some(nj)])?;
            a.data
        }
        None if nj == 24 => SMPL_JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        None if nj == 52 => empose_math::skeletons::smplh_joint_names(),
        None => (0..nj).map(|j| format!("joint_{j}")).collect(),
    };
    let articulated = match r.bools("articulated")? {
        Some(a) => {
            r.check_shape("articulated", &a.shape, &[Some(nj)])?;
            a.data
        }
        None => vec![true; nj],
    };
    let up_axis = match r.string("up_axis")?.as_deref() {
        None | Some("y") | Some("Y") => UpAxis::Y,
        Some("z") | Some("Z") => UpAxis::Z,
        Some(other) => return Err(r.invalid("up_axis", format!("'{other}', expected \"y\" or \"z\"")).into()),
    };
    let id = match r.string("model_id")? {
        Some(id) => id,
        None if nj == 24 => "smpl".into(),
        None if nj == 52 => "smplh".into(),
        None => r.path().file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "body".into()),
    };
    let rest_pose = r.string("rest_pose")?;
    let tpose = match r.floats("tpose")? {
        Some(t) => {
            r.check_shape("tpose", &t.shape, &[Some(nj), Some(3)])?;
            bounded(r, "tpose", &t.data)?;
            Some(vec3s(&t.data))
        }
        None => None,
    };
    Ok(Metadata { joint_names, articulated, up_axis, id, rest_pose, tpose })
}

/// Parents from a kintree table; the root's parent is negative, >= J, or 2^32-1.
fn parse_tree(table: &[i64], nj: usize) -> Result<Vec<Option<usize>>, String> {
    if nj == 0 {
        return Err("no joints".into());
    }
    let (par, ids) = table.split_at(nj);
    if ids.iter().enumerate().any(|(i, &id)| id != i as i64) {
        return Err(format!("row 1 must list joints 0..{} in order, found {:?}", nj - 1, &ids[..ids.len().min(8)]));
    }
    let parents: Vec<Option<usize>> =
        par.iter().map(|&p| if p < 0 || p as usize >= nj { None } else { Some(p as usize) }).collect();
    let roots: Vec<usize> = (0..nj).filter(|&j| parents[j].is_none()).collect();
    if roots.len() != 1 {
        return Err(format!("expected exactly one root (parent -1 or 4294967295), found {} ({roots:?})", roots.len()));
    }
    for start in 0..nj {
        let mut j = start;
        for _ in 0..=nj {
            match parents[j] {
                None => break,
                Some(p) if p == start => return Err(format!("joint {start} is its own ancestor (a cycle)")),
                Some(p) => j = p,
            }
        }
    }
    Ok(parents)
}

/// Largest magnitude of any coordinate, blend-shape or regressor entry: a body
/// model in metres (or even millimetres) stays far inside it, and what is
/// inside it poses and skins to finite vertices.
const MAX_MAGNITUDE: f64 = 1e4;

fn bounded(r: &NpzReader, key: &str, data: &[f64]) -> Result<(), ModelError> {
    Ok(r.check_within(key, data, MAX_MAGNITUDE, "a body model's values")?)
}

fn sparse_weights(r: &NpzReader, w: &[f64], nv: usize, nj: usize) -> Result<Vec<Vec<(u32, f64)>>, ModelError> {
    let mut out = Vec::with_capacity(nv);
    for v in 0..nv {
        let row = &w[v * nj..(v + 1) * nj];
        if let Some(j) = row.iter().position(|&x| x < 0.0) {
            return Err(r.invalid("weights", format!("vertex {v} has negative weight {} on joint {j}", row[j])).into());
        }
        let sum: f64 = row.iter().sum();
        if (sum - 1.0).abs() > 1e-2 {
            return Err(r.invalid("weights", format!("weights of vertex {v} sum to {sum}, expected 1")).into());
        }
        // Tiny weights are numerical dust from the exporters; they cost time, not accuracy.
        let mut entries: Vec<(u32, f64)> =
            row.iter().enumerate().filter(|(_, &x)| x > 1e-6).map(|(j, &x)| (j as u32, x)).collect();
        let kept: f64 = entries.iter().map(|e| e.1).sum();
        for e in &mut entries {
            e.1 /= kept;
        }
        out.push(entries);
    }
    Ok(out)
}

/// Rest joints and their shape basis: from `J_template`/`J_shapedirs` if present,
/// else regressed (`J = R v_template`, `J_dirs = R shapedirs`).
fn joints(
    r: &mut NpzReader,
    vt: &[f64],
    sd: &[f64],
    nv: usize,
    nj: usize,
    b: usize,
) -> Result<(Vec<Vec3>, Vec<f64>), ModelError> {
    if let Some(jt) = r.floats("J_template")? {
        r.check_shape("J_template", &jt.shape, &[Some(nj), Some(3)])?;
        bounded(r, "J_template", &jt.data)?;
        let jd = r.require_floats("J_shapedirs")?;
        r.check_shape("J_shapedirs", &jd.shape, &[Some(nj), Some(3), Some(b)])?;
        bounded(r, "J_shapedirs", &jd.data)?;
        return Ok((vec3s(&jt.data), jd.data));
    }
    // Regressor rows as sparse (vertex, weight) lists.
    let rows: Vec<Vec<(usize, f64)>> = if let Some(dense) = r.floats("J_regressor")? {
        r.check_shape("J_regressor", &dense.shape, &[Some(nj), Some(nv)])?;
        bounded(r, "J_regressor", &dense.data)?;
        (0..nj)
            .map(|j| {
                dense.data[j * nv..(j + 1) * nv]
                    .iter()
                    .enumerate()
                    .filter(|(_, &x)| x != 0.0)
                    .map(|(v, &x)| (v, x))
                    .collect()
            })
            .collect()
    } else if r.has("J_regressor_data") {
        let data = r.require_floats("J_regressor_data")?;
        bounded(r, "J_regressor_data", &data.data)?;
        let indices = r.require_ints("J_regressor_indices")?;
        let indptr = r.require_ints("J_regressor_indptr")?;
        r.check_shape("J_regressor_indptr", &indptr.shape, &[Some(nj + 1)])?;
        r.check_shape("J_regressor_indices", &indices.shape, &[Some(data.data.len())])?;
        let mut rows = Vec::with_capacity(nj);
        for j in 0..nj {
            let (a, z) = (indptr.data[j], indptr.data[j + 1]);
            if a < 0 || z < a || z as usize > data.data.len() {
                return Err(r
                    .invalid("J_regressor_indptr", format!("row {j} spans {a}..{z}, outside 0..{}", data.data.len()))
                    .into());
            }
            let mut row = Vec::new();
            for k in a as usize..z as usize {
                let v = indices.data[k];
                if v < 0 || v as usize >= nv {
                    return Err(r.invalid("J_regressor_indices", format!("vertex {v} out of range 0..{nv}")).into());
                }
                row.push((v as usize, data.data[k]));
            }
            rows.push(row);
        }
        rows
    } else {
        return Err(r
            .invalid(
                "J_regressor",
                "missing: a body model needs J_regressor (dense or CSR) or J_template + J_shapedirs",
            )
            .into());
    };
    let mut jt = vec![Vec3::zeros(); nj];
    let mut jd = vec![0.0; nj * 3 * b];
    for (j, row) in rows.iter().enumerate() {
        for &(v, w) in row {
            for d in 0..3 {
                jt[j][d] += w * vt[v * 3 + d];
                for k in 0..b {
                    jd[(j * 3 + d) * b + k] += w * sd[(v * 3 + d) * b + k];
                }
            }
        }
    }
    Ok((jt, jd))
}
