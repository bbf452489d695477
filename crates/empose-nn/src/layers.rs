//! The layers.

use crate::cell::cell;
use crate::weights::{Weights, WeightsError};

/// Dot product: AVX2 + FMA where the CPU has them (checked once at run time),
/// else eight independent accumulators, which the compiler vectorises (a plain
/// iterator sum is sequential in f32 and does not).
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the features were just detected; slices are cut to one length.
            return unsafe { dot_fma(&a[..n], &b[..n]) };
        }
    }
    dot_portable(&a[..n], &b[..n])
}

fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn dot_fma(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len();
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let (mut s0, mut s1, mut s2, mut s3) =
        (_mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps(), _mm256_setzero_ps());
    let mut i = 0;
    while i + 32 <= n {
        s0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), s0);
        s1 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i + 8)), _mm256_loadu_ps(pb.add(i + 8)), s1);
        s2 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i + 16)), _mm256_loadu_ps(pb.add(i + 16)), s2);
        s3 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i + 24)), _mm256_loadu_ps(pb.add(i + 24)), s3);
        i += 32;
    }
    while i + 8 <= n {
        s0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), s0);
        i += 8;
    }
    let s = _mm256_add_ps(_mm256_add_ps(s0, s1), _mm256_add_ps(s2, s3));
    let mut lanes = [0.0f32; 8];
    _mm256_storeu_ps(lanes.as_mut_ptr(), s);
    let mut total: f32 = lanes.iter().sum();
    while i < n {
        total += a[i] * b[i];
        i += 1;
    }
    total
}

/// Dot product of f16-stored weights with f32 inputs (F16C + FMA where present).
pub fn dot_half(a: &[half::f16], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
            && std::is_x86_feature_detected!("f16c")
        {
            // SAFETY: the features were just detected; slices are cut to one length.
            return unsafe { dot_half_f16c(&a[..n], &b[..n]) };
        }
    }
    a[..n].iter().zip(&b[..n]).map(|(w, x)| w.to_f32() * x).sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn dot_half_f16c(a: &[half::f16], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len();
    let (pa, pb) = (a.as_ptr() as *const __m128i, b.as_ptr());
    let (mut s0, mut s1) = (_mm256_setzero_ps(), _mm256_setzero_ps());
    let mut i = 0;
    while i + 16 <= n {
        let w0 = _mm256_cvtph_ps(_mm_loadu_si128(pa.add(i / 8)));
        let w1 = _mm256_cvtph_ps(_mm_loadu_si128(pa.add(i / 8 + 1)));
        s0 = _mm256_fmadd_ps(w0, _mm256_loadu_ps(pb.add(i)), s0);
        s1 = _mm256_fmadd_ps(w1, _mm256_loadu_ps(pb.add(i + 8)), s1);
        i += 16;
    }
    let s = _mm256_add_ps(s0, s1);
    let mut lanes = [0.0f32; 8];
    _mm256_storeu_ps(lanes.as_mut_ptr(), s);
    let mut total: f32 = lanes.iter().sum();
    while i < n {
        total += a[i].to_f32() * b[i];
        i += 1;
    }
    total
}

