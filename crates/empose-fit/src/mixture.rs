//! The Gaussian-mixture pose prior: a mixture over the body joints' axis-angle
//! rotations (root excluded), as SMPLify's, fitted by EM on staged motion.
//!
//! The energy is the mixture's negative log density, `-log sum_k w_k N(theta;
//! mu_k, Sigma_k)`, evaluated by log-sum-exp. SMPLify takes the minimum over the
//! components instead; the full mixture is smooth everywhere, which L-BFGS needs.

use std::collections::HashMap;

use empose_body::{BodyModel, Pose, Vec3};
use linfa::prelude::*;
use linfa_clustering::KMeans;
use ndarray::Array2;
use rand_xoshiro::rand_core::SeedableRng;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};

use crate::prior::{pose_features, prior_joints};
use crate::FitError;

/// The metadata `format` of a mixture prior file.
pub(crate) const FORMAT: &str = "empose-pose-prior-1";

/// A Gaussian mixture over the rotations of `joints` (flattened axis-angle).
#[derive(Debug, Clone, PartialEq)]
pub struct MixturePrior {
    /// Model joints the prior covers, by name, in the order of the feature vector.
    pub joints: Vec<String>,
    /// Their indices in the body model it was made for (set by [`Self::for_model`]).
    indices: Vec<usize>,
    /// Components.
    components: Vec<Component>,
}

/// One mixture component in information form.
#[derive(Debug, Clone, PartialEq)]
struct Component {
    /// w_k.
    weight: f64,
    /// log w_k + log N's normaliser (0.5 log det P_k - D/2 log 2 pi).
    log_scale: f64,
    mean: Vec<f64>,
    /// Precision matrix P_k = Sigma_k^-1, row-major D x D.
    precision: Vec<f64>,
    /// Its Cholesky factor L (P = L L^T), row-major D x D, lower triangle.
    chol: Vec<f64>,
}

/// Settings of [`MixturePrior::learn`].
#[derive(Debug, Clone, Copy)]
pub struct PriorSettings {
    /// Mixture components (SMPLify: 8).
    pub components: usize,
    /// Added to every covariance's diagonal (rad^2), so joints the data hardly
    /// moves do not give a singular component.
    pub regularisation: f64,
    /// EM iterations at most.
    pub max_iterations: u64,
}

impl Default for PriorSettings {
    fn default() -> Self {
        Self { components: 32, regularisation: 1e-4, max_iterations: 200 }
    }
}

impl MixturePrior {
    /// Fits the mixture to `poses` (each one rotation per model joint) by EM
    /// from a k-means start (linfa's, fixed seed: the same data gives the same prior).
    pub fn learn(model: &BodyModel, poses: &[Vec<Vec3>], settings: PriorSettings) -> Result<Self, FitError> {
        let indices = prior_joints(model);
        let d = 3 * indices.len();
        if poses.len() < 10 * settings.components.max(1) {
            return Err(FitError::Prior(format!(
                "{} poses are too few to fit {} components",
                poses.len(),
                settings.components
            )));
        }
        let rows = pose_features(model, &indices, poses)?;
        let data = Array2::from_shape_vec((rows.len(), d), rows.concat())
            .map_err(|e| FitError::Prior(format!("pose features: {e}")))?;
        let components = em(&data, settings)?;
        let joints = indices.iter().map(|&j| model.joint_names[j].clone()).collect();
        Ok(Self { joints, indices, components })
    }

    /// The prior bound to `model`'s joints (by name); an error names a joint the model lacks.
    pub fn for_model(mut self, model: &BodyModel) -> Result<Self, FitError> {
        self.indices = crate::prior::bind_joints(&self.joints, model)?;
        Ok(self)
    }

    /// Mixture components.
    pub fn components(&self) -> usize {
        self.components.len()
    }

    /// Weight and mean of component `k`.
    pub fn component(&self, k: usize) -> (f64, &[f64]) {
        (self.components[k].weight, &self.components[k].mean)
    }

    /// The feature vector of `pose`: its covered joints' axis-angle rotations.
    fn features(&self, pose: &Pose) -> Vec<f64> {
        crate::prior::features(&self.indices, pose)
    }

