//! The bodies of the fuzz targets in `fuzz/` (cargo-fuzz), as plain functions,
//! so that `cargo test` replays every committed corpus entry through exactly the
//! code the fuzzer ran. Each target feeds its bytes to one of empose's readers
//! (BVH, the `.npz` formats, AMASS, the TOML files, manifests, a checkpoint's
//! sidecar and weights) and must return for every input: a reader answers `Ok`
//! or `Err`, and a panic is a finding. Each says whether its reader accepted the
//! input. Whatever a reader accepts is then used the way the program uses it
//! (posed, simulated, retargeted, written and read back), because accepting
//! input that later breaks the program is the same defect one step later.
#![forbid(unsafe_code)]

use std::sync::OnceLock;

use empose_body::{BodyModel, Pose, Vec3};
use empose_motion::split::Split;
use empose_motion::{bvh_from_clip, Bvh, JointLimits, JointMap, MotionClip, Retargeter, TargetSkeleton};
use empose_npz::{NpzOut, NpzReader};
use empose_sensors::{Placement, RigState, SensorReading, SensorRig, Subject};

/// A target: feeds bytes to a reader, and says whether the reader accepted them.
pub type Target = fn(&[u8]) -> bool;

/// Every target by the name of its `fuzz/fuzz_targets/NAME.rs` and `fuzz/corpus/NAME/`.
pub const TARGETS: &[(&str, Target)] = &[
    ("bvh", bvh),
    ("npz_clip", npz_clip),
    ("npz_recording", npz_recording),
    ("npz_body_model", npz_body_model),
    ("npz_amass", npz_amass),
    ("json_manifest", json_manifest),
    ("toml_placement", toml_placement),
    ("toml_subject", toml_subject),
    ("toml_profile", toml_profile),
    ("toml_map", toml_map),
    ("toml_limits", toml_limits),
    ("checkpoint_config", checkpoint_config),
    ("checkpoint_weights", checkpoint_weights),
    ("prior", prior),
    ("stream_packet", stream_packet),
    ("stream_record", stream_record),
];

const ORIGIN: &str = "<fuzz input>";

fn open_model() -> &'static BodyModel {
    static MODEL: OnceLock<BodyModel> = OnceLock::new();
    MODEL.get_or_init(BodyModel::open_default)
}

fn open_target() -> &'static TargetSkeleton {
    static TARGET: OnceLock<TargetSkeleton> = OnceLock::new();
    TARGET.get_or_init(|| empose_synth::target_skeleton(open_model()))
}

fn text(data: &[u8]) -> Option<&str> {
    std::str::from_utf8(data).ok()
}

fn archive(data: &[u8]) -> Option<NpzReader> {
    // An owned copy: the reader keeps its bytes (`'static`), the fuzzer's are borrowed.
    let owned: Vec<u8> = data.into();
    NpzReader::from_bytes(ORIGIN, owned).ok()
}

/// Writing what was read and reading it back must succeed and be a fixed point:
/// the second write gives the same bytes as the first.
fn round_trip<T>(
    first: NpzOut,
    read: impl Fn(NpzReader) -> Result<T, empose_npz::NpzError>,
    write: impl Fn(&T) -> NpzOut,
) {
    let bytes = first.to_bytes();
    let again = NpzReader::from_bytes("<written back>", bytes.clone()).expect("a written archive opens");
    let again = read(again).unwrap_or_else(|e| panic!("what was accepted does not read back after writing: {e}"));
    assert!(write(&again).to_bytes() == bytes, "writing what was read back changed the file");
}

/// A BVH file, plain or gzip: parse, pose a few frames, write and parse again.
pub fn bvh(data: &[u8]) -> bool {
    let Ok(bvh) = Bvh::from_bytes(ORIGIN, data) else { return false };
    for f in 0..bvh.frames().min(4) {
        let _ = bvh.world(f);
    }
    Bvh::parse(&bvh.to_text()).expect("a written BVH parses");
    true
}

/// A motion clip `.npz`: read, derive frame counts, write and read back.
pub fn npz_clip(data: &[u8]) -> bool {
    let Some(r) = archive(data) else { return false };
    let Ok(clip) = MotionClip::from_reader(r) else { return false };
    let _ = (clip.duration_s(), clip.frames_at(30.0), clip.frames_at(120.0));
    round_trip(clip.to_npz(), MotionClip::from_reader, MotionClip::to_npz);
    true
}

