//! A whole recording in blocks of frames through matrix products (the default
//! offline path) against the streaming arithmetic, on the shipped models and the
//! demo walk through the simulated EM tracker: `bit_exact` reproduces a stream
//! bit for bit, the blocked path differs by rounding only.
//!
//! Why a bound on rounding is safe although L_r is not smooth: the authors' L_r
//! is a sum of unsquared norms, whose gradient `r / |r|` turns with its residual
//! `r` and is undefined at `r = 0`. A perturbation `e` of Omega moves the
//! gradient input by about `|e| / |r|`, so rounding (`|e|` ~ 1e-7 relative) is
//! amplified only where a residual is as small as the rounding itself; with the
//! tracker's noise (millimetres and tenths of a degree per sensor) no residual
//! comes near that, and each learned step is a smooth MLP of its input. The
//! measured gap (tens of nanometres to a few micrometres per joint) is what the
//! bounds below hold, with a wide margin.

use std::path::Path;

use empose_body::{BodyModel, Kinematics, Pose};
use empose_model::{Estimator, ShapeMode};
use empose_motion::MotionClip;
use empose_synth::{EvalSequence, Sensors, Synthesis};

fn root() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
}

fn joints(model: &BodyModel, poses: &[Pose]) -> Vec<Vec<empose_body::Vec3>> {
    poses.iter().map(|p| Kinematics::new(model, p).positions).collect()
}

fn mpjpe_mm(a: &[Vec<empose_body::Vec3>], b: &[Vec<empose_body::Vec3>]) -> f64 {
    let (sum, count) = a
        .iter()
        .zip(b)
        .flat_map(|(p, q)| p.iter().zip(q).map(|(x, y)| (x - y).norm()))
        .fold((0.0, 0usize), |(s, n), d| (s + d, n + 1));
    1e3 * sum / count as f64
}

/// A shipped model calibrated for the demo walk through the EM simulation
/// (subject and noise from `seed`), and that recording as `eval` scores it.
fn demo_input(model: &BodyModel, name: &str, seed: u64) -> (Estimator, EvalSequence) {
    let clip = MotionClip::read(&root().join("assets/motion/demo-walk.npz")).unwrap();
    let est = Estimator::load(&root().join("assets/models").join(name), model.clone()).unwrap();
    let sensors = Sensors::new(model, &est.config.sensors).unwrap();
    let synthesis = Synthesis { em: Some(empose_em::EmConfig::default()), fps: est.config.fps, ..Synthesis::default() };
    let rec = synthesis.recording(model, &sensors, &clip, seed).unwrap();
    let seq = EvalSequence::from_recording(&rec, &est.config.sensors, model, synthesis.fps, false).unwrap();
    (est.with_offsets(seq.offsets.clone()).unwrap(), seq)
}

#[test]
fn blocked_offline_estimates_equal_streaming_up_to_rounding_on_the_shipped_models() {
    let model = BodyModel::open_default();
    for name in ["lgd-rnn-12", "lgd-rnn-6"] {
        let (est, seq) = demo_input(&model, name, 3);
        // More frames than one block, and not a multiple of it.
        assert!(seq.truth.len() > 300, "{} frames", seq.truth.len());

        let streamed = empose_synth::estimate(&est, &seq.readings, &seq.mask, &[], true).unwrap();
        let exact = est.clone().bit_exact(true).estimate(&seq.readings, &seq.mask).unwrap();
        assert_eq!(exact, streamed, "{name}: bit_exact differs from the stream");
        let blocked = est.estimate(&seq.readings, &seq.mask).unwrap();
        assert_ne!(blocked, streamed, "{name}: the blocked path is expected to round differently");

        let (truth, s, b) = (joints(&model, &seq.truth), joints(&model, &streamed), joints(&model, &blocked));
        let worst =
            s.iter().zip(&b).flat_map(|(p, q)| p.iter().zip(q).map(|(x, y)| (x - y).norm())).fold(0.0f64, f64::max);
        let (e_stream, e_blocked) = (mpjpe_mm(&s, &truth), mpjpe_mm(&b, &truth));
        eprintln!("{name}: worst joint {:.2e} m, MPJPE {e_stream:.4} (stream) / {e_blocked:.4} mm (blocked)", worst);
        assert!(worst < 1e-4, "{name}: a joint moved {worst} m between the paths");
        assert!((e_stream - e_blocked).abs() < 0.01, "{name}: MPJPE {e_stream} vs {e_blocked} mm");
        let shape = streamed
            .iter()
            .zip(&blocked)
            .flat_map(|(p, q)| p.betas.iter().zip(&q.betas))
            .fold(0.0f64, |w, (x, y)| w.max((x - y).abs()));
        assert!(shape < 1e-4, "{name}: shape moved by {shape}");
    }
}