/// `out[r] += w[r] . x` for every row of the row-major f16 matrix `w` (`x.len()`
/// columns): one feature check per matrix, four rows per pass over `x`.
pub fn matvec_half_add(w: &[half::f16], x: &[f32], out: &mut [f32]) {
    let cols = x.len();
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
            && std::is_x86_feature_detected!("f16c")
        {
            assert!(w.len() >= out.len() * cols, "matrix smaller than rows x columns");
            // SAFETY: features detected; the matrix holds out.len() rows of x.len() values.
            unsafe { matvec_half_f16c(w, x, out) };
            return;
        }
    }
    for (r, o) in out.iter_mut().enumerate() {
        *o += dot_half(&w[r * cols..(r + 1) * cols], x);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn matvec_half_f16c(w: &[half::f16], x: &[f32], out: &mut [f32]) {
    use std::arch::x86_64::*;
    let cols = x.len();
    let rows = out.len();
    let px = x.as_ptr();
    let load = |p: *const half::f16| _mm256_cvtph_ps(_mm_loadu_si128(p as *const __m128i));
    let hsum = |v: __m256| {
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), v);
        lanes.iter().sum::<f32>()
    };
    // Four rows, sixteen columns a pass: eight independent accumulators, enough
    // to keep both FMA pipes busy through the FMA latency (four were not).
    let (body16, body) = (cols - cols % 16, cols - cols % 8);
    let mut r = 0;
    while r + 4 <= rows {
        let p = [0, 1, 2, 3].map(|k| w.as_ptr().add((r + k) * cols));
        let mut s = [_mm256_setzero_ps(); 4];
        let mut t = [_mm256_setzero_ps(); 4];
        let mut i = 0;
        while i < body16 {
            let (x0, x1) = (_mm256_loadu_ps(px.add(i)), _mm256_loadu_ps(px.add(i + 8)));
            for k in 0..4 {
                s[k] = _mm256_fmadd_ps(load(p[k].add(i)), x0, s[k]);
                t[k] = _mm256_fmadd_ps(load(p[k].add(i + 8)), x1, t[k]);
            }
            i += 16;
        }
        while i < body {
            let xv = _mm256_loadu_ps(px.add(i));
            for k in 0..4 {
                s[k] = _mm256_fmadd_ps(load(p[k].add(i)), xv, s[k]);
            }
            i += 8;
        }
        for k in 0..4 {
            let mut total = hsum(_mm256_add_ps(s[k], t[k]));
            for (j, xj) in x.iter().enumerate().skip(body) {
                total += (*p[k].add(j)).to_f32() * xj;
            }
            out[r + k] += total;
        }
        r += 4;
    }
    while r < rows {
        out[r] += dot_half_f16c(&w[r * cols..(r + 1) * cols], x);
        r += 1;
    }
}

/// A row-major matrix in f32, or in f16 when its file stored it so.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Rows {
    F32(Vec<f32>),
    F16(Vec<half::f16>),
    /// int8 with a scale per row and 64 columns ([`Rows::quantize_int8`]).
    I8(crate::int8::Int8Rows),
}

impl Rows {
    pub(crate) fn new(values: Vec<f32>, half: bool) -> Self {
        if half {
            Self::F16(values.into_iter().map(half::f16::from_f32).collect())
        } else {
            Self::F32(values)
        }
    }

    /// The matrix (of `cols` columns) in int8 with a scale per row and 64 columns.
    pub(crate) fn quantize_int8(&mut self, cols: usize) {
        let values: Vec<f32> = match self {
            Self::F32(v) => v.clone(),
            Self::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
            Self::I8(_) => return,
        };
        *self = Self::I8(crate::int8::Int8Rows::quantize(&values, cols));
    }

    /// Multiplies row `r` (of `cols` values) by `s`; f16 storage rounds the product once.
    fn scale_row(&mut self, r: usize, cols: usize, s: f32) {
        match self {
            Self::I8(q) => q.scale_row(r, s),
            Self::F32(v) => v[r * cols..(r + 1) * cols].iter_mut().for_each(|x| *x *= s),
            Self::F16(v) => {
                v[r * cols..(r + 1) * cols].iter_mut().for_each(|x| *x = half::f16::from_f32(x.to_f32() * s))
            }
        }
    }

