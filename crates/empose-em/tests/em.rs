//! EM physics: fields and voltages against hand-computed values, the coupling
//! derivative against finite differences, and the pose solver: noise-free round
//! trips, warm start, the hemisphere ambiguity, and degenerate inputs.

use empose_em::solve::coupling_derivative;
use empose_em::{coupling, dipole_field, solve, Hemisphere, Profile, SolveError, SolveHint};
use empose_math::{rotation, Mat3, Vec3};
use rand::{Rng, SeedableRng};

#[test]
fn dipole_field_matches_hand_values() {
    // On the axis: B = mu0/4pi * 2 m / r^3; on the equator: -mu0/4pi * m / r^3.
    let m = Vec3::new(0.0, 0.0, 1.0);
    let on_axis = dipole_field(&Vec3::new(0.0, 0.0, 0.5), &m);
    assert!((on_axis - Vec3::new(0.0, 0.0, 1.6e-6)).norm() < 1e-18, "{on_axis:?}");
    let equator = dipole_field(&Vec3::new(0.5, 0.0, 0.0), &m);
    assert!((equator - Vec3::new(0.0, 0.0, -0.8e-6)).norm() < 1e-18, "{equator:?}");
    // At 45 degrees in the x-z plane, r = 1: B = 1e-7 (3 (m.p^) p^ - m).
    let p = Vec3::new(1.0, 0.0, 1.0).normalize();
    let b = dipole_field(&p, &m);
    let expected = (p * (3.0 * p.z) - m) * 1e-7;
    assert!((b - expected).norm() < 1e-20);
    // The coupling matrix's columns are the unit-moment fields.
    let q = Vec3::new(0.3, -0.4, 0.5);
    let a = coupling(&q);
    for k in 0..3 {
        let mut e = Vec3::zeros();
        e[k] = 1.0;
        assert!((a.column(k) - dipole_field(&q, &e)).norm() < 1e-20);
    }
    assert_eq!(coupling(&q), coupling(&-q), "the field is even in p");
}

#[test]
fn voltages_follow_eq_2() {
    let profile = Profile {
        moments: [0.1, 0.2, 0.3],
        frequencies_hz: [10e3, 20e3, 30e3],
        sensor_turns_area: 1e-3,
        gains: [1.0, 2.0, 3.0],
    };
    let p = Vec3::new(0.0, 0.0, 0.5);
    let v = profile.voltages(&p, &Mat3::identity());
    // Sensor coil z on the axis of emitter coil z: omega n_a m B_unit = 2 pi 30e3 * 1e-3 * 0.3 * 1.6e-6, times gain 3.
    let expected = 2.0 * std::f64::consts::PI * 30e3 * 1e-3 * 0.3 * 1.6e-6 * 3.0;
    assert!((v[(2, 2)] - expected).abs() < 1e-15, "{} vs {expected}", v[(2, 2)]);
    // Emitter x, sensor x: equatorial field -0.8e-6, gain 1.
    let vxx = 2.0 * std::f64::consts::PI * 10e3 * 1e-3 * 0.1 * -0.8e-6;
    assert!((v[(0, 0)] - vxx).abs() < 1e-15);
    assert!(v[(0, 2)].abs() < 1e-20 && v[(2, 0)].abs() < 1e-20);
    // Rotating the sensor by 90 degrees about z: its y coil now points along -x.
    let rz = rotation::exp(&Vec3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2));
    let vr = profile.voltages(&p, &rz);
    assert!((vr[(0, 1)] / 2.0 + v[(0, 0)]).abs() < 1e-15);
}

#[test]
fn coupling_derivative_matches_finite_differences() {
    let p = Vec3::new(0.31, -0.42, 0.57);
    for i in 0..3 {
        let h = 1e-7;
        let mut a = p;
        a[i] += h;
        let mut b = p;
        b[i] -= h;
        let fd = (coupling(&a) - coupling(&b)) / (2.0 * h);
        let an = coupling_derivative(&p, i);
        assert!((fd - an).norm() < 1e-8 * an.norm(), "axis {i}");
    }
}

fn random_pose(rng: &mut impl Rng) -> (Vec3, Mat3) {
    let dir =
        Vec3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0)).normalize();
    let r = rng.random_range(0.2..1.2);
    let rot = rotation::exp(&Vec3::new(
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
        rng.random_range(-3.0..3.0),
    ));
    (dir * r, rot)
}

fn angle_deg(a: &Mat3, b: &Mat3) -> f64 {
    rotation::log(&(a.transpose() * b)).norm().to_degrees()
}

#[test]
fn noise_free_round_trip_is_exact() {
    let profile = Profile::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    for _ in 0..200 {
        let (p, r) = random_pose(&mut rng);
        let v = profile.voltages(&p, &r);
        let s = solve(&profile, &v, &SolveHint { previous: None, prior: Some(p) }).unwrap();
        assert_eq!(s.hemisphere, Hemisphere::Prior);
        assert!((s.position - p).norm() <= 1e-6, "{:?} vs {p:?}", s.position);
        assert!(angle_deg(&s.rotation, &r) <= 1e-3);
        assert!(s.relative_residual < 1e-9);
    }
}