#[test]
fn streams_stepped_together_equal_separate_streams_up_to_rounding() {
    let model = BodyModel::open_default();
    let (est, seq) = demo_input(&model, "lgd-rnn-12", 4);
    let s = est.rig.len();
    let frame = |k: usize, t: usize| {
        // Stream k plays the recording from frame 7k on.
        let f = (7 * k + t) % seq.truth.len();
        (&seq.readings[f * s..(f + 1) * s], &seq.mask[f * s..(f + 1) * s])
    };
    // Few rows per group (each weight widened once per row group) and many in
    // one group (the matrix widened, then sgemm).
    for (count, groups) in [(5, 2), (20, 1)] {
        let mut together = est.streams(count, groups).unwrap();
        assert_eq!(together.len(), count);
        let mut alone: Vec<_> = (0..count).map(|_| est.stream().unwrap()).collect();
        let mut worst = 0.0f64;
        for t in 0..60 {
            if t == 40 {
                // Stream 3 starts over; the others carry on.
                together.reset(3).unwrap();
                alone[3].reset();
            }
            let frames: Vec<_> = (0..count).map(|k| frame(k, t)).collect();
            let poses = together.push(&frames).unwrap();
            for (k, stream) in alone.iter_mut().enumerate() {
                let want = stream.push(frames[k].0, frames[k].1).unwrap();
                let (a, b) = (Kinematics::new(&model, &want).positions, Kinematics::new(&model, &poses[k]).positions);
                worst = a.iter().zip(&b).map(|(x, y)| (x - y).norm()).fold(worst, f64::max);
            }
        }
        eprintln!("{count} streams in {groups} groups: worst joint {worst:.2e} m");
        assert!(worst < 1e-4, "{count} streams: a joint differs by {worst} m");
    }
    // One stream alone runs matrix-vector products, as a `Stream` does: bit for bit.
    let (mut one, mut alone) = (est.streams(1, 0).unwrap(), est.stream().unwrap());
    for t in 0..30 {
        let (r, m) = frame(0, t);
        assert_eq!(one.push(&[(r, m)]).unwrap()[0], alone.push(r, m).unwrap(), "frame {t}");
    }
    let e = est.streams(2, 1).unwrap().push(&[frame(0, 0)]).unwrap_err().to_string();
    assert!(e.contains("1 frames given for 2 streams"), "{e}");
    let e = est.streams(2, 1).unwrap().push(&[frame(0, 0), (&seq.readings[..3], &seq.mask[..3])]).unwrap_err();
    assert!(e.to_string().contains("stream 1") && e.to_string().contains("expected 12"), "{e}");
}

