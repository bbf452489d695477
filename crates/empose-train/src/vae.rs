//! Training of the VAE pose prior ([`empose_fit::VaePrior`]) in tch: tanh MLP
//! encoder and decoder over the axis-angle features, a Gaussian decoder with a
//! learned noise per feature (floored, as the mixture's covariances are), and
//! the negative ELBO with one reparameterised sample (Kingma & Welling 2014),
//! minimised by Adam. The weights that validate best (the fits' energy, at the
//! posterior mean, on held-out poses) are the prior.

use anyhow::{bail, Result};
use nalgebra::{DMatrix, DVector};
use rand::{Rng, SeedableRng};
use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use empose_fit::vae::{Dense, Mlp};
use empose_fit::VaePrior;

use crate::adam::Adam;

/// Sizes and budget of a VAE prior's training.
#[derive(Debug, Clone, Copy)]
pub struct VaeSettings {
    /// Units of each hidden layer.
    pub width: usize,
    /// Hidden layers of the encoder and of the decoder.
    pub hidden_layers: usize,
    /// Latent dimensions L (VPoser: 32).
    pub latent: usize,
    /// Adam steps.
    pub steps: usize,
    /// Poses per step.
    pub batch: usize,
    /// Adam's learning rate at the start; it decays to a tenth by the last step.
    pub lr: f64,
    /// Floor of the decoder's noise sigma, radians (as the mixture's 1e-4 rad^2).
    pub min_sigma: f64,
    /// Validate (and keep the best weights) every this many steps.
    pub validate_every: usize,
    /// Seed of the weights and the batches.
    pub seed: u64,
}

impl Default for VaeSettings {
    fn default() -> Self {
        Self {
            width: 256,
            hidden_layers: 2,
            latent: 32,
            steps: 20_000,
            batch: 256,
            lr: 1e-3,
            min_sigma: 0.01,
            validate_every: 500,
            seed: 0,
        }
    }
}

/// What a VAE training measured.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VaeReport {
    /// The step whose weights are the prior.
    pub best_step: usize,
    /// Mean energy (the fits' E_prior) of the validation poses under them.
    pub validation_energy: f64,
    /// Mean negative ELBO (one sample per pose) of the validation poses.
    pub validation_neg_elbo: f64,
    /// Mean energy of the training poses.
    pub train_energy: f64,
    /// (step, mean validation energy) at every validation.
    pub validation_curve: Vec<(usize, f64)>,
}

/// The VAE in tch, layer for layer what [`VaePrior`] evaluates.
struct Net {
    encoder: Vec<nn::Linear>,
    decoder: Vec<nn::Linear>,
    log_sigma: Tensor,
    latent: i64,
    min_log_sigma: f64,
}

fn run(layers: &[nn::Linear], x: &Tensor) -> Tensor {
    let mut h = x.shallow_clone();
    for (k, l) in layers.iter().enumerate() {
        h = l.forward(&h);
        if k + 1 < layers.len() {
            h = h.tanh();
        }
    }
    h
}

impl Net {
    fn new(p: &nn::Path, features: i64, s: &VaeSettings) -> Self {
        let (w, l) = (s.width as i64, s.latent as i64);
        let chain = |name: &str, first: i64, last: i64| {
            let sizes: Vec<i64> =
                std::iter::once(first).chain(std::iter::repeat_n(w, s.hidden_layers)).chain([last]).collect();
            sizes
                .windows(2)
                .enumerate()
                .map(|(k, io)| nn::linear(p / name / k, io[0], io[1], Default::default()))
                .collect()
        };
        Self {
            encoder: chain("encoder", features, 2 * l),
            decoder: chain("decoder", l, features),
            log_sigma: p.var("log_sigma", &[features], nn::Init::Const((0.1f64).ln())),
            latent: l,
            min_log_sigma: s.min_sigma.ln(),
        }
    }

    fn log_sigma(&self) -> Tensor {
        self.log_sigma.clamp_min(self.min_log_sigma)
    }

    /// Per pose (rows of `x`): the negative ELBO with the reconstruction at one
    /// reparameterised sample, or (`sample` false) at the posterior mean: the fits' energy.
    fn energy(&self, x: &Tensor, sample: bool) -> Tensor {
        let out = run(&self.encoder, x);
        let mu = out.narrow(1, 0, self.latent);
        let log_var = out.narrow(1, self.latent, self.latent);
        let z = if sample { &mu + (&log_var * 0.5).exp() * mu.randn_like() } else { mu.shallow_clone() };
        let recon = run(&self.decoder, &z);
        let ls = self.log_sigma();
        let d = x.size()[1] as f64;
        let rec = ((x - recon) * (-&ls).exp()).square().sum_dim_intlist(1, false, Kind::Float) * 0.5
            + ls.sum(Kind::Float)
            + 0.5 * d * (2.0 * std::f64::consts::PI).ln();
        let kl = (mu.square() + log_var.exp() - &log_var - 1.0).sum_dim_intlist(1, false, Kind::Float) * 0.5;
        rec + kl
    }