/// A sensor recording `.npz` in either layout: read, write and read back. The
/// same bytes are also tried as an EM-POSE `*_offsets.npz` beside a valid
/// EM-POSE recording.
pub fn npz_recording(data: &[u8]) -> bool {
    use empose_sensors::Recording;
    if let (Some(offsets), Some(clean)) = (archive(data), archive(empose_layout_clean())) {
        if let Ok(rec) = Recording::from_empose_reader(clean, Some(offsets), empose_sensors::recording::EMPOSE_FPS) {
            round_trip(rec.to_npz(), Recording::from_reader, Recording::to_npz);
        }
    }
    let Some(r) = archive(data) else { return false };
    let Ok(rec) = Recording::from_reader_any(r) else { return false };
    round_trip(rec.to_npz(), Recording::from_reader, Recording::to_npz);
    true
}

/// A three-frame recording in the EM-POSE real-data layout: 12 sensors, a
/// metre apart, upright and present.
fn empose_layout_clean() -> &'static [u8] {
    static CLEAN: OnceLock<Vec<u8>> = OnceLock::new();
    CLEAN.get_or_init(|| {
        let frames = 3;
        let pos: Vec<f64> = (0..frames * 36).map(|i| (i % 36) as f64 * 0.1).collect();
        let eye = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let oris: Vec<f64> = (0..frames * 12).flat_map(|_| eye).collect();
        let mut out = NpzOut::new();
        out.f64("sensor_pos", &[frames, 36], pos).f64("sensor_oris", &[frames, 108], oris).bool(
            "sensor_masks",
            &[frames, 12],
            vec![true; frames * 12],
        );
        out.to_bytes()
    })
}

/// An AMASS `.npz`: read as a clip on SMPL or SMPL-H, write and read back.
pub fn npz_amass(data: &[u8]) -> bool {
    let Some(r) = archive(data) else { return false };
    let Ok(clip) = MotionClip::from_amass_reader(r) else { return false };
    let _ = (clip.duration_s(), clip.frames_at(60.0));
    round_trip(clip.to_npz(), MotionClip::from_reader, MotionClip::to_npz);
    true
}

/// A motion directory's `manifest.json`: parse and select every split.
pub fn json_manifest(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let Ok(manifest) = empose_motion::Manifest::parse(text, std::path::Path::new(ORIGIN)) else { return false };
    for split in [Split::Train, Split::Validation, Split::Test] {
        let _ = manifest.select(split, &[], None);
        let _ = manifest.select(split, &["cmu-iclone".into()], Some(3));
    }
    let _ = manifest.dataset_names();
    true
}

/// An SMPL-layout body model `.npz`: load, validate, pose and skin at rest.
pub fn npz_body_model(data: &[u8]) -> bool {
    let Some(r) = archive(data) else { return false };
    let Ok(model) = BodyModel::from_reader(r) else { return false };
    let body = empose_body::pose_body(&model, &Pose::rest(&model));
    assert!(
        body.vertices.iter().all(|v| v.iter().all(|x| x.is_finite())),
        "a valid model skins to non-finite vertices"
    );
    true
}

/// A sensor placement table: parse, place on the open model, read at rest.
pub fn toml_placement(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let Ok(placement) = Placement::parse(text, ORIGIN) else { return false };
    let model = open_model();
    let Ok(rig) = SensorRig::new(model, &placement) else { return false };
    let mut state = RigState::default();
    rig.read(model, &Pose::rest(model), &[], &mut state);
    true
}

/// A subject file: parse, take mean and sampled offsets, write and parse again.
pub fn toml_subject(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let Ok(subject) = Subject::parse(text, ORIGIN) else { return false };
    let names: Vec<String> = subject.sensors.iter().map(|s| s.name.clone()).collect();
    let _ = subject.mean_offsets(&names);
    let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(0);
    let _ = subject.sample_offsets(&names, &mut rng);
    Subject::parse(&subject.to_toml(), "<written back>").expect("a written subject parses");
    true
}

