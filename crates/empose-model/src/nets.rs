//! The networks, assembled from empose-nn layers under the parameter names the
//! training code (empose-train) gives them; BatchNorm is folded at load.

use empose_nn::{prelu_rows, BiLstm, GemmScratch, Linear, Lstm, PRelu, Weights, WeightsError};

use crate::config::{Arch, ModelConfig};

/// BatchNorm1d epsilon (torch's default).
const BN_EPS: f32 = 1e-5;

/// Reusable activations of rows of frames through an MLP or ResNet (one set
/// per thread, so that a frame allocates nothing): the hidden buffers, rows x
/// width each, and the matrix products' own.
#[derive(Debug, Clone, Default)]
pub struct Activations {
    h: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    /// The batched layers' buffers.
    pub gemm: GemmScratch,
}

impl Activations {
    /// The three hidden buffers, each `len` long.
    fn sized(&mut self, len: usize) -> (&mut [f32], &mut [f32], &mut [f32], &mut GemmScratch) {
        for v in [&mut self.h, &mut self.a, &mut self.b] {
            v.resize(len, 0.0);
        }
        (&mut self.h, &mut self.a, &mut self.b, &mut self.gemm)
    }
}

/// `Linear -> BatchNorm -> PReLU`, BatchNorm folded.
#[derive(Debug, Clone)]
struct Unit {
    lin: Linear,
    act: PRelu,
}

impl Unit {
    fn load(w: &Weights, prefix: &str, inputs: usize, outputs: usize) -> Result<Self, WeightsError> {
        let mut lin = Linear::load(w, &format!("{prefix}.lin"), inputs, outputs)?;
        lin.fold_batch_norm(w, &format!("{prefix}.bn"), BN_EPS)?;
        let act = PRelu::load(w, &format!("{prefix}.act"), lin.outputs())?;
        Ok(Self { lin, act })
    }

    /// `rows` inputs at row stride `x_stride` to `out` (rows x outputs, contiguous).
    fn forward_rows(&self, x: (&[f32], usize), rows: usize, out: &mut [f32], gemm: &mut GemmScratch) {
        let n = self.lin.outputs();
        self.lin.forward_rows(x, rows, (out, n), gemm);
        prelu_rows(&mut out[..rows * n], n, &self.act.weight);
    }
}

/// The authors' MLP: `Linear(in, H), BN, PReLU`, then residual blocks of two such
/// units, then `Linear(H, out)`.
#[derive(Debug, Clone)]
pub struct Mlp {
    input: Unit,
    blocks: Vec<[Unit; 2]>,
    output: Linear,
}

impl Mlp {
    /// Loads `<prefix>.input`, `<prefix>.blocks.{k}.{0,1}`, `<prefix>.output` of an
    /// MLP `inputs -> hidden -> outputs`.
    pub fn load(
        w: &Weights,
        prefix: &str,
        blocks: usize,
        [inputs, hidden, outputs]: [usize; 3],
    ) -> Result<Self, WeightsError> {
        let blocks = (0..blocks)
            .map(|k| {
                Ok([
                    Unit::load(w, &format!("{prefix}.blocks.{k}.0"), hidden, hidden)?,
                    Unit::load(w, &format!("{prefix}.blocks.{k}.1"), hidden, hidden)?,
                ])
            })
            .collect::<Result<_, WeightsError>>()?;
        Ok(Self {
            input: Unit::load(w, &format!("{prefix}.input"), inputs, hidden)?,
            blocks,
            output: Linear::load(w, &format!("{prefix}.output"), hidden, outputs)?,
        })
    }

    /// Output size.
    pub fn outputs(&self) -> usize {
        self.output.outputs()
    }

    /// `rows` inputs at once, one matrix product per layer (with one row, the
    /// matrix-vector kernel a stream runs): row `r` of `x` at `r * x_stride`, its
    /// output at `r * out_stride` of `out`.
    pub fn forward_rows(&self, x: (&[f32], usize), rows: usize, out: (&mut [f32], usize), act: &mut Activations) {
        let w = self.input.lin.outputs();
        let (h, a, b, gemm) = act.sized(rows * w);
        self.input.forward_rows(x, rows, h, gemm);
        for [u0, u1] in &self.blocks {
            u0.forward_rows((h, w), rows, a, gemm);
            u1.forward_rows((a, w), rows, b, gemm);
            for (hv, bv) in h.iter_mut().zip(b.iter()) {
                *hv += bv;
            }
        }
        self.output.forward_rows((h, w), rows, out, gemm);
    }
}

