//! The VAE pose prior (VPoser's kind, Pavlakos et al. 2019): an encoder q(z|theta)
//! = N(mu(theta), diag exp(l(theta))) and a decoder p(theta|z) = N(D(z), diag
//! sigma^2) over the body joints' axis-angle rotations, both tanh MLPs, trained
//! by empose-train (`empose prior --kind vae`).
//!
//! The fits minimise over theta itself, not over the latent code as VPoser's
//! users do, so that both priors slot into the same objective. The energy is the
//! negative evidence lower bound with its reconstruction term taken at the
//! posterior mean (deterministic and smooth, which L-BFGS needs):
//!
//! `E(theta) = sum_i (theta_i - D_i(mu))^2 / 2 sigma_i^2 + log sigma_i + log(2 pi) / 2
//!           + KL(N(mu, exp l) || N(0, I))`,
//!
//! its gradient by hand-written back-propagation through decoder and encoder
//! (checked against finite differences in tests/fit.rs).

use std::collections::HashMap;

use empose_body::{BodyModel, Pose, Vec3};
use nalgebra::{DMatrix, DVector};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use crate::FitError;

/// The metadata `format` of a VAE prior file.
pub(crate) const FORMAT: &str = "empose-pose-vae-1";

/// One affine layer `W x + b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Dense {
    /// W, outputs x inputs.
    pub weight: DMatrix<f64>,
    /// b.
    pub bias: DVector<f64>,
}

/// An MLP: affine layers with tanh between them, the last one linear.
#[derive(Debug, Clone, PartialEq)]
pub struct Mlp {
    /// The layers, input first.
    pub layers: Vec<Dense>,
}

impl Mlp {
    /// Inputs of the first layer.
    pub fn inputs(&self) -> usize {
        self.layers.first().map_or(0, |l| l.weight.ncols())
    }

    /// Outputs of the last layer.
    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(0, |l| l.weight.nrows())
    }

    /// Every layer's output for input `x`, `x` first and the MLP's output last
    /// (hidden layers after their tanh): what [`Self::input_gradient`] needs.
    pub fn forward(&self, x: DVector<f64>) -> Vec<DVector<f64>> {
        let last = self.layers.len().saturating_sub(1);
        let mut out = vec![x];
        for (k, layer) in self.layers.iter().enumerate() {
            let mut y = &layer.weight * &out[k] + &layer.bias;
            if k < last {
                y.apply(|v| *v = v.tanh());
            }
            out.push(y);
        }
        out
    }

    /// The gradient w.r.t. the input of a function of the output whose gradient
    /// w.r.t. the output is `grad_out`, through the activations `acts` of [`Self::forward`].
    pub fn input_gradient(&self, acts: &[DVector<f64>], grad_out: DVector<f64>) -> DVector<f64> {
        let last = self.layers.len().saturating_sub(1);
        let mut g = grad_out;
        for (k, layer) in self.layers.iter().enumerate().rev() {
            if k < last {
                // d tanh(u)/du = 1 - tanh(u)^2, with tanh(u) the layer's stored output.
                g.zip_apply(&acts[k + 1], |gi, a| *gi *= 1.0 - a * a);
            }
            g = layer.weight.tr_mul(&g);
        }
        g
    }

    /// Checks that the layers chain (each one's outputs the next one's inputs).
    fn check(&self, what: &str) -> Result<(), FitError> {
        if self.layers.is_empty() {
            return Err(FitError::Prior(format!("the {what} has no layers")));
        }
        for (k, l) in self.layers.iter().enumerate() {
            if l.bias.len() != l.weight.nrows() {
                return Err(FitError::Prior(format!(
                    "{what} layer {k}: bias of {} for {} outputs",
                    l.bias.len(),
                    l.weight.nrows()
                )));
            }
            if k > 0 && l.weight.ncols() != self.layers[k - 1].weight.nrows() {
                return Err(FitError::Prior(format!(
                    "{what} layer {k} takes {} inputs, layer {} gives {}",
                    l.weight.ncols(),
                    k - 1,
                    self.layers[k - 1].weight.nrows()
                )));
            }
        }
        Ok(())
    }
}