#[test]
fn warm_start_and_continuity() {
    let profile = Profile::default();
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    let (mut p, mut r) = random_pose(&mut rng);
    let mut prev = None;
    // A sensor moving smoothly through the hemisphere boundary of any prior.
    for step in 0..50 {
        p += Vec3::new(0.004, -0.003, 0.002);
        r *= rotation::exp(&Vec3::new(0.01, 0.02, -0.01));
        let v = profile.voltages(&p, &r);
        let s = solve(&profile, &v, &SolveHint { previous: prev, prior: None }).unwrap();
        if step > 0 {
            assert_eq!(s.hemisphere, Hemisphere::Continuity);
        }
        if prev.is_some() {
            assert!((s.position - p).norm() < 1e-6, "step {step}");
            assert!(angle_deg(&s.rotation, &r) < 1e-3);
        }
        prev = Some((if step == 0 { p } else { s.position }, s.rotation));
    }
}

#[test]
fn the_hemisphere_flip_is_handled_and_reported() {
    let profile = Profile::default();
    let (p, r) = (Vec3::new(0.2, 0.5, -0.3), rotation::exp(&Vec3::new(0.4, -1.0, 2.0)));
    let v = profile.voltages(&p, &r);
    assert!((profile.voltages(&-p, &r) - v).norm() < 1e-18, "p and -p are indistinguishable");
    let none = solve(&profile, &v, &SolveHint::default()).unwrap();
    assert_eq!(none.hemisphere, Hemisphere::Ambiguous);
    assert!((none.position - p).norm() < 1e-6 || (none.position + p).norm() < 1e-6);
    // The prior picks the right side, whichever side the closed form landed on.
    for prior in [p, -p] {
        let s = solve(&profile, &v, &SolveHint { previous: None, prior: Some(prior) }).unwrap();
        assert!((s.position - prior).norm() < 1e-6);
    }
    // A prior perpendicular to p cannot decide.
    let perp = p.cross(&Vec3::new(1.0, 0.0, 0.0));
    assert_eq!(
        solve(&profile, &v, &SolveHint { previous: None, prior: Some(perp) }).unwrap().hemisphere,
        Hemisphere::Ambiguous
    );
    // Continuity beats a wrong prior.
    let s = solve(&profile, &v, &SolveHint { previous: Some((p * 1.01, r)), prior: Some(-p) }).unwrap();
    assert!((s.position - p).norm() < 1e-6);
}

#[test]
fn degenerate_inputs_are_errors_not_panics() {
    let profile = Profile::default();
    assert_eq!(solve(&profile, &Mat3::zeros(), &SolveHint::default()), Err(SolveError::NoSignal));
    let mut v = profile.voltages(&Vec3::new(0.3, 0.2, 0.1), &Mat3::identity());
    v[(1, 2)] = f64::NAN;
    assert_eq!(solve(&profile, &v, &SolveHint::default()), Err(SolveError::NonFinite));
    // A sensor at the source: infinite field.
    let at_source = profile.voltages(&Vec3::zeros(), &Mat3::identity());
    assert!(solve(&profile, &at_source, &SolveHint::default()).is_err());
    // Very close and very far still solve or fail cleanly.
    for r in [1e-4, 50.0] {
        let p = Vec3::new(r, 0.3 * r, -0.2 * r);
        let v = profile.voltages(&p, &Mat3::identity());
        if let Ok(s) = solve(&profile, &v, &SolveHint { previous: None, prior: Some(p) }) {
            assert!((s.position - p).norm() < 1e-6 * r.max(1.0) * 10.0, "r = {r}: {:?}", s.position);
        }
    }
    // Rank-deficient garbage: no panic.
    let garbage = Mat3::new(1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0) * 1e-6;
    let _ = solve(&profile, &garbage, &SolveHint::default());
}

#[test]
fn procrustes_recovers_a_known_transform() {
    use empose_em::accuracy::{align, median, procrustes};
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let x_rot = rotation::exp(&Vec3::new(0.3, -1.2, 0.5));
    let x_t = Vec3::new(1.0, -2.0, 0.5);
    let y_rot = rotation::exp(&Vec3::new(-0.4, 0.2, 0.9));
    let lever = Vec3::new(0.02, -0.01, 0.03);
    let mut a = Vec::new();
    let mut b = Vec::new();
    for i in 0..200 {
        let (p, r) = random_pose(&mut rng);
        a.push(Some((p, r)));
        let q = x_rot * (p + r * lever) + x_t;
        b.push(if i % 17 == 0 { None } else { Some((q, x_rot * r * y_rot)) });
    }
    let al = align(&a, &b).unwrap();
    assert!((al.world.rotation - x_rot).norm() < 1e-9);
    assert!((al.world.translation - x_t).norm() < 1e-9);
    assert!((al.offset.rotation - y_rot).norm() < 1e-9);
    assert!((al.offset.translation - lever).norm() < 1e-9);
    assert!(al.position_errors.iter().all(|e| *e < 1e-9) && al.angle_errors.iter().all(|e| *e < 1e-6));
    assert_eq!(al.position_errors.len(), 200 - 12, "missing samples are skipped");
    // Plain point Procrustes.
    let pts: Vec<Vec3> = (0..10).map(|i| Vec3::new(i as f64, (i * i) as f64 * 0.1, 1.0 - i as f64)).collect();
    let moved: Vec<Vec3> = pts.iter().map(|p| x_rot * p + x_t).collect();
    let t = procrustes(&pts, &moved);
    assert!((t.rotation - x_rot).norm() < 1e-9 && (t.translation - x_t).norm() < 1e-9);
    assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
    assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
    assert!(align(&a[..2], &b[..2]).is_none(), "too few frames");
}
