//! The EM-POSE estimator at inference time (paper Sec. 5; docs/architecture.md decision 3): a
//! checkpoint (safetensors weights + JSON sidecar) loads into one of four
//! architectures — `lgd-rnn` (an LSTM initial estimate refined by learned gradient
//! descent, Eq. 5), `lgd` (the same without the RNN), `birnn` and `resnet` — that
//! run in plain Rust, over a whole recording in blocks of frames through matrix
//! products, causally one frame at a time, or as many causal streams stepped
//! together. The LGD gradient input dL_r/dOmega comes from the analytic sensor code
//! (empose-sensors), not from a framework. Input normalisation and the parameter
//! layout live here too, so that training (empose-train) builds its inputs with
//! exactly the code inference uses.
#![forbid(unsafe_code)]

pub mod config;
pub mod estimator;
pub mod gate;
pub mod gradient;
pub mod input;
pub mod layout;
pub mod nets;
pub mod shape;
pub mod smooth;
pub mod streams;

pub use config::{Arch, Inputs, ModelConfig, OffsetModel, Reference, RefitConfig, Sizes, MAX_PERSISTENCE};
pub use estimator::{loss_config, rig_for, Estimator, Stream};
pub use gradient::{joint_loss, LgdGradient};
pub use input::{Normalised, Normaliser};
pub use layout::ParamLayout;
pub use shape::ShapeMode;
pub use smooth::{OneEuro, PoseSmoother};
pub use streams::Streams;

/// An error loading or running a checkpoint, naming the file and what was wrong.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The sidecar could not be read or parsed.
    #[error("{path}: {message}")]
    Config { path: String, message: String },
    /// The weights do not fit the architecture.
    #[error(transparent)]
    Weights(#[from] empose_nn::WeightsError),
    /// Sensors or joints of the checkpoint are not on this body model.
    #[error(transparent)]
    Sensors(#[from] empose_sensors::SensorError),
    /// Input frames do not match the checkpoint's sensors.
    #[error("{0}")]
    Input(String),
}
