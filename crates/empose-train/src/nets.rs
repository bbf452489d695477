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
    /// The temporal gate (empose_model::gate), when the sizes ask for it.
    gate: Option<nn::Linear>,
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
        // Starts nearly open (g = sigmoid(3) = 0.95) with almost no velocity
        // (b = sigmoid(-4) = 0.02): a fine-tune from a model without the gate
        // begins close to where that model was.
        let gate = s.gate.then(|| {
            let p = root / "gate" / "lin";
            let cfg =
                nn::LinearConfig { ws_init: nn::Init::Randn { mean: 0.0, stdev: 0.01 }, bs_init: None, bias: false };
            let ws = nn::linear(&p, s.rnn_hidden as i64 + n, 2 * n, cfg).ws;
            let bias = Tensor::cat(
                &[
                    Tensor::full([n], 3.0, (Kind::Float, tch::Device::Cpu)),
                    Tensor::full([n], -4.0, (Kind::Float, tch::Device::Cpu)),
                ],
                0,
            );
            let bs = p.var_copy("bias", &bias);
            nn::Linear { ws, bs: Some(bs) }
        });
        Self { init, step, gate, pose_len: pl }
    }

    /// Omega^(0) for inputs x of shape (B, T, D): (B, T, P + S), and the
    /// recurrent features (B, T, H) where the initialiser has them.
    pub fn initial(&self, x: &Tensor, train: bool) -> (Tensor, Option<Tensor>) {
        let (b, t, d) = x.size3().expect("inputs are (batch, frames, features)");
        match &self.init {
            Init::Rnn { rnn, pose, shape } => {
                let (h, _) = rnn.seq(x);
                (Tensor::cat(&[pose.forward(&h), shape.forward(&h)], -1), Some(h))
            }
            Init::Mlp(m) => (m.forward(&x.reshape([b * t, d]), train).reshape([b, t, -1]), None),
            Init::ResNet(r) => (r.forward(x), None),
        }
    }

    /// Whether the network ends in the temporal gate.
    pub fn has_gate(&self) -> bool {
        self.gate.is_some()
    }

    /// The temporal gate over windows (empose_model::gate): `omega` (B, T, n)
    /// refined estimates, `hidden` (B, T, H), `turns` (B, T, 4) the unit
    /// quaternion (w, x, y, z) of `R_t^T R_(t-1)` (frame 0: anything).
    pub fn gate(&self, omega: &Tensor, hidden: &Tensor, turns: &Tensor) -> Tensor {
        let lin = self.gate.as_ref().expect("a gated network");
        let (t, n) = (omega.size()[1], omega.size()[2]);
        let mut y = omega.select(1, 0);
        let mut u = y.zeros_like();
        let mut out = vec![y.shallow_clone()];
        for f in 1..t {
            let root = quat_log(&quat_mul(&turns.select(1, f), &quat_exp(&y.narrow(1, 0, 3))));
            let predicted = Tensor::cat(&[root, y.narrow(1, 3, n - 3)], 1) + &u;
            let r = omega.select(1, f) - &predicted;
            let gains = lin.forward(&Tensor::cat(&[hidden.select(1, f), r.abs()], 1)).sigmoid();
            y = predicted + gains.narrow(1, 0, n) * &r;
            // Not `+=`: an in-place add would rewrite a tensor the graph still holds.
            u = gains.narrow(1, n, n) * &r + &u;
            out.push(y.shallow_clone());
        }
        Tensor::stack(&out, 1)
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

/// Unit quaternions (N, 4) as (w, x, y, z) of rotation vectors (N, 3).
fn quat_exp(r: &Tensor) -> Tensor {
    // sqrt(|r|^2 + eps) keeps the gradient finite at the identity.
    let theta = (r * r).sum_dim_intlist(-1, true, Kind::Float).f_add_scalar(1e-12).expect("add").sqrt();
    let half = &theta * 0.5;
    // sin(theta/2)/theta = 0.5 sinc(theta / (2 pi)), torch's normalised sinc.
    let k = (&theta / (2.0 * std::f64::consts::PI)).sinc() * 0.5;
    Tensor::cat(&[half.cos(), r * k], -1)
}

/// Hamilton product of quaternions (N, 4).
fn quat_mul(a: &Tensor, b: &Tensor) -> Tensor {
    let c = |q: &Tensor, i: i64| q.narrow(1, i, 1);
    let (aw, ax, ay, az) = (c(a, 0), c(a, 1), c(a, 2), c(a, 3));
    let (bw, bx, by, bz) = (c(b, 0), c(b, 1), c(b, 2), c(b, 3));
    Tensor::cat(
        &[
            &aw * &bw - &ax * &bx - &ay * &by - &az * &bz,
            &aw * &bx + &ax * &bw + &ay * &bz - &az * &by,
            &aw * &by - &ax * &bz + &ay * &bw + &az * &bx,
            &aw * &bz + &ax * &by - &ay * &bx + &az * &bw,
        ],
        1,
    )
}

/// Rotation vectors (N, 3) of unit quaternions (N, 4), angle in [0, pi].
fn quat_log(q: &Tensor) -> Tensor {
    // q and -q are one rotation: take the one with w >= 0 (the shorter angle).
    let sign = q.narrow(1, 0, 1).sign().clamp_min(0.0) * 2.0 - 1.0;
    let q = q * sign;
    let (w, v) = (q.narrow(1, 0, 1), q.narrow(1, 1, 3));
    let s = (&v * &v).sum_dim_intlist(-1, true, Kind::Float).f_add_scalar(1e-12).expect("add").sqrt();
    v * (s.atan2(&w) * 2.0 / &s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use empose_body::{rotation, Vec3};

    #[test]
    fn quaternion_helpers_match_the_rotation_code_and_have_finite_gradients() {
        let rs = [
            Vec3::new(0.3, -0.2, 0.9),
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1e-5, 2e-5, 0.0),
            Vec3::new(-2.0, 1.0, 1.5),
        ];
        let turn = Vec3::new(0.05, -0.1, 0.02);
        let a = rotation::exp(&turn);
        let qa = {
            let t = Tensor::from_slice(&[turn.x as f32, turn.y as f32, turn.z as f32]).reshape([1, 3]);
            quat_exp(&t).repeat([rs.len() as i64, 1])
        };
        let flat: Vec<f32> = rs.iter().flat_map(|r| [r.x as f32, r.y as f32, r.z as f32]).collect();
        let r = Tensor::from_slice(&flat).reshape([rs.len() as i64, 3]).set_requires_grad(true);
        let out = quat_log(&quat_mul(&qa, &quat_exp(&r)));
        let got = Vec::<f32>::try_from(out.reshape([-1])).unwrap();
        for (i, rv) in rs.iter().enumerate() {
            let want = rotation::log(&(a * rotation::exp(rv)));
            for k in 0..3 {
                assert!((got[3 * i + k] as f64 - want[k]).abs() < 1e-5, "{i}: {:?} vs {want}", &got[3 * i..3 * i + 3]);
            }
        }
        out.sum(Kind::Float).backward();
        let g = Vec::<f32>::try_from(r.grad().reshape([-1])).unwrap();
        assert!(g.iter().all(|v| v.is_finite()), "{g:?}");
    }
}
