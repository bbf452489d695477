//! Linear shape spaces `points(beta) = template + sum_k beta_k basis_k` over a
//! flat point set, laid out for the two loops that touch the whole basis: the
//! blend (forward) and `dL/dbeta = basis . dL/dpoints` (backward). Both the
//! sensor vertices and the joints of the model are posed through one.

use crate::wide::avx2_where_present;
use crate::Vec3;

/// The width both loops work in; coordinates are zero-padded to whole blocks.
const LANES: usize = 16;

/// A shape space over `len` points, with coordinates flat and zero-padded to
/// `stride`; the basis is laid out by coefficient, (B, stride).
#[derive(Debug, Clone, Default)]
pub(crate) struct ShapeSpace {
    template: Vec<f64>,
    basis: Vec<f64>,
    stride: usize,
}

impl ShapeSpace {
    /// From each point's template and its shape directions, laid out (3, B) as in
    /// SMPL's `shapedirs`.
    pub(crate) fn new<'a>(points: impl Iterator<Item = (Vec3, &'a [f64])> + Clone, dims: usize) -> Self {
        let len = points.clone().count();
        let stride = (3 * len).div_ceil(LANES) * LANES;
        let padded = |coords: Vec<f64>| coords.into_iter().chain(std::iter::repeat(0.0)).take(stride);
        let template = padded(points.clone().flat_map(|(t, _)| [t.x, t.y, t.z]).collect()).collect();
        let basis = (0..dims)
            .flat_map(|k| padded(points.clone().flat_map(|(_, d)| [d[k], d[dims + k], d[2 * dims + k]]).collect()))
            .collect();
        Self { template, basis, stride }
    }

    /// Length of the flat, padded coordinate vectors this space reads and writes.
    pub(crate) fn stride(&self) -> usize {
        self.stride
    }

    /// The points for shape `betas` into `out` (resized to [`Self::stride`]).
    /// Betas beyond the space's dimension are ignored, missing ones are zero.
    pub(crate) fn blend(&self, betas: &[f64], out: &mut Vec<f64>) {
        out.resize(self.stride, 0.0);
        let dims = betas.len().min(self.basis.len() / self.stride.max(1));
        blend(&self.template, &self.basis, &betas[..dims], out);
    }

    /// Backward of [`Self::blend`]: `g_betas += basis . g_points`, with `g_points`
    /// flat and padded like the blend's output.
    pub(crate) fn backward(&self, g_points: &[f64], g_betas: &mut [f64]) {
        for (g, row) in g_betas.iter_mut().zip(self.basis.chunks_exact(self.stride.max(1))) {
            *g += dot(row, g_points);
        }
    }
}

/// Point `i` of a flat coordinate vector.
pub(crate) fn point(flat: &[f64], i: usize) -> Vec3 {
    Vec3::new(flat[3 * i], flat[3 * i + 1], flat[3 * i + 2])
}

avx2_where_present! {
    /// `out = template + sum_k betas[k] basis[k]` over whole blocks: each block
    /// stays in registers across all coefficients, so `out` is written once.
    fn blend / blend_avx2 / blend_baseline(template: &[f64], basis: &[f64], betas: &[f64], out: &mut [f64]) |madd| {
        let n = template.len();
        for c in (0..n).step_by(LANES) {
            let mut acc: [f64; LANES] = template[c..c + LANES].try_into().expect("whole blocks");
            for (k, &beta) in betas.iter().enumerate() {
                for (a, d) in acc.iter_mut().zip(&basis[k * n + c..k * n + c + LANES]) {
                    *a = madd(*d, beta, *a);
                }
            }
            out[c..c + LANES].copy_from_slice(&acc);
        }
    }
}

avx2_where_present! {
    /// Dot product over whole blocks with one accumulator per lane, so it
    /// pipelines (and vectorises) although float addition is not associative.
    fn dot / dot_avx2 / dot_baseline(a: &[f64], b: &[f64]) -> f64 |madd| {
        let mut acc = [0.0; LANES];
        for (x, y) in a.chunks_exact(LANES).zip(b.chunks_exact(LANES)) {
            for k in 0..LANES {
                acc[k] = madd(x[k], y[k], acc[k]);
            }
        }
        acc.iter().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[cfg(target_arch = "x86_64")]
    fn avx2_and_baseline_agree() {
        if crate::wide::skip_without_avx2_fma() {
            return;
        }
        let n = 3 * LANES;
        let template: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let basis: Vec<f64> = (0..5 * n).map(|i| (i as f64 * 0.11).cos()).collect();
        let betas = [0.3, -1.1, 2.2, 0.01, -0.7];
        let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
        blend_baseline(&template, &basis, &betas, &mut a);
        // SAFETY: AVX2 and FMA were just detected.
        unsafe { blend_avx2(&template, &basis, &betas, &mut b) };
        // Fused multiply-adds round once where the baseline rounds twice.
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 1e-14 * (1.0 + x.abs()), "{x} vs {y}");
        }
        let (x, y) = (dot_baseline(&basis, &template), unsafe { dot_avx2(&basis, &template) });
        assert!(x != 0.0 && (x - y).abs() <= 1e-13 * x.abs(), "{x} vs {y}");
    }

    #[test]
    fn blend_and_backward_match_the_per_point_formula() {
        let dims = 3;
        let pts: Vec<(Vec3, Vec<f64>)> = (0..7)
            .map(|i| {
                let f = i as f64;
                (Vec3::new(f, -f, 0.5 * f), (0..3 * dims).map(|k| (f * 0.3 + k as f64 * 0.7).sin()).collect())
            })
            .collect();
        let space = ShapeSpace::new(pts.iter().map(|(t, d)| (*t, d.as_slice())), dims);
        assert_eq!(space.stride(), 32);
        let betas = [0.4, -1.2, 0.9, 7.0]; // the extra coefficient is ignored
        let mut out = Vec::new();
        space.blend(&betas, &mut out);
        for (i, (t, d)) in pts.iter().enumerate() {
            let want = t + Vec3::from_fn(|c, _| (0..dims).map(|k| d[c * dims + k] * betas[k]).sum::<f64>());
            assert!((point(&out, i) - want).norm() < 1e-12);
        }
        assert!(out[21..].iter().all(|&x| x == 0.0), "padding stays zero");
        // dL/dbeta of L = g . points, against the formula.
        let g: Vec<f64> = (0..space.stride()).map(|c| if c < 21 { (c as f64).cos() } else { 0.0 }).collect();
        let mut gb = vec![0.0; dims];
        space.backward(&g, &mut gb);
        for (k, gk) in gb.iter().enumerate() {
            let want: f64 = pts
                .iter()
                .enumerate()
                .map(|(i, (_, d))| (0..3).map(|c| d[c * dims + k] * g[3 * i + c]).sum::<f64>())
                .sum();
            assert!((gk - want).abs() < 1e-12);
        }
    }
}