/// The frame-wise ResNet baseline: `Linear(in, H), ReLU`, residual ReLU blocks,
/// pose and shape heads.
#[derive(Debug, Clone)]
pub struct ResNet {
    input: Linear,
    blocks: Vec<[Linear; 2]>,
    pose: Linear,
    shape: Linear,
}

fn relu(x: &mut [f32]) {
    for v in x {
        *v = v.max(0.0);
    }
}

impl ResNet {
    /// Loads a ResNet `inputs -> hidden -> (pose, shape)`.
    fn load(
        w: &Weights,
        prefix: &str,
        blocks: usize,
        [inputs, hidden, pose, shape]: [usize; 4],
    ) -> Result<Self, WeightsError> {
        let blocks = (0..blocks)
            .map(|k| {
                Ok([
                    Linear::load(w, &format!("{prefix}.blocks.{k}.0"), hidden, hidden)?,
                    Linear::load(w, &format!("{prefix}.blocks.{k}.1"), hidden, hidden)?,
                ])
            })
            .collect::<Result<_, WeightsError>>()?;
        Ok(Self {
            input: Linear::load(w, &format!("{prefix}.input"), inputs, hidden)?,
            blocks,
            pose: Linear::load(w, &format!("{prefix}.pose"), hidden, pose)?,
            shape: Linear::load(w, &format!("{prefix}.shape"), hidden, shape)?,
        })
    }

    fn forward(&self, x: &[f32], out: &mut [f32], act: &mut Activations) {
        let (h, a, b, _) = act.sized(self.input.outputs());
        self.input.forward(x, h);
        relu(h);
        for [l0, l1] in &self.blocks {
            l0.forward(h, a);
            relu(a);
            l1.forward(a, b);
            for (hv, bv) in h.iter_mut().zip(b.iter()) {
                *hv = (*hv + bv).max(0.0);
            }
        }
        let p = self.pose.outputs();
        self.pose.forward(h, &mut out[..p]);
        self.shape.forward(h, &mut out[p..]);
    }
}

/// How the initial estimate Omega^(0) (or the only one) is made.
#[derive(Debug, Clone)]
pub enum Initialiser {
    /// Unidirectional LSTM with pose and shape heads (LGD-RNN).
    Rnn { rnn: Lstm, pose: Linear, shape: Linear },
    /// Per-frame MLP (LGD without RNN).
    Mlp(Mlp),
    /// Bidirectional LSTM with pose and shape heads (BiRNN baseline).
    BiRnn { rnn: BiLstm, pose: Linear, shape: Linear },
    /// Frame-wise ResNet (baseline).
    ResNet(ResNet),
}

/// The learned gradient step N of Eq. 5: pose and shape MLPs shared across iterations.
#[derive(Debug, Clone)]
pub struct LgdStep {
    /// Pose MLP.
    pub pose: Mlp,
    /// Shape MLP.
    pub shape: Mlp,
}

/// A whole network: initialiser and, for LGD architectures, the update step.
#[derive(Debug, Clone)]
pub struct Network {
    /// Omega^(0).
    pub init: Initialiser,
    /// N, when the architecture refines by LGD.
    pub step: Option<LgdStep>,
    /// The temporal gate on the final estimate, when the checkpoint has one.
    pub gate: Option<crate::gate::TemporalGate>,
}