    /// The prior energy `-log p(theta)` of `pose`; adds `scale` times its
    /// gradient w.r.t. each covered joint's axis-angle to `grad` (one per model joint).
    pub fn energy(&self, pose: &Pose, scale: f64, grad: &mut [Vec3]) -> f64 {
        let x = self.features(pose);
        let d = x.len();
        // Per component y = L^T (x - mu) with P = L L^T, so the Mahalanobis term is |y|^2
        // at half the work of P (x - mu); P (x - mu) = L y is formed below only where it counts.
        let mut ys = vec![0.0; self.components.len() * d];
        let mut diff = vec![0.0; d];
        let mut terms = Vec::with_capacity(self.components.len());
        for (c, y) in self.components.iter().zip(ys.chunks_mut(d.max(1))) {
            for ((v, a), m) in diff.iter_mut().zip(&x).zip(&c.mean) {
                *v = a - m;
            }
            for (r, yr) in y.iter_mut().enumerate() {
                *yr = (r..d).map(|k| c.chol[k * d + r] * diff[k]).sum();
            }
            terms.push(c.log_scale - 0.5 * y.iter().map(|v| v * v).sum::<f64>());
        }
        let top = terms.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let sum: f64 = terms.iter().map(|t| (t - top).exp()).sum();
        let log_density = top + sum.ln();
        // d(-log p)/dx = sum_k gamma_k P_k (x - mu_k), gamma_k the responsibilities;
        // components with a negligible share of the density add nothing measurable.
        for ((t, c), y) in terms.iter().zip(&self.components).zip(ys.chunks(d.max(1))) {
            let gamma = (t - log_density).exp() * scale;
            if gamma.abs() < 1e-12 * scale.abs().max(f64::MIN_POSITIVE) {
                continue;
            }
            for (slot, &j) in self.indices.iter().enumerate() {
                for (a, g) in grad[j].iter_mut().enumerate() {
                    let r = 3 * slot + a;
                    let p_diff: f64 = (0..=r).map(|k| c.chol[r * d + k] * y[k]).sum();
                    *g += gamma * p_diff;
                }
            }
        }
        -log_density
    }

    /// The prior as safetensors bytes (f64 tensors `weights` [K], `means` [K, D],
    /// `precisions` [K, D, D]; the joints in the metadata).
    pub fn to_bytes(&self) -> Vec<u8> {
        let d = 3 * self.joints.len();
        let k = self.components.len();
        let weights: Vec<f64> = self.components.iter().map(|c| c.weight).collect();
        let means: Vec<f64> = self.components.iter().flat_map(|c| c.mean.iter().copied()).collect();
        let precisions: Vec<f64> = self.components.iter().flat_map(|c| c.precision.iter().copied()).collect();
        let bytes = |v: &[f64]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
        let (w, m, p) = (bytes(&weights), bytes(&means), bytes(&precisions));
        let views = [
            ("weights", TensorView::new(Dtype::F64, vec![k], &w)),
            ("means", TensorView::new(Dtype::F64, vec![k, d], &m)),
            ("precisions", TensorView::new(Dtype::F64, vec![k, d, d], &p)),
        ];
        let views: Vec<(&str, TensorView)> =
            views.into_iter().map(|(n, v)| (n, v.expect("tensor sizes follow from the prior's own fields"))).collect();
        let meta = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("joints".to_string(), serde_json::to_string(&self.joints).unwrap_or_default()),
        ]);
        safetensors::serialize(views, Some(meta)).expect("in-memory serialisation of valid views")
    }

    /// Reads a prior written by [`Self::to_bytes`]; `name` stands for the file in errors.
    pub fn from_bytes(name: &str, bytes: &[u8]) -> Result<Self, FitError> {
        let bad = |m: String| FitError::Prior(format!("{name}: {m}"));
        let meta = crate::prior::metadata(name, bytes)?;
        if meta.get("format").map(String::as_str) != Some(FORMAT) {
            return Err(bad(format!("not a mixture pose prior (metadata 'format' is not '{FORMAT}')")));
        }
        let joints = crate::prior::metadata_joints(name, &meta)?;
        let st = SafeTensors::deserialize(bytes).map_err(|e| bad(e.to_string()))?;
        let d = 3 * joints.len();
        let tensor = |key: &str| crate::prior::read_tensor(&st, key, &bad);
        let (ws, w) = tensor("weights")?;
        let k = ws.first().copied().unwrap_or(0);
        let (ms, m) = tensor("means")?;
        let (ps, p) = tensor("precisions")?;
        if ws.len() != 1 || k == 0 || ms != [k, d] || ps != [k, d, d] {
            return Err(bad(format!(
                "shapes weights {ws:?}, means {ms:?}, precisions {ps:?}; expected [K], [K, {d}], [K, {d}, {d}]"
            )));
        }
        let components = (0..k)
            .map(|i| Component::new(w[i], m[i * d..(i + 1) * d].to_vec(), p[i * d * d..(i + 1) * d * d].to_vec()))
            .collect::<Result<_, _>>()
            .map_err(|e| bad(e.to_string()))?;
        Ok(Self { joints, indices: Vec::new(), components })
    }
}

impl Component {
    fn new(weight: f64, mean: Vec<f64>, precision: Vec<f64>) -> Result<Self, FitError> {
        let d = mean.len();
        let scale = precision.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let asymmetric =
            (0..d).any(|r| (0..r).any(|c| (precision[r * d + c] - precision[c * d + r]).abs() > 1e-9 * scale));
        if precision.len() != d * d || asymmetric {
            return Err(FitError::Prior("a component's precision matrix is not symmetric".into()));
        }
        let l = nalgebra::DMatrix::from_row_slice(d, d, &precision)
            .cholesky()
            .ok_or_else(|| FitError::Prior("a component's precision matrix is not positive definite".into()))?
            .unpack();
        let log_det_p = 2.0 * l.diagonal().iter().map(|v| v.ln()).sum::<f64>();
        let chol: Vec<f64> = l.transpose().iter().copied().collect();
        if weight <= 0.0 {
            return Err(FitError::Prior(format!("a component has weight {weight}")));
        }
        let log_scale = weight.ln() + 0.5 * log_det_p - 0.5 * d as f64 * (2.0 * std::f64::consts::PI).ln();
        Ok(Self { weight, log_scale, mean, precision, chol })
    }
}

