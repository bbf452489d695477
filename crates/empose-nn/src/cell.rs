//! The LSTM cell's non-linearities, eight lanes at a time where the CPU has
//! AVX2 + FMA: five exponentials per hidden unit per frame were a tenth of a
//! width-512 model's time through libm. The vector exponential is Cephes'
//! `expf` (range reduction by ln 2 in two parts, a degree-5 polynomial), within
//! a few ulp of libm's; sigmoid and tanh are written with it.

/// Logistic sigmoid.
pub(crate) fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// The LSTM cell from its gate pre-activations `gates` (input, forget, cell,
/// output; `W_ih x + W_hh h + b`): `c` and `h` move on in place.
pub(crate) fn cell(h: &mut [f32], c: &mut [f32], gates: &[f32]) {
    let hsz = h.len();
    let mut start = 0;
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            assert!(c.len() >= hsz && gates.len() >= 4 * hsz, "cell buffers shorter than the hidden size");
            // SAFETY: features detected; h, c hold hsz values and gates 4 hsz.
            start = unsafe { cell_avx2(h, c, gates) };
        }
    }
    for j in start..hsz {
        let i = sigmoid(gates[j]);
        let f = sigmoid(gates[hsz + j]);
        let g = gates[2 * hsz + j].tanh();
        let o = sigmoid(gates[3 * hsz + j]);
        c[j] = f * c[j] + i * g;
        h[j] = o * c[j].tanh();
    }
}

/// The cell over the first multiple of eight units; returns how many it did.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn cell_avx2(h: &mut [f32], c: &mut [f32], gates: &[f32]) -> usize {
    use std::arch::x86_64::*;
    let hsz = h.len();
    let g = gates.as_ptr();
    let mut j = 0;
    while j + 8 <= hsz {
        let i = sigmoid8(_mm256_loadu_ps(g.add(j)));
        let f = sigmoid8(_mm256_loadu_ps(g.add(hsz + j)));
        let gg = tanh8(_mm256_loadu_ps(g.add(2 * hsz + j)));
        let o = sigmoid8(_mm256_loadu_ps(g.add(3 * hsz + j)));
        let cj = _mm256_fmadd_ps(f, _mm256_loadu_ps(c.as_ptr().add(j)), _mm256_mul_ps(i, gg));
        _mm256_storeu_ps(c.as_mut_ptr().add(j), cj);
        _mm256_storeu_ps(h.as_mut_ptr().add(j), _mm256_mul_ps(o, tanh8(cj)));
        j += 8;
    }
    j
}

/// e^x per lane (Cephes expf), for x clamped to [-87, 88]: there 2^n stays a
/// normal f32 (n within -126..127), so the exponent-bit trick below cannot
/// wrap into infinity; the clamped ends are ~1.6e-38 and ~1.7e38, which the
/// sigmoid and tanh take to their limits exactly.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn exp8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let x = _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-87.0)), _mm256_set1_ps(88.0));
    // x = n ln 2 + r, |r| <= ln 2 / 2, with ln 2 in two parts for an exact n ln 2.
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
        x,
        _mm256_set1_ps(std::f32::consts::LOG2_E),
    ));
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693_359_4), x);
    let r = _mm256_fnmadd_ps(n, _mm256_set1_ps(-2.121_944_4e-4), r);
    let mut p = _mm256_set1_ps(1.987_569_1e-4);
    for k in [1.398_199_9e-3, 8.333_452e-3, 4.166_579_6e-2, 1.666_666_5e-1, 0.5] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(k));
    }
    let p = _mm256_add_ps(_mm256_fmadd_ps(p, _mm256_mul_ps(r, r), r), _mm256_set1_ps(1.0));
    // 2^n by the exponent bits (n within -128..128 after the clamp).
    let pow2 = _mm256_slli_epi32::<23>(_mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127)));
    _mm256_mul_ps(p, _mm256_castsi256_ps(pow2))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn sigmoid8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let one = _mm256_set1_ps(1.0);
    _mm256_div_ps(one, _mm256_add_ps(one, exp8(_mm256_sub_ps(_mm256_setzero_ps(), x))))
}

/// tanh x = 2 sigmoid(2x) - 1.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn tanh8(x: std::arch::x86_64::__m256) -> std::arch::x86_64::__m256 {
    use std::arch::x86_64::*;
    let two = _mm256_set1_ps(2.0);
    _mm256_fmsub_ps(two, sigmoid8(_mm256_mul_ps(two, x)), _mm256_set1_ps(1.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_vector_cell_matches_the_scalar_one() {
        // Pre-activations from -300 to 300 (saturated gates, and arguments of
        // the exponential beyond f32's range), 3 units beyond a multiple of
        // eight for the scalar tail.
        let hsz = 43;
        let gates: Vec<f32> = (0..4 * hsz).map(|k| ((k as f32 * 0.618).fract() - 0.5) * 600.0).collect();
        let c0: Vec<f32> = (0..hsz).map(|k| ((k as f32 * 0.37).sin()) * 3.0).collect();
        let (mut h, mut c) = (vec![0.0; hsz], c0.clone());
        cell(&mut h, &mut c, &gates);
        for j in 0..hsz {
            let i = sigmoid(gates[j]);
            let f = sigmoid(gates[hsz + j]);
            let g = gates[2 * hsz + j].tanh();
            let o = sigmoid(gates[3 * hsz + j]);
            let cj = f * c0[j] + i * g;
            assert!((c[j] - cj).abs() < 1e-6, "c[{j}]: {} vs {cj}", c[j]);
            assert!((h[j] - o * cj.tanh()).abs() < 1e-6, "h[{j}]: {} vs {}", h[j], o * cj.tanh());
        }
        // The limits: gates shut and open, cell state at +-infinity's edge.
        for v in [-1e30f32, -200.0, -88.5, -87.5, 87.5, 88.5, 200.0, 1e30] {
            let (mut h, mut c) = (vec![0.0; 8], vec![0.5; 8]);
            cell(&mut h, &mut c, &[v; 32]);
            let (i, g) = (sigmoid(v), v.tanh());
            let cj = i * 0.5 + i * g;
            assert!(c.iter().all(|x| (x - cj).abs() < 1e-6), "gates {v}: c {c:?} against {cj}");
            assert!(h.iter().all(|x| (x - i * cj.tanh()).abs() < 1e-6), "gates {v}: h {h:?}");
        }
        // Small arguments, where tanh's cancellation would show.
        let small: Vec<f32> = (0..4 * 8).map(|k| (k as f32 - 16.0) * 1e-3).collect();
        let (mut h, mut c) = (vec![0.0; 8], vec![0.0; 8]);
        cell(&mut h, &mut c, &small);
        for j in 0..8 {
            let cj = sigmoid(small[j + 8]) * 0.0 + sigmoid(small[j]) * small[j + 16].tanh();
            assert!((c[j] - cj).abs() < 1e-7 + 1e-5 * cj.abs(), "small c[{j}]: {} vs {cj}", c[j]);
        }
    }
}