    /// `out[r] += row_r . x` for every row (rows of `x.len()` values).
    pub(crate) fn matvec_add(&self, x: &[f32], out: &mut [f32]) {
        let w = x.len();
        match self {
            Self::F32(v) => {
                for (r, o) in out.iter_mut().enumerate() {
                    *o += dot(&v[r * w..(r + 1) * w], x);
                }
            }
            Self::F16(v) => matvec_half_add(v, x, out),
            Self::I8(q) => q.matvec_add(x, out),
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn dot_matches_a_plain_sum_at_every_length() {
        for n in 0..70 {
            let a: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin()).collect();
            let b: Vec<f32> = (0..n).map(|i| (i as f32 * 0.11).cos()).collect();
            let plain: f64 = a.iter().zip(&b).map(|(x, y)| (*x as f64) * (*y as f64)).sum();
            assert!((super::dot(&a, &b) as f64 - plain).abs() < 1e-5, "n = {n}");
            assert!((super::dot_portable(&a, &b) as f64 - plain).abs() < 1e-5, "n = {n}");
            let h: Vec<half::f16> = a.iter().map(|&v| half::f16::from_f32(v)).collect();
            let plain_h: f64 = h.iter().zip(&b).map(|(x, y)| (x.to_f32() as f64) * (*y as f64)).sum();
            assert!((super::dot_half(&h, &b) as f64 - plain_h).abs() < 1e-5, "n = {n}");
            // Matrix-vector over 7 rows of the same (rows 4-6 take the one-row path).
            let m: Vec<half::f16> = (0..7).flat_map(|_| h.iter().copied()).collect();
            let mut out = vec![1.0f32; 7];
            super::matvec_half_add(&m, &b, &mut out);
            assert!(out.iter().all(|&o| (o as f64 - 1.0 - plain_h).abs() < 1e-5), "n = {n}");
        }
    }
}

/// y = W x + b, W row-major (out x in), as torch.nn.Linear.
#[derive(Debug, Clone, PartialEq)]
pub struct Linear {
    /// Weights, out x in: f16 when the file stored f16 (half the memory traffic,
    /// and no precision the file had is lost), else f32. One copy only.
    pub(crate) weight: Rows,
    /// Bias, out.
    pub bias: Vec<f32>,
    /// Input size.
    pub inputs: usize,
}

impl Linear {
    /// Reads `<prefix>.weight` (outputs x inputs) and `<prefix>.bias` (outputs),
    /// each checked against the sizes the network needs.
    pub fn load(w: &Weights, prefix: &str, inputs: usize, outputs: usize) -> Result<Self, WeightsError> {
        Ok(Self {
            weight: Rows::new(w.get(&format!("{prefix}.weight"), &[outputs, inputs])?.to_vec(), w.is_half()),
            bias: w.get(&format!("{prefix}.bias"), &[outputs])?.to_vec(),
            inputs,
        })
    }

    /// Output size.
    pub fn outputs(&self) -> usize {
        self.bias.len()
    }

    /// How the weights are held: "f32", "f16" or "int8".
    pub fn storage(&self) -> &'static str {
        match self.weight {
            Rows::F32(_) => "f32",
            Rows::F16(_) => "f16",
            Rows::I8(_) => "int8",
        }
    }

    /// Holds the weights in int8 with a scale per row and 64 columns (src/int8.rs); the
    /// bias stays f32.
    pub fn quantize_int8(&mut self) {
        self.weight.quantize_int8(self.inputs);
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
            self.weight.scale_row(o, self.inputs, s);
            self.bias[o] = (self.bias[o] - mean[o]) * s + beta[o];
        }
        Ok(())
    }

    /// y = W x + b into `out`.
    pub fn forward(&self, x: &[f32], out: &mut [f32]) {
        let out = &mut out[..self.outputs()];
        out.copy_from_slice(&self.bias);
        self.weight.matvec_add(&x[..self.inputs], out);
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
    // Branch-free, so it vectorises: max(x, 0) + a min(x, 0).
    if let [a] = slopes {
        for v in x.iter_mut() {
            *v = v.max(0.0) + a * v.min(0.0);
        }
    } else {
        for (v, a) in x.iter_mut().zip(slopes) {
            *v = v.max(0.0) + a * v.min(0.0);
        }
    }
}

/// One LSTM layer, torch gate order (input, forget, cell, output).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct LstmLayer {
    pub(crate) w_ih: Rows,
    pub(crate) w_hh: Rows,
    pub(crate) bias: Vec<f32>,
    pub(crate) inputs: usize,
}

