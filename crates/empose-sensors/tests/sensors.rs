//! Virtual sensors (Eq. 3-4) and the reconstruction loss (Eq. 6): finite-difference
//! gradient checks, frame orthonormality, left/right symmetry, masks and bad tables.

use empose_body::{rotation, BodyModel, Mat3, Pose, PoseGradient, Vec3};
use empose_sensors::{
    LossConfig, Norm, Objective, Placement, RigState, SensorOffset, SensorReading, SensorRig, PRESET_12,
};
use rand::{Rng, SeedableRng};

fn rand_vec(rng: &mut impl Rng, s: f64) -> Vec3 {
    Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)) * s
}

fn random_pose(model: &BodyModel, rng: &mut impl Rng, scale: f64) -> Pose {
    let mut p = Pose::rest(model);
    for (j, r) in p.rotations.iter_mut().enumerate() {
        if model.articulated[j] {
            *r = rand_vec(rng, scale);
        }
    }
    p.trans = rand_vec(rng, 0.5);
    for b in p.betas.iter_mut() {
        *b = rng.random_range(-1.5..1.5);
    }
    p
}

fn random_offsets(n: usize, rng: &mut impl Rng) -> Vec<SensorOffset> {
    (0..n)
        .map(|_| SensorOffset { translation: rand_vec(rng, 0.03), rotation: rotation::exp(&rand_vec(rng, 1.5)) })
        .collect()
}

fn open_rig(model: &BodyModel, preset: &str) -> SensorRig {
    SensorRig::new(model, &Placement::preset(preset, model).unwrap()).unwrap()
}

fn check_gradient(
    model: &BodyModel,
    rig: &SensorRig,
    pose: &Pose,
    cfg: &LossConfig,
    mask: &[bool],
    rng: &mut impl Rng,
    what: &str,
) {
    let offsets = random_offsets(rig.len(), rng);
    // Measurements: the sensors of a nearby pose, so residuals are non-zero.
    let mut other = pose.clone();
    for r in other.rotations.iter_mut() {
        *r += rand_vec(rng, 0.1);
    }
    let mut st = RigState::default();
    rig.read(model, &other, &offsets, &mut st);
    let measured = st.readings.clone();
    let mut grad = PoseGradient::zeros(model);
    let objective = Objective { model, rig, offsets: &offsets, config: *cfg };
    objective.loss_and_gradient(pose, &measured, mask, &mut st, &mut grad);
    let mut f = |p: &Pose| objective.loss(p, &measured, mask, &mut st);
    let h = 1e-6;
    let tol = |fd: f64| 1e-5 * (1.0 + fd.abs());
    for j in 0..model.num_joints() {
        for k in 0..3 {
            let mut p = pose.clone();
            p.rotations[j][k] += h;
            let lp = f(&p);
            p.rotations[j][k] -= 2.0 * h;
            let fd = (lp - f(&p)) / (2.0 * h);
            let a = grad.rotations[j][k];
            assert!((fd - a).abs() < tol(fd), "{what}: joint {} axis {k}: fd {fd} analytic {a}", model.joint_names[j]);
        }
    }
    for k in 0..model.shape_dims {
        let mut p = pose.clone();
        p.betas[k] += h;
        let lp = f(&p);
        p.betas[k] -= 2.0 * h;
        let fd = (lp - f(&p)) / (2.0 * h);
        assert!((fd - grad.betas[k]).abs() < tol(fd), "{what}: beta {k}: fd {fd} analytic {}", grad.betas[k]);
    }
    for k in 0..3 {
        let mut p = pose.clone();
        p.trans[k] += h;
        let lp = f(&p);
        p.trans[k] -= 2.0 * h;
        let fd = (lp - f(&p)) / (2.0 * h);
        assert!((fd - grad.trans[k]).abs() < tol(fd), "{what}: trans {k}");
    }
}

