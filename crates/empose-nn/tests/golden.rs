//! Parity with torch: an LSTM, Linear + BatchNorm (folded) + PReLU evaluated by
//! torch itself (tools/make_nn_fixture.py) and by these layers, to 1e-5.

use empose_nn::{Linear, Lstm, PRelu, Weights};
use empose_npz::NpzReader;

fn data(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name)
}

#[test]
fn matches_torch() {
    let w = Weights::read(&data("nn_golden.safetensors")).unwrap();
    let mut r = NpzReader::open(data("nn_golden.npz")).unwrap();
    let x = r.require_floats("x").unwrap();
    let lstm_out = r.require_floats("lstm_out").unwrap();
    let y = r.require_floats("y").unwrap();
    let (batch, frames, inputs) = (x.shape[0], x.shape[1], x.shape[2]);
    let lstm = Lstm::load(&w, "lstm", 2, 7, 5).unwrap();
    let mut lin = Linear::load(&w, "lin", 5, 6).unwrap();
    lin.fold_batch_norm(&w, "bn", 1e-5).unwrap();
    let prelu = PRelu::load(&w, "prelu", 6).unwrap();
    for b in 0..batch {
        let xs: Vec<f32> = x.data[b * frames * inputs..(b + 1) * frames * inputs].iter().map(|&v| v as f32).collect();
        let h = lstm.forward(&xs, inputs);
        for (k, v) in h.iter().enumerate() {
            let expected = lstm_out.data[b * frames * 5 + k];
            assert!((*v as f64 - expected).abs() < 1e-5, "lstm {b} {k}: {v} vs {expected}");
        }
        // Causal stepping gives the same outputs: bit for bit as the stepwise
        // sequence, to rounding as the blocked one (its sums in another order).
        let stepwise = lstm.forward_stepwise(&xs, inputs);
        let mut st = lstm.zero_state();
        for f in 0..frames {
            let out = lstm.step(&mut st, &xs[f * inputs..(f + 1) * inputs]).to_vec();
            assert_eq!(out, stepwise[f * 5..(f + 1) * 5].to_vec());
            for (a, b) in out.iter().zip(&h[f * 5..(f + 1) * 5]) {
                assert!((a - b).abs() < 1e-6, "blocked against stepped, frame {f}: {b} vs {a}");
            }
            let mut o = vec![0.0; 6];
            lin.forward(&out, &mut o);
            prelu.apply(&mut o);
            for (j, v) in o.iter().enumerate() {
                let expected = y.data[(b * frames + f) * 6 + j];
                assert!((*v as f64 - expected).abs() < 1e-5, "head {b} {f} {j}: {v} vs {expected}");
            }
        }
    }
}

#[test]
fn wrong_shapes_and_missing_tensors_are_named() {
    let w = Weights::read(&data("nn_golden.safetensors")).unwrap();
    let e = Lstm::load(&w, "lstm", 2, 8, 5).err().unwrap().to_string();
    assert!(e.contains("weight_ih_l0") && e.contains("[20, 7]") && e.contains("[20, 8]"), "{e}");
    let e = Lstm::load(&w, "lstm", 3, 7, 5).err().unwrap().to_string();
    assert!(e.contains("missing") && e.contains("l2"), "{e}");
    assert!(Weights::read(&data("absent.safetensors")).is_err());
    assert!(Weights::from_bytes("junk", b"not safetensors").is_err());
}
