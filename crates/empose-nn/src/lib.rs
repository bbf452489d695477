//! Pure-Rust inference layers for empose's networks (docs/architecture.md
//! decision 3: no libtorch at inference): weights read from a safetensors file under PyTorch's
//! parameter names, a Linear layer with an eval-mode BatchNorm folded into it,
//! PReLU, and a multi-layer unidirectional LSTM with PyTorch's gate order that
//! runs a whole sequence or one step at a time with its state carried (the
//! causal streaming mode). Weights are held in f32, in f16 when the file stores
//! them so (half the memory traffic), or in int8 when asked (src/int8.rs);
//! inputs, activations and sums are f32. Each layer also runs over many rows
//! at once (frames of a recording, or streams) as matrix-matrix products
//! (src/batch.rs).

mod batch;
mod cell;
mod int8;
mod layers;
mod weights;

pub use batch::{prelu_rows, GemmScratch, LstmRows};
pub use int8::kernel as int8_kernel;
pub use layers::{dot, prelu, BiLstm, Linear, Lstm, LstmState, PRelu};
pub use weights::{Weights, WeightsError};