#[test]
fn loss_gradient_matches_finite_differences() {
    let model = BodyModel::open_default();
    let rig = open_rig(&model, "12");
    let mut rng = rand::rngs::StdRng::seed_from_u64(21);
    let all = vec![true; 12];
    let mut some = all.clone();
    some[3] = false;
    some[7] = false;
    for cfg in
        [LossConfig::default(), LossConfig::authors(), LossConfig { position_weight: 0.0, ..LossConfig::default() }]
    {
        let p = random_pose(&model, &mut rng, 0.6);
        check_gradient(&model, &rig, &p, &cfg, &all, &mut rng, &format!("{cfg:?} random"));
        check_gradient(&model, &rig, &p, &cfg, &some, &mut rng, &format!("{cfg:?} masked"));
        let p0 = random_pose(&model, &mut rng, 1e-7);
        check_gradient(&model, &rig, &p0, &cfg, &all, &mut rng, &format!("{cfg:?} near zero"));
        let mut ppi = random_pose(&model, &mut rng, 0.5);
        for r in ppi.rotations.iter_mut().skip(1).step_by(3) {
            if r.norm() > 0.0 {
                *r = r.normalize() * (std::f64::consts::PI - 1e-4);
            }
        }
        check_gradient(&model, &rig, &ppi, &cfg, &all, &mut rng, &format!("{cfg:?} near pi"));
    }
}

#[test]
fn gradient_through_pose_correctives_on_an_smpl_layout_model() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../empose-body/tests/data/smpl_tiny.npz");
    let model = BodyModel::load(&path).unwrap();
    // Vertices used by faces of the random fixture mesh.
    let used: Vec<usize> = model.faces.iter().take(3).map(|f| f[0] as usize).collect();
    let text: String =
        used.iter().enumerate().map(|(i, v)| format!("[[sensor]]\nname = \"s{i}\"\nvertex = {v}\n\n")).collect();
    let rig = SensorRig::new(&model, &Placement::parse(&text, "test").unwrap()).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let p = random_pose(&model, &mut rng, 0.5);
    check_gradient(&model, &rig, &p, &LossConfig::default(), &[true; 3], &mut rng, "smpl tiny");
}

#[test]
fn frames_are_orthonormal_and_right_handed() {
    let model = BodyModel::open_default();
    let rig = open_rig(&model, "12");
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    let mut st = RigState::default();
    for _ in 0..10 {
        let p = random_pose(&model, &mut rng, 0.8);
        let offsets = random_offsets(12, &mut rng);
        rig.read(&model, &p, &offsets, &mut st);
        for r in st.raw.iter().chain(&st.readings) {
            assert!((r.rotation.transpose() * r.rotation - Mat3::identity()).norm() < 1e-9);
            assert!((r.rotation.determinant() - 1.0).abs() < 1e-9);
        }
    }
}

#[test]
fn rest_sensors_are_left_right_symmetric_and_on_the_outside() {
    let model = BodyModel::open_default();
    let rig = open_rig(&model, "12");
    let mut st = RigState::default();
    rig.read(&model, &Pose::rest(&model), &[], &mut st);
    let pos = |name: &str| st.readings[rig.names.iter().position(|n| n == name).unwrap()];
    for name in PRESET_12.iter().filter(|n| n.starts_with("left_")) {
        let l = pos(name);
        let r = pos(&name.replace("left_", "right_"));
        let mirrored = Vec3::new(-r.position.x, r.position.y, r.position.z);
        assert!((l.position - mirrored).norm() < 0.02, "{name}: {:?} vs {:?}", l.position, r.position);
        // Normals mirror too.
        let (nl, nr) = (l.rotation.column(2), r.rotation.column(2));
        assert!(
            (nl.x + nr.x).abs() < 0.05 && (nl.y - nr.y).abs() < 0.05 && (nl.z - nr.z).abs() < 0.05,
            "{name} normals"
        );
        assert!(l.position.x > 0.0, "{name} is on the body's left (+X)");
    }
    for name in ["back", "head"] {
        assert!(pos(name).position.x.abs() < 0.01, "{name} on the midline");
    }
    // The back sensor faces backwards (-Z), the shins forwards (+Z).
    assert!(pos("back").rotation[(2, 2)] < -0.8);
    assert!(pos("left_lower_leg").rotation[(2, 2)] > 0.5);
}

