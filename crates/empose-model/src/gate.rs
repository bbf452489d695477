//! The temporal gate (not in the paper): the estimator's own smoothing, learned
//! end to end with the rest of LGD-RNN. The EM tracker's noise is white from
//! frame to frame, and a per-frame refinement copies it into every joint (raw
//! jitter about 7x the truth's). The gate is a learned alpha-beta recurrence on
//! the final estimate, per entry of Omega: it predicts this frame from the
//! previous output and its velocity, and corrects the prediction by the new
//! refined estimate with gains the network chooses from its recurrent state and
//! from the size of the correction:
//!
//! `P_t = Y_(t-1) + U_(t-1)`, `r_t = Omega^_t - P_t`,
//! `[g_t, b_t] = sigmoid(W [h_t, |r_t|] + c)`,
//! `Y_t = P_t + g_t * r_t`, `U_t = U_(t-1) + b_t * r_t`,
//!
//! where `Y_(t-1)` is the previous output carried into this frame's normalised
//! coordinates (the root rotation turned by `R_t^T R_(t-1)`). A large correction
//! opens the gate (a sudden move is followed), small ones are averaged (noise is
//! not), and the velocity keeps steady motion from lagging. Unlike a filter
//! bolted on after the estimator, the gains are trained on the pose losses, so
//! it smooths only where that makes the pose more accurate.

use empose_body::{rotation, Mat3, Vec3};
use empose_nn::{Linear, Weights, WeightsError};

/// The gate's one layer, `gate.lin`: `(hidden + |Omega|) -> 2 |Omega|` (the gains g, then b).
#[derive(Debug, Clone)]
pub struct TemporalGate {
    lin: Linear,
}

/// What the gate carries from frame to frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GateState {
    /// The last output Y.
    output: Vec<f32>,
    /// Its velocity estimate U, per frame.
    velocity: Vec<f32>,
    /// The normalised frame the output is in.
    frame: Mat3,
    /// Buffers of one step: the prediction, the layer's input and output.
    predicted: Vec<f32>,
    input: Vec<f32>,
    z: Vec<f32>,
}

impl TemporalGate {
    /// Loads `gate.lin` for recurrent features of size `hidden` and `params` entries of Omega.
    pub fn load(w: &Weights, hidden: usize, params: usize) -> Result<Self, WeightsError> {
        let lin = Linear::load(w, "gate.lin", hidden + params, 2 * params)?;
        Ok(Self { lin })
    }

    /// Holds the layer's weights in int8 with a scale per row and 64 columns.
    pub fn quantize_int8(&mut self) {
        self.lin.quantize_int8();
    }

    /// One frame: `params` (the refined estimate, normalised frame `frame`)
    /// becomes the gated output, given the recurrent features `hidden`; `state`
    /// (none at the start of a recording) moves on to this frame.
    pub fn apply(&self, hidden: &[f32], frame: &Mat3, state: &mut Option<GateState>, params: &mut [f32]) {
        let n = params.len();
        let Some(st) = state else {
            *state = Some(GateState {
                output: params.to_vec(),
                velocity: vec![0.0; n],
                frame: *frame,
                predicted: Vec::with_capacity(n),
                input: Vec::with_capacity(hidden.len() + n),
                z: vec![0.0; 2 * n],
            });
            return;
        };
        let (predicted, input, z) = (&mut st.predicted, &mut st.input, &mut st.z);
        carry_into(&st.output, &st.frame, frame, predicted);
        for (p, u) in predicted.iter_mut().zip(&st.velocity) {
            *p += u;
        }
        input.clear();
        input.extend_from_slice(hidden);
        input.extend(params.iter().zip(predicted.iter()).map(|(p, q)| (p - q).abs()));
        z.resize(2 * n, 0.0);
        self.lin.forward(input, z);
        let sigmoid = |z: f32| 1.0 / (1.0 + (-z).exp());
        for k in 0..n {
            let residual = params[k] - predicted[k];
            params[k] = predicted[k] + sigmoid(z[k]) * residual;
            st.velocity[k] += sigmoid(z[n + k]) * residual;
        }
        st.output.copy_from_slice(params);
        st.frame = *frame;
    }
}

/// The previous output `prev` (normalised frame `prev_frame`) in the coordinates
/// of the frame `frame`: the root rotation (the first three entries) turned by
/// `frame^T prev_frame`, everything else (rotations relative to parents, shape)
/// as is; written to `out`.
pub fn carry_into(prev: &[f32], prev_frame: &Mat3, frame: &Mat3, out: &mut Vec<f32>) {
    out.clear();
    out.extend_from_slice(prev);
    let root = Vec3::new(prev[0] as f64, prev[1] as f64, prev[2] as f64);
    let turned = rotation::log(&(frame.transpose() * prev_frame * rotation::exp(&root)));
    for k in 0..3 {
        out[k] = turned[k] as f32;
    }
}
