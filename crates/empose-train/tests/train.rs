//! Training on the committed demo clip (no data needed): the loss falls, resume
//! is bit-identical, and the pure-Rust estimator equals the tch forward.

use std::path::Path;

use empose_body::BodyModel;
use empose_model::{Arch, Estimator};
use empose_motion::MotionClip;
use empose_sensors::PRESET_12;
use empose_synth::Clips;
use empose_train::{TrainOptions, Trainer};

fn demo_clips() -> Clips {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../assets/motion/demo-walk.npz");
    Clips::new(vec![MotionClip::read(&path).unwrap()], vec!["demo-walk".into()])
}

fn small(arch: Arch, sensors: &[&str]) -> TrainOptions {
    let mut o = TrainOptions::authors(arch, sensors.iter().map(|s| s.to_string()).collect());
    o.sizes.rnn_hidden = 24;
    o.sizes.mlp_hidden = 32;
    o.sizes.mlp_blocks = 1;
    o.sizes.iterations = 2;
    o.sizes.birnn_hidden = 16;
    o.sizes.resnet_hidden = 32;
    o.batch = 4;
    o.window = 16;
    o.steps = 8;
    o.em = true;
    o
}

fn trainer(o: TrainOptions) -> Trainer {
    tch::set_num_threads(1);
    Trainer::with_clips(o, demo_clips(), Some(demo_clips()), BodyModel::open_default()).unwrap()
}

/// Every estimate of tch's forward on one sequence, flattened.
fn tch_estimates(t: &mut Trainer, prepared: &empose_synth::Prepared) -> Vec<Vec<f32>> {
    t.forward_eval(std::slice::from_ref(prepared))
        .iter()
        .map(|e| Vec::<f32>::try_from(e.reshape([-1])).unwrap())
        .collect()
}

/// Parity on the same weights and the same inputs: the initial estimate, then each
/// learned gradient step applied by Rust to tch's previous estimate. (Chaining the
/// Rust steps on their own estimates is not a parity measure: the Euclidean L_r
/// gradient is non-smooth, so f32 rounding differences grow ~10x per step on
/// untrained weights.)
#[test]
fn rust_inference_equals_tch_forward_for_every_architecture() {
    for arch in [Arch::LgdRnn, Arch::Lgd, Arch::Birnn, Arch::Resnet] {
        let mut t = trainer(small(arch, &PRESET_12));
        // A few steps, so weights and BatchNorm statistics are not at their initial values.
        for _ in 0..3 {
            t.train_step();
        }
        let dir = tempfile::tempdir().unwrap();
        t.export(dir.path()).unwrap();
        // Eq. 5 as trained: every step in full.
        let est = Estimator::load(dir.path(), t.data.model.clone()).unwrap().backtracking(false);
        let seq = t.synthesize(0, 40, 11).unwrap();
        let prepared = t.prepare(&seq);
        let estimates = tch_estimates(&mut t, &prepared);
        let mut est_offline = est.clone();
        est_offline.config.sizes.iterations = 0;
        let (frames, initial) = est_offline.estimate_params(&seq.readings, &seq.mask).unwrap();
        assert_eq!(frames.len(), 40);
        // The normalised inputs are the same code on both sides.
        assert_eq!(frames.iter().flat_map(|f| f.x.clone()).collect::<Vec<_>>(), prepared.x);
        let n = initial[0].len();
        let worst = |rust: &[Vec<f32>], torch: &[f32]| {
            rust.iter()
                .enumerate()
                .fold(0.0f32, |w, (f, p)| p.iter().enumerate().fold(w, |w, (k, v)| w.max((v - torch[f * n + k]).abs())))
        };
        let w0 = worst(&initial, &estimates[0]);
        assert!(w0 < 1e-4, "{}: initial estimates differ by {w0}", arch.name());
        let expected_steps = if arch.uses_lgd() { 2 } else { 0 };
        assert_eq!(estimates.len(), expected_steps + 1);
        let mut scratch = empose_model::gradient::Scratch::default();
        for k in 0..expected_steps {
            let stepped: Vec<Vec<f32>> = (0..40)
                .map(|f| {
                    let mut p = estimates[k][f * n..(f + 1) * n].to_vec();
                    est.lgd_step(&frames[f], &mut p, &mut scratch);
                    p
                })
                .collect();
            let w = worst(&stepped, &estimates[k + 1]);
            assert!(w < 1e-4, "{}: LGD step {k} differs by {w}", arch.name());
        }
    }
}