impl Network {
    /// Builds the network of `config` from `w`.
    pub fn load(config: &ModelConfig, w: &Weights) -> Result<Self, WeightsError> {
        let s = &config.sizes;
        let d = config.input_len();
        // Every layer is checked against the sizes the sidecar implies, so that a
        // sidecar and weights that do not belong together are refused here.
        let (pose, shape, n) = (config.pose_len(), config.shape_dims, config.param_len());
        let init = match config.arch {
            Arch::LgdRnn => Initialiser::Rnn {
                rnn: Lstm::load(w, "init.rnn", s.rnn_layers, d, s.rnn_hidden)?,
                pose: Linear::load(w, "init.pose", s.rnn_hidden, pose)?,
                shape: Linear::load(w, "init.shape", s.rnn_hidden, shape)?,
            },
            Arch::Lgd => Initialiser::Mlp(Mlp::load(w, "init.mlp", s.mlp_blocks, [d, s.mlp_hidden, n])?),
            Arch::Birnn => Initialiser::BiRnn {
                rnn: BiLstm::load(w, "init.rnn", s.rnn_layers, d, s.birnn_hidden)?,
                pose: Linear::load(w, "init.pose", 2 * s.birnn_hidden, pose)?,
                shape: Linear::load(w, "init.shape", 2 * s.birnn_hidden, shape)?,
            },
            Arch::Resnet => {
                Initialiser::ResNet(ResNet::load(w, "init.resnet", s.resnet_blocks, [d, s.resnet_hidden, pose, shape])?)
            }
        };
        // The step sees the input, Omega and dL_r/dOmega (`Estimator::lgd_step`).
        let step = if config.arch.uses_lgd() {
            Some(LgdStep {
                pose: Mlp::load(w, "step.pose", s.mlp_blocks, [d + 2 * n, s.mlp_hidden, pose])?,
                shape: Mlp::load(w, "step.shape", s.mlp_blocks, [d + 2 * n, s.mlp_hidden, shape])?,
            })
        } else {
            None
        };
        let gate =
            if s.gate { Some(crate::gate::TemporalGate::load(w, s.rnn_hidden, config.param_len())?) } else { None };
        Ok(Self { init, step, gate })
    }
}

impl Unit {
    fn quantize_int8(&mut self) {
        self.lin.quantize_int8();
    }
}

impl Mlp {
    /// Holds every layer's weights in int8 with a scale per row and 64 columns.
    pub fn quantize_int8(&mut self) {
        self.input.quantize_int8();
        for [u0, u1] in &mut self.blocks {
            u0.quantize_int8();
            u1.quantize_int8();
        }
        self.output.quantize_int8();
    }
}

impl Network {
    /// How the weights are held ("f32", "f16" or "int8"; all layers alike).
    pub fn storage(&self) -> &'static str {
        match &self.init {
            Initialiser::Rnn { pose, .. } | Initialiser::BiRnn { pose, .. } => pose.storage(),
            Initialiser::Mlp(m) => m.output.storage(),
            Initialiser::ResNet(r) => r.pose.storage(),
        }
    }

    /// Holds every weight matrix in int8 with a scale per row and 64 columns (empose-nn's
    /// int8): half the bytes of f16 for a streamed frame, at a cost in accuracy
    /// measured in docs/performance.md.
    pub fn quantize_int8(&mut self) {
        match &mut self.init {
            Initialiser::Rnn { rnn, pose, shape } => {
                rnn.quantize_int8();
                pose.quantize_int8();
                shape.quantize_int8();
            }
            Initialiser::BiRnn { rnn, pose, shape } => {
                rnn.quantize_int8();
                pose.quantize_int8();
                shape.quantize_int8();
            }
            Initialiser::Mlp(m) => m.quantize_int8(),
            Initialiser::ResNet(r) => {
                for l in std::iter::once(&mut r.input).chain(r.blocks.iter_mut().flatten()) {
                    l.quantize_int8();
                }
                r.pose.quantize_int8();
                r.shape.quantize_int8();
            }
        }
        if let Some(step) = &mut self.step {
            step.pose.quantize_int8();
            step.shape.quantize_int8();
        }
        if let Some(gate) = &mut self.gate {
            gate.quantize_int8();
        }
    }
}

/// The frame-wise part of an initialiser for `rows` frames: Omega^(0) (rows x
/// |Omega|) from each frame's features (the RNN's hidden output, or the input
/// itself) at row stride `stride`, one matrix product per layer; the ResNet
/// baseline goes frame by frame.
pub fn frame_head(
    init: &Initialiser,
    (features, stride): (&[f32], usize),
    rows: usize,
    out: &mut [f32],
    act: &mut Activations,
) {
    let n = out.len() / rows.max(1);
    match init {
        Initialiser::Rnn { pose, shape, .. } | Initialiser::BiRnn { pose, shape, .. } => {
            let p = pose.outputs();
            pose.forward_rows((features, stride), rows, (out, n), &mut act.gemm);
            shape.forward_rows((features, stride), rows, (&mut out[p..], n), &mut act.gemm);
        }
        Initialiser::Mlp(m) => m.forward_rows((features, stride), rows, (out, n), act),
        Initialiser::ResNet(resnet) => {
            for (r, o) in out.chunks_exact_mut(n).enumerate() {
                resnet.forward(&features[r * stride..], o, act);
            }
        }
    }
}
