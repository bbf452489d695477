//! Sensor recordings: round trip of the contract, the EM-POSE real-data layouts
//! (both array shapes), and NaN readings turned into missing samples.

use empose_body::{Mat3, Vec3};
use empose_npz::NpzOut;
use empose_sensors::{Recording, SensorReading, PRESET_12};

/// A path in a fresh temporary folder, removed when the returned guard drops.
fn tmp(name: &str) -> (tempfile::TempDir, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    (dir, path)
}

fn rot(k: f64) -> Mat3 {
    empose_body::rotation::exp(&Vec3::new(0.1 * k, -0.2, 0.3 * k))
}

#[test]
fn empose_real_layout_loads_in_both_shapes() {
    let (f, s) = (4usize, 12usize);
    let pos: Vec<f64> = (0..f * s * 3).map(|i| i as f64 * 0.01).collect();
    let oris: Vec<f64> = (0..f * s)
        .flat_map(|i| {
            let m = rot(i as f64);
            (0..3).flat_map(move |r| (0..3).map(move |c| m[(r, c)]))
        })
        .collect();
    let mut mask = vec![true; f * s];
    mask[5] = false;
    for (pos_shape, ori_shape) in [(vec![f, 36], vec![f, 108]), (vec![f, 12, 3], vec![f, 12, 3, 3])] {
        let (_clean_dir, clean) = tmp("s1_clean.npz");
        NpzOut::new()
            .f64("sensor_pos", &pos_shape, pos.clone())
            .f64("sensor_oris", &ori_shape, oris.clone())
            .bool("sensor_masks", &[f, s], mask.clone())
            .f64("smpl_poses", &[f, 66], vec![0.05; f * 66])
            .f64("smpl_shape", &[10], vec![0.3; 10])
            .f64("smpl_trans", &[f, 3], vec![1.0; f * 3])
            .f64("offset_means", &[s, 3], vec![0.01; s * 3])
            .f64("offset_covs", &[s, 3, 3], vec![0.0; s * 9])
            .f64("offset_r", &[s, 3, 3], (0..s).flat_map(|_| [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]).collect())
            .write_atomic(&clean)
            .unwrap();
        let (_offsets_dir, offsets) = tmp("s1_offsets.npz");
        NpzOut::new()
            .f64("means", &[s, 3], vec![0.02; s * 3])
            .f64("covs", &[s, 3, 3], vec![0.0; s * 9])
            .f64("r", &[s, 3, 3], (0..s).flat_map(|_| [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]).collect())
            .i64("vertex_ids", &[s], vec![0; s])
            .write_atomic(&offsets)
            .unwrap();
        let rec = Recording::from_empose(&clean, Some(&offsets), 60.0).unwrap();
        assert_eq!((rec.frames(), rec.sensors()), (f, s));
        assert_eq!(rec.sensor_names, PRESET_12.map(String::from).to_vec());
        assert!((rec.timestamps[3] - 3.0 / 60.0).abs() < 1e-12);
        assert_eq!(rec.frame(1)[0].position, Vec3::new(0.36, 0.37, 0.38));
        assert!((rec.frame(1)[0].rotation - rot(12.0)).norm() < 1e-12);
        assert!(!rec.frame_mask(0)[5] && rec.frame_mask(0)[4]);
        let truth = rec.truth.as_ref().unwrap();
        assert_eq!((truth.joints, truth.betas.len()), (22, 10));
        assert_eq!(rec.offsets.as_ref().unwrap().means[0], Vec3::new(0.02, 0.02, 0.02), "the offsets file wins");
        let without = Recording::from_empose(&clean, None, 60.0).unwrap();
        assert_eq!(without.offsets.unwrap().means[0], Vec3::new(0.01, 0.01, 0.01));
    }
    let (_bad_dir, bad) = tmp("bad_clean.npz");
    NpzOut::new().f64("sensor_pos", &[f, 30], vec![0.0; f * 30]).write_atomic(&bad).unwrap();
    let e = Recording::from_empose(&bad, None, 60.0).unwrap_err().to_string();
    assert!(e.contains("'sensor_pos'") && e.contains("(4, 30)") && e.contains("(4, 36)"), "{e}");
}

fn offsets(t: f64) -> empose_sensors::SubjectOffsets {
    empose_sensors::SubjectOffsets {
        means: vec![Vec3::new(t, 0.0, -t), Vec3::new(0.0, t, 0.0)],
        covs: vec![Mat3::identity() * 1e-6; 2],
        rotations: vec![rot(t), rot(2.0 * t)],
    }
}

