//! int8 weights for streaming near the memory limit: half the bytes of f16, and
//! integer products the CPU does sixteen at a time. Each row is cut into groups
//! of [`GROUP`] columns with a scale each (`w = s_rg q`): an LGD step's input
//! joins quantities of very different sizes (sensor poses, Omega, the gradient),
//! and one scale per row would round the weights of the small ones away. A
//! matrix-vector product quantises its input to i16 per group the same way
//! (2^-15 of the group's largest value), multiplies with `vpmaddwd` (pairs of
//! i16 products summed into i32) and scales each group's integer sum back:
//! `out[r] += sum_g s_rg s_xg sum_(i in g) q_ri x_i`. The weights' rounding is
//! what costs accuracy; it is measured on the models' MPJPE
//! (docs/performance.md), not assumed.
//!
//! Where the CPU has AVX-512 VNNI, `vpdpwssd` does the same products 32
//! columns a step, the pairs' sums added into the accumulator in the one
//! instruction; the integer sums are the same, only the order in which they
//! are rounded into floats differs.

/// Columns per scale group (four 16-column steps of the kernel).
pub(crate) const GROUP: usize = 64;

/// Columns of the input quantised at once (a stack buffer; a multiple of GROUP).
const CHUNK: usize = 2048;

/// A matrix as int8 values and one scale per row and column group. Rows are
/// zero-padded to a multiple of 16 columns and the matrix to a multiple of 4
/// rows, and the scales of four consecutive rows for one group lie side by
/// side, so the kernel has no tails and loads four rows' scales at once.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Int8Rows {
    /// padded rows x stride.
    values: Vec<i8>,
    /// (padded rows / 4) x groups x 4.
    scales: Vec<f32>,
    rows: usize,
    cols: usize,
    stride: usize,
}

/// Scale groups of a row of `cols` columns.
fn groups(cols: usize) -> usize {
    cols.div_ceil(GROUP)
}

impl Int8Rows {
    /// Rounds each group of each row of `rows x cols` values to int8 with the
    /// scale that maps its largest magnitude to 127.
    pub(crate) fn quantize(values: &[f32], cols: usize) -> Self {
        let rows = values.len().checked_div(cols).unwrap_or(0);
        let (stride, g) = (cols.div_ceil(16) * 16, groups(cols));
        let padded = rows.div_ceil(4) * 4;
        let mut q = vec![0i8; padded * stride];
        let mut scales = vec![1.0f32; padded * g];
        for (r, row) in values.chunks_exact(cols.max(1)).take(rows).enumerate() {
            for (k, group) in row.chunks(GROUP).enumerate() {
                let top = group.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                let s = if top > 0.0 { top / 127.0 } else { 1.0 };
                let dst = &mut q[r * stride + k * GROUP..];
                for (d, v) in dst.iter_mut().zip(group) {
                    *d = (v / s).round().clamp(-127.0, 127.0) as i8;
                }
                scales[Self::scale_index(g, r, k)] = s;
            }
        }
        Self { values: q, scales, rows, cols, stride }
    }

    fn scale_index(groups: usize, r: usize, k: usize) -> usize {
        ((r / 4) * groups + k) * 4 + r % 4
    }

    /// Multiplies row `r` by `s` (exactly: its scales).
    pub(crate) fn scale_row(&mut self, r: usize, s: f32) {
        let g = groups(self.cols);
        for k in 0..g {
            self.scales[Self::scale_index(g, r, k)] *= s;
        }
    }

    /// Row `r` as f32 (`s_rg q_r`), into `out` (`cols` values).
    pub(crate) fn widen_row(&self, r: usize, out: &mut [f32]) {
        let g = groups(self.cols);
        let row = &self.values[r * self.stride..r * self.stride + self.cols];
        for (k, (o, q)) in out[..self.cols].chunks_mut(GROUP).zip(row.chunks(GROUP)).enumerate() {
            let s = self.scales[Self::scale_index(g, r, k)];
            for (o, q) in o.iter_mut().zip(q) {
                *o = s * *q as f32;
            }
        }
    }

