//! The layers.

use crate::weights::{Weights, WeightsError};

/// y = W x + b, W row-major (out x in), as torch.nn.Linear.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    /// Weights, out x in.
    pub weight: Vec<f32>,
    /// Bias, out.
    pub bias: Vec<f32>,
    /// Input size.
    pub inputs: usize,
}

impl Linear {
    /// Reads `<prefix>.weight` and `<prefix>.bias`.
    pub fn load(w: &Weights, prefix: &str) -> Result<Self, WeightsError> {
        let shape = w.shape(&format!("{prefix}.weight")).map(<[usize]>::to_vec).unwrap_or_default();
        let (out, inputs) = match shape.as_slice() {
            [o, i] => (*o, *i),
            [] if w.shape(&format!("{prefix}.weight")).is_none() => {
                return Err(WeightsError::Missing { path: w.path().into(), name: format!("{prefix}.weight") })
            }
            _ => {
                return Err(WeightsError::Shape {
                    path: w.path().into(),
                    name: format!("{prefix}.weight"),
                    found: shape,
                    expected: vec![0, 0],
                })
            }
        };
        Ok(Self {
            weight: w.get(&format!("{prefix}.weight"), &[out, inputs])?.to_vec(),
            bias: w.get(&format!("{prefix}.bias"), &[out])?.to_vec(),
            inputs,
        })
    }

    /// Output size.
    pub fn outputs(&self) -> usize {
        self.bias.len()
    }

    /// Folds an eval-mode BatchNorm1d that follows this layer into it:
    /// `gamma (W x + b - mean) / sqrt(var + eps) + beta`.
    pub fn fold_batch_norm(&mut self, w: &Weights, prefix: &str, eps: f32) -> Result<(), WeightsError> {
        let n = self.outputs();
        let gamma = w.get(&format!("{prefix}.weight"), &[n])?;
        let beta = w.get(&format!("{prefix}.bias"), &[n])?;
        let mean = w.get(&format!("{prefix}.running_mean"), &[n])?;
        let var = w.get(&format!("{prefix}.running_var"), &[n])?;
        for o in 0..n {
            let s = gamma[o] / (var[o] + eps).sqrt();
            for x in &mut self.weight[o * self.inputs..(o + 1) * self.inputs] {
                *x *= s;
            }
            self.bias[o] = (self.bias[o] - mean[o]) * s + beta[o];
        }
        Ok(())
    }

    /// y = W x + b into `out`.
    pub fn forward(&self, x: &[f32], out: &mut [f32]) {
        for (o, y) in out.iter_mut().enumerate().take(self.outputs()) {
            let row = &self.weight[o * self.inputs..(o + 1) * self.inputs];
            *y = self.bias[o] + row.iter().zip(x).map(|(a, b)| a * b).sum::<f32>();
        }
    }
}

/// PReLU with one slope per channel (or one shared).
#[derive(Debug, Clone, PartialEq)]
pub struct PRelu {
    /// Slopes for negative inputs.
    pub weight: Vec<f32>,
}

impl PRelu {
    /// Reads `<prefix>.weight`.
    pub fn load(w: &Weights, prefix: &str, channels: usize) -> Result<Self, WeightsError> {
        let name = format!("{prefix}.weight");
        let n = if w.shape(&name) == Some(&[1]) { 1 } else { channels };
        Ok(Self { weight: w.get(&name, &[n])?.to_vec() })
    }

    /// Applies in place.
    pub fn apply(&self, x: &mut [f32]) {
        prelu(x, &self.weight);
    }
}

/// PReLU in place: x for x >= 0, a x otherwise.
pub fn prelu(x: &mut [f32], slopes: &[f32]) {
    for (i, v) in x.iter_mut().enumerate() {
        if *v < 0.0 {
            *v *= if slopes.len() == 1 { slopes[0] } else { slopes[i] };
        }
    }
}

