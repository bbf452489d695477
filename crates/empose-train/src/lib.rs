//! Training of the EM-POSE estimators (paper Sec. 5.3; docs/architecture.md decision 2) with
//! libtorch through tch: synthetic sensor windows from motion capture, the four
//! architectures under the parameter names empose-model runs at inference, the
//! LGD unrolled with its gradient input from the analytic body code (fed in
//! detached, as the authors do), the authors' loss over every estimate, Adam
//! with its state in the checkpoint for bit-identical resume, validation through
//! the pure-Rust estimator. Needs libtorch: `scripts/install-libtorch.sh`.
//!
//! The joint and reconstruction terms of the loss are not re-implemented in tch
//! ops: their analytic gradients (the same code inference uses, checked against
//! finite differences in empose-body and empose-sensors) enter the graph through
//! the surrogate `sum(omega * dL/domega)`, whose parameter gradient is exactly
//! the chain rule's. One implementation of the body math, and no autograd cost.
// One `unsafe` block: loading libtorch's CUDA library (device.rs).
#![deny(unsafe_code)]

pub mod adam;
pub mod device;
pub mod nets;
pub mod options;
pub mod train;
pub mod vae;

pub use device::parse_device;
pub use options::{LossWeights, Resume, TrainOptions};
pub use train::{StepLosses, StepProfile, Trainer, Validation};
