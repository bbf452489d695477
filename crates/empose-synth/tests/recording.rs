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
        let eval = EvalSequence::from_recording(&rec, &names, &model, synthesis.fps, false).unwrap();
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
    let a = EvalSequence::from_recording(&rec, &names, &model, 60.0, false).unwrap();
    let b = EvalSequence::from_recording(&back, &names, &model, 60.0, false).unwrap();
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

#[test]
fn known_subjects_are_worn_one_per_sequence_and_a_given_calibration_is_taken_as_it_is() {
    use rand::SeedableRng;
    let (model, sensors, clip, names) = setup();
    let draw = |seed| empose_sensors::Subject::random(&names, &mut rand::rngs::StdRng::seed_from_u64(seed));
    let (a, b) = (draw(1), draw(2));
    let rotations = |s: &empose_sensors::Subject| -> Vec<_> {
        s.mean_offsets(&names).unwrap().iter().map(|o| o.rotation).collect()
    };
    let one_of = Synthesis { wearer: Wearer::OneOf(vec![a.clone(), b.clone()]), ..Synthesis::default() };
    let mut worn_by = [0, 0];
    for seed in 0..12 {
        let rec = one_of.recording(&model, &sensors, &clip, seed).unwrap();
        let worn = &rec.worn_offsets.as_ref().unwrap().rotations;
        let k = [&a, &b].iter().position(|s| &rotations(s) == worn).expect("worn by one of the two subjects");
        worn_by[k] += 1;
    }
    assert!(worn_by[0] > 0 && worn_by[1] > 0, "{worn_by:?}");
    let empty = Synthesis { wearer: Wearer::OneOf(Vec::new()), ..Synthesis::default() };
    assert!(empty.recording(&model, &sensors, &clip, 0).unwrap_err().to_string().contains("no subjects"));

    // Worn by a, calibrated as b: the estimator is given b's mean offsets, exactly.
    let given =
        Synthesis { wearer: Wearer::OneOf(vec![a.clone()]), calibration: Some(b.clone()), ..Synthesis::default() };
    let rec = given.recording(&model, &sensors, &clip, 4).unwrap();
    let b_mean = b.mean_offsets(&names).unwrap();
    let offsets = rec.offsets.as_ref().unwrap();
    assert!(offsets.means.iter().zip(&b_mean).all(|(m, o)| (m - o.translation).norm() < 1e-12));
    assert_eq!(offsets.rotations, rotations(&b));
    assert_eq!(rec.worn_offsets.as_ref().unwrap().rotations, rotations(&a));
}

#[test]
fn the_no_t_ablation_wears_and_calibrates_rotations_only_and_no_rt_the_skin() {
    let (model, sensors, clip, _) = setup();
    let no_t = Synthesis { offset_model: empose_model::OffsetModel::NoTranslation, ..Synthesis::default() };
    let rec = no_t.recording(&model, &sensors, &clip, 3).unwrap();
    let (given, worn) = (rec.offsets.as_ref().unwrap(), rec.worn_offsets.as_ref().unwrap());
    assert!(given.means.iter().chain(&worn.means).all(|t| t.norm() == 0.0));
    let full = Synthesis::default().recording(&model, &sensors, &clip, 3).unwrap();
    assert!(full.worn_offsets.as_ref().unwrap().means.iter().all(|t| t.norm() > 1e-3));
    assert!(worn.rotations.iter().all(|r| (r - empose_body::Mat3::identity()).norm() > 1e-3));
    let no_rt = Synthesis { offset_model: empose_model::OffsetModel::Raw, ..Synthesis::default() };
    let rec = no_rt.recording(&model, &sensors, &clip, 3).unwrap();
    let worn = rec.worn_offsets.as_ref().map(|w| w.means.iter().all(|t| t.norm() == 0.0)).unwrap_or(true);
    assert!(worn, "no [R|t] puts the sensors on the skin");
}

#[test]
fn a_recording_lacking_sensors_is_refused_unless_the_estimator_serves_subsets() {
    let (model, sensors, clip, names) = setup();
    let rec = Synthesis::default().recording(&model, &sensors, &clip, 3).unwrap();
    let mut twelve: Vec<String> = empose_sensors::PRESET_12.iter().map(|s| s.to_string()).collect();
    let err = empose_synth::sensor_inputs(&rec, &twelve, false).unwrap_err().to_string();
    assert!(err.contains("no sensor 'right_upper_arm'") && err.contains("--subsets"), "{err}");
    let got = empose_synth::sensor_inputs(&rec, &twelve, true).unwrap();
    let worn: Vec<bool> = twelve.iter().map(|n| names.contains(n)).collect();
    assert_eq!(got.worn, worn);
    let full = empose_synth::sensor_inputs(&rec, &names, false).unwrap();
    assert!(full.worn.is_empty(), "nothing lacking: all worn");
    let (s, k) = (twelve.len(), names.len());
    for f in 0..rec.frames() {
        for (i, n) in twelve.iter().enumerate() {
            match names.iter().position(|m| m == n) {
                Some(j) => {
                    assert_eq!(got.readings[f * s + i], full.readings[f * k + j]);
                    assert_eq!(got.mask[f * s + i], full.mask[f * k + j]);
                }
                None => {
                    assert!(!got.mask[f * s + i] && got.readings[f * s + i] == empose_sensors::SensorReading::absent())
                }
            }
        }
    }
    // Scored as worn: the paper's frames are those with the recorded sensors present.
    let seq = EvalSequence::from_recording(&rec, &twelve, &model, 60.0, true).unwrap();
    assert!(seq.scoring_mask().iter().all(|&m| m), "ideal sensors: nothing the recording has is missing");
    // The anchor cannot be lacking.
    twelve.retain(|n| n != "back");
    let mut no_back = rec.clone();
    no_back.sensor_names[0] = "spare".into();
    let err = empose_synth::sensor_inputs(&no_back, &[&["back".to_string()][..], &twelve].concat(), true).unwrap_err();
    assert!(err.to_string().contains("no sensor 'back', the anchor"), "{err}");
}
