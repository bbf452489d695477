//! The four architectures in tch, under the parameter names empose-model reads
//! (`init.*`, `step.*`), so a trained VarStore exports straight to inference.

use tch::nn::{self, Module, ModuleT, RNN};
use tch::{Kind, Tensor};

use empose_model::{Arch, ModelConfig};

/// `Linear -> BatchNorm -> PReLU`.
#[derive(Debug)]
struct Unit {
    lin: nn::Linear,
    bn: nn::BatchNorm,
    act: Tensor,
}

impl Unit {
    fn new(p: &nn::Path, inputs: i64, outputs: i64) -> Self {
        let bn_config = nn::BatchNormConfig { ws_init: nn::Init::Const(1.0), ..Default::default() };
        Self {
            lin: nn::linear(p / "lin", inputs, outputs, Default::default()),
            bn: nn::batch_norm1d(p / "bn", outputs, bn_config),
            // torch.nn.PReLU(): one slope, 0.25.
            act: (p / "act").var("weight", &[1], nn::Init::Const(0.25)),
        }
    }

    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        self.bn.forward_t(&self.lin.forward(x), train).prelu(&self.act)
    }
}

/// The authors' MLP (see empose_model::nets::Mlp); input and output are (N, features).
#[derive(Debug)]
pub struct Mlp {
    input: Unit,
    blocks: Vec<[Unit; 2]>,
    output: nn::Linear,
}

impl Mlp {
    fn new(p: &nn::Path, inputs: i64, hidden: i64, blocks: usize, outputs: i64) -> Self {
        let b = p / "blocks";
        Self {
            input: Unit::new(&(p / "input"), inputs, hidden),
            blocks: (0..blocks)
                .map(|k| {
                    let bk = &b / k;
                    [Unit::new(&(&bk / 0), hidden, hidden), Unit::new(&(&bk / 1), hidden, hidden)]
                })
                .collect(),
            output: nn::linear(p / "output", hidden, outputs, Default::default()),
        }
    }

    fn forward(&self, x: &Tensor, train: bool) -> Tensor {
        let mut h = self.input.forward(x, train);
        for [u0, u1] in &self.blocks {
            h = &h + u1.forward(&u0.forward(&h, train), train);
        }
        self.output.forward(&h)
    }
}

/// The frame-wise ResNet baseline.
#[derive(Debug)]
struct ResNet {
    input: nn::Linear,
    blocks: Vec<[nn::Linear; 2]>,
    pose: nn::Linear,
    shape: nn::Linear,
}

impl ResNet {
    fn new(p: &nn::Path, inputs: i64, hidden: i64, blocks: usize, pose: i64, shape: i64) -> Self {
        let b = p / "blocks";
        let lin = |q: nn::Path, i, o| nn::linear(q, i, o, Default::default());
        Self {
            input: lin(p / "input", inputs, hidden),
            blocks: (0..blocks).map(|k| [lin(&b / k / 0, hidden, hidden), lin(&b / k / 1, hidden, hidden)]).collect(),
            pose: lin(p / "pose", hidden, pose),
            shape: lin(p / "shape", hidden, shape),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = self.input.forward(x).relu();
        for [l0, l1] in &self.blocks {
            h = (&h + l1.forward(&l0.forward(&h).relu())).relu();
        }
        Tensor::cat(&[self.pose.forward(&h), self.shape.forward(&h)], -1)
    }
}

#[derive(Debug)]
enum Init {
    Rnn { rnn: nn::LSTM, pose: nn::Linear, shape: nn::Linear },
    Mlp(Mlp),
    ResNet(ResNet),
}

/// A whole network in tch: the initial estimate and, for LGD, the shared step.
#[derive(Debug)]
pub struct Network {
    init: Init,
    /// Pose and shape MLPs of the learned gradient step.
    pub step: Option<(Mlp, Mlp)>,
    pose_len: i64,
}

impl Network {
    /// Creates the variables of `config` under `root`.
    pub fn new(root: &nn::Path, config: &ModelConfig) -> Self {
        let s = &config.sizes;
        let (d, pl, sl) = (config.input_len() as i64, config.pose_len() as i64, config.shape_dims as i64);
        let n = pl + sl;
        let init = root / "init";
        let rnn_cfg = |bidirectional| nn::RNNConfig {
            num_layers: s.rnn_layers as i64,
            batch_first: true,
            bidirectional,
            ..Default::default()
        };
        let lin = |q: nn::Path, i, o| nn::linear(q, i, o, Default::default());
        let init = match config.arch {
            Arch::LgdRnn => {
                let h = s.rnn_hidden as i64;
                Init::Rnn {
                    rnn: nn::lstm(&init / "rnn", d, h, rnn_cfg(false)),
                    pose: lin(&init / "pose", h, pl),
                    shape: lin(&init / "shape", h, sl),
                }
            }
            Arch::Birnn => {
                let h = s.birnn_hidden as i64;
                Init::Rnn {
                    rnn: nn::lstm(&init / "rnn", d, h, rnn_cfg(true)),
                    pose: lin(&init / "pose", 2 * h, pl),
                    shape: lin(&init / "shape", 2 * h, sl),
                }
            }
            Arch::Lgd => Init::Mlp(Mlp::new(&(&init / "mlp"), d, s.mlp_hidden as i64, s.mlp_blocks, n)),
            Arch::Resnet => {
                Init::ResNet(ResNet::new(&(&init / "resnet"), d, s.resnet_hidden as i64, s.resnet_blocks, pl, sl))
            }
        };
        let step = config.arch.uses_lgd().then(|| {
            let (i, h, b) = (d + 2 * n, s.mlp_hidden as i64, s.mlp_blocks);
            (Mlp::new(&(root / "step" / "pose"), i, h, b, pl), Mlp::new(&(root / "step" / "shape"), i, h, b, sl))
        });
        Self { init, step, pose_len: pl }
    }

    /// Omega^(0) for inputs x of shape (B, T, D): (B, T, P + S).
    pub fn initial(&self, x: &Tensor, train: bool) -> Tensor {
        let (b, t, d) = x.size3().expect("inputs are (batch, frames, features)");
        match &self.init {
            Init::Rnn { rnn, pose, shape } => {
                let (h, _) = rnn.seq(x);
                Tensor::cat(&[pose.forward(&h), shape.forward(&h)], -1)
            }
            Init::Mlp(m) => m.forward(&x.reshape([b * t, d]), train).reshape([b, t, -1]),
            Init::ResNet(r) => r.forward(x),
        }
    }

    /// One learned gradient step (Eq. 5): `omega + alpha N(x, omega, grad)`, with
    /// omega fed to N detached and the update itself kept in the graph.
    pub fn update(&self, x: &Tensor, omega: &Tensor, grad: &Tensor, alpha: f64, train: bool) -> Tensor {
        let (pose_net, shape_net) = self.step.as_ref().expect("an LGD architecture");
        let (b, t, _) = x.size3().expect("inputs are (batch, frames, features)");
        let input = Tensor::cat(&[x, &omega.detach(), grad], -1);
        let flat = input.reshape([b * t, -1]);
        let delta = Tensor::cat(&[pose_net.forward(&flat, train), shape_net.forward(&flat, train)], -1);
        omega + delta.reshape([b, t, -1]) * alpha
    }

    /// Pose entries of Omega.
    pub fn pose_len(&self) -> i64 {
        self.pose_len
    }
}

/// Mean absolute error, as torch.nn.functional.l1_loss.
pub fn l1(a: &Tensor, b: &Tensor) -> Tensor {
    (a - b).abs().mean(Kind::Float)
}