/// Expectation maximisation of a full-covariance mixture on the rows of `x`,
/// from linfa's k-means clustering. linfa's own mixture EM (0.8.1) stopped on
/// a NaN ("Undefined ordering between a tested pair of values") from each of
/// 5 seeds on 20,000 staged poses, so EM is done here, in log space with the
/// weights floored: the textbook algorithm (Bishop 2006, Sec. 9.2.2).
fn em(x: &Array2<f64>, settings: PriorSettings) -> Result<Vec<Component>, FitError> {
    let (n, d) = x.dim();
    let k = settings.components.max(1);
    let rng = rand_xoshiro::Xoshiro256Plus::seed_from_u64(0);
    let dataset = DatasetBase::from(x.clone());
    let kmeans = KMeans::params_with_rng(k, rng)
        .max_n_iterations(100)
        .tolerance(1e-5)
        .fit(&dataset)
        .map_err(|e| FitError::Prior(format!("k-means: {e}")))?;
    let labels = kmeans.predict(&dataset);
    let xm = nalgebra::DMatrix::from_row_iterator(n, d, x.iter().copied());
    let mut resp = nalgebra::DMatrix::<f64>::zeros(n, k);
    for (i, &l) in labels.iter().enumerate() {
        resp[(i, l)] = 1.0;
    }
    let mut previous = f64::NEG_INFINITY;
    let mut params = m_step(&xm, &resp, settings.regularisation)?;
    for _ in 0..settings.max_iterations {
        let bound = e_step(&xm, &params, &mut resp)?;
        params = m_step(&xm, &resp, settings.regularisation)?;
        if (bound - previous).abs() < 1e-6 * bound.abs().max(1.0) {
            break;
        }
        previous = bound;
    }
    params
        .into_iter()
        .map(|(w, mean, cov)| {
            let precision = cov
                .cholesky()
                .ok_or_else(|| FitError::Prior("a covariance is not positive definite".into()))?
                .inverse();
            Component::new(w, mean.iter().copied().collect(), precision.transpose().iter().copied().collect())
        })
        .collect()
}

/// Weight, mean and covariance of one component.
type Gaussian = (f64, nalgebra::DVector<f64>, nalgebra::DMatrix<f64>);

/// The M-step: each component's weight, mean and covariance (+ `reg` I) from the responsibilities.
fn m_step(x: &nalgebra::DMatrix<f64>, resp: &nalgebra::DMatrix<f64>, reg: f64) -> Result<Vec<Gaussian>, FitError> {
    let (n, d) = x.shape();
    (0..resp.ncols())
        .map(|c| {
            let r = resp.column(c);
            let nk = r.sum().max(1e-9);
            let mean = x.transpose() * r / nk;
            let mut centred = x.clone();
            for (i, mut row) in centred.row_iter_mut().enumerate() {
                let s = r[i].sqrt();
                for (v, m) in row.iter_mut().zip(mean.iter()) {
                    *v = (*v - m) * s;
                }
            }
            let cov = centred.transpose() * &centred / nk + nalgebra::DMatrix::identity(d, d) * reg;
            Ok(((nk / n as f64).max(1e-12), mean, cov))
        })
        .collect()
}

/// The E-step: responsibilities in place; returns the mean log likelihood.
fn e_step(x: &nalgebra::DMatrix<f64>, params: &[Gaussian], resp: &mut nalgebra::DMatrix<f64>) -> Result<f64, FitError> {
    let (n, d) = x.shape();
    let half_log_2pi = 0.5 * d as f64 * (2.0 * std::f64::consts::PI).ln();
    for (c, (w, mean, cov)) in params.iter().enumerate() {
        let chol =
            cov.clone().cholesky().ok_or_else(|| FitError::Prior("a covariance is not positive definite".into()))?;
        let l = chol.l();
        let half_log_det: f64 = l.diagonal().iter().map(|v| v.ln()).sum();
        let mut centred = x.transpose();
        for mut col in centred.column_iter_mut() {
            col -= mean;
        }
        let y = l.solve_lower_triangular(&centred).ok_or_else(|| FitError::Prior("singular covariance".into()))?;
        for i in 0..n {
            resp[(i, c)] = w.ln() - half_log_2pi - half_log_det - 0.5 * y.column(i).norm_squared();
        }
    }
    let mut total = 0.0;
    for mut row in resp.row_iter_mut() {
        let top = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let lse = top + row.iter().map(|v| (v - top).exp()).sum::<f64>().ln();
        total += lse;
        for v in row.iter_mut() {
            *v = (*v - lse).exp();
        }
    }
    Ok(total / n as f64)
}
