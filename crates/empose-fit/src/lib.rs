//! The optimisation baselines of EM-POSE (paper Table 1): instead of a learned
//! estimator, every frame's pose and shape are found by minimising the
//! reconstruction loss L_r (Eq. 6) between measured and virtual sensors, plus a
//! learned pose prior (a Gaussian mixture over the joint rotations, fitted to
//! staged motion, as SMPLify's, or a VAE, as VPoser) and a shape regulariser, warm-started from the
//! previous frame so that the fit is causal. `pos+ori` matches positions and
//! orientations, `pos-only` positions alone (as MoSh fits markers). The same
//! fit refines a learned estimate: on every frame, held near it, or (a refit
//! gate, what the shipped models run) only on the frames where the estimate
//! disagrees with its sensors. The gradients are the body and sensor crates'
//! analytic ones; L-BFGS is argmin's.

pub mod correction;
pub mod fitter;
pub mod mixture;
pub mod prior;
pub mod vae;

pub use correction::{Correction, Easing};
pub use fitter::{Anchor, FitMethod, FitSettings, Fitter, Refit};
pub use prior::{MixturePrior, PosePrior, PriorSettings, VaePrior};

/// An error fitting or loading a prior, naming what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    /// The pose prior could not be fitted, read or bound to the body model.
    #[error("pose prior: {0}")]
    Prior(String),
    /// Inputs or settings do not fit together.
    #[error("fit: {0}")]
    Settings(String),
}