    /// `out[r] += row_r . x` for every row.
    pub(crate) fn matvec_add(&self, x: &[f32], out: &mut [f32]) {
        let cols = self.cols;
        assert!(x.len() >= cols, "input shorter than the matrix's columns");
        assert!(out.len() <= self.rows, "more outputs than the matrix has rows");
        if x[..cols].iter().any(|v| !v.is_finite()) {
            // NaN or infinity in, NaN out (as a float product would give).
            out.iter_mut().for_each(|o| *o = f32::NAN);
            return;
        }
        let mut xq = [0i16; CHUNK];
        let mut sx = [0.0f32; CHUNK / GROUP];
        for start in (0..self.stride).step_by(CHUNK) {
            let width = (self.stride - start).min(CHUNK);
            let part = &x[start.min(cols)..(start + width).min(cols)];
            xq[..width].fill(0);
            for ((group, q), s) in part.chunks(GROUP).zip(xq.chunks_mut(GROUP)).zip(sx.iter_mut()) {
                let top = group.iter().fold(0.0f32, |m, v| m.max(v.abs()));
                *s = top / 32767.0;
                let inv = if top > 0.0 { 32767.0 / top } else { 0.0 };
                quantize_i16(group, inv, &mut q[..group.len()]);
            }
            self.chunk_add(&xq[..width], &sx, start, out);
        }
    }

    /// `out[r] += sum_g s_rg sx_g (q_r[g] . xq[g])` over the (padded) columns of
    /// one chunk starting at `start`.
    fn chunk_add(&self, xq: &[i16], sx: &[f32], start: usize, out: &mut [f32]) {
        match Kernel::detect() {
            // SAFETY (both vector kernels): their features were detected; the
            // padded matrix holds every row of `stride` columns and the chunk
            // lies within them (the VNNI kernel's loads are masked to it).
            #[cfg(target_arch = "x86_64")]
            Kernel::Vnni => unsafe { chunk_add_vnni(self, xq, sx, start, out) },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { chunk_add_avx2(self, xq, sx, start, out) },
            Kernel::Portable => self.chunk_add_portable(xq, sx, start, out),
        }
    }

    /// [`Self::chunk_add`] without vector instructions.
    fn chunk_add_portable(&self, xq: &[i16], sx: &[f32], start: usize, out: &mut [f32]) {
        let g = groups(self.cols);
        for (r, o) in out.iter_mut().enumerate() {
            let row = &self.values[r * self.stride + start..r * self.stride + start + xq.len()];
            for (k, (w, x)) in row.chunks(GROUP).zip(xq.chunks(GROUP)).enumerate() {
                let sum: i32 = w.iter().zip(x).map(|(w, x)| *w as i32 * *x as i32).sum();
                *o += self.scales[Self::scale_index(g, r, start / GROUP + k)] * sx[k] * sum as f32;
            }
        }
    }
}

/// `q = round(x * inv)` to i16 (ties to even; |x * inv| <= 32767 by the caller's scale).
fn quantize_i16(x: &[f32], inv: f32, q: &mut [i16]) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: feature detected; q is as long as x.
            done = unsafe { quantize_i16_avx2(x, inv, q) };
        }
    }
    for (q, v) in q[done..].iter_mut().zip(&x[done..]) {
        *q = (v * inv).round_ties_even() as i16;
    }
}

