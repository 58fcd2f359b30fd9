//! Priority metrics from raw network outputs, and the exact softplus (spec: "Building blocks").

/// `softplus(z) = max(z, 0) + log1p(exp(-|z|))`, exactly (no identity cut-off above 20).
#[inline]
pub fn softplus(z: f64) -> f64 {
    z.max(0.0) + (-z.abs()).exp().ln_1p()
}

/// Number of raw outputs for a d x d metric.
pub const fn tril_len(d: usize) -> usize {
    d * (d + 1) / 2
}

/// `M = L L^T` (row-major d x d into `m`), `L` filled from `raw` in `torch.tril_indices(d, d)`
/// order (row-major over the lower triangle), its diagonal `softplus(.) + 1e-5`. `l` is d x d
/// scratch (it receives `L^T`).
pub fn metric_from_raw(raw: &[f64], d: usize, l: &mut [f64], m: &mut [f64]) {
    debug_assert_eq!(raw.len(), tril_len(d));
    // `l` holds L^T (row c = column c of L), so each row of M is a sum of contiguous rows.
    l.fill(0.0);
    let mut k = 0;
    for i in 0..d {
        for j in 0..=i {
            l[j * d + i] = if i == j {
                softplus(raw[k]) + 1e-5
            } else {
                raw[k]
            };
            k += 1;
        }
    }
    // M_ij = sum_{c <= j} L_ic L_jc for j <= i: row i of M gets L_ic * (row c of L^T).
    for i in 0..d {
        let row = &mut m[i * d..i * d + i + 1];
        row.fill(0.0);
        for c in 0..=i {
            let lic = l[c * d + i];
            for (mj, &lt) in row[c..].iter_mut().zip(&l[c * d + c..c * d + i + 1]) {
                *mj += lic * lt;
            }
        }
    }
    for i in 0..d {
        for j in 0..i {
            m[j * d + i] = m[i * d + j];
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
        // d = 2: raw = (L00, L10, L11).
        let mut l = [0.0; 4];
        let mut m = [0.0; 4];
        metric_from_raw(&[0.0, 3.0, 0.0], 2, &mut l, &mut m);
        let s = softplus(0.0) + 1e-5;
        assert_eq!(l, [s, 3.0, 0.0, s]); // L^T
        assert_eq!(m, [s * s, 3.0 * s, 3.0 * s, 9.0 + s * s]);
    }
}
