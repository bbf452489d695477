//! Body-model files that are wrong in one way each are refused with an error
//! naming the key, the shape found and the shape expected; valid variants load.

use empose_body::{BodyModel, ModelError};
use empose_npz::NpzOut;

const NV: usize = 6;
const NJ: usize = 3;
const NB: usize = 2;

/// A valid tiny SMPL-layout model: 6 vertices, 3 joints in a chain, 2 betas.
fn valid() -> Vec<(&'static str, Arr)> {
    let mut w = vec![0.0; NV * NJ];
    for v in 0..NV {
        w[v * NJ + v % NJ] = 0.75;
        w[v * NJ + (v + 1) % NJ] = 0.25;
    }
    let mut jr = vec![0.0; NJ * NV];
    for j in 0..NJ {
        jr[j * NV + 2 * j] = 0.5;
        jr[j * NV + 2 * j + 1] = 0.5;
    }
    vec![
        ("v_template", Arr::F((0..NV * 3).map(|i| i as f64 * 0.1).collect(), vec![NV, 3])),
        ("shapedirs", Arr::F(vec![0.01; NV * 3 * NB], vec![NV, 3, NB])),
        ("posedirs", Arr::F(vec![0.001; NV * 3 * 9 * (NJ - 1)], vec![NV, 3, 9 * (NJ - 1)])),
        ("J_regressor", Arr::F(jr, vec![NJ, NV])),
        ("weights", Arr::F(w, vec![NV, NJ])),
        ("kintree_table", Arr::I(vec![4294967295, 0, 1, 0, 1, 2], vec![2, NJ])),
        ("f", Arr::I(vec![0, 1, 2, 3, 4, 5], vec![2, 3])),
    ]
}

#[derive(Clone)]
enum Arr {
    F(Vec<f64>, Vec<usize>),
    I(Vec<i64>, Vec<usize>),
}

fn write(entries: &[(&str, Arr)]) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.npz");
    let mut out = NpzOut::new();
    for (k, a) in entries {
        match a {
            Arr::F(d, s) => out.f64(k, s, d.clone()),
            Arr::I(d, s) => out.i64(k, s, d.clone()),
        };
    }
    out.write_atomic(&path).unwrap();
    (dir, path)
}

fn with(key: &str, value: Option<Arr>) -> Vec<(&'static str, Arr)> {
    let mut e = valid();
    e.retain(|(k, _)| *k != key);
    if let Some(v) = value {
        let k: &'static str = Box::leak(key.to_string().into_boxed_str());
        e.push((k, v));
    }
    e
}

