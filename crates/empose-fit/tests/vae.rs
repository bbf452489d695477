//! The VAE prior: its energy's gradient against finite differences, its energy
//! against the formula evaluated independently, its file's round trip and the
//! errors for bad files, and a fit under it.

use empose_body::{BodyModel, Pose, Vec3};
use empose_fit::prior::prior_joints;
use empose_fit::vae::{Dense, Mlp};
use empose_fit::{FitMethod, FitSettings, Fitter, PosePrior, VaePrior};
use empose_sensors::{Placement, RigState, SensorRig};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};

fn mlp(sizes: &[usize], rng: &mut impl Rng) -> Mlp {
    let layers = sizes
        .windows(2)
        .map(|w| {
            // f32-representable values, so the F32 file holds them exactly.
            let scale = 1.5 / (w[0] as f64).sqrt();
            let mut draw = || (rng.random_range(-scale..scale) as f32) as f64;
            Dense { weight: DMatrix::from_fn(w[1], w[0], |_, _| draw()), bias: DVector::from_fn(w[1], |_, _| draw()) }
        })
        .collect();
    Mlp { layers }
}

/// A VAE with random weights over the open model's prior joints.
fn random_vae(model: &BodyModel, latent: usize, seed: u64) -> VaePrior {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let joints: Vec<String> = prior_joints(model).iter().map(|&j| model.joint_names[j].clone()).collect();
    let d = 3 * joints.len();
    let encoder = mlp(&[d, 24, 16, 2 * latent], &mut rng);
    let decoder = mlp(&[latent, 16, 24, d], &mut rng);
    let log_sigma = (0..d).map(|_| (rng.random_range(-2.5..-0.5) as f32) as f64).collect();
    VaePrior::new(joints, encoder, decoder, log_sigma).unwrap().for_model(model).unwrap()
}

fn random_pose(model: &BodyModel, seed: u64) -> Pose {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut p = Pose::rest(model);
    for j in prior_joints(model) {
        p.rotations[j] =
            Vec3::new(rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6), rng.random_range(-0.6..0.6));
    }
    p
}

#[test]
fn vae_energy_gradient_matches_finite_differences() {
    let m = BodyModel::open_default();
    let vae = random_vae(&m, 5, 1);
    let pose = random_pose(&m, 2);
    let mut grad = vec![Vec3::zeros(); m.num_joints()];
    let e = vae.energy(&pose, 1.0, &mut grad);
    assert!(e.is_finite());
    let h = 1e-6;
    let mut sink = vec![Vec3::zeros(); m.num_joints()];
    let mut largest = 0.0f64;
    for &j in &prior_joints(&m) {
        for (a, analytic) in grad[j].iter().enumerate() {
            let (mut plus, mut minus) = (pose.clone(), pose.clone());
            plus.rotations[j][a] += h;
            minus.rotations[j][a] -= h;
            let fd = (vae.energy(&plus, 1.0, &mut sink) - vae.energy(&minus, 1.0, &mut sink)) / (2.0 * h);
            assert!((fd - analytic).abs() <= 1e-5 * (1.0 + fd.abs()), "joint {j} axis {a}: {fd} vs {analytic}");
            largest = largest.max(fd.abs());
        }
    }
    // Joints the prior does not cover get nothing; the gradient is not trivially small.
    let root = (0..m.num_joints()).find(|&j| m.parents[j].is_none()).unwrap();
    assert_eq!(grad[root], Vec3::zeros());
    assert!(largest > 1.0, "{largest}");
    // `scale` scales the gradient added, not the energy.
    let mut scaled = vec![Vec3::zeros(); m.num_joints()];
    assert_eq!(vae.energy(&pose, 3.0, &mut scaled), e);
    let j = prior_joints(&m)[4];
    assert!((scaled[j] - 3.0 * grad[j]).norm() < 1e-9 * (1.0 + grad[j].norm()));
}