/// One LSTM layer, torch gate order (input, forget, cell, output).
#[derive(Debug, Clone, PartialEq)]
struct LstmLayer {
    w_ih: Vec<f32>,
    w_hh: Vec<f32>,
    bias: Vec<f32>,
    inputs: usize,
}

/// A multi-layer unidirectional LSTM (torch.nn.LSTM, batch_first irrelevant here).
#[derive(Debug, Clone, PartialEq)]
pub struct Lstm {
    layers: Vec<LstmLayer>,
    /// Hidden size H.
    pub hidden: usize,
}

/// The carried state: h and c per layer.
#[derive(Debug, Clone, PartialEq)]
pub struct LstmState {
    h: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    gates: Vec<f32>,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl Lstm {
    /// Reads `<prefix>.weight_ih_l{k}`, `weight_hh_l{k}`, `bias_ih_l{k}`, `bias_hh_l{k}`.
    pub fn load(w: &Weights, prefix: &str, layers: usize, inputs: usize, hidden: usize) -> Result<Self, WeightsError> {
        let mut out = Vec::with_capacity(layers);
        for k in 0..layers {
            let i = if k == 0 { inputs } else { hidden };
            let bi = w.get(&format!("{prefix}.bias_ih_l{k}"), &[4 * hidden])?;
            let bh = w.get(&format!("{prefix}.bias_hh_l{k}"), &[4 * hidden])?;
            out.push(LstmLayer {
                w_ih: w.get(&format!("{prefix}.weight_ih_l{k}"), &[4 * hidden, i])?.to_vec(),
                w_hh: w.get(&format!("{prefix}.weight_hh_l{k}"), &[4 * hidden, hidden])?.to_vec(),
                bias: bi.iter().zip(bh).map(|(a, b)| a + b).collect(),
                inputs: i,
            });
        }
        Ok(Self { layers: out, hidden })
    }

    /// The zero initial state.
    pub fn zero_state(&self) -> LstmState {
        let n = self.layers.len();
        LstmState {
            h: vec![vec![0.0; self.hidden]; n],
            c: vec![vec![0.0; self.hidden]; n],
            gates: vec![0.0; 4 * self.hidden],
        }
    }

    /// One time step: consumes x, advances the state, returns the top layer's h.
    pub fn step<'s>(&self, state: &'s mut LstmState, x: &[f32]) -> &'s [f32] {
        let hsz = self.hidden;
        for (k, layer) in self.layers.iter().enumerate() {
            let input: Vec<f32> = if k == 0 { x.to_vec() } else { state.h[k - 1].clone() };
            let gates = &mut state.gates;
            for (g, gate) in gates.iter_mut().enumerate() {
                let wi = &layer.w_ih[g * layer.inputs..(g + 1) * layer.inputs];
                let wh = &layer.w_hh[g * hsz..(g + 1) * hsz];
                *gate = layer.bias[g]
                    + wi.iter().zip(&input).map(|(a, b)| a * b).sum::<f32>()
                    + wh.iter().zip(&state.h[k]).map(|(a, b)| a * b).sum::<f32>();
            }
            for j in 0..hsz {
                let i = sigmoid(gates[j]);
                let f = sigmoid(gates[hsz + j]);
                let g = gates[2 * hsz + j].tanh();
                let o = sigmoid(gates[3 * hsz + j]);
                state.c[k][j] = f * state.c[k][j] + i * g;
                state.h[k][j] = o * state.c[k][j].tanh();
            }
        }
        &state.h[self.layers.len() - 1]
    }

    /// A whole sequence (frames x inputs, row-major) from the zero state; returns
    /// frames x hidden. Equal to stepping frame by frame.
    pub fn forward(&self, xs: &[f32], inputs: usize) -> Vec<f32> {
        let mut st = self.zero_state();
        xs.chunks_exact(inputs).flat_map(|x| self.step(&mut st, x).to_vec()).collect()
    }
}
