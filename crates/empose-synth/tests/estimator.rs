//! The estimator on small checkpoints made by `empose train`
//! (empose-model/tests/data), fed synthetic sequences: causal
//! streaming equals offline estimation, missing sensors are data, bad input and
//! bad checkpoints are refused with errors that say what is wrong.

use std::path::{Path, PathBuf};

use empose_body::{BodyModel, Vec3};
use empose_model::{Estimator, ModelConfig};
use empose_motion::MotionClip;
use empose_synth::{Sensors, Sequence, Synthesis};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../empose-model/tests/data").join(name)
}

fn demo_clip() -> MotionClip {
    MotionClip::read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz")).unwrap()
}

fn sequence(est: &Estimator, frames: usize, em: bool) -> Sequence {
    let sensors = Sensors::new(&est.model, &est.config.sensors).unwrap();
    let synth = Synthesis { em: em.then(empose_em::EmConfig::default), ..Synthesis::default() };
    synth.sequence(&est.model, &sensors, &demo_clip(), 0.2, frames, 5).unwrap()
}

#[test]
fn causal_stream_equals_offline_estimate() {
    let est = Estimator::load(&data("tiny-lgd-rnn"), BodyModel::open_default()).unwrap();
    assert!(est.config.arch.causal());
    let seq = sequence(&est, 90, true);
    // Bit for bit with the streaming arithmetic; the default blocked path rounds
    // differently (tests/offline.rs bounds it on the shipped models: on this
    // untrained checkpoint rounding grows with every LGD step).
    let offline = est.clone().bit_exact(true).estimate(&seq.readings, &seq.mask).unwrap();
    let streamed = empose_synth::estimate(&est, &seq.readings, &seq.mask, &[], true).unwrap();
    assert_eq!(streamed, offline);
    // A reset stream starts over exactly.
    let s = est.rig.len();
    let mut stream = est.stream().unwrap();
    for (r, m) in seq.readings.chunks(s).zip(seq.mask.chunks(s)).take(30) {
        stream.push(r, m).unwrap();
    }
    stream.reset();
    let again = stream.push(&seq.readings[..s], &seq.mask[..s]).unwrap();
    assert!((again.rotations[0] - offline[0].rotations[0]).norm() < 1e-6);
}