#[test]
fn vae_energy_is_the_negative_elbo_at_the_posterior_mean() {
    // The formula spelled out with plain loops, apart from the nalgebra code.
    let m = BodyModel::open_default();
    let vae = random_vae(&m, 4, 3);
    let pose = random_pose(&m, 4);
    let x: Vec<f64> = prior_joints(&m).iter().flat_map(|&j| pose.rotations[j].iter().copied()).collect();
    let (enc, dec, log_sigma) = vae.parts();
    let run = |mlp: &Mlp, input: &[f64]| {
        let mut h = input.to_vec();
        for (k, l) in mlp.layers.iter().enumerate() {
            h = (0..l.weight.nrows())
                .map(|r| {
                    let u = l.bias[r] + (0..h.len()).map(|c| l.weight[(r, c)] * h[c]).sum::<f64>();
                    if k + 1 < mlp.layers.len() {
                        u.tanh()
                    } else {
                        u
                    }
                })
                .collect();
        }
        h
    };
    let out = run(enc, &x);
    let (mu, lv) = out.split_at(4);
    let recon = run(dec, mu);
    let mut expected = 0.0;
    for i in 0..x.len() {
        let s = log_sigma[i].exp();
        expected += (x[i] - recon[i]).powi(2) / (2.0 * s * s) + s.ln() + 0.5 * (2.0 * std::f64::consts::PI).ln();
    }
    for (mj, vj) in mu.iter().zip(lv) {
        expected += 0.5 * (mj * mj + vj.exp() - vj - 1.0);
    }
    let got = vae.energy(&pose, 1.0, &mut vec![Vec3::zeros(); m.num_joints()]);
    assert!((got - expected).abs() < 1e-9 * expected.abs(), "{got} vs {expected}");
}

#[test]
fn vae_file_round_trips_and_bad_files_are_named() {
    let m = BodyModel::open_default();
    let vae = random_vae(&m, 3, 5);
    let prior = PosePrior::Vae(vae.clone());
    let bytes = prior.to_bytes();
    let back = PosePrior::from_bytes("v.safetensors", &bytes).unwrap().for_model(&m).unwrap();
    assert_eq!(back.kind(), "vae");
    assert_eq!(back, prior, "the F32 file holds f32-representable weights exactly");
    // A mixture file is told apart by its format.
    let err = VaePrior::from_bytes(
        "v.safetensors",
        &empose_fit::PosePrior::learn(
            &m,
            &(0..40)
                .map(|i| {
                    let mut r = vec![Vec3::zeros(); m.num_joints()];
                    r[1] = Vec3::new(0.01 * i as f64, 0.0, 0.0);
                    r
                })
                .collect::<Vec<_>>(),
            empose_fit::PriorSettings { components: 1, ..Default::default() },
        )
        .unwrap()
        .to_bytes(),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("v.safetensors") && err.contains("not a VAE"), "{err}");
    // A decoder that does not give back the features' count is refused by shape.
    let (enc, dec, ls) = vae.parts();
    let mut short = dec.clone();
    let last = short.layers.last_mut().unwrap();
    last.weight = last.weight.rows(0, 6).into_owned();
    last.bias = last.bias.rows(0, 6).into_owned();
    let err =
        VaePrior::new(vae.joints.clone(), enc.clone(), short, ls.iter().copied().collect()).unwrap_err().to_string();
    assert!(err.contains("decoder 3 -> 6"), "{err}");
    // A broken chain names the layer.
    let mut broken = enc.clone();
    broken.layers[1].weight = DMatrix::zeros(16, 23);
    let err =
        VaePrior::new(vae.joints.clone(), broken, dec.clone(), ls.iter().copied().collect()).unwrap_err().to_string();
    assert!(err.contains("encoder layer 1 takes 23 inputs"), "{err}");
    // A file with a tensor missing names it.
    let mut renamed = bytes.clone();
    let at = renamed.windows(9).position(|w| w == b"log_sigma").unwrap();
    renamed[at + 8] = b'X';
    let err = PosePrior::from_bytes("v.safetensors", &renamed).unwrap_err().to_string();
    assert!(err.contains("v.safetensors") && err.contains("'log_sigma'"), "{err}");
}

#[test]
fn a_fit_under_the_vae_prior_recovers_an_ideal_pose() {
    let m = BodyModel::open_default();
    let vae = PosePrior::Vae(random_vae(&m, 4, 7));
    let rig = SensorRig::new(&m, &Placement::preset("12", &m).unwrap()).unwrap();
    let mut truth = Pose::rest(&m);
    for j in prior_joints(&m) {
        truth.rotations[j] = Vec3::new(0.1, -0.05, 0.08);
    }
    let mut state = RigState::default();
    rig.read(&m, &truth, &[], &mut state);
    let settings = FitSettings { prior_weight: 1e-3, ..Default::default() };
    let fitter = Fitter { model: &m, rig: &rig, prior: &vae, method: FitMethod::PosOri, settings };
    let fit = fitter.fit(&state.readings, &vec![true; rig.len()], &[]).unwrap();
    let mut fitted = RigState::default();
    rig.read(&m, &fit[0], &[], &mut fitted);
    let worst =
        state.readings.iter().zip(&fitted.readings).map(|(a, b)| (a.position - b.position).norm()).fold(0.0, f64::max);
    assert!(worst < 0.01, "worst sensor {worst} m from the ideal readings");
}
