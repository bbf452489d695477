//! The batched forms of the layers, for a whole recording at once: where frames
//! are independent (an input projection, a per-frame MLP) a block of frames goes
//! through each matrix as one matrix-matrix product (`matrixmultiply`'s sgemm),
//! which uses the cores' vector units far better than one matrix-vector product
//! per frame. f16 weights are widened to f32 once per product, in a buffer the
//! caller keeps. Results equal the one-frame forms up to rounding (the sums are
//! taken in another order).

use crate::cell::cell;
use crate::layers::{prelu, Linear, Lstm, LstmLayer, LstmState, Rows};

/// Frames per block of an LSTM's input projections.
pub(crate) const LSTM_BLOCK: usize = 256;

/// Reusable buffers of the batched layers (one per thread).
#[derive(Debug, Clone, Default)]
pub struct GemmScratch {
    /// A matrix's f16 weights widened to f32.
    wide: Vec<f32>,
    /// An LSTM block's gate pre-activations.
    gates: Vec<f32>,
}

/// f16 to f32 over a slice (F16C where the CPU has it).
fn widen_half(src: &[half::f16], dst: &mut [f32]) {
    let n = src.len().min(dst.len());
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("f16c") {
            // SAFETY: the features were just detected; both slices hold n values.
            unsafe { widen_f16c(&src[..n], &mut dst[..n]) };
            return;
        }
    }
    for (d, s) in dst[..n].iter_mut().zip(&src[..n]) {
        *d = s.to_f32();
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,f16c")]
unsafe fn widen_f16c(src: &[half::f16], dst: &mut [f32]) {
    use std::arch::x86_64::*;
    let n = src.len();
    let mut i = 0;
    while i + 8 <= n {
        let v = _mm256_cvtph_ps(_mm_loadu_si128(src.as_ptr().add(i) as *const __m128i));
        _mm256_storeu_ps(dst.as_mut_ptr().add(i), v);
        i += 8;
    }
    for k in i..n {
        dst[k] = src[k].to_f32();
    }
}

/// From this many rows on, a product with f16 weights widens the matrix to f32
/// and runs sgemm; below it, the rows share each widened weight (a few rows
/// cannot pay for widening the whole matrix).
const WIDEN_FROM_ROWS: usize = 16;

/// `out[r][o] += w[o] . x[r]` for `rows` (at most 4) rows of `x`, `w` row-major
/// n x k in f16: each weight widened once for all the rows (F16C + FMA where
/// the CPU has them).
fn matmul_half_rows(w: &[half::f16], k: usize, x: (&[f32], usize), rows: usize, out: (&mut [f32], usize), n: usize) {
    debug_assert!(rows <= 4);
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2")
            && std::is_x86_feature_detected!("fma")
            && std::is_x86_feature_detected!("f16c")
        {
            // SAFETY: features detected; the caller checked that w holds n x k
            // values, x `rows` rows of k at its stride and out `rows` rows of n.
            unsafe {
                match rows {
                    1 => matmul_half_f16c::<1>(w, k, x, out, n),
                    2 => matmul_half_f16c::<2>(w, k, x, out, n),
                    3 => matmul_half_f16c::<3>(w, k, x, out, n),
                    _ => matmul_half_f16c::<4>(w, k, x, out, n),
                }
            }
            return;
        }
    }
    let ((x, xs), (out, os)) = (x, out);
    for r in 0..rows {
        for o in 0..n {
            out[r * os + o] += crate::layers::dot_half(&w[o * k..(o + 1) * k], &x[r * xs..r * xs + k]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,f16c")]
unsafe fn matmul_half_f16c<const R: usize>(
    w: &[half::f16],
    k: usize,
    (x, xs): (&[f32], usize),
    (out, os): (&mut [f32], usize),
    n: usize,
) {
    use std::arch::x86_64::*;
    let load = |p: *const half::f16| _mm256_cvtph_ps(_mm_loadu_si128(p as *const __m128i));
    let hsum = |v: __m256| {
        let mut lanes = [0.0f32; 8];
        _mm256_storeu_ps(lanes.as_mut_ptr(), v);
        lanes.iter().sum::<f32>()
    };
    let body = k - k % 8;
    let px: [*const f32; R] = std::array::from_fn(|r| x.as_ptr().add(r * xs));
    let mut o = 0;
    // Two weight rows at a time against R input rows: 2R accumulators.
    while o < n {
        let two = o + 1 < n;
        let (p0, p1) = (w.as_ptr().add(o * k), w.as_ptr().add(if two { o + 1 } else { o } * k));
        let mut s0 = [_mm256_setzero_ps(); R];
        let mut s1 = [_mm256_setzero_ps(); R];
        let mut i = 0;
        while i < body {
            let (w0, w1) = (load(p0.add(i)), load(p1.add(i)));
            for r in 0..R {
                let xv = _mm256_loadu_ps(px[r].add(i));
                s0[r] = _mm256_fmadd_ps(w0, xv, s0[r]);
                s1[r] = _mm256_fmadd_ps(w1, xv, s1[r]);
            }
            i += 8;
        }
        for r in 0..R {
            let (mut t0, mut t1) = (hsum(s0[r]), hsum(s1[r]));
            for j in body..k {
                let xj = *px[r].add(j);
                t0 += (*p0.add(j)).to_f32() * xj;
                t1 += (*p1.add(j)).to_f32() * xj;
            }
            out[r * os + o] += t0;
            if two {
                out[r * os + o + 1] += t1;
            }
        }
        o += 2;
    }
}

impl Rows {
    /// `out += xs W^T`, with `xs` rows of `k` values at row stride `x_stride`, `W`
    /// this n x k matrix and `out` rows of `n` values at row stride `out_stride`.
    pub(crate) fn gemm_add(
        &self,
        (xs, x_stride): (&[f32], usize),
        rows: usize,
        [k, n]: [usize; 2],
        (out, out_stride): (&mut [f32], usize),
        scratch: &mut GemmScratch,
    ) {
        if rows == 0 || n == 0 {
            return;
        }
        assert!(x_stride >= k && xs.len() >= (rows - 1) * x_stride + k, "input smaller than rows x columns");
        assert!(out_stride >= n && out.len() >= (rows - 1) * out_stride + n, "output smaller than rows x outputs");
        if rows == 1 {
            // One row is a matrix-vector product: the streaming kernel, with its
            // arithmetic (a single stream of `Streams` computes as a `Stream`).
            self.matvec_add(&xs[..k], &mut out[..n]);
            return;
        }
        if rows < WIDEN_FROM_ROWS {
            if let Self::F16(w) = self {
                assert!(w.len() >= n * k, "matrix smaller than outputs x inputs");
                // Few rows: widening the whole matrix would cost more than the
                // product; each weight is widened once for up to four rows instead.
                for first in (0..rows).step_by(4) {
                    let group = (rows - first).min(4);
                    let (x, o) = (&xs[first * x_stride..], &mut out[first * out_stride..]);
                    matmul_half_rows(w, k, (x, x_stride), group, (o, out_stride), n);
                }
                return;
            }
        }
        if rows < WIDEN_FROM_ROWS {
            if let Self::I8(q) = self {
                for r in 0..rows {
                    q.matvec_add(&xs[r * x_stride..r * x_stride + k], &mut out[r * out_stride..r * out_stride + n]);
                }
                return;
            }
        }
        let w: &[f32] = match self {
            Self::F32(v) => v,
            Self::F16(v) => {
                scratch.wide.resize(v.len(), 0.0);
                widen_half(v, &mut scratch.wide);
                &scratch.wide
            }
            Self::I8(q) => {
                scratch.wide.resize(n * k, 0.0);
                for (r, row) in scratch.wide.chunks_exact_mut(k).enumerate() {
                    q.widen_row(r, row);
                }
                &scratch.wide
            }
        };
        assert!(w.len() >= n * k, "matrix smaller than outputs x inputs");
        // SAFETY: the asserts above bound every element the strides reach: xs
        // (rows x k at its row stride), W^T (k x n read from the n x k W) and out
        // (rows x n at its row stride).
        unsafe {
            matrixmultiply::sgemm(
                rows,
                k,
                n,
                1.0,
                xs.as_ptr(),
                x_stride as isize,
                1,
                w.as_ptr(),
                1,
                k as isize,
                1.0,
                out.as_mut_ptr(),
                out_stride as isize,
                1,
            );
        }
    }
}

impl Linear {
    /// `y = W x + b` for `rows` inputs at once, one matrix-matrix product: row `r`
    /// of `xs` starts at `r * x_stride` (its first `inputs` values are read), its
    /// output at `r * out_stride` of `out`.
    pub fn forward_rows(
        &self,
        (xs, x_stride): (&[f32], usize),
        rows: usize,
        (out, out_stride): (&mut [f32], usize),
        scratch: &mut GemmScratch,
    ) {
        let n = self.outputs();
        for r in 0..rows {
            out[r * out_stride..r * out_stride + n].copy_from_slice(&self.bias);
        }
        self.weight.gemm_add((xs, x_stride), rows, [self.inputs, n], (out, out_stride), scratch);
    }
}

/// PReLU over `rows` rows of `slopes.len()` channels (or one shared slope).
pub fn prelu_rows(x: &mut [f32], channels: usize, slopes: &[f32]) {
    for row in x.chunks_exact_mut(channels) {
        prelu(row, slopes);
    }
}

impl LstmLayer {
    /// `gates` (rows x 4H) = `b + W_ih x` for the rows of `xs`: one matrix product.
    fn project(&self, xs: &[f32], rows: usize, gates: &mut Vec<f32>, scratch: &mut GemmScratch) {
        let g = self.bias.len();
        gates.resize(rows * g, 0.0);
        for row in gates.chunks_exact_mut(g) {
            row.copy_from_slice(&self.bias);
        }
        self.w_ih.gemm_add((xs, self.inputs), rows, [self.inputs, g], (gates, g), scratch);
    }

    /// The frames `xs` (rows x inputs) forwards in time from the state `h`, `c`
    /// (carried on): outputs rows x hidden. Input projections as one matrix
    /// product, then the recurrence frame by frame; equal to stepping up to rounding.
    pub(crate) fn block(&self, xs: &[f32], h: &mut [f32], c: &mut [f32], scratch: &mut GemmScratch) -> Vec<f32> {
        let (rows, hidden) = (xs.len() / self.inputs, h.len());
        let mut gates = std::mem::take(&mut scratch.gates);
        self.project(xs, rows, &mut gates, scratch);
        let mut out = vec![0.0; rows * hidden];
        for (g, o) in gates.chunks_exact_mut(4 * hidden).zip(out.chunks_exact_mut(hidden)) {
            self.recur(h, c, g);
            o.copy_from_slice(h);
        }
        scratch.gates = gates;
        out
    }

    /// A whole sequence (frames x inputs) from the zero state, forwards or
    /// backwards in time, outputs frames x hidden in time order, in blocks of
    /// [`LSTM_BLOCK`] frames as [`Self::block`].
    pub(crate) fn sequence_blocked(
        &self,
        xs: &[f32],
        hidden: usize,
        reverse: bool,
        scratch: &mut GemmScratch,
    ) -> Vec<f32> {
        let frames = xs.len() / self.inputs;
        let g = 4 * hidden;
        let mut out = vec![0.0; frames * hidden];
        let (mut h, mut c) = (vec![0.0; hidden], vec![0.0; hidden]);
        let mut gates = std::mem::take(&mut scratch.gates);
        for block in 0..frames.div_ceil(LSTM_BLOCK) {
            // Blocks in the order the recurrence visits them.
            let (near, far) = (block * LSTM_BLOCK, ((block + 1) * LSTM_BLOCK).min(frames));
            let (a, b) = if reverse { (frames - far, frames - near) } else { (near, far) };
            let rows = b - a;
            self.project(&xs[a * self.inputs..b * self.inputs], rows, &mut gates, scratch);
            for i in 0..rows {
                let r = if reverse { rows - 1 - i } else { i };
                self.recur(&mut h, &mut c, &mut gates[r * g..(r + 1) * g]);
                out[(a + r) * hidden..(a + r + 1) * hidden].copy_from_slice(&h);
            }
        }
        scratch.gates = gates;
        out
    }
}

/// The carried state of several independent streams through one LSTM: per
/// layer, h and c of every stream as the rows of a matrix (streams x H).
#[derive(Debug, Clone, PartialEq)]
pub struct LstmRows {
    h: Vec<Vec<f32>>,
    c: Vec<Vec<f32>>,
    gates: Vec<f32>,
    rows: usize,
}

impl LstmRows {
    /// Streams.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Starts stream `r` over (its h and c to zero).
    pub fn reset(&mut self, r: usize) {
        let hidden = self.h[0].len() / self.rows.max(1);
        for m in self.h.iter_mut().chain(self.c.iter_mut()) {
            m[r * hidden..(r + 1) * hidden].fill(0.0);
        }
    }
}

impl Lstm {
    /// The zero state of `rows` streams.
    pub fn zero_rows(&self, rows: usize) -> LstmRows {
        let n = self.layers.len();
        LstmRows {
            h: vec![vec![0.0; rows * self.hidden]; n],
            c: vec![vec![0.0; rows * self.hidden]; n],
            gates: vec![0.0; rows * 4 * self.hidden],
            rows,
        }
    }

    /// One time step of every stream of `state` (`xs`: streams x inputs): each
    /// layer's products `W_ih x + W_hh h` over all streams at once; returns the
    /// top layer's h, streams x H. Equal to [`Lstm::step`] per stream up to rounding.
    pub fn step_rows<'s>(&self, state: &'s mut LstmRows, xs: &[f32], scratch: &mut GemmScratch) -> &'s [f32] {
        let (rows, hidden) = (state.rows, self.hidden);
        let g = 4 * hidden;
        for (k, layer) in self.layers.iter().enumerate() {
            let (below, rest) = state.h.split_at_mut(k);
            let input = if k == 0 { xs } else { &below[k - 1] };
            let gates = &mut state.gates;
            for row in gates.chunks_exact_mut(g) {
                row.copy_from_slice(&layer.bias);
            }
            layer.w_ih.gemm_add((input, layer.inputs), rows, [layer.inputs, g], (gates, g), scratch);
            let (h, c) = (&mut rest[0], &mut state.c[k]);
            layer.w_hh.gemm_add((h, hidden), rows, [hidden, g], (gates, g), scratch);
            for ((h, c), gates) in h.chunks_exact_mut(hidden).zip(c.chunks_exact_mut(hidden)).zip(gates.chunks_exact(g))
            {
                cell(h, c, gates);
            }
        }
        &state.h[self.layers.len() - 1]
    }

    /// The next frames of a sequence (rows x inputs), continuing from `state`:
    /// the top layer's h per frame (rows x hidden). Each layer runs the whole
    /// block before the next (input projections as matrix products); equal to
    /// [`Lstm::step`] frame by frame up to rounding.
    pub fn forward_block(&self, state: &mut LstmState, xs: &[f32], scratch: &mut GemmScratch) -> Vec<f32> {
        let mut seq = self.layers[0].block(xs, &mut state.h[0], &mut state.c[0], scratch);
        for (k, layer) in self.layers.iter().enumerate().skip(1) {
            seq = layer.block(&seq, &mut state.h[k], &mut state.c[k], scratch);
        }
        seq
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn matrix(rows: usize, cols: usize, seed: f32) -> Vec<f32> {
        (0..rows * cols).map(|i| (i as f32 * 0.731 + seed).sin() * 0.5).collect()
    }

    #[test]
    fn widening_matches_the_scalar_conversion_at_every_length() {
        for n in 0..40 {
            let h: Vec<half::f16> = matrix(1, n, 0.3).iter().map(|&v| half::f16::from_f32(v)).collect();
            let mut out = vec![f32::NAN; n];
            widen_half(&h, &mut out);
            assert!(h.iter().zip(&out).all(|(a, b)| a.to_f32() == *b), "n = {n}");
        }
    }

    #[test]
    fn the_matrix_product_equals_one_matrix_vector_product_per_row() {
        // Odd sizes (no multiple of the kernels' tiles), a row stride wider than
        // the row, both storages, and row counts on both sides of widening.
        let (k, n, stride) = (29, 13, 31);
        for (rows, kind) in [(37, 0), (37, 1), (1, 1), (2, 1), (3, 1), (6, 1), (15, 1), (3, 2), (37, 2)] {
            let (xs, half) = (matrix(rows, stride, 1.0), kind == 1);
            let mut w = Rows::new(matrix(n, k, 2.0), half);
            if kind == 2 {
                w.quantize_int8(k);
            }
            // Outputs at a row stride wider than the row: the gaps are left alone.
            let out_stride = n + 3;
            let mut out = vec![0.5f32; rows * out_stride];
            w.gemm_add((&xs, stride), rows, [k, n], (&mut out, out_stride), &mut GemmScratch::default());
            for r in 0..rows {
                let mut want = vec![0.5f32; n];
                w.matvec_add(&xs[r * stride..r * stride + k], &mut want);
                let row = &out[r * out_stride..(r + 1) * out_stride];
                // int8 products of many rows run on the widened matrix, without
                // the input's i16 rounding (2^-15 of its largest value).
                let tolerance = if kind == 2 { 1e-4 } else { 1e-5 };
                for (o, e) in row.iter().zip(&want) {
                    assert!((o - e).abs() < tolerance, "row {r}, kind {kind}: {o} against {e}");
                }
                assert!(row[n..].iter().all(|&v| v == 0.5), "row {r}: the gap was written");
            }
        }
    }

    #[test]
    fn a_blocked_sequence_equals_stepping_across_blocks_and_backwards() {
        let (inputs, hidden, frames) = (11, 9, 2 * LSTM_BLOCK + 37);
        let xs = matrix(frames, inputs, 3.0);
        for half in [false, true] {
            let layer = LstmLayer {
                w_ih: Rows::new(matrix(4 * hidden, inputs, 4.0), half),
                w_hh: Rows::new(matrix(4 * hidden, hidden, 5.0), half),
                bias: matrix(1, 4 * hidden, 6.0),
                inputs,
            };
            for reverse in [false, true] {
                let want = layer.sequence(&xs, hidden, reverse);
                let got = layer.sequence_blocked(&xs, hidden, reverse, &mut GemmScratch::default());
                let worst = want.iter().zip(&got).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
                assert!(worst < 1e-5, "half {half}, reverse {reverse}: {worst}");
                // The state is carried across block boundaries: the first frame
                // after one differs from a run started afresh there.
                let rest = frames - LSTM_BLOCK;
                let (afresh, carried) = if reverse {
                    let i = (rest - 1) * hidden;
                    (layer.sequence(&xs[..rest * inputs], hidden, true)[i], got[i])
                } else {
                    (layer.sequence(&xs[LSTM_BLOCK * inputs..], hidden, false)[0], got[LSTM_BLOCK * hidden])
                };
                assert!((afresh - carried).abs() > 1e-3, "half {half}, reverse {reverse}: {afresh} vs {carried}");
            }
        }
    }

    /// A two-layer LSTM with f16 weights of no particular meaning.
    fn two_layer_lstm(inputs: usize, hidden: usize) -> Lstm {
        let layer = |seed: f32, i: usize| LstmLayer {
            w_ih: Rows::new(matrix(4 * hidden, i, seed), true),
            w_hh: Rows::new(matrix(4 * hidden, hidden, seed + 1.0), true),
            bias: matrix(1, 4 * hidden, seed + 2.0),
            inputs: i,
        };
        Lstm { layers: vec![layer(1.0, inputs), layer(4.0, hidden)], hidden }
    }

    #[test]
    fn blocks_of_any_size_continue_the_state_as_stepping_does() {
        let (inputs, hidden) = (7, 6);
        let lstm = two_layer_lstm(inputs, hidden);
        let xs = matrix(50, inputs, 9.0);
        let mut state = lstm.zero_state();
        let stepped: Vec<f32> = xs.chunks(inputs).flat_map(|x| lstm.step(&mut state, x).to_vec()).collect();
        let (mut state, mut scratch) = (lstm.zero_state(), GemmScratch::default());
        let mut blocked = Vec::new();
        for (a, b) in [(0, 1), (1, 18), (18, 50)] {
            blocked.extend(lstm.forward_block(&mut state, &xs[a * inputs..b * inputs], &mut scratch));
        }
        let worst = stepped.iter().zip(&blocked).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst < 1e-5 && blocked.len() == stepped.len(), "{worst}");
        assert_eq!(lstm.forward(&xs, inputs).len(), stepped.len());
    }

    #[test]
    fn streams_stepped_together_equal_each_stepped_alone() {
        let (inputs, hidden, streams) = (7, 6, 5);
        let lstm = two_layer_lstm(inputs, hidden);
        let xs: Vec<Vec<f32>> = (0..streams).map(|r| matrix(20, inputs, r as f32)).collect();
        let mut alone: Vec<LstmState> = (0..streams).map(|_| lstm.zero_state()).collect();
        let (mut together, mut scratch) = (lstm.zero_rows(streams), GemmScratch::default());
        for t in 0..20 {
            if t == 12 {
                // Stream 3 starts over: only its row is reset.
                alone[3] = lstm.zero_state();
                together.reset(3);
            }
            let frame: Vec<f32> = xs.iter().flat_map(|x| x[t * inputs..(t + 1) * inputs].to_vec()).collect();
            let h = lstm.step_rows(&mut together, &frame, &mut scratch).to_vec();
            for (r, state) in alone.iter_mut().enumerate() {
                let want = lstm.step(state, &xs[r][t * inputs..(t + 1) * inputs]);
                for (a, b) in want.iter().zip(&h[r * hidden..(r + 1) * hidden]) {
                    assert!((a - b).abs() < 1e-5, "frame {t}, stream {r}: {a} vs {b}");
                }
            }
        }
    }
}