/// A VAE over the rotations of `joints` (flattened axis-angle).
#[derive(Debug, Clone, PartialEq)]
pub struct VaePrior {
    /// Model joints the prior covers, by name, in the order of the feature vector.
    pub joints: Vec<String>,
    /// Their indices in the body model it was made for (set by [`Self::for_model`]).
    indices: Vec<usize>,
    /// theta -> (mu, l): 2 L outputs, the posterior mean then its log variance.
    encoder: Mlp,
    /// z -> D(z), the decoder's mean.
    decoder: Mlp,
    /// log sigma_i, the decoder's noise per feature.
    log_sigma: DVector<f64>,
}

impl VaePrior {
    /// A prior from trained parts, checked: the encoder maps the 3 |joints|
    /// features to 2 L numbers, the decoder L back to them, one log sigma each.
    pub fn new(joints: Vec<String>, encoder: Mlp, decoder: Mlp, log_sigma: Vec<f64>) -> Result<Self, FitError> {
        encoder.check("encoder")?;
        decoder.check("decoder")?;
        let d = 3 * joints.len();
        let latent = decoder.inputs();
        if encoder.inputs() != d || decoder.outputs() != d || log_sigma.len() != d || encoder.outputs() != 2 * latent {
            return Err(FitError::Prior(format!(
                "a VAE over {} features needs encoder {d} -> 2 L, decoder L -> {d} and {d} log sigmas; \
                 found encoder {} -> {}, decoder {} -> {}, {} log sigmas",
                d,
                encoder.inputs(),
                encoder.outputs(),
                decoder.inputs(),
                decoder.outputs(),
                log_sigma.len()
            )));
        }
        Ok(Self { joints, indices: Vec::new(), encoder, decoder, log_sigma: DVector::from_vec(log_sigma) })
    }

    /// The prior bound to `model`'s joints (by name); an error names a joint the model lacks.
    pub fn for_model(mut self, model: &BodyModel) -> Result<Self, FitError> {
        self.indices = crate::prior::bind_joints(&self.joints, model)?;
        Ok(self)
    }

    /// Latent dimensions L.
    pub fn latent(&self) -> usize {
        self.decoder.inputs()
    }

    /// The encoder, decoder and log sigma (for parity tests with the trainer).
    pub fn parts(&self) -> (&Mlp, &Mlp, &DVector<f64>) {
        (&self.encoder, &self.decoder, &self.log_sigma)
    }

    /// The energy of the feature vector `x` (module doc) and its gradient.
    pub fn feature_energy(&self, x: &DVector<f64>) -> (f64, DVector<f64>) {
        let l = self.latent();
        let enc = self.encoder.forward(x.clone());
        let out = &enc[enc.len() - 1];
        let (mu, log_var) = (out.rows(0, l).into_owned(), out.rows(l, l).into_owned());
        let dec = self.decoder.forward(mu.clone());
        let recon = &dec[dec.len() - 1];
        let inv_var = self.log_sigma.map(|s| (-2.0 * s).exp());
        // r = dE/d recon = (recon - x) / sigma^2.
        let r = (recon - x).component_mul(&inv_var);
        let half_ln_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
        let reconstruction: f64 = (recon - x).iter().zip(r.iter()).map(|(e, ri)| 0.5 * e * ri).sum::<f64>()
            + self.log_sigma.sum()
            + half_ln_2pi * x.len() as f64;
        let kl: f64 = mu.iter().zip(log_var.iter()).map(|(m, v)| 0.5 * (m * m + v.exp() - v - 1.0)).sum();
        let grad_mu = self.decoder.input_gradient(&dec, r.clone()) + &mu;
        let grad_log_var = log_var.map(|v| 0.5 * (v.exp() - 1.0));
        let mut grad_out = DVector::zeros(2 * l);
        grad_out.rows_mut(0, l).copy_from(&grad_mu);
        grad_out.rows_mut(l, l).copy_from(&grad_log_var);
        let grad = self.encoder.input_gradient(&enc, grad_out) - r;
        (reconstruction + kl, grad)
    }