fn load_err(entries: Vec<(&str, Arr)>) -> String {
    let (_d, p) = write(&entries);
    match BodyModel::load(&p) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn valid_file_loads() {
    let (_d, p) = write(&valid());
    let m = BodyModel::load(&p).unwrap();
    assert_eq!((m.num_vertices(), m.num_joints(), m.shape_dims), (NV, NJ, NB));
    assert_eq!(m.parents, vec![None, Some(0), Some(1)]);
    assert!(m.posedirs.is_some());
    assert_eq!(m.joint_names[0], "joint_0");
    assert_eq!(m.id, "model");
    // J = J_regressor v_template: joint 1 is the mean of vertices 2 and 3.
    let j1 = (m.v_template[2] + m.v_template[3]) / 2.0;
    assert!((m.j_template()[1] - j1).norm() < 1e-12);
}

#[test]
fn every_required_key_is_named_when_missing() {
    for key in ["v_template", "shapedirs", "weights", "kintree_table", "f"] {
        let msg = load_err(with(key, None));
        assert!(msg.contains(&format!("'{key}'")), "{key}: {msg}");
        assert!(msg.contains("missing"), "{key}: {msg}");
    }
    let msg = load_err(with("J_regressor", None));
    assert!(msg.contains("J_regressor") && msg.contains("J_template"), "{msg}");
}

#[test]
fn absurd_magnitudes_are_refused_before_they_skin_to_infinity() {
    // Found by the npz_body_model fuzz target: finite but astronomically large
    // values passed the loader and skinned to non-finite vertices.
    let mut v = vec![0.1; 6 * 3];
    v[4] = 9e251;
    let msg = load_err(with("v_template", Some(Arr::F(v, vec![6, 3]))));
    assert!(msg.contains("'v_template'") && msg.contains("9e251") && msg.contains("flat index 4"), "{msg}");
}

#[test]
fn wrong_shapes_name_found_and_expected() {
    let msg = load_err(with("shapedirs", Some(Arr::F(vec![0.0; 5 * 3 * NB], vec![5, 3, NB]))));
    assert!(msg.contains("'shapedirs'") && msg.contains("(5, 3, 2)") && msg.contains("(6, 3, *)"), "{msg}");
    let msg = load_err(with("weights", Some(Arr::F(vec![0.5; NV * 2], vec![NV, 2]))));
    assert!(msg.contains("'weights'") && msg.contains("(6, 2)") && msg.contains("(6, 3)"), "{msg}");
    let msg = load_err(with("posedirs", Some(Arr::F(vec![0.0; NV * 3 * 9], vec![NV, 3, 9]))));
    assert!(msg.contains("'posedirs'") && msg.contains("(6, 3, 18)"), "{msg}");
    let msg = load_err(with("v_template", Some(Arr::F(vec![0.0; NV * 2], vec![NV, 2]))));
    assert!(msg.contains("'v_template'") && msg.contains("(*, 3)"), "{msg}");
}

#[test]
fn nan_is_refused_naming_the_key() {
    let mut v: Vec<f64> = (0..NV * 3).map(|i| i as f64).collect();
    v[7] = f64::NAN;
    let msg = load_err(with("v_template", Some(Arr::F(v, vec![NV, 3]))));
    assert!(msg.contains("'v_template'") && msg.contains("index 7"), "{msg}");
}

#[test]
fn broken_trees_are_refused() {
    let two_roots = load_err(with("kintree_table", Some(Arr::I(vec![-1, -1, 1, 0, 1, 2], vec![2, NJ]))));
    assert!(two_roots.contains("kintree_table") && two_roots.contains("one root"), "{two_roots}");
    let cycle = load_err(with("kintree_table", Some(Arr::I(vec![-1, 2, 1, 0, 1, 2], vec![2, NJ]))));
    assert!(cycle.contains("cycle"), "{cycle}");
    let order = load_err(with("kintree_table", Some(Arr::I(vec![-1, 0, 1, 0, 2, 1], vec![2, NJ]))));
    assert!(order.contains("row 1"), "{order}");
    let (_d, p) = write(&with("kintree_table", Some(Arr::I(vec![-1, 0, 1, 0, 2, 1], vec![2, NJ]))));
    assert!(matches!(BodyModel::load(&p), Err(ModelError::Tree { .. })));
}

#[test]
fn bad_weights_and_faces_are_refused() {
    let msg = load_err(with("weights", Some(Arr::F(vec![0.5; NV * NJ], vec![NV, NJ]))));
    assert!(msg.contains("'weights'") && msg.contains("sum to 1.5"), "{msg}");
    let msg = load_err(with("f", Some(Arr::I(vec![0, 1, 2, 3, 4, 6], vec![2, 3]))));
    assert!(msg.contains("'f'") && msg.contains("vertex 6"), "{msg}");
}

#[test]
fn sparse_regressor_equals_dense() {
    let (_d, p) = write(&valid());
    let dense = BodyModel::load(&p).unwrap();
    let mut e = with("J_regressor", None);
    // CSR of the same matrix: row j has vertices 2j and 2j+1 with weight 0.5.
    e.push(("J_regressor_data", Arr::F(vec![0.5; 2 * NJ], vec![2 * NJ])));
    e.push(("J_regressor_indices", Arr::I((0..2 * NJ as i64).collect(), vec![2 * NJ])));
    e.push(("J_regressor_indptr", Arr::I((0..=NJ as i64).map(|j| 2 * j).collect(), vec![NJ + 1])));
    let (_d2, p2) = write(&e);
    let sparse = BodyModel::load(&p2).unwrap();
    assert_eq!(dense.j_template(), sparse.j_template());
    assert_eq!(dense.joint_shapedirs(), sparse.joint_shapedirs());
}

#[test]
fn not_an_npz_is_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("x.npz");
    std::fs::write(&p, "hello").unwrap();
    let e = BodyModel::load(&p).unwrap_err().to_string();
    assert!(e.contains("x.npz"), "{e}");
    assert!(BodyModel::load(dir.path().join("absent.npz")).is_err());
}

#[test]
fn open_model_facts() {
    let m = BodyModel::open_default();
    assert_eq!(m.id, "empose-open-cmu_mb");
    assert_eq!(m.num_joints(), 31);
    assert_eq!(m.shape_dims, 10);
    assert_eq!(m.rest_pose.as_deref(), Some("A"));
    assert_eq!(m.joint_names[0], "Hips");
    assert!(m.tpose.is_some());
    let h = m.height(&[0.0; 10]);
    assert!((1.5..1.95).contains(&h), "mean height {h}");
    // Skin weights normalised.
    for w in &m.weights {
        let s: f64 = w.iter().map(|e| e.1).sum();
        assert!((s - 1.0).abs() < 1e-9);
    }
    // Coefficient 0 is the largest-variance direction: it moves vertices most.
    let norm = |k: usize| {
        (0..m.num_vertices())
            .map(|v| (0..3).map(|d| m.shapedirs[(v * 3 + d) * 10 + k].powi(2)).sum::<f64>())
            .sum::<f64>()
    };
    assert!(norm(0) > norm(1) && norm(1) > norm(9));
}