/// The first multiple of sixteen values of [`quantize_i16`]; returns how many.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn quantize_i16_avx2(x: &[f32], inv: f32, q: &mut [i16]) -> usize {
    use std::arch::x86_64::*;
    let n = x.len().min(q.len()) / 16 * 16;
    let s = _mm256_set1_ps(inv);
    let mut i = 0;
    while i < n {
        // cvtps rounds to nearest even; packs works per 128-bit lane, so the
        // 64-bit quarters are put back in order after it.
        let a = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(x.as_ptr().add(i)), s));
        let b = _mm256_cvtps_epi32(_mm256_mul_ps(_mm256_loadu_ps(x.as_ptr().add(i + 8)), s));
        let packed = _mm256_permute4x64_epi64::<0b11_01_10_00>(_mm256_packs_epi32(a, b));
        _mm256_storeu_si256(q.as_mut_ptr().add(i) as *mut __m256i, packed);
        i += 16;
    }
    n
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chunk_add_avx2(m: &Int8Rows, xq: &[i16], sx: &[f32], start: usize, out: &mut [f32]) {
    use std::arch::x86_64::*;
    let (g, n, rows) = (groups(m.cols), xq.len(), out.len());
    let px = xq.as_ptr();
    let lane: [__m256i; 4] = std::array::from_fn(|k| _mm256_set1_epi32(k as i32));
    // Four rows a pass; per 16 columns one widening and one multiply-add of
    // pairs per row; per group the four rows' scales in one load, and the
    // integer sums scaled into float accumulators.
    for block in 0..rows.div_ceil(4) {
        let p: [*const i8; 4] = std::array::from_fn(|k| m.values.as_ptr().add((4 * block + k) * m.stride + start));
        let mut acc = [_mm256_setzero_ps(); 4];
        for (k_group, group_start) in (0..n).step_by(GROUP).enumerate() {
            let end = (group_start + GROUP).min(n);
            let mut s = [_mm256_setzero_si256(); 4];
            let mut i = group_start;
            while i < end {
                let xv = _mm256_loadu_si256(px.add(i) as *const __m256i);
                for k in 0..4 {
                    let w = _mm256_cvtepi8_epi16(_mm_loadu_si128(p[k].add(i) as *const __m128i));
                    s[k] = _mm256_add_epi32(s[k], _mm256_madd_epi16(w, xv));
                }
                i += 16;
            }
            let scales = m.scales.as_ptr().add(((block * g) + start / GROUP + k_group) * 4);
            let sc = _mm256_castps128_ps256(_mm_mul_ps(_mm_loadu_ps(scales), _mm_set1_ps(sx[k_group])));
            for k in 0..4 {
                let scale = _mm256_permutevar8x32_ps(sc, lane[k]);
                acc[k] = _mm256_fmadd_ps(_mm256_cvtepi32_ps(s[k]), scale, acc[k]);
            }
        }
        for (k, o) in out[4 * block..].iter_mut().take(4).enumerate() {
            let mut lanes = [0.0f32; 8];
            _mm256_storeu_ps(lanes.as_mut_ptr(), acc[k]);
            *o += lanes.iter().sum::<f32>();
        }
    }
}

/// The int8 kernels, one chosen per CPU.
#[derive(Clone, Copy)]
enum Kernel {
    #[cfg(target_arch = "x86_64")]
    Vnni,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    Portable,
}

impl Kernel {
    /// The fastest kernel this CPU has (the one rule `kernel` reports and
    /// `chunk_add` runs).
    fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if vnni() {
                return Self::Vnni;
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                return Self::Avx2;
            }
        }
        Self::Portable
    }
}

/// The int8 kernel this CPU runs: "avx512-vnni", "avx2" or "portable".
pub fn kernel() -> &'static str {
    match Kernel::detect() {
        #[cfg(target_arch = "x86_64")]
        Kernel::Vnni => "avx512-vnni",
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => "avx2",
        Kernel::Portable => "portable",
    }
}

/// Whether the CPU has AVX-512 VNNI's `vpdpwssd` (and the AVX-512 the kernel uses).
#[cfg(target_arch = "x86_64")]
fn vnni() -> bool {
    std::is_x86_feature_detected!("avx512f")
        && std::is_x86_feature_detected!("avx512bw")
        && std::is_x86_feature_detected!("avx512vl")
        && std::is_x86_feature_detected!("avx512vnni")
}