    /// The weights as the pure-Rust prior over `joints`.
    fn export(&self, joints: &[String]) -> Result<VaePrior> {
        let mlp = |layers: &[nn::Linear]| -> Result<Mlp> {
            let layers = layers
                .iter()
                .map(|l| {
                    let (out, inp) = (l.ws.size()[0] as usize, l.ws.size()[1] as usize);
                    let w = Vec::<f32>::try_from(l.ws.detach().reshape([-1]))?;
                    let b = match &l.bs {
                        Some(b) => Vec::<f32>::try_from(b.detach().reshape([-1]))?,
                        None => vec![0.0; out],
                    };
                    Ok(Dense {
                        weight: DMatrix::from_row_iterator(out, inp, w.iter().map(|&v| v as f64)),
                        bias: DVector::from_iterator(out, b.iter().map(|&v| v as f64)),
                    })
                })
                .collect::<Result<Vec<_>>>()?;
            Ok(Mlp { layers })
        };
        let ls = Vec::<f32>::try_from(self.log_sigma().detach())?;
        Ok(VaePrior::new(
            joints.to_vec(),
            mlp(&self.encoder)?,
            mlp(&self.decoder)?,
            ls.iter().map(|&v| v as f64).collect(),
        )?)
    }
}

fn rows(x: &[Vec<f64>]) -> Tensor {
    let d = x.first().map_or(0, Vec::len) as i64;
    Tensor::from_slice(&x.iter().flatten().map(|&v| v as f32).collect::<Vec<f32>>()).reshape([x.len() as i64, d])
}

/// Mean of `f` over `x` in chunks, without gradients.
fn mean_over(x: &Tensor, f: impl Fn(&Tensor) -> Tensor) -> f64 {
    tch::no_grad(|| {
        let n = x.size()[0];
        let total: f64 =
            (0..n).step_by(4096).map(|s| f(&x.narrow(0, s, 4096.min(n - s))).sum(Kind::Double).double_value(&[])).sum();
        total / n.max(1) as f64
    })
}

/// Trains a VAE prior over `joints` on the feature rows `train` (each 3 |joints|
/// axis-angle numbers, as `empose_fit::prior::pose_features` makes them),
/// validating on `validation`; `progress(step, train loss, validation energy)`
/// is called every step (validation only where measured).
pub fn train_vae(
    joints: &[String],
    train: &[Vec<f64>],
    validation: &[Vec<f64>],
    settings: VaeSettings,
    mut progress: impl FnMut(usize, f64, Option<f64>),
) -> Result<(VaePrior, VaeReport)> {
    let d = 3 * joints.len();
    if train.len() < settings.batch || validation.is_empty() {
        bail!(
            "{} training and {} validation poses: need a batch ({}) and one",
            train.len(),
            validation.len(),
            settings.batch
        );
    }
    if let Some(row) = train.iter().chain(validation).find(|r| r.len() != d) {
        bail!("a pose has {} features, the prior's {} joints {d}", row.len(), joints.len());
    }
    if settings.steps == 0 || settings.latent == 0 || settings.width == 0 {
        bail!("steps, latent and width must be at least 1");
    }
    // libtorch's generator is global and the training draws from it every
    // step (the posterior samples): hold the trainers' lock throughout, so
    // that a run is the same whatever else seeds or draws on other threads.
    let _guard = crate::train::INIT.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(settings.seed as i64);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = Net::new(&vs.root(), d as i64, &settings);
    let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let mut adam = Adam::new(named, settings.lr);
    let (train_x, val_x) = (rows(train), rows(validation));
    let mut rng = rand::rngs::StdRng::seed_from_u64(settings.seed);
    let mut best: Option<(f64, f64, usize, VaePrior)> = None;
    let mut validation_curve = Vec::new();
    for step in 1..=settings.steps {
        adam.lr = settings.lr * 0.1f64.powf((step - 1) as f64 / settings.steps.max(2) as f64);
        let idx: Vec<i64> = (0..settings.batch).map(|_| rng.random_range(0..train.len()) as i64).collect();
        let x = train_x.index_select(0, &Tensor::from_slice(&idx));
        adam.zero_grad();
        let loss = net.energy(&x, true).mean(Kind::Float);
        loss.backward();
        adam.step();
        let validate = step % settings.validate_every.max(1) == 0 || step == settings.steps;
        let val = validate.then(|| mean_over(&val_x, |b| net.energy(b, false)));
        if let Some(v) = val {
            validation_curve.push((step, v));
            if v.is_finite() && best.as_ref().is_none_or(|(b, ..)| v < *b) {
                let neg_elbo = mean_over(&val_x, |b| net.energy(b, true));
                best = Some((v, neg_elbo, step, net.export(joints)?));
            }
        }
        progress(step, loss.double_value(&[]), val);
    }
    let Some((validation_energy, validation_neg_elbo, best_step, prior)) = best else {
        bail!("the VAE's validation energy never was finite")
    };
    // The kept weights on (up to 5,000) training poses, through the pure-Rust prior.
    let seen = &train[..train.len().min(5000)];
    let train_energy =
        seen.iter().map(|r| prior.feature_energy(&DVector::from_column_slice(r)).0).sum::<f64>() / seen.len() as f64;
    let report = VaeReport { best_step, validation_energy, validation_neg_elbo, train_energy, validation_curve };
    Ok((prior, report))
}

/// The tch energy (at the posterior mean) of a fresh, seeded VAE and the same
/// weights exported to [`VaePrior`], for each row of `x`: a parity check.
pub fn parity(joints: &[String], x: &[Vec<f64>], settings: VaeSettings) -> Result<(Vec<f64>, VaePrior)> {
    let _guard = crate::train::INIT.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(settings.seed as i64);
    let vs = nn::VarStore::new(Device::Cpu);
    let net = Net::new(&vs.root(), 3 * joints.len() as i64, &settings);
    let e = tch::no_grad(|| net.energy(&rows(x), false));
    Ok((Vec::<f32>::try_from(e)?.iter().map(|&v| v as f64).collect(), net.export(joints)?))
}