#[test]
fn int8_weights_stay_near_f16_and_stream_as_they_run_offline() {
    let model = BodyModel::open_default();
    let (est, seq) = demo_input(&model, "lgd-rnn-12", 5);
    let q = est.clone().int8();
    assert_eq!((est.storage(), q.storage()), ("f16", "int8"));
    let half = empose_synth::estimate(&est, &seq.readings, &seq.mask, &[], true).unwrap();
    let streamed = empose_synth::estimate(&q, &seq.readings, &seq.mask, &[], true).unwrap();
    let offline = q.estimate(&seq.readings, &seq.mask).unwrap();
    let truth = joints(&model, &seq.truth);
    let (h, s, o) = (joints(&model, &half), joints(&model, &streamed), joints(&model, &offline));
    let (e_half, e_int8) = (mpjpe_mm(&h, &truth), mpjpe_mm(&s, &truth));
    // The weights' rounding moves every pose a little (this is the accuracy the
    // int8 option trades, measured on the test split in docs/performance.md) ...
    let moved = mpjpe_mm(&s, &h);
    eprintln!("MPJPE f16 {e_half:.3} mm, int8 {e_int8:.3} mm; int8 against f16 {moved:.3} mm");
    assert!(moved > 0.01 && moved < 3.0, "int8 moved the joints by {moved} mm on average");
    assert!((e_int8 - e_half).abs() < 1.0, "MPJPE {e_half} (f16) vs {e_int8} (int8)");
    // ... and offline (matrix products on the widened int8 matrix, inputs not
    // rounded to i16) differs from its stream by the inputs' rounding only.
    let gap = mpjpe_mm(&o, &s);
    eprintln!("int8 offline against int8 stream: {gap:.4} mm");
    assert!(gap < 0.1, "int8 offline and streamed differ by {gap} mm on average");
}

#[test]
fn each_stream_wears_its_own_subjects_offsets() {
    let model = BodyModel::open_default();
    // Two people: the estimator calibrated for the first, the second's
    // calibration given to stream 1 alone.
    let (est, first) = demo_input(&model, "lgd-rnn-12", 6);
    let (second_est, second) = demo_input(&model, "lgd-rnn-12", 7);
    assert_ne!(first.offsets, second.offsets);
    let s = est.rig.len();
    let mut together = est.streams(2, 1).unwrap();
    together.set_offsets(1, &second.offsets).unwrap();
    let (mut a, mut b) = (est.stream().unwrap(), second_est.stream().unwrap());
    let mut uncalibrated = est.stream().unwrap();
    let (mut worst, mut wrong) = (0.0f64, 0.0f64);
    for f in 0..80 {
        let one = (&first.readings[f * s..(f + 1) * s], &first.mask[f * s..(f + 1) * s]);
        let two = (&second.readings[f * s..(f + 1) * s], &second.mask[f * s..(f + 1) * s]);
        let poses = together.push(&[one, two]).unwrap();
        let want = [a.push(one.0, one.1).unwrap(), b.push(two.0, two.1).unwrap()];
        let other = uncalibrated.push(two.0, two.1).unwrap();
        for (p, q) in poses.iter().zip(&want) {
            let (x, y) = (Kinematics::new(&model, p).positions, Kinematics::new(&model, q).positions);
            worst = x.iter().zip(&y).map(|(u, v)| (u - v).norm()).fold(worst, f64::max);
        }
        let (x, y) = (Kinematics::new(&model, &poses[1]).positions, Kinematics::new(&model, &other).positions);
        wrong = x.iter().zip(&y).map(|(u, v)| (u - v).norm()).fold(wrong, f64::max);
    }
    assert!(worst < 1e-4, "a stream differs from its own subject's stream by {worst} m");
    // The second subject's offsets matter: with the first's, its poses move.
    assert!(wrong > 5e-3, "the second subject's calibration changed nothing ({wrong} m)");
    let e = together.reset(2).unwrap_err().to_string();
    assert!(e.contains("stream 2") && e.contains("2 streams"), "{e}");
    let e = together.set_offsets(2, &second.offsets).unwrap_err().to_string();
    assert!(e.contains("stream 2") && e.contains("2 streams"), "{e}");
    let e = together.set_offsets(0, &second.offsets[..3]).unwrap_err().to_string();
    assert!(e.contains("3 offsets given for 12 sensors"), "{e}");
}

