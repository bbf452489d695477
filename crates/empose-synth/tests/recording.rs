//! One draw, one measurement: a clip simulated as a recording and the same clip
//! synthesised as a training sequence carry the same subject, sensors and truth;
//! the recording gives the estimator a calibration that is close to, but not,
//! the offsets as worn; and a recording scores the same read back from disk.

use std::path::Path;

use empose_body::BodyModel;
use empose_motion::MotionClip;
use empose_sensors::{Recording, PRESET_6};
use empose_synth::{EvalSequence, Sensors, Synthesis, Wearer};

fn setup() -> (BodyModel, Sensors, MotionClip, Vec<String>) {
    let model = BodyModel::open_default();
    let names: Vec<String> = PRESET_6.iter().map(|s| s.to_string()).collect();
    let sensors = Sensors::new(&model, &names).unwrap();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    let mut clip = MotionClip::read(&path).unwrap();
    let j = clip.joints();
    clip.poses.truncate(90 * j);
    clip.trans.truncate(90);
    (model, sensors, clip, names)
}

#[test]
fn a_recording_and_a_sequence_of_one_seed_draw_the_same_subject_and_sensors() {
    let (model, sensors, clip, names) = setup();
    for em in [None, Some(empose_em::EmConfig::default())] {
        let synthesis = Synthesis { em, ..Synthesis::default() };
        let rec = synthesis.recording(&model, &sensors, &clip, 11).unwrap();
        let seq = synthesis.sequence(&model, &sensors, &clip, 0.0, rec.frames(), 11).unwrap();
        let eval = EvalSequence::from_recording(&rec, &names, &model, synthesis.fps).unwrap();
        assert_eq!(eval.truth, seq.truth, "the same body and motion");
        assert_eq!(eval.mask, seq.mask, "the same drops");
        // The sequence has the calibration taken out already; the recording leaves it to the estimator.
        let s = names.len();
        for (i, (raw, done)) in eval.readings.iter().zip(&seq.readings).enumerate() {
            if eval.mask[i] {
                let r = eval.offsets[i % s].remove(raw);
                assert!((r.position - done.position).norm() < 1e-12 && (r.rotation - done.rotation).norm() < 1e-12);
            }
        }
    }
}

#[test]
fn the_estimator_gets_a_calibration_a_few_millimetres_off_the_worn_offsets() {
    let (model, sensors, clip, _) = setup();
    let rec = Synthesis::default().recording(&model, &sensors, &clip, 3).unwrap();
    let (given, worn) = (rec.offsets.as_ref().unwrap(), rec.worn_offsets.as_ref().unwrap());
    let errors: Vec<f64> = given.means.iter().zip(&worn.means).map(|(a, b)| (a - b).norm() * 1e3).collect();
    assert!(errors.iter().all(|&e| e > 0.0 && e < 60.0), "{errors:?} mm");
    assert_eq!(given.covs, worn.covs, "one subject's covariances");

    let skin = Synthesis { wearer: Wearer::Skin, ..Synthesis::default() };
    let rec = skin.recording(&model, &sensors, &clip, 3).unwrap();
    assert!(rec.offsets.is_none() && rec.worn_offsets.is_none(), "nothing to calibrate on the skin");

    // The clip's own shape wins over a random one.
    let mut shaped = clip.clone();
    shaped.betas = vec![0.5, -0.25];
    let rec = Synthesis::default().recording(&model, &sensors, &shaped, 3).unwrap();
    let betas = &rec.truth.as_ref().unwrap().betas;
    assert_eq!(betas.len(), model.shape_dims);
    assert_eq!(&betas[..3], &[0.5, -0.25, 0.0]);
}

#[test]
fn a_recording_scores_the_same_read_back_from_disk() {
    let (model, sensors, clip, names) = setup();
    let synthesis = Synthesis { em: Some(empose_em::EmConfig::default()), ..Synthesis::default() };
    let rec = synthesis.recording(&model, &sensors, &clip, 5).unwrap();
    let dir = tempfile::tempdir().unwrap();
    rec.write(&dir.path().join("r.npz")).unwrap();
    let back = Recording::open(&dir.path().join("r.npz")).unwrap();
    let a = EvalSequence::from_recording(&rec, &names, &model, 60.0).unwrap();
    let b = EvalSequence::from_recording(&back, &names, &model, 60.0).unwrap();
    assert_eq!(a.offsets, b.offsets);
    assert_eq!(a.truth, b.truth);
    assert_eq!(a.mask, b.mask);
}

#[test]
fn a_clip_on_another_skeleton_or_too_short_is_refused() {
    let (model, sensors, clip, _) = setup();
    let mut other = clip.clone();
    other.joint_names[0] = "Pelvis".into();
    let e = Synthesis::default().recording(&model, &sensors, &other, 0).unwrap_err().to_string();
    assert!(e.contains("not on the skeleton"), "{e}");
    let mut short = clip;
    let j = short.joints();
    short.poses.truncate(j);
    short.trans.truncate(1);
    let e = Synthesis::default().recording(&model, &sensors, &short, 0).unwrap_err().to_string();
    assert!(e.contains("at least 2 frames"), "{e}");
}