#[test]
fn missing_and_nan_sensors_are_data_not_crashes() {
    let est = Estimator::load(&data("tiny-lgd-rnn"), BodyModel::open_default()).unwrap();
    let mut seq = sequence(&est, 40, false);
    let s = est.rig.len();
    for f in 0..40 {
        // The anchor (back) drops for a while, a wrist is NaN, a leg is masked.
        if (10..20).contains(&f) {
            seq.mask[f * s] = false;
        }
        seq.readings[f * s + 2].position = Vec3::new(f64::NAN, 0.0, 0.0);
        seq.mask[f * s + 3] = f % 3 != 0;
    }
    // Everything missing from the start, for a few frames.
    for v in &mut seq.mask[..3 * s] {
        *v = false;
    }
    let poses = est.estimate(&seq.readings, &seq.mask).unwrap();
    assert_eq!(poses.len(), 40);
    for p in &poses {
        assert!(p.rotations.iter().all(|r| r.iter().all(|v| v.is_finite())));
        assert!(p.trans.iter().all(|v| v.is_finite()) && p.betas.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn bidirectional_checkpoint_runs_offline_and_refuses_to_stream() {
    let est = Estimator::load(&data("tiny-birnn"), BodyModel::open_default()).unwrap();
    let seq = sequence(&est, 30, false);
    assert_eq!(est.estimate(&seq.readings, &seq.mask).unwrap().len(), 30);
    let e = est.stream().unwrap_err().to_string();
    assert!(e.contains("not causal"), "{e}");
}

#[test]
fn wrong_inputs_and_checkpoints_are_refused_by_name() {
    let est = Estimator::load(&data("tiny-lgd-rnn"), BodyModel::open_default()).unwrap();
    let seq = sequence(&est, 5, false);
    let e = est.estimate(&seq.readings[..7], &seq.mask[..7]).unwrap_err().to_string();
    assert!(e.contains("6 sensor readings"), "{e}");
    let e = est.clone().with_offsets(vec![Default::default(); 2]).unwrap_err().to_string();
    assert!(e.contains("2 offsets given for 6 sensors"), "{e}");

    let dir = tempfile::tempdir().unwrap();
    let cfg = std::fs::read_to_string(data("tiny-lgd-rnn/config.json")).unwrap();
    std::fs::write(dir.path().join("config.json"), cfg.replace("\"format\": 1", "\"format\": 9")).unwrap();
    std::fs::copy(data("tiny-lgd-rnn/weights.safetensors"), dir.path().join("weights.safetensors")).unwrap();
    let e = Estimator::load(dir.path(), BodyModel::open_default()).unwrap_err().to_string();
    assert!(e.contains("config.json") && e.contains("format 9"), "{e}");

    std::fs::write(dir.path().join("config.json"), cfg.replace("\"rnn_hidden\": 16", "\"rnn_hidden\": 32")).unwrap();
    let e = Estimator::load(dir.path(), BodyModel::open_default()).unwrap_err().to_string();
    assert!(e.contains("weights.safetensors") && e.contains("init.rnn.") && e.contains("[64]"), "{e}");

    std::fs::write(dir.path().join("config.json"), cfg.replace("\"left_lower_leg\"\n", "\"left_pinky\"\n")).unwrap();
    let e = Estimator::load(dir.path(), BodyModel::open_default()).unwrap_err().to_string();
    assert!(e.contains("left_pinky"), "{e}");

    std::fs::write(dir.path().join("config.json"), "{ not json").unwrap();
    let e = ModelConfig::read(&dir.path().join("config.json")).unwrap_err().to_string();
    assert!(e.contains("not a checkpoint sidecar"), "{e}");
}

#[test]
fn f16_storage_is_computed_in_f16_and_agrees_with_f32() {
    use safetensors::tensor::{Dtype, TensorView};
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(data("tiny-lgd-rnn/config.json"), dir.path().join("config.json")).unwrap();
    let bytes = std::fs::read(data("tiny-lgd-rnn/weights.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let halves: Vec<(String, Vec<usize>, Vec<u8>)> = st
        .tensors()
        .into_iter()
        .map(|(name, view)| {
            assert_eq!(view.dtype(), Dtype::F32);
            let h: Vec<u8> = view
                .data()
                .chunks_exact(4)
                .flat_map(|c| half::f16::from_f32(f32::from_le_bytes([c[0], c[1], c[2], c[3]])).to_le_bytes())
                .collect();
            (name, view.shape().to_vec(), h)
        })
        .collect();
    let views: Vec<(String, TensorView)> =
        halves.iter().map(|(n, s, d)| (n.clone(), TensorView::new(Dtype::F16, s.clone(), d).unwrap())).collect();
    safetensors::serialize_to_file(views, None, &dir.path().join("weights.safetensors")).unwrap();
    assert!(empose_nn::Weights::read(&dir.path().join("weights.safetensors")).unwrap().is_half());

    let full = Estimator::load(&data("tiny-lgd-rnn"), BodyModel::open_default()).unwrap();
    let half = Estimator::load(dir.path(), BodyModel::open_default()).unwrap();
    let seq = sequence(&full, 60, false);
    let a = full.estimate(&seq.readings, &seq.mask).unwrap();
    let b = half.estimate(&seq.readings, &seq.mask).unwrap();
    let worst = a
        .iter()
        .zip(&b)
        .flat_map(|(p, q)| p.rotations.iter().zip(&q.rotations).map(|(x, y)| (x - y).norm()))
        .fold(0.0, f64::max);
    assert!(worst > 0.0 && worst < 0.02, "f16 vs f32 rotations differ by {worst} rad");
}

#[test]
fn an_ablated_offset_model_takes_out_only_the_offsets_it_models() {
    use empose_model::OffsetModel;
    use empose_sensors::SensorOffset;
    let full = Estimator::load(&data("tiny-lgd-rnn"), BodyModel::open_default()).unwrap();
    let with_model = |m: OffsetModel| {
        let mut e = full.clone();
        e.config.offsets = m;
        e
    };
    let seq = sequence(&full, 12, false);
    let offsets: Vec<SensorOffset> = (0..full.rig.len())
        .map(|i| SensorOffset {
            translation: Vec3::new(0.01, 0.02 * i as f64, -0.015),
            rotation: empose_body::rotation::exp(&Vec3::new(0.4, -0.1 * i as f64, 0.2)),
        })
        .collect();
    let run = |e: &Estimator, o: &[SensorOffset]| {
        e.clone().with_offsets(o.to_vec()).unwrap().estimate(&seq.readings, &seq.mask).unwrap()
    };
    let differ = |a: &[empose_body::Pose], b: &[empose_body::Pose]| {
        a.iter().zip(b).map(|(p, q)| (p.trans - q.trans).norm()).fold(0.0, f64::max)
    };
    let raw_model = with_model(OffsetModel::Raw);
    assert_eq!(differ(&run(&raw_model, &offsets), &run(&raw_model, &[])), 0.0);
    let rotations: Vec<SensorOffset> =
        offsets.iter().map(|o| SensorOffset { translation: Vec3::zeros(), rotation: o.rotation }).collect();
    assert_eq!(differ(&run(&with_model(OffsetModel::NoTranslation), &offsets), &run(&full, &rotations)), 0.0);
    // The offsets matter, so the two checks above can fail.
    assert!(differ(&run(&full, &offsets), &run(&full, &rotations)) > 1e-4);
    assert!(differ(&run(&full, &rotations), &run(&full, &[])) > 1e-4);
}

/// Omega holds the articulated joints only; written back into a pose, the fixed
/// ones must sit where motion data holds them (the T-pose rotations). At zero,
/// every estimate's hips were bent 10° away from the bodies the networks learned
/// and the sensors measured: the knees and ankles 40-80 mm off on clean input.
#[test]
fn the_true_omega_written_back_is_the_true_body_and_reads_its_own_sensors() {
    use empose_body::{Kinematics, Pose};
    use empose_model::gradient::{LgdGradient, Scratch};
    use empose_model::{rig_for, ParamLayout};
    let model = BodyModel::open_default();
    let layout = ParamLayout::articulated(&model);
    assert!(layout.joints.len() < model.num_joints(), "the open model has fixed joints, which this test is about");
    let names: Vec<String> = empose_sensors::PRESET_12.iter().map(|s| s.to_string()).collect();
    let rig = rig_for(&model, &names).unwrap();
    let g = LgdGradient::new(&model, &rig, empose_sensors::LossConfig::default(), &layout);
    let (mut scratch, mut st) = (Scratch::default(), empose_sensors::RigState::default());
    let mut out = vec![0.0; layout.len()];
    let clip = demo_clip();
    for f in (0..clip.frames()).step_by(7) {
        let truth = Pose::from_parts(&model, clip.frame(f), Vec3::zeros(), &[0.4, -0.8, 0.2]);
        let omega = layout.from_pose(&truth);
        let back = layout.to_pose(&model, &omega);
        let (kt, kb) = (Kinematics::new(&model, &truth), Kinematics::new(&model, &back));
        let worst = kt.positions.iter().zip(&kb.positions).map(|(a, b)| (a - b).norm()).fold(0.0, f64::max);
        assert!(worst < 1e-6, "frame {f}: a joint of the written-back pose is {:.1} mm off the truth", worst * 1e3);
        rig.read(&model, &truth, &[], &mut st);
        let (loss, _) = g.evaluate(&omega, &st.readings, &[true; 12], &mut scratch, &mut out);
        assert!(loss < 1e-9, "frame {f}: L_r at the true Omega against its own sensors is {loss}");
    }
}
