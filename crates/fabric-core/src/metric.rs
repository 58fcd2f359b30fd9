//! Priority metrics from raw network outputs, and the exact softplus (spec: "Building blocks").

use crate::kernels::{dispatched, padded, Rows};

/// `softplus(z) = max(z, 0) + log1p(exp(-|z|))`, exactly (no identity cut-off above 20).
#[inline]
pub fn softplus(z: f64) -> f64 {
    z.max(0.0) + (-z.abs()).exp().ln_1p()
}

/// Number of raw outputs for a d x d metric.
pub const fn tril_len(d: usize) -> usize {
    d * (d + 1) / 2
}

/// `L^T` (padded rows) from the raw outputs, the diagonal through softplus.
#[inline(always)]
fn fill_factor(raw: &[f64], d: usize, lt: &mut [f64]) {
    debug_assert_eq!(raw.len(), tril_len(d));
    let s = padded(d);
    lt[..d * s].fill(0.0);
    let mut k = 0;
    for i in 0..d {
        for j in 0..=i {
            lt[j * s + i] = if i == j {
                softplus(raw[k]) + 1e-5
            } else {
                raw[k]
            };
            k += 1;
        }
    }
}

#[inline(always)]
fn metric_g<R: Rows>(v: R, raw: &[f64], d: usize, lt: &mut [f64], m: &mut [f64]) {
    fill_factor(raw, d, lt);
    let s = padded(d);
    crate::dense::with_stride!(s, |s| lower_times_upper(v, s, d, lt, m));
}

dispatched! {
    /// `M = L L^T`, `L` filled from `raw` in `torch.tril_indices(d, d)` order (row-major over
    /// the lower triangle), its diagonal `softplus(.) + 1e-5`. Both matrices are row-major
    /// with rows padded to `s` = [`padded`]`(d)` (buffers of `d * s`): `lt` receives `L^T`
    /// (row c = column c of L, zero elsewhere and in the padding), `m` the whole symmetric
    /// `M` (zero padding). Row i of M is `sum_{c <= i} L_ic (row c of L^T)`, whole 8-wide
    /// chunks, each entry summed over c in order (the entries above the diagonal equal those
    /// below, bit for bit: the extra terms are exact zeros).
    pub fn metric_from_raw / metric_from_raw_on = metric_g(raw: &[f64], d: usize, lt: &mut [f64], m: &mut [f64])
}

/// Row i of `M` = `sum_{c <= i} L_ic (row c of L^T)`, whole rows of stride `s`.
#[inline(always)]
fn lower_times_upper<R: Rows>(v: R, s: usize, d: usize, lt: &[f64], m: &mut [f64]) {
    for (i, row) in m[..d * s].chunks_exact_mut(s).enumerate() {
        row.fill(0.0);
        for c in 0..=i {
            v.axpy(row, lt[c * s + i], &lt[c * s..(c + 1) * s]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn softplus_is_exact_above_twenty() {
        // log1p(exp(-25)) = 1.3887943864771144e-11: the identity cut-off would drop it.
        assert_eq!(softplus(25.0), 25.0 + (-25.0_f64).exp().ln_1p());
        assert!(softplus(25.0) > 25.0);
        assert!((softplus(0.0) - std::f64::consts::LN_2).abs() < 1e-16);
        assert!(softplus(-800.0) >= 0.0);
    }

    #[test]
    fn tril_order_and_product() {
        // d = 2 (rows padded to 8): raw = (L00, L10, L11).
        let mut l = [9.0; 16];
        let mut m = [9.0; 16];
        metric_from_raw(&[0.0, 3.0, 0.0], 2, &mut l, &mut m);
        let s = softplus(0.0) + 1e-5;
        assert_eq!(l[..2], [s, 3.0]); // L^T
        assert_eq!(l[8..10], [0.0, s]);
        assert_eq!(m[..2], [s * s, 3.0 * s]);
        assert_eq!(m[8..10], [3.0 * s, 9.0 + s * s]);
        assert!(l[2..8]
            .iter()
            .chain(&l[10..])
            .chain(&m[2..8])
            .chain(&m[10..])
            .all(|&v| v == 0.0));
    }

    #[test]
    fn every_path_gives_the_same_bits() {
        use crate::kernels::Simd;
        for d in [1, 7, 8, 9, 23] {
            let raw: Vec<f64> = (0..tril_len(d))
                .map(|k| ((k * 37) % 11) as f64 * 0.3 - 1.4)
                .collect();
            let s = padded(d);
            let mut out = Vec::new();
            for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                let (mut l, mut m) = (vec![0.0; d * s], vec![0.0; d * s]);
                metric_from_raw_on(simd, &raw, d, &mut l, &mut m);
                for i in 0..d {
                    for j in 0..d {
                        assert_eq!(m[i * s + j], m[j * s + i]);
                        let want: f64 = (0..d).map(|c| l[c * s + i] * l[c * s + j]).sum();
                        assert!((m[i * s + j] - want).abs() < 1e-12);
                    }
                }
                out.push((l, m));
            }
            assert!(out.windows(2).all(|w| w[0] == w[1]));
        }
    }
}
