//! Adam (Kingma & Ba) with its moments kept as named tensors, so a checkpoint
//! holds the whole optimiser state and `--resume` continues bit-identically.

use tch::{Kind, Tensor};

/// Adam over a fixed list of named parameters.
pub struct Adam {
    /// Learning rate.
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
    /// Steps taken.
    pub t: i64,
    /// (name, parameter, first moment, second moment).
    pub params: Vec<(String, Tensor, Tensor, Tensor)>,
}

impl Adam {
    /// Adam with torch's defaults (0.9, 0.999, 1e-8) over `params`.
    pub fn new(params: Vec<(String, Tensor)>, lr: f64) -> Self {
        let params = params
            .into_iter()
            .map(|(n, p)| {
                let (m, v) = (p.zeros_like(), p.zeros_like());
                (n, p, m, v)
            })
            .collect();
        Self { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, t: 0, params }
    }

    /// Zeroes every gradient.
    pub fn zero_grad(&mut self) {
        for (_, p, _, _) in &mut self.params {
            let mut g = p.grad();
            if g.defined() {
                let _ = g.zero_();
            }
        }
    }

    /// One update from the accumulated gradients (as torch.optim.Adam).
    pub fn step(&mut self) {
        self.t += 1;
        let (b1, b2) = (self.beta1, self.beta2);
        let c1 = 1.0 - b1.powi(self.t as i32);
        let c2 = 1.0 - b2.powi(self.t as i32);
        let (lr, eps) = (self.lr, self.eps);
        tch::no_grad(|| {
            for (_, p, m, v) in &mut self.params {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = m.g_mul_scalar_(b1).g_add_(&(&g * (1.0 - b1)));
                let _ = v.g_mul_scalar_(b2).g_add_(&(&g * &g * (1.0 - b2)));
                let denom = (&*v / c2).sqrt() + eps;
                let update = (&*m / c1) / denom * lr;
                let _ = p.g_sub_(&update.to_kind(Kind::Float));
            }
        });
    }
}