#[test]
fn recording_round_trips_and_nan_readings_become_missing() {
    let (f, s) = (3usize, 2usize);
    let mut readings: Vec<SensorReading> = (0..f * s)
        .map(|i| SensorReading { position: Vec3::new(i as f64, 0.5, -1.0), rotation: rot(i as f64) })
        .collect();
    readings[3].position.y = f64::NAN;
    let rec = Recording {
        sensor_names: vec!["a".into(), "b".into()],
        timestamps: vec![0.0, 1.0 / 120.0, 2.0 / 120.0],
        readings,
        mask: vec![true, true, true, true, false, true],
        truth: Some(empose_sensors::GroundTruth {
            poses: vec![Vec3::new(0.1, 0.2, 0.3); f * 2],
            joints: 2,
            betas: vec![1.0],
            trans: vec![Vec3::zeros(); f],
        }),
        offsets: Some(offsets(0.01)),
        worn_offsets: Some(offsets(0.02)),
        clean: Some(
            (0..f * s)
                .map(|i| SensorReading { position: Vec3::new(0.0, i as f64, 0.0), rotation: Mat3::identity() })
                .collect(),
        ),
        flags: Some(vec![0, 1, 2, 4, 8, 16]),
        source: "test".into(),
    };
    let (_path_dir, path) = tmp("r.npz");
    rec.write(&path).unwrap();
    let back = Recording::read(&path).unwrap();
    assert_eq!(back.sensor_names, rec.sensor_names);
    assert_eq!(back.timestamps, rec.timestamps);
    assert_eq!(back.truth, rec.truth);
    assert_eq!((&back.clean, &back.flags), (&rec.clean, &rec.flags));
    assert_eq!((&back.offsets, &back.worn_offsets), (&rec.offsets, &rec.worn_offsets), "both offset sets kept apart");
    assert_eq!(back.mask, vec![true, true, true, false, false, true], "the NaN reading is masked");
    for (a, b) in back.readings.iter().zip(&rec.readings).filter(|(a, _)| a.position.y.is_finite()) {
        assert_eq!(a, b);
    }
}

/// Three sensors over five frames, a dropped sample at frame 2, truth on two joints.
fn moving_recording() -> Recording {
    let (f, s) = (5usize, 3usize);
    let readings = (0..f * s)
        .map(|i| SensorReading { position: Vec3::new(i as f64, 0.1 * i as f64, -0.2), rotation: rot(i as f64) })
        .collect();
    let mut mask = vec![true; f * s];
    mask[2 * s + 1] = false;
    Recording {
        sensor_names: vec!["a".into(), "b".into(), "c".into()],
        timestamps: (0..f).map(|i| 0.5 + i as f64 / 30.0).collect(),
        readings,
        mask,
        truth: Some(empose_sensors::GroundTruth {
            poses: (0..f * 2).map(|i| Vec3::new(0.1 * i as f64, -0.05 * i as f64, 0.3)).collect(),
            joints: 2,
            betas: vec![0.5],
            trans: (0..f).map(|i| Vec3::new(i as f64, 0.0, 1.0)).collect(),
        }),
        offsets: None,
        worn_offsets: None,
        clean: None,
        flags: None,
        source: "test".into(),
    }
}

#[test]
fn upsampling_keeps_every_frame_and_interpolates_between_them() {
    let rec = moving_recording();
    let up = rec.upsampled(2);
    assert_eq!(up.frames(), 9);
    let s = rec.sensors();
    for i in 0..rec.frames() {
        assert_eq!(up.frame(2 * i), rec.frame(i), "input frame {i} is kept exactly");
        assert_eq!(up.frame_mask(2 * i), rec.frame_mask(i));
        assert_eq!(up.timestamps[2 * i], rec.timestamps[i]);
    }
    // Half way: the mean position, the rotation half way along the geodesic.
    let (a, b, m) = (rec.frame(1)[0], rec.frame(2)[0], up.frame(3)[0]);
    assert!((m.position - (a.position + b.position) / 2.0).norm() < 1e-12);
    let half = |x: &Mat3, y: &Mat3| empose_body::rotation::log(&(x.transpose() * y)).norm();
    assert!((half(&a.rotation, &m.rotation) - half(&m.rotation, &b.rotation)).abs() < 1e-9);
    assert!(half(&a.rotation, &m.rotation) > 0.05, "the rotations differ, so the test can fail");
    // A dropped sample is not invented: the frames on either side of it are masked too.
    let dropped: Vec<usize> = (0..up.frames()).filter(|&i| !up.frame_mask(i)[1]).collect();
    assert_eq!(dropped, vec![3, 4, 5]);
    assert_eq!(up.mask.iter().filter(|m| !**m).count(), 3, "{s} sensors, one dropped sample");
    let truth = up.truth.as_ref().unwrap();
    assert_eq!((truth.poses.len(), truth.trans.len()), (18, 9));
    assert_eq!(truth.trans[1], Vec3::new(0.5, 0.0, 1.0));
    assert_eq!(&truth.poses[4..6], &rec.truth.as_ref().unwrap().poses[2..4]);
}

#[test]
fn decimating_an_upsampled_recording_gives_it_back() {
    let rec = moving_recording();
    for k in [2, 3, 4] {
        let back = rec.upsampled(k).decimated(k);
        assert_eq!(back, rec, "factor {k}");
    }
    let every_other = rec.decimated(2);
    assert_eq!(every_other.frames(), 3);
    assert_eq!(every_other.frame(1), rec.frame(2));
    assert_eq!(
        every_other.truth.unwrap().trans,
        vec![Vec3::new(0.0, 0.0, 1.0), Vec3::new(2.0, 0.0, 1.0), Vec3::new(4.0, 0.0, 1.0)]
    );
}