/// An EM tracker profile: parse and simulate a short, still recording of two sensors.
pub fn toml_profile(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let Ok(config) = empose_em::EmConfig::parse(text, ORIGIN) else { return false };
    let still = |_t: f64, world: &mut [SensorReading]| {
        let at = |x: f64| SensorReading { position: Vec3::new(x, 0.2, 0.1), rotation: empose_body::Mat3::identity() };
        world.copy_from_slice(&[at(0.4), at(-0.5)]);
        at(0.0)
    };
    let prior = [Vec3::new(1.0, 0.0, 0.0), Vec3::new(-1.0, 0.0, 0.0)];
    let out = empose_em::simulate(&config, 0.05, 60.0, &prior, 1, still);
    assert_eq!(out.readings.len(), out.timestamps.len() * 2, "one reading per sensor and output frame");
    true
}

/// A joint map: parse and retarget three frames of the open model's own skeleton.
pub fn toml_map(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let Ok(map) = JointMap::parse(text, ORIGIN) else { return false };
    let target = open_target();
    let bvh = demo_bvh();
    let Ok(retargeter) = Retargeter::new(bvh, &map, target) else { return false };
    let _ = retargeter.run(bvh, ORIGIN, None);
    true
}

/// An anatomical limits table: parse for the open model and check a rest frame.
pub fn toml_limits(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let target = open_target();
    let Ok(limits) = JointLimits::parse(text, ORIGIN, target) else { return false };
    let rest = vec![empose_body::Mat3::identity(); target.names.len()];
    let _ = limits.violations(&rest);
    let _ = limits.report_poses(&vec![Vec3::zeros(); target.names.len() * 2], target.names.len());
    true
}

/// A checkpoint's `config.json`, bound to the weights of the tiny test checkpoint.
pub fn checkpoint_config(data: &[u8]) -> bool {
    let Some(text) = text(data) else { return false };
    let Ok(config) = empose_model::ModelConfig::parse(text, ORIGIN) else { return false };
    bind(config, tiny_weights())
}

/// A checkpoint's `weights.safetensors`, bound to the sidecar of the tiny test checkpoint.
pub fn checkpoint_weights(data: &[u8]) -> bool {
    let Ok(weights) = empose_nn::Weights::from_bytes(ORIGIN, data) else { return false };
    bind(tiny_config().clone(), &weights)
}

/// A pose prior (`fit --prior`): bound to the open model, then one frame of
/// the 6 sensors at rest fitted under it (a few iterations).
pub fn prior(data: &[u8]) -> bool {
    let Ok(prior) = empose_fit::PosePrior::from_bytes(ORIGIN, data) else { return false };
    let model = open_model();
    let Ok(prior) = prior.for_model(model) else { return false };
    let rig = SensorRig::new(model, &Placement::preset("6", model).expect("the 6-sensor preset")).expect("its rig");
    let mut state = RigState::default();
    rig.read(model, &Pose::rest(model), &[], &mut state);
    let settings = empose_fit::FitSettings { iterations: 3, first_iterations: 3, ..Default::default() };
    let fitter =
        empose_fit::Fitter { model, rig: &rig, prior: &prior, method: empose_fit::FitMethod::PosOri, settings };
    let poses = fitter.fit(&state.readings, &vec![true; rig.len()], &[]).expect("one frame of the rig's own readings");
    assert_eq!(poses.len(), 1, "one pose per frame");
    true
}

/// Binds a sidecar and weights as `Estimator::new` does; the networks are
/// checked against the weights first, so that the body model (tens of MB) is
/// copied only for a pair that fits.
fn bind(config: empose_model::ModelConfig, weights: &empose_nn::Weights) -> bool {
    if empose_model::nets::Network::load(&config, weights).is_err() {
        return false;
    }
    empose_model::Estimator::new(config, weights, open_model().clone()).is_ok_and(|e| estimates_at_rest(&e))
}

/// A bound checkpoint runs on two frames of its sensors read at rest, one
/// sensor missing in the second.
fn estimates_at_rest(est: &empose_model::Estimator) -> bool {
    let mut state = RigState::default();
    est.rig.read(&est.model, &Pose::rest(&est.model), &[], &mut state);
    let frame: Vec<SensorReading> = state.readings.clone();
    let readings = [frame.clone(), frame].concat();
    let mut mask = vec![true; readings.len()];
    mask[readings.len() - 1] = false;
    let poses = est.estimate(&readings, &mask).expect("readings of the checkpoint's own rig are accepted");
    assert_eq!(poses.len(), 2, "one pose per frame");
    true
}