impl LstmLayer {
    /// Reads `<prefix>.weight_ih_l{k}{suffix}` and its siblings.
    fn load(
        w: &Weights,
        prefix: &str,
        k: usize,
        suffix: &str,
        inputs: usize,
        hidden: usize,
    ) -> Result<Self, WeightsError> {
        let bi = w.get(&format!("{prefix}.bias_ih_l{k}{suffix}"), &[4 * hidden])?;
        let bh = w.get(&format!("{prefix}.bias_hh_l{k}{suffix}"), &[4 * hidden])?;
        Ok(Self {
            w_ih: Rows::new(
                w.get(&format!("{prefix}.weight_ih_l{k}{suffix}"), &[4 * hidden, inputs])?.to_vec(),
                w.is_half(),
            ),
            w_hh: Rows::new(
                w.get(&format!("{prefix}.weight_hh_l{k}{suffix}"), &[4 * hidden, hidden])?.to_vec(),
                w.is_half(),
            ),
            bias: bi.iter().zip(bh).map(|(a, b)| a + b).collect(),
            inputs,
        })
    }

    fn quantize_int8(&mut self, hidden: usize) {
        self.w_ih.quantize_int8(self.inputs);
        self.w_hh.quantize_int8(hidden);
    }

    /// One step of one layer: `h`, `c` updated in place from input `x`.
    fn step(&self, x: &[f32], h: &mut [f32], c: &mut [f32], gates: &mut [f32]) {
        gates.copy_from_slice(&self.bias);
        self.w_ih.matvec_add(&x[..self.inputs], gates);
        self.recur(h, c, gates);
    }

    /// The recurrent half of a step: `gates` holds `b + W_ih x` (from [`Self::step`]
    /// or a block's matrix product) and gets `W_hh h`, then `h`, `c` move on.
    pub(crate) fn recur(&self, h: &mut [f32], c: &mut [f32], gates: &mut [f32]) {
        self.w_hh.matvec_add(h, gates);
        cell(h, c, gates);
    }

    /// A whole sequence (frames x inputs) from the zero state, forwards or backwards
    /// in time; outputs frames x hidden in time order.
    pub(crate) fn sequence(&self, xs: &[f32], hidden: usize, reverse: bool) -> Vec<f32> {
        let frames = xs.len() / self.inputs;
        let mut out = vec![0.0; frames * hidden];
        let (mut h, mut c, mut gates) = (vec![0.0; hidden], vec![0.0; hidden], vec![0.0; 4 * hidden]);
        for i in 0..frames {
            let f = if reverse { frames - 1 - i } else { i };
            self.step(&xs[f * self.inputs..(f + 1) * self.inputs], &mut h, &mut c, &mut gates);
            out[f * hidden..(f + 1) * hidden].copy_from_slice(&h);
        }
        out
    }
}

/// A multi-layer unidirectional LSTM (torch.nn.LSTM, batch_first irrelevant here).
#[derive(Debug, Clone, PartialEq)]
pub struct Lstm {
    pub(crate) layers: Vec<LstmLayer>,
    /// Hidden size H.
    pub hidden: usize,
}

/// The carried state: h and c per layer.
#[derive(Debug, Clone, PartialEq)]
pub struct LstmState {
    pub(crate) h: Vec<Vec<f32>>,
    pub(crate) c: Vec<Vec<f32>>,
    gates: Vec<f32>,
}

impl Lstm {
    /// Reads `<prefix>.weight_ih_l{k}`, `weight_hh_l{k}`, `bias_ih_l{k}`, `bias_hh_l{k}`.
    pub fn load(w: &Weights, prefix: &str, layers: usize, inputs: usize, hidden: usize) -> Result<Self, WeightsError> {
        let layers = (0..layers)
            .map(|k| LstmLayer::load(w, prefix, k, "", if k == 0 { inputs } else { hidden }, hidden))
            .collect::<Result<_, _>>()?;
        Ok(Self { layers, hidden })
    }