#[test]
fn offsets_follow_eq_4() {
    let model = BodyModel::open_default();
    let rig = open_rig(&model, "6");
    assert_eq!(rig.len(), 6);
    let mut st = RigState::default();
    let pose = Pose::rest(&model);
    rig.read(&model, &pose, &[], &mut st);
    let raw = st.raw.clone();
    let off =
        SensorOffset { translation: Vec3::new(0.0, 0.0, 0.01), rotation: rotation::exp(&Vec3::new(0.0, 0.0, 0.5)) };
    rig.read(&model, &pose, &[off; 6], &mut st);
    for (r, o) in raw.iter().zip(&st.readings) {
        // 1 cm out along the skin normal, rotated about it by 0.5 rad.
        assert!((o.position - (r.position + r.rotation.column(2) * 0.01)).norm() < 1e-12);
        assert!((o.rotation - r.rotation * off.rotation).norm() < 1e-12);
    }
}

#[test]
fn masked_and_nan_sensors_do_not_count() {
    let model = BodyModel::open_default();
    let rig = open_rig(&model, "12");
    let mut st = RigState::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(9);
    let pose = random_pose(&model, &mut rng, 0.3);
    rig.read(&model, &pose, &[], &mut st);
    let mut measured = st.readings.clone();
    let obj = Objective { model: &model, rig: &rig, offsets: &[], config: LossConfig::default() };
    let zero = obj.loss(&pose, &measured, &[true; 12], &mut st);
    assert!(zero < 1e-20);
    measured[4].position.x += 0.1;
    let one = obj.loss(&pose, &measured, &[true; 12], &mut st);
    assert!((one - 0.01).abs() < 1e-12);
    let mut mask = [true; 12];
    mask[4] = false;
    assert!(obj.loss(&pose, &measured, &mask, &mut st) < 1e-20);
    measured[4].position.x = f64::NAN;
    let mut grad = PoseGradient::zeros(&model);
    let l = obj.loss_and_gradient(&pose, &measured, &[true; 12], &mut st, &mut grad);
    assert!(l.is_finite() && l < 1e-20);
    assert!(grad.rotations.iter().all(|g| g.iter().all(|v| v.is_finite())));
    let _ = Norm::Squared;
    let _: SensorReading = measured[0];
}

#[test]
fn bad_tables_are_refused_with_the_sensor_named() {
    let model = BodyModel::open_default();
    let bind = |t: &str| SensorRig::new(&model, &Placement::parse(t, "t.toml").unwrap()).unwrap_err().to_string();
    let e = bind("[[sensor]]\nname = \"a\"\nvertex = 99999999\n");
    assert!(e.contains("'a'") && e.contains("out of range"), "{e}");
    let e = bind("[[sensor]]\nname = \"a\"\nvertex = 0\nneighbor = 5000\n");
    assert!(e.contains("'a'") && e.contains("neighbor 5000"), "{e}");
    let e = bind("[[sensor]]\nname = \"a\"\nvertex = 0\n[[sensor]]\nname = \"a\"\nvertex = 1\n");
    assert!(e.contains("twice"), "{e}");
    let e = bind("model = \"smpl\"\n[[sensor]]\nname = \"a\"\nvertex = 0\n");
    assert!(e.contains("smpl") && e.contains("empose-open-cmu_mb"), "{e}");
    let e = Placement::parse("[[sensor]]\nname = \"a\"\nvertx = 1\n", "t.toml").unwrap_err().to_string();
    assert!(e.contains("t.toml") && e.contains("vertx"), "{e}");
    let smpl = Placement::builtin("smpl").unwrap();
    assert_eq!(smpl.sensors.len(), 12);
    assert_eq!(smpl.sensors[0].vertex, 3027);
    assert_eq!(smpl.names(), PRESET_12.map(String::from).to_vec());
}