/// A small LGD-RNN checkpoint made by `empose train` (6 sensors), so that
/// weights files the size of a fuzz input can match it.
const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../empose-model/tests/data/tiny-lgd-rnn");

fn tiny_config() -> &'static empose_model::ModelConfig {
    static CONFIG: OnceLock<empose_model::ModelConfig> = OnceLock::new();
    CONFIG.get_or_init(|| {
        empose_model::ModelConfig::read(&std::path::Path::new(TINY).join("config.json")).expect("tiny sidecar")
    })
}

fn tiny_weights() -> &'static empose_nn::Weights {
    static WEIGHTS: OnceLock<empose_nn::Weights> = OnceLock::new();
    WEIGHTS.get_or_init(|| {
        empose_nn::Weights::read(&std::path::Path::new(TINY).join("weights.safetensors")).expect("tiny weights")
    })
}

/// Three frames of the demo walk as a BVH on the open model's skeleton.
fn demo_bvh() -> &'static Bvh {
    static BVH: OnceLock<Bvh> = OnceLock::new();
    BVH.get_or_init(|| {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/motion/demo-walk.npz");
        let mut clip = MotionClip::read(std::path::Path::new(path)).expect("demo clip");
        let j = clip.joints();
        clip.poses.truncate(3 * j);
        clip.trans.truncate(3);
        let target = open_target();
        bvh_from_clip(&clip, &target.parents, &target.rest_joints)
    })
}

/// Sensor packets (`empose stream`): the bytes cut into packets as a TCP reader
/// frames them (the declared length, else one byte skipped), each parsed; every
/// parsed packet encodes back to its bytes and goes through frame assembly,
/// whose frames must leave in order with finite readings.
pub fn stream_packet(data: &[u8]) -> bool {
    use empose_stream::{Assembler, AssemblerSettings, Frame, Packet};
    use std::time::Duration;
    let settings = AssemblerSettings { sensors: 12, window: 1, max_wait: Duration::from_millis(5) };
    let mut assembler = Assembler::new(settings);
    let (mut rest, mut accepted, mut t) = (data, false, Duration::ZERO);
    let mut frames: Vec<Frame> = Vec::new();
    while !rest.is_empty() {
        let len = Packet::declared_len(rest).unwrap_or(1).clamp(1, rest.len());
        let (bytes, tail) = rest.split_at(len);
        rest = tail;
        if let Ok(packet) = Packet::decode(bytes) {
            assert_eq!(packet.encode(), bytes, "a parsed packet encodes back to its bytes");
            accepted = true;
            t += Duration::from_millis(1);
            frames.extend(assembler.push(&packet, t));
        }
    }
    frames.extend(assembler.finish());
    let resynced = assembler.counts.resyncs > 0;
    for (i, f) in frames.iter().enumerate() {
        assert_eq!((f.readings.len(), f.mask.len()), (12, 12));
        assert!(f.readings.iter().zip(&f.mask).all(|(r, &m)| !m || r.position.iter().all(|v| v.is_finite())));
        if i > 0 && !resynced {
            let step = f.sequence.wrapping_sub(frames[i - 1].sequence) as i32;
            assert!(step > 0, "frames leave in order");
        }
    }
    accepted
}

/// A stream recording (`stream --record`, read by `infer`): read whole; what it
/// reads is one reading and one mask entry per sensor and frame, with a
/// timestamp per frame that never goes back.
pub fn stream_record(data: &[u8]) -> bool {
    let Ok(read) = empose_stream::record::from_bytes(ORIGIN, data) else { return false };
    let rec = &read.recording;
    let s = rec.sensor_names.len();
    assert_eq!(rec.readings.len(), rec.timestamps.len() * s);
    assert_eq!(rec.mask.len(), rec.readings.len());
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_em_pose_recording_offsets_files_are_tried_beside_reads() {
        let clean = archive(empose_layout_clean()).unwrap();
        let rec = empose_sensors::Recording::from_empose_reader(clean, None, 60.0).unwrap();
        assert_eq!((rec.frames(), rec.sensors()), (3, 12));
    }
}