    /// Holds every layer's weights in int8 with a scale per row and 64 columns (src/int8.rs).
    pub fn quantize_int8(&mut self) {
        for layer in &mut self.layers {
            layer.quantize_int8(self.hidden);
        }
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
        for (k, layer) in self.layers.iter().enumerate() {
            let (below, rest) = state.h.split_at_mut(k);
            let input = if k == 0 { x } else { &below[k - 1] };
            layer.step(input, &mut rest[0], &mut state.c[k], &mut state.gates);
        }
        &state.h[self.layers.len() - 1]
    }

    /// A whole sequence (frames x inputs, row-major) from the zero state; returns
    /// frames x hidden. Each layer's input projections run as matrix products over
    /// blocks of frames (crate::batch), so this equals stepping frame by frame up
    /// to rounding; [`Self::forward_stepwise`] is the bit-identical form.
    pub fn forward(&self, xs: &[f32], inputs: usize) -> Vec<f32> {
        debug_assert_eq!(inputs, self.layers[0].inputs);
        let (mut state, mut scratch) = (self.zero_state(), crate::GemmScratch::default());
        let block = crate::batch::LSTM_BLOCK * inputs;
        xs.chunks(block).flat_map(|x| self.forward_block(&mut state, x, &mut scratch)).collect()
    }

    /// [`Self::forward`] as `step` computes it, frame by frame: bit-identical to streaming.
    pub fn forward_stepwise(&self, xs: &[f32], inputs: usize) -> Vec<f32> {
        debug_assert_eq!(inputs, self.layers[0].inputs);
        let mut seq = xs.to_vec();
        for layer in &self.layers {
            seq = layer.sequence(&seq, self.hidden, false);
        }
        seq
    }
}

/// A multi-layer bidirectional LSTM (torch.nn.LSTM with bidirectional=True): each
/// layer's input is the previous layer's forward and backward outputs side by side.
#[derive(Debug, Clone, PartialEq)]
pub struct BiLstm {
    pub(crate) layers: Vec<(LstmLayer, LstmLayer)>,
    /// Hidden size H per direction (outputs are 2H wide).
    pub hidden: usize,
}

impl BiLstm {
    /// Reads the forward (`..._l{k}`) and backward (`..._l{k}_reverse`) weights.
    pub fn load(w: &Weights, prefix: &str, layers: usize, inputs: usize, hidden: usize) -> Result<Self, WeightsError> {
        let layers = (0..layers)
            .map(|k| {
                let i = if k == 0 { inputs } else { 2 * hidden };
                Ok((
                    LstmLayer::load(w, prefix, k, "", i, hidden)?,
                    LstmLayer::load(w, prefix, k, "_reverse", i, hidden)?,
                ))
            })
            .collect::<Result<_, WeightsError>>()?;
        Ok(Self { layers, hidden })
    }

    /// Holds every layer's weights in int8 with a scale per row and 64 columns (src/int8.rs).
    pub fn quantize_int8(&mut self) {
        for (f, b) in &mut self.layers {
            f.quantize_int8(self.hidden);
            b.quantize_int8(self.hidden);
        }
    }

    /// A whole sequence (frames x inputs); returns frames x 2H (forward, backward),
    /// input projections as matrix products over blocks of frames.
    pub fn forward(&self, xs: &[f32]) -> Vec<f32> {
        let hsz = self.hidden;
        let mut scratch = crate::GemmScratch::default();
        let mut seq = xs.to_vec();
        for (fwd, bwd) in &self.layers {
            let a = fwd.sequence_blocked(&seq, hsz, false, &mut scratch);
            let b = bwd.sequence_blocked(&seq, hsz, true, &mut scratch);
            seq = a.chunks_exact(hsz).zip(b.chunks_exact(hsz)).flat_map(|(x, y)| x.iter().chain(y).copied()).collect();
        }
        seq
    }
}
