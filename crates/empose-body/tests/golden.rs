//! The open model and the SMPL path against independent implementations: anny's
//! own forward kinematics and skinning (golden file written by
//! tools/export_open_body.py) and a NumPy transcription of smplx's lbs()
//! (tools/make_smpl_fixture.py), both to 1e-4 m.

use empose_body::{pose_body, BodyModel, Pose, Vec3};
use empose_math::vec3s;
use empose_npz::NpzReader;

fn data(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn max_err(a: &[Vec3], b: &[Vec3]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max)
}

fn check(model: &BodyModel, r: &mut NpzReader, prefix: &str, keys: [&str; 5]) -> usize {
    let betas = r.require_floats(&format!("{prefix}{}", keys[0])).unwrap();
    let poses = r.require_floats(&format!("{prefix}{}", keys[1])).unwrap();
    let trans = r.require_floats(&format!("{prefix}{}", keys[2])).unwrap();
    let verts = r.require_floats(&format!("{prefix}{}", keys[3])).unwrap();
    let joints = r.require_floats(&format!("{prefix}{}", keys[4])).unwrap();
    let cases = betas.shape[0];
    let (nb, nj, nv) = (betas.shape[1], model.num_joints(), model.num_vertices());
    for i in 0..cases {
        let pose = Pose {
            rotations: vec3s(&poses.data[i * nj * 3..(i + 1) * nj * 3]),
            trans: Vec3::new(trans.data[i * 3], trans.data[i * 3 + 1], trans.data[i * 3 + 2]),
            betas: betas.data[i * nb..(i + 1) * nb].to_vec(),
        };
        let posed = pose_body(model, &pose);
        let ev = max_err(&posed.vertices, &vec3s(&verts.data[i * nv * 3..(i + 1) * nv * 3]));
        let ej = max_err(&posed.joints, &vec3s(&joints.data[i * nj * 3..(i + 1) * nj * 3]));
        assert!(ev < 1e-4 && ej < 1e-4, "case {i}: vertex error {ev} m, joint error {ej} m");
    }
    cases
}

#[test]
fn open_model_matches_anny() {
    let model = BodyModel::open_default();
    let mut r = NpzReader::open(data("open_golden.npz")).unwrap();
    let n = check(&model, &mut r, "", ["betas", "poses", "trans", "vertices", "joints"]);
    assert!(n >= 5);
}

#[test]
fn smpl_layout_with_posedirs_and_regressor_matches_smplx_lbs() {
    let model = BodyModel::load(data("smpl_tiny.npz")).unwrap();
    assert!(model.posedirs.is_some());
    let mut r = NpzReader::open(data("smpl_tiny.npz")).unwrap();
    check(&model, &mut r, "golden_", ["betas", "poses", "trans", "vertices", "joints"]);
}
