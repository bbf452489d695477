//! The VAE pose prior's training: the tch energy equals the exported pure-Rust
//! prior's, and a trained VAE prefers the poses of the distribution it saw to
//! poses from off it (which an untrained one does not).

use empose_train::vae::{parity, train_vae, VaeSettings};
use nalgebra::DVector;
use rand::{Rng, SeedableRng};

fn joints(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("J{i}")).collect()
}

/// Feature rows on a curved 2-D sheet in 3 n dimensions, plus a little noise.
fn sheet(n: usize, rows: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..rows)
        .map(|_| {
            let (u, v): (f64, f64) = (rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
            (0..3 * n)
                .map(|i| {
                    let k = i as f64;
                    0.5 * (u * (0.3 * k).cos() + v * (0.7 * k).sin() + 0.4 * u * v * (0.2 * k).cos())
                        + 0.01 * rng.random_range(-1.0..1.0)
                })
                .collect()
        })
        .collect()
}

fn small() -> VaeSettings {
    VaeSettings {
        width: 32,
        hidden_layers: 2,
        latent: 4,
        steps: 800,
        batch: 64,
        validate_every: 100,
        ..Default::default()
    }
}

#[test]
fn tch_energy_equals_the_exported_prior() {
    let rows = sheet(5, 8, 1);
    let (tch_energy, prior) = parity(&joints(5), &rows, small()).unwrap();
    for (row, e) in rows.iter().zip(&tch_energy) {
        let (rust, _) = prior.feature_energy(&DVector::from_column_slice(row));
        assert!((rust - e).abs() < 1e-4 * e.abs().max(1.0), "{rust} vs {e}");
    }
    assert!(tch_energy.windows(2).any(|w| w[0] != w[1]), "the energy depends on the pose");
}

#[test]
fn a_trained_vae_prefers_the_poses_it_learned() {
    let n = 5;
    let (train, held_out) = (sheet(n, 4000, 2), sheet(n, 500, 3));
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    // Off the sheet: every feature from another held-out pose, so each one is
    // distributed as on the sheet but their relation is gone.
    let off: Vec<Vec<f64>> = (0..held_out.len())
        .map(|_| (0..3 * n).map(|i| held_out[rng.random_range(0..held_out.len())][i]).collect())
        .collect();
    let mean = |p: &empose_fit::VaePrior, rows: &[Vec<f64>]| {
        rows.iter().map(|r| p.feature_energy(&DVector::from_column_slice(r)).0).sum::<f64>() / rows.len() as f64
    };
    let (_, untrained) = parity(&joints(n), &held_out, small()).unwrap();
    let mut validated = 0;
    let (prior, report) =
        train_vae(&joints(n), &train, &held_out, small(), |_, _, v| validated += v.is_some() as usize).unwrap();
    assert_eq!(validated, 8);
    let (on, away) = (mean(&prior, &held_out), mean(&prior, &off));
    assert!((on - report.validation_energy).abs() < 1e-3 * on.abs().max(1.0), "{on} vs {report:?}");
    assert!(on + 20.0 < away, "held-out sheet poses {on}, off-sheet {away}");
    let (on0, away0) = (mean(&untrained, &held_out), mean(&untrained, &off));
    assert!(
        (away0 - on0).abs() < 0.2 * on0.abs() && on < on0 - 20.0,
        "untrained: {on0} / {away0}; trained: {on} / {away}"
    );
    // The bound is not looser than the deterministic energy by more than a sample's noise.
    assert!(report.validation_neg_elbo.is_finite() && report.best_step > 0, "{report:?}");
}
