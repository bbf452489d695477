//! Finite-difference checks (f64, central differences) of the analytic
//! derivatives of skinned subset vertices w.r.t. every joint rotation, translation
//! and shape, on the open model and on an SMPL-layout model with pose correctives.

use empose_body::{rotation, BodyModel, Mat3, Pose, PoseGradient, SubsetState, Vec3, VertexSubset};
use rand::{Rng, SeedableRng};

fn data(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

fn random_pose(model: &BodyModel, rng: &mut impl Rng, scale: f64) -> Pose {
    let mut p = Pose::rest(model);
    for r in p.rotations.iter_mut() {
        *r = Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * scale;
    }
    p.trans = Vec3::new(0.1, -0.2, 0.3);
    for b in p.betas.iter_mut() {
        *b = rng.random_range(-1.5..1.5);
    }
    p
}

/// L = sum_i <c_i, v_i>, so dL/dv_i = c_i.
fn loss(model: &BodyModel, subset: &VertexSubset, pose: &Pose, c: &[Vec3]) -> f64 {
    let mut st = SubsetState::default();
    subset.forward(model, pose, &mut st);
    st.vertices.iter().zip(c).map(|(v, c)| v.dot(c)).sum()
}

fn check_pose(model: &BodyModel, subset: &VertexSubset, pose: &Pose, c: &[Vec3], what: &str) {
    let mut st = SubsetState::default();
    subset.forward(model, pose, &mut st);
    let mut g = PoseGradient::zeros(model);
    subset.backward(model, Some(&pose.rotations), &mut st, c, &mut g);
    let h = 1e-6;
    let tol = |fd: f64| 2e-6 * (1.0 + fd.abs());
    for j in 0..model.num_joints() {
        for k in 0..3 {
            let mut p = pose.clone();
            p.rotations[j][k] += h;
            let lp = loss(model, subset, &p, c);
            p.rotations[j][k] -= 2.0 * h;
            let lm = loss(model, subset, &p, c);
            let fd = (lp - lm) / (2.0 * h);
            assert!(
                (fd - g.rotations[j][k]).abs() < tol(fd),
                "{what}: joint {j} axis {k}: fd {fd} analytic {}",
                g.rotations[j][k]
            );
        }
    }
    for k in 0..3 {
        let mut p = pose.clone();
        p.trans[k] += h;
        let lp = loss(model, subset, &p, c);
        p.trans[k] -= 2.0 * h;
        let fd = (lp - loss(model, subset, &p, c)) / (2.0 * h);
        assert!((fd - g.trans[k]).abs() < tol(fd), "{what}: trans {k}");
    }
    for k in 0..model.shape_dims {
        let mut p = pose.clone();
        p.betas[k] += h;
        let lp = loss(model, subset, &p, c);
        p.betas[k] -= 2.0 * h;
        let fd = (lp - loss(model, subset, &p, c)) / (2.0 * h);
        assert!((fd - g.betas[k]).abs() < tol(fd), "{what}: beta {k}: fd {fd} analytic {}", g.betas[k]);
    }
}

fn run(model: &BodyModel, seed: u64) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let ids: Vec<usize> = (0..25).map(|_| rng.random_range(0..model.num_vertices())).collect();
    let subset = VertexSubset::new(model, &ids);
    let c: Vec<Vec3> = (0..ids.len())
        .map(|_| Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)))
        .collect();
    check_pose(model, &subset, &random_pose(model, &mut rng, 0.8), &c, "random pose");
    check_pose(model, &subset, &random_pose(model, &mut rng, 1e-7), &c, "near-zero angles");
    let mut p = random_pose(model, &mut rng, 0.5);
    for r in p.rotations.iter_mut().step_by(2) {
        *r = r.normalize() * (std::f64::consts::PI - 1e-4);
    }
    check_pose(model, &subset, &p, &c, "near-pi angles");
    check_pose(model, &subset, &Pose::rest(model), &c, "rest pose");
}

#[test]
fn open_model_vertex_gradients_match_finite_differences() {
    run(&BodyModel::open_default(), 1);
}