#[test]
fn loss_decreases_on_a_tiny_set() {
    let mut o = small(
        Arch::LgdRnn,
        &["back", "head", "right_lower_arm", "right_lower_leg", "left_lower_arm", "left_lower_leg"],
    );
    o.lr = 3e-3;
    let mut t = trainer(o);
    let losses: Vec<f64> = (0..60).map(|_| t.train_step().total).collect();
    let first: f64 = losses[..10].iter().sum::<f64>() / 10.0;
    let last: f64 = losses[50..].iter().sum::<f64>() / 10.0;
    assert!(last < 0.7 * first, "loss {first:.3} -> {last:.3}");
}

#[test]
fn resume_continues_bit_identically() {
    let run = |split: bool| -> Vec<u8> {
        let dir = tempfile::tempdir().unwrap();
        let mut t = trainer(small(Arch::LgdRnn, &PRESET_12));
        if split {
            for _ in 0..3 {
                t.train_step();
            }
            t.save_state(dir.path()).unwrap();
            drop(t);
            let mut o = small(Arch::LgdRnn, &PRESET_12);
            o.seed = 0;
            t = trainer(o);
            t.load_state(dir.path()).unwrap();
            assert_eq!(t.step, 3);
        }
        while t.step < 6 {
            t.train_step();
        }
        t.export(dir.path()).unwrap();
        std::fs::read(dir.path().join("weights.safetensors")).unwrap()
    };
    assert_eq!(run(false), run(true), "a resumed run must give the same weights");
}

/// Synthesising the next batch while tch runs must not change a run: the same
/// weights with it and without it (a batch of the wrong step, or one used twice,
/// would change them).
#[test]
fn synthesising_ahead_leaves_the_run_unchanged() {
    let run = |ahead: bool| -> (Vec<u8>, usize) {
        let dir = tempfile::tempdir().unwrap();
        let mut t = trainer(small(Arch::LgdRnn, &PRESET_12));
        t.set_prefetch(ahead);
        for _ in 0..4 {
            t.train_step();
        }
        t.export(dir.path()).unwrap();
        (std::fs::read(dir.path().join("weights.safetensors")).unwrap(), t.profile.steps)
    };
    let (with, steps) = run(true);
    assert_eq!(steps, 4);
    assert_eq!(with, run(false).0, "synthesising ahead changed the weights");
}

#[test]
fn resume_refuses_other_options() {
    let dir = tempfile::tempdir().unwrap();
    let t = trainer(small(Arch::LgdRnn, &PRESET_12));
    t.save_state(dir.path()).unwrap();
    let mut o = small(Arch::LgdRnn, &PRESET_12);
    o.batch += 1;
    let mut other = trainer(o);
    let e = other.load_state(dir.path()).unwrap_err().to_string();
    assert!(e.contains("other options"), "{e}");
}