    /// The prior energy of `pose` (module doc); adds `scale` times its gradient
    /// w.r.t. each covered joint's axis-angle to `grad` (one per model joint).
    pub fn energy(&self, pose: &Pose, scale: f64, grad: &mut [Vec3]) -> f64 {
        let x = DVector::from_vec(crate::prior::features(&self.indices, pose));
        let (e, g) = self.feature_energy(&x);
        for (slot, &j) in self.indices.iter().enumerate() {
            for a in 0..3 {
                grad[j][a] += scale * g[3 * slot + a];
            }
        }
        e
    }

    /// The prior as safetensors bytes: F32 tensors `encoder.K.weight` [out, in],
    /// `encoder.K.bias`, the same for `decoder.K`, and `log_sigma` [D]; the joints in the metadata.
    pub fn to_bytes(&self) -> Vec<u8> {
        let f32_bytes =
            |v: &mut dyn Iterator<Item = f64>| v.flat_map(|x| (x as f32).to_le_bytes()).collect::<Vec<u8>>();
        let mut tensors: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (name, mlp) in [("encoder", &self.encoder), ("decoder", &self.decoder)] {
            for (k, l) in mlp.layers.iter().enumerate() {
                let (rows, cols) = l.weight.shape();
                // Row-major, as torch stores an nn.Linear weight.
                let w = f32_bytes(
                    &mut (0..rows).flat_map(|r| (0..cols).map(move |c| (r, c))).map(|(r, c)| l.weight[(r, c)]),
                );
                tensors.push((format!("{name}.{k}.weight"), vec![rows, cols], w));
                tensors.push((format!("{name}.{k}.bias"), vec![rows], f32_bytes(&mut l.bias.iter().copied())));
            }
        }
        tensors.push(("log_sigma".into(), vec![self.log_sigma.len()], f32_bytes(&mut self.log_sigma.iter().copied())));
        let views: Vec<(String, TensorView)> = tensors
            .iter()
            .map(|(n, shape, b)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F32, shape.clone(), b).expect("sizes follow from the prior's own fields"),
                )
            })
            .collect();
        let meta = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("joints".to_string(), serde_json::to_string(&self.joints).unwrap_or_default()),
            ("activation".to_string(), "tanh".to_string()),
        ]);
        safetensors::serialize(views, Some(meta)).expect("in-memory serialisation of valid views")
    }

    /// Reads a prior written by [`Self::to_bytes`]; `name` stands for the file in errors.
    pub fn from_bytes(name: &str, bytes: &[u8]) -> Result<Self, FitError> {
        let bad = |m: String| FitError::Prior(format!("{name}: {m}"));
        let meta = crate::prior::metadata(name, bytes)?;
        if meta.get("format").map(String::as_str) != Some(FORMAT) {
            return Err(bad(format!("not a VAE pose prior (metadata 'format' is not '{FORMAT}')")));
        }
        if meta.get("activation").map(String::as_str) != Some("tanh") {
            return Err(bad(format!("metadata 'activation' is {:?}, expected 'tanh'", meta.get("activation"))));
        }
        let joints = crate::prior::metadata_joints(name, &meta)?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        let mlp = |what: &str| -> Result<Mlp, FitError> {
            let mut layers = Vec::new();
            while st.tensor(&format!("{what}.{}.weight", layers.len())).is_ok() {
                let k = layers.len();
                let (ws, w) = crate::prior::read_tensor(&st, &format!("{what}.{k}.weight"), &bad)?;
                let (bs, b) = crate::prior::read_tensor(&st, &format!("{what}.{k}.bias"), &bad)?;
                if ws.len() != 2 || bs.len() != 1 {
                    return Err(bad(format!(
                        "{what}.{k}: weight {ws:?} and bias {bs:?}; expected [out, in] and [out]"
                    )));
                }
                layers.push(Dense { weight: DMatrix::from_row_slice(ws[0], ws[1], &w), bias: DVector::from_vec(b) });
            }
            Ok(Mlp { layers })
        };
        let (encoder, decoder) = (mlp("encoder")?, mlp("decoder")?);
        let (_, log_sigma) = crate::prior::read_tensor(&st, "log_sigma", &bad)?;
        Self::new(joints, encoder, decoder, log_sigma).map_err(|e| match e {
            FitError::Prior(m) => bad(m),
            other => other,
        })
    }
}
