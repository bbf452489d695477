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

fn static_errors(config: &empose_em::EmConfig, distance: f64, seed: u64) -> (f64, f64, f64) {
    use empose_sensors::SensorReading;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let sensors = 8;
    let poses: Vec<SensorReading> = (0..sensors)
        .map(|_| {
            let (p, r) = random_pose(&mut rng);
            SensorReading { position: p.normalize() * distance, rotation: r }
        })
        .collect();
    let prior: Vec<Vec3> = poses.iter().map(|p| p.position).collect();
    let emitter = SensorReading { position: Vec3::zeros(), rotation: Mat3::identity() };
    let sim = empose_em::simulate(config, 5.0, 60.0, &prior, seed, |_, w| {
        w.copy_from_slice(&poses);
        emitter
    });
    let mut pos = Vec::new();
    let mut ang = Vec::new();
    for ((r, c), m) in sim.readings.iter().zip(&sim.clean).zip(&sim.mask) {
        if *m {
            pos.push((r.position - c.position).norm());
            ang.push(angle_deg(&r.rotation, &c.rotation));
        }
    }
    let present = sim.mask.iter().filter(|m| **m).count() as f64 / sim.mask.len() as f64;
    (empose_em::accuracy::median(&pos), empose_em::accuracy::median(&ang), present)
}

#[test]
fn noise_statistics_match_the_papers_range() {
    let config = empose_em::EmConfig { burst_start_prob: 0.0, ..Default::default() };
    let mut last = (0.0, 0.0);
    for d in [0.3, 0.5, 0.7, 1.0, 1.3] {
        let (p, a, present) = static_errors(&config, d, 3);
        eprintln!("distance {d} m: median {:.2} mm, {:.2} deg, present {present}", p * 1000.0, a);
        if (0.3..=1.0).contains(&d) {
            assert!(
                (0.0025..0.01).contains(&p) && (0.5..3.0).contains(&a),
                "inside the calibrated range at {d} m: {p} m, {a} deg"
            );
        }
        assert!(p >= last.0 && a >= last.1 * 0.8, "errors grow with distance");
        last = (p, a);
    }
    let (far, _, _) = static_errors(&config, 1.3, 4);
    let (near, _, _) = static_errors(&config, 0.5, 4);
    assert!(far > 2.0 * near, "beyond the calibrated range the error grows quickly: {far} vs {near}");
}

#[test]
fn faults_show_in_mask_and_flags_never_as_nan() {
    use empose_em::simulate::flags;
    use empose_sensors::SensorReading;
    let emitter =
        SensorReading { position: Vec3::new(1.0, 0.9, 0.0), rotation: rotation::exp(&Vec3::new(0.0, 0.5, 0.0)) };
    // Sensor 0 nearby, sensor 1 beyond the tracker's range, sensor 2 next to metal.
    let rel = [Vec3::new(0.0, 0.4, 0.2), Vec3::new(0.0, 2.5, 0.0), Vec3::new(0.3, -0.4, 0.1)];
    let world: Vec<SensorReading> = rel
        .iter()
        .map(|p| SensorReading { position: emitter.position + emitter.rotation * p, rotation: emitter.rotation })
        .collect();
    let config = empose_em::EmConfig {
        burst_start_prob: 0.02,
        mean_burst_len: 8.0,
        metal_position: Some([0.35, -0.35, 0.1]),
        metal_strength: 2e3,
        ..Default::default()
    };
    let sim = empose_em::simulate(&config, 20.0, 60.0, &rel, 11, |_, w| {
        w.copy_from_slice(&world);
        emitter
    });
    let s = 3;
    let frames = sim.timestamps.len();
    assert_eq!(frames, 1201);
    assert!(sim.readings.iter().all(|r| r.position.iter().chain(r.rotation.iter()).all(|v| v.is_finite())));
    let col = |k: usize| (0..frames).map(move |f| f * s + k);
    // Drops come in bursts at the configured rate, and are masked.
    let dropped: Vec<bool> = col(0).map(|i| sim.flags[i] & flags::DROPPED != 0).collect();
    let frac = dropped.iter().filter(|d| **d).count() as f64 / frames as f64;
    assert!((0.05..0.35).contains(&frac), "dropped fraction {frac}");
    let runs = dropped.windows(2).filter(|w| !w[0] && w[1]).count().max(1);
    assert!(dropped.iter().filter(|d| **d).count() as f64 / runs as f64 > 3.0, "bursts, not isolated drops");
    assert!(col(0).all(|i| sim.flags[i] & flags::DROPPED == 0 || !sim.mask[i]));
    // Out of range: flagged and masked in every frame.
    assert!(col(1).all(|i| sim.flags[i] & (flags::OUT_OF_RANGE | flags::DROPPED) != 0 && !sim.mask[i]));
    assert!(col(1).any(|i| sim.flags[i] & flags::OUT_OF_RANGE != 0));
    // The metal object distorts sensor 2 far beyond the noise of sensor 0.
    let err = |k: usize| {
        let e: Vec<f64> = col(k)
            .filter(|&i| sim.mask[i])
            .map(|i| (sim.readings[i].position - sim.clean[i].position).norm())
            .collect();
        empose_em::accuracy::median(&e)
    };
    assert!(col(2).any(|i| sim.flags[i] & flags::DISTORTED != 0));
    assert!(err(2) > 3.0 * err(0), "metal: {} vs {}", err(2), err(0));
    // Output timestamps are the regular output grid.
    assert!((sim.timestamps[600] - 10.0).abs() < 1e-12);
    assert!(empose_em::EmConfig::parse("snr_db = 40.0\nrate_hz = 0.0\n", "p.toml").is_err());
    assert_eq!(empose_em::EmConfig::parse("snr_db = 40.0\n", "p.toml").unwrap().snr_db, 40.0);
}

#[test]
fn profiles_take_defaults_for_what_they_omit_and_refuse_what_no_tracker_is() {
    // A partial [profile] table: the rest are the defaults.
    let c = empose_em::EmConfig::parse("[profile]\ngains = [2.0, 2.0, 2.0]\n", "p.toml").unwrap();
    assert_eq!((c.profile.gains, c.profile.moments), ([2.0; 3], empose_em::Profile::default().moments));
    for (text, field) in [
        ("snr_db = nan", "snr_db"),
        ("burst_start_prob = 2.0", "burst_start_prob"),
        ("jitter_ms = -1.0", "jitter_ms"),
        ("jitter_ms = inf", "jitter_ms"),
        ("rate_hz = 1e9", "rate_hz"),
        ("rate_hz = 1e7", "rate_hz"),
        ("[profile]\nmoments = [0.05, nan, 0.05]", "profile.moments"),
        ("metal_position = [0.0, 1e300, 0.0]", "metal_position"),
    ] {
        let err = empose_em::EmConfig::parse(text, "p.toml").unwrap_err();
        assert!(
            err.starts_with(&format!("p.toml: {field} = ")) && err.contains("expected a number in"),
            "{text}: {err}"
        );
    }
}