#[test]
fn the_pooled_shape_is_the_running_mean_of_each_frames_own_and_moves_no_rotation() {
    let model = BodyModel::open_default();
    let (est, mut seq) = demo_input(&model, "lgd-rnn-12", 5);
    let s = est.rig.len();
    // A stretch with half the sensors gone weighs half; a frame with none, nothing.
    for f in 40..60 {
        for k in (0..s).step_by(2) {
            seq.mask[f * s + k] = false;
        }
    }
    seq.mask[70 * s..71 * s].fill(false);
    let per_frame = est.clone().shape(ShapeMode::PerFrame);
    let own = empose_synth::estimate(&per_frame, &seq.readings, &seq.mask, &[], true).unwrap();
    let pooled = empose_synth::estimate(&est, &seq.readings, &seq.mask, &[], true).unwrap();
    let offline = est.estimate(&seq.readings, &seq.mask).unwrap();
    let (mut sum, mut weight) = (vec![0.0f64; own[0].betas.len()], 0.0);
    let (mut spread, mut missed) = (0.0f64, 0usize);
    for (f, ((o, p), q)) in own.iter().zip(&pooled).zip(&offline).enumerate() {
        let seen = seq.mask[f * s..(f + 1) * s].iter().filter(|&&m| m).count() as f64 / s as f64;
        for (a, b) in sum.iter_mut().zip(&o.betas) {
            *a += seen * b;
        }
        weight += seen;
        for (k, (a, b)) in sum.iter().zip(&p.betas).enumerate() {
            assert!((a / weight - b).abs() < 1e-5, "frame {f}, beta {k}: mean {} against {b}", a / weight);
            spread = spread.max((o.betas[k] - b).abs());
        }
        assert_eq!(o.rotations, p.rotations, "frame {f}: pooling the shape moved a rotation");
        // The root's translation is solved again for the pooled shape, so the
        // sensors stay where they were seen: the root joint moves little.
        let root = |p: &Pose| Kinematics::new(&model, p).positions[model.order[0]];
        let moved = (root(o) - root(p)).norm();
        assert!(seen == 0.0 || moved < 0.02, "frame {f}: the root joint moved {moved:.3} m");
        // Exactly: the translation is the least-squares one (the mean offset), so the
        // present skin-frame sensors' centroid on the pooled body is the measured one
        // (the estimator takes the calibrated offsets out first). Swapping the shape in
        // without solving again misses it (counted below).
        let present: Vec<usize> = (0..s).filter(|&k| seq.mask[f * s + k]).collect();
        let centroid = |p: &Pose| {
            let skin = est.rig.read_batch(&model, std::slice::from_ref(p), &[]).remove(0);
            let measured = |k: usize| seq.offsets[k].remove(&seq.readings[f * s + k]).position;
            present.iter().map(|&k| skin[k].position - measured(k)).sum::<empose_body::Vec3>()
                / present.len().max(1) as f64
        };
        if !present.is_empty() {
            assert!(centroid(p).norm() < 1e-5, "frame {f}: pooled body's sensors {:.5} m off", centroid(p).norm());
            let swapped = Pose { betas: p.betas.clone(), ..o.clone() };
            missed += usize::from(centroid(&swapped).norm() > 1e-3);
        }
        // Offline pools exactly as a stream does.
        assert!(p.betas.iter().zip(&q.betas).all(|(a, b)| (a - b).abs() < 1e-4), "frame {f}: offline pooled otherwise");
    }
    // Each frame's own estimate wanders: otherwise this test could not tell the modes apart.
    assert!(spread > 0.05, "per-frame betas within {spread} of the pooled ones");
    assert!(missed > own.len() / 2, "only {missed} frames would miss the sensors with the shape swapped in");
}