#[test]
fn smpl_layout_vertex_gradients_with_posedirs_match_finite_differences() {
    let model = BodyModel::load(data("smpl_tiny.npz")).unwrap();
    run(&model, 2);
}

#[test]
fn matrix_and_6d_paths_agree_with_axis_angle() {
    let model = BodyModel::open_default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    let pose = random_pose(&model, &mut rng, 0.7);
    let ids = [10usize, 2000, 5000, 9000];
    let subset = VertexSubset::new(&model, &ids);
    let c = vec![Vec3::new(0.3, -0.2, 1.0); ids.len()];
    let mut st = SubsetState::default();
    subset.forward(&model, &pose, &mut st);
    let mut g = PoseGradient::zeros(&model);
    subset.backward(&model, Some(&pose.rotations), &mut st, &c, &mut g);
    let verts = st.vertices.clone();
    // The same pose through 6D: R = from_6d(to_6d(R)).
    let six: Vec<[f64; 6]> = pose.local_matrices().iter().map(rotation::to_6d).collect();
    let local: Vec<Mat3> = six.iter().map(rotation::from_6d).collect();
    let mut st6 = SubsetState::default();
    subset.forward_matrices(&model, &local, &pose.trans, &pose.betas, &mut st6);
    for (a, b) in verts.iter().zip(&st6.vertices) {
        assert!((a - b).norm() < 1e-12);
    }
    let mut g6 = PoseGradient::zeros(&model);
    subset.backward(&model, None, &mut st6, &c, &mut g6);
    // 6D gradient of one joint against finite differences through from_6d.
    let j = model.joint("LeftForeArm").unwrap();
    let ga = rotation::from_6d_backward(&six[j], &g6.matrix(j, &local[j]));
    let h = 1e-6;
    for k in 0..6 {
        let mut l = local.clone();
        let mut a = six[j];
        a[k] += h;
        l[j] = rotation::from_6d(&a);
        subset.forward_matrices(&model, &l, &pose.trans, &pose.betas, &mut st6);
        let lp: f64 = st6.vertices.iter().zip(&c).map(|(v, c)| v.dot(c)).sum();
        a[k] -= 2.0 * h;
        l[j] = rotation::from_6d(&a);
        subset.forward_matrices(&model, &l, &pose.trans, &pose.betas, &mut st6);
        let lm: f64 = st6.vertices.iter().zip(&c).map(|(v, c)| v.dot(c)).sum();
        let fd = (lp - lm) / (2.0 * h);
        assert!((fd - ga[k]).abs() < 1e-6 * (1.0 + fd.abs()), "6D component {k}: fd {fd} analytic {}", ga[k]);
    }
    for (j, r) in local.iter().enumerate() {
        assert!((g.body[j] - g6.body[j]).norm() < 1e-9);
        assert!((g.matrix(j, r) - g6.matrix(j, r)).norm() < 1e-9);
    }
}

#[test]
fn subset_equals_full_mesh() {
    let model = BodyModel::open_default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    let pose = random_pose(&model, &mut rng, 0.6);
    let full = empose_body::pose_body(&model, &pose);
    let ids: Vec<usize> = (0..model.num_vertices()).step_by(97).collect();
    let subset = VertexSubset::new(&model, &ids);
    let mut st = SubsetState::default();
    subset.forward(&model, &pose, &mut st);
    for (i, &v) in ids.iter().enumerate() {
        assert!((st.vertices[i] - full.vertices[v]).norm() < 1e-12);
    }
    let batch = empose_body::pose_bodies(&model, &[pose.clone(), Pose::rest(&model)]);
    assert_eq!(batch[0].vertices, full.vertices);
}

#[test]
fn empty_subset_is_fine() {
    let model = BodyModel::open_default();
    let subset = VertexSubset::new(&model, &[]);
    let mut st = SubsetState::default();
    let pose = Pose::rest(&model);
    subset.forward(&model, &pose, &mut st);
    assert!(st.vertices.is_empty());
    let mut g = PoseGradient::zeros(&model);
    subset.backward(&model, Some(&pose.rotations), &mut st, &[], &mut g);
    assert!(g.betas.iter().all(|b| *b == 0.0));
}
