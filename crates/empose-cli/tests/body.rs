//! `empose body` and `empose sensors`: the `--json` contract, the OBJ export
//! round trip, and bad arguments named.

use empose_body::mesh::parse_obj;
use empose_body::{pose_body, BodyModel, Pose, Vec3};

mod common;
use common::{empose, json};

#[test]
fn body_info_json() {
    let v = json(&["body", "info", "--json"]);
    assert_eq!(v["vertices"], 13348);
    assert_eq!(v["faces"], 26692);
    assert_eq!(v["shape_dims"], 10);
    assert_eq!(v["up_axis"], "y");
    let joints = v["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 31);
    assert_eq!(joints[0]["name"], "Hips");
    assert!(joints[0]["parent"].is_null());
    assert_eq!(joints[2]["parent"], "LHipJoint");
    let h = v["height_m"].as_f64().unwrap();
    assert!((1.5..2.0).contains(&h));
}

#[test]
fn sensors_show_json() {
    for (preset, n) in [("12", 12), ("6", 6)] {
        let v = json(&["sensors", "show", "--preset", preset, "--json"]);
        let s = v["sensors"].as_array().unwrap();
        assert_eq!(s.len(), n);
        assert_eq!(s[0]["name"], "back");
        let r = &s[1]["rotation"];
        // Columns are orthonormal.
        let col = |c: usize| Vec3::new(r[0][c].as_f64().unwrap(), r[1][c].as_f64().unwrap(), r[2][c].as_f64().unwrap());
        assert!((col(0).norm() - 1.0).abs() < 1e-9 && col(0).dot(&col(2)).abs() < 1e-9);
        assert_eq!(s[0]["position"].as_array().unwrap().len(), 3);
    }
    let (ok, _, err) = empose(&["sensors", "show", "--preset", "/nonexistent.toml"]);
    assert!(!ok && err.contains("/nonexistent.toml") && err.contains("expected 6, 12"), "{err}");
}

#[test]
fn obj_export_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("posed.obj");
    let out_s = out.to_str().unwrap();
    let (ok, _, err) = empose(&[
        "body",
        "export",
        "--out",
        out_s,
        "--shape",
        "1.0,-0.5",
        "--pose",
        "LeftForeArm=-1.2,0,0",
        "--pose",
        "Hips=0,0.5,0",
    ]);
    assert!(ok, "{err}");
    let mesh = parse_obj(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let model = BodyModel::open_default();
    let mut pose = Pose::rest(&model);
    pose.betas[0] = 1.0;
    pose.betas[1] = -0.5;
    pose.rotations[model.joint("LeftForeArm").unwrap()] = Vec3::new(-1.2, 0.0, 0.0);
    pose.rotations[0] = Vec3::new(0.0, 0.5, 0.0);
    let posed = pose_body(&model, &pose);
    assert_eq!(mesh.objects.len(), 13);
    assert_eq!(mesh.objects[0], ("body".to_string(), 0, model.num_vertices()));
    assert!(mesh.objects[1].0.starts_with("sensor_back"));
    for (a, b) in posed.vertices.iter().zip(&mesh.vertices) {
        assert!((a - b).norm() < 2e-6);
    }
    assert_eq!(&mesh.faces[..model.faces.len()], &model.faces[..]);
    // Existing files are not overwritten without --force.
    let (ok, _, err) = empose(&["body", "export", "--out", out_s]);
    assert!(!ok && err.contains("--force"), "{err}");
    let (ok, _, _) = empose(&["body", "export", "--out", out_s, "--force", "--tpose", "--sensors", "none"]);
    assert!(ok);
    assert_eq!(parse_obj(&std::fs::read_to_string(&out).unwrap()).unwrap().objects.len(), 1);
}

#[test]
fn bad_arguments_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.obj");
    let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--pose", "Elbow=1,2,3"]);
    assert!(!ok && err.contains("no joint 'Elbow'"), "{err}");
    let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--shape", "1,x"]);
    assert!(!ok && err.contains("'x'"), "{err}");
    let (ok, _, err) = empose(&["body", "info", "--model", "/nonexistent/model.npz"]);
    assert!(!ok && err.contains("/nonexistent/model.npz"), "{err}");
    for bad in ["1,nan", "inf"] {
        let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--shape", bad]);
        assert!(!ok && err.contains("--shape") && err.contains("not a finite number"), "{err}");
    }
    let (ok, _, err) = empose(&["body", "export", "--out", out.to_str().unwrap(), "--pose", "LeftArm=0,nan,0"]);
    assert!(!ok && err.contains("--pose") && err.contains("'nan'"), "{err}");
    assert!(!out.exists());
}