/// [`Int8Rows::chunk_add`] with `vpdpwssd`: per row and group of 64 columns
/// two widenings of 32 weights and two fused multiply-adds of pairs, where the
/// AVX2 kernel takes four of each and four additions. The loads of a group
/// that ends the chunk early are masked to it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni")]
unsafe fn chunk_add_vnni(m: &Int8Rows, xq: &[i16], sx: &[f32], start: usize, out: &mut [f32]) {
    use std::arch::x86_64::*;
    let (g, n, rows) = (groups(m.cols), xq.len(), out.len());
    let lanes = |count: usize| -> __mmask32 {
        if count >= 32 {
            !0
        } else {
            (1u32 << count) - 1
        }
    };
    for block in 0..rows.div_ceil(4) {
        let p: [*const i8; 4] = std::array::from_fn(|k| m.values.as_ptr().add((4 * block + k) * m.stride + start));
        let mut acc = [_mm512_setzero_ps(); 4];
        for (k_group, group_start) in (0..n).step_by(GROUP).enumerate() {
            let left = n - group_start;
            let (m0, m1) = (lanes(left), lanes(left.saturating_sub(32)));
            let x0 = _mm512_maskz_loadu_epi16(m0, xq.as_ptr().add(group_start));
            let x1 = _mm512_maskz_loadu_epi16(m1, xq.as_ptr().add(group_start + 32));
            let at = ((block * g) + start / GROUP + k_group) * 4;
            for k in 0..4 {
                let w0 = _mm512_cvtepi8_epi16(_mm256_maskz_loadu_epi8(m0, p[k].add(group_start)));
                let w1 = _mm512_cvtepi8_epi16(_mm256_maskz_loadu_epi8(m1, p[k].add(group_start + 32)));
                let sum = _mm512_dpwssd_epi32(_mm512_dpwssd_epi32(_mm512_setzero_si512(), w0, x0), w1, x1);
                let scale = _mm512_set1_ps(*m.scales.get_unchecked(at + k) * sx[k_group]);
                acc[k] = _mm512_fmadd_ps(_mm512_cvtepi32_ps(sum), scale, acc[k]);
            }
        }
        for (k, o) in out[4 * block..].iter_mut().take(4).enumerate() {
            *o += _mm512_reduce_add_ps(acc[k]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_int8_product_is_the_product_of_the_rounded_matrix() {
        // Sizes off the kernel's tiles and groups; a chunk boundary crossed.
        for (rows, cols) in [(7, 37), (4, 16), (5, 302), (3, CHUNK + 21)] {
            let w: Vec<f32> = (0..rows * cols).map(|i| (i as f32 * 0.77).sin() * 0.3).collect();
            // Inputs of very different sizes in different groups.
            let x: Vec<f32> = (0..cols).map(|i| (i as f32 * 0.31).cos() * if i < 64 { 100.0 } else { 0.01 }).collect();
            let q = Int8Rows::quantize(&w, cols);
            let mut out = vec![1.0f32; rows];
            q.matvec_add(&x, &mut out);
            let mut row = vec![0.0; cols];
            for r in 0..rows {
                q.widen_row(r, &mut row);
                // Against the rounded matrix: only the input's i16 rounding differs.
                let exact: f64 = row.iter().zip(&x).map(|(a, b)| *a as f64 * *b as f64).sum();
                let scale: f64 = row.iter().zip(&x).map(|(a, b)| (*a as f64 * *b as f64).abs()).sum();
                let got = out[r] as f64 - 1.0;
                assert!((got - exact).abs() < 1e-4 * scale + 1e-5, "{rows}x{cols} row {r}: {got} vs {exact}");
                // And the rounded matrix is within half a step of the original.
                for (k, (a, b)) in row.iter().zip(&w[r * cols..(r + 1) * cols]).enumerate() {
                    let step = q.scales[Int8Rows::scale_index(groups(cols), r, k / GROUP)];
                    assert!((a - b).abs() <= 0.5 * step * 1.0001, "{rows}x{cols} [{r}][{k}]");
                }
            }
        }
        // The vector rounding is the scalar one, ties to even included.
        let x: Vec<f32> = (0..53).map(|i| (i as f32 - 26.0) * 0.5 + if i % 7 == 0 { 0.25 } else { 0.0 }).collect();
        let mut q = vec![0i16; 53];
        quantize_i16(&x, 2.0, &mut q);
        assert!(q.iter().zip(&x).all(|(q, v)| *q == (v * 2.0).round_ties_even() as i16), "{q:?}");
        let q = Int8Rows::quantize(&[0.0, 0.0, 1.0, -2.0], 2);
        let mut out = vec![0.0; 2];
        q.matvec_add(&[0.0, 0.0], &mut out);
        assert_eq!(out, vec![0.0, 0.0]);
        q.matvec_add(&[f32::NAN, 0.0], &mut out);
        assert!(out.iter().all(|v| v.is_nan()));
    }

    /// The integer sums of every kernel are exact, so the kernels differ only in
    /// how they round them into floats: each against the exact product, on
    /// strides that end a group early (16, 32, 48 columns past a group), rows
    /// past a multiple of four, a second chunk, and the largest inputs.
    #[test]
    fn every_kernel_gives_the_exact_products() {
        #[cfg(target_arch = "x86_64")]
        {
            type Kernel = unsafe fn(&Int8Rows, &[i16], &[f32], usize, &mut [f32]);
            let mut kernels: Vec<(&str, Kernel)> = Vec::new();
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                kernels.push(("avx2", chunk_add_avx2));
            }
            if vnni() {
                kernels.push(("avx512-vnni", chunk_add_vnni));
            } else {
                eprintln!("SKIPPED (in part): this CPU has no AVX-512 VNNI, its kernel is not tested here");
            }
            assert!(!kernels.is_empty() || !std::is_x86_feature_detected!("avx2"));
            for (rows, cols) in [(7, 37), (5, 16), (9, 80), (4, 96), (6, 112), (13, 200), (3, CHUNK + 48)] {
                // Weights of both signs up to 127 steps; inputs up to +-32767,
                // the extremes included, so the high bytes reach 0 and 255.
                let w: Vec<f32> = (0..rows * cols).map(|i| (i as f32 * 0.77).sin()).collect();
                let q = Int8Rows::quantize(&w, cols);
                let stride = cols.div_ceil(16) * 16;
                let xq: Vec<i16> = (0..stride)
                    .map(|i| match i % 11 {
                        0 => 32767,
                        1 => -32767,
                        2 => 0,
                        _ => ((i as f32 * 1.3).cos() * 32767.0) as i16,
                    })
                    .collect();
                let sx: Vec<f32> = (0..stride.div_ceil(GROUP)).map(|k| 1e-3 * (k + 1) as f32).collect();
                for start in (0..stride).step_by(CHUNK) {
                    let width = (stride - start).min(CHUNK);
                    let (x, s) = (&xq[start..start + width], &sx[start / GROUP..]);
                    // The exact product of the integers, and its scale for the rounding.
                    let g = groups(cols);
                    let (mut exact, mut size) = (vec![0.5f64; rows], vec![0.0f64; rows]);
                    for r in 0..rows {
                        for (i, x) in x.iter().enumerate() {
                            let f =
                                q.scales[Int8Rows::scale_index(g, r, (start + i) / GROUP)] as f64 * s[i / GROUP] as f64;
                            let v = q.values[r * stride + start + i] as f64 * *x as f64 * f;
                            exact[r] += v;
                            size[r] += v.abs();
                        }
                    }
                    let mut want = vec![0.5f32; rows];
                    q.chunk_add_portable(x, s, start, &mut want);
                    let mut results = vec![("portable", want)];
                    for (name, kernel) in &kernels {
                        let mut got = vec![0.5f32; rows];
                        // SAFETY: the kernels were detected above.
                        unsafe { kernel(&q, x, s, start, &mut got) };
                        results.push((name, got));
                    }
                    for (name, got) in &results {
                        for r in 0..rows {
                            let error = (got[r] as f64 - exact[r]).abs();
                            assert!(
                                error <= 1e-6 * size[r] + 1e-6,
                                "{name} {rows}x{cols} row {r}: {} vs {}",
                                got[r],
                                exact[r]
                            );
                        }
                    }
                }
            }
        }
    }
}