/// The temporal gate: Rust applies it to tch's last refined estimate exactly as
/// tch does; a stream gives what the whole recording gives; it is trained (its
/// gain leaves the initial value) and can be added to a run trained without it.
#[test]
fn temporal_gate_matches_tch_streams_like_offline_and_joins_a_trained_run() {
    let dir = tempfile::tempdir().unwrap();
    let mut plain = trainer(small(Arch::LgdRnn, &PRESET_12));
    for _ in 0..2 {
        plain.train_step();
    }
    plain.save_state(dir.path()).unwrap();
    let mut o = small(Arch::LgdRnn, &PRESET_12);
    o.sizes.gate = true;
    o.weights.acc = 0.5;
    let mut t = trainer(o);
    t.load_state(dir.path()).unwrap();
    assert_eq!(t.step, 2);
    for _ in 0..4 {
        t.train_step();
    }
    t.export(dir.path()).unwrap();
    let est = Estimator::load(dir.path(), t.data.model.clone()).unwrap();
    assert!(est.config.sizes.gate);
    let seq = t.synthesize(0, 40, 5).unwrap();
    let prepared = t.prepare(&seq);
    let estimates = tch_estimates(&mut t, &prepared);
    assert_eq!(estimates.len(), 2 + 2, "N + 1 refined estimates and the gated one");
    let n = est.layout.len();
    let (frames, _) = est.estimate_params(&seq.readings, &seq.mask).unwrap();
    let (hidden, width) = est.hidden(&frames).unwrap();
    let refined: Vec<Vec<f32>> = estimates[2].chunks(n).map(<[f32]>::to_vec).collect();
    let gated = est.gated(&frames, &hidden, width, refined.clone());
    let worst = gated.iter().flatten().zip(&estimates[3]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(worst < 1e-4, "Rust and tch gates differ by {worst}");
    let moved = gated.iter().flatten().zip(refined.iter().flatten()).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
    assert!(moved > 1e-4, "the gate changes the estimate ({moved})");
    assert_eq!(gated[0], refined[0], "the first frame has nothing to blend with");
    // Streaming carries the gate's state as the whole-recording pass does (its
    // frame-by-frame arithmetic: the blocked one rounds differently, and on these
    // barely trained weights rounding grows with every LGD step).
    let offline = est.clone().bit_exact(true).estimate(&seq.readings, &seq.mask).unwrap();
    let streamed = empose_synth::estimate(&est, &seq.readings, &seq.mask, &[], true).unwrap();
    assert_eq!(streamed.len(), offline.len());
    for (f, p) in streamed.iter().enumerate() {
        for (a, b) in p.rotations.iter().zip(&offline[f].rotations) {
            assert!((a - b).norm() < 1e-5, "frame {f}: {a} vs {b}");
        }
    }
}

/// A fine-tune starts from a checkpoint's weights exactly (f16 storage rounded),
/// and a checkpoint of another network is refused by the weight that differs.
#[test]
fn init_from_starts_at_a_checkpoint_and_refuses_another_network() {
    let dir = tempfile::tempdir().unwrap();
    let mut a = trainer(small(Arch::LgdRnn, &PRESET_12));
    for _ in 0..2 {
        a.train_step();
    }
    a.export(dir.path()).unwrap();
    let mut o = small(Arch::LgdRnn, &PRESET_12);
    o.seed = 9;
    o.augment.subsets = 6;
    let mut b = trainer(o);
    let other = tempfile::tempdir().unwrap();
    b.export(other.path()).unwrap();
    let weights = |d: &Path| std::fs::read(d.join("weights.safetensors")).unwrap();
    assert_ne!(weights(dir.path()), weights(other.path()), "another seed, other weights");
    b.init_from(dir.path()).unwrap();
    b.export(other.path()).unwrap();
    assert_eq!(weights(dir.path()), weights(other.path()), "the fine-tune starts at the checkpoint");
    // It trains on from there, on subsets, and its checkpoint says it serves them.
    assert!(b.data.config.any_subset() && !a.data.config.any_subset());
    let l = b.train_step();
    assert!(l.total.is_finite());
    let mut wide = small(Arch::LgdRnn, &PRESET_12);
    wide.sizes.mlp_hidden = 48;
    let err = trainer(wide).init_from(dir.path()).unwrap_err().to_string();
    assert!(err.contains("weights.safetensors") && err.contains("this run's network has"), "{err}");
    let err = trainer(small(Arch::Resnet, &PRESET_12)).init_from(dir.path()).unwrap_err().to_string();
    assert!(err.contains("not a weight of this run's network") || err.contains("no '"), "{err}");
}
