//! Priority metrics from raw network outputs, and the exact softplus (spec: "Building blocks").

use crate::kernels::{dispatched, padded, Rows};

/// `softplus(z) = max(z, 0) + log1p(exp(-|z|))`, exactly (no identity cut-off above 20): to
/// within about an ulp of that formula in exact arithmetic, by the same operations as
/// [`softplus_many`] (so one value and many give the same bits). `exp` and `log1p` are this
/// module's own (Cody-Waite reduction and a degree-13 polynomial; fdlibm's log kernel), so the
/// result does not depend on the platform's libm. Below z = -708 it returns 0 (the exact
/// value is under 1e-307).
#[inline]
pub fn softplus(z: f64) -> f64 {
    sp::scalar(z)
}

/// [`softplus`] of every entry of `z` into `out`: eight at a time in AVX-512 registers where
/// the CPU has them (the same bits as one at a time).
pub fn softplus_many(z: &[f64], out: &mut [f64]) {
    assert!(out.len() >= z.len());
    #[cfg(target_arch = "x86_64")]
    {
        if crate::kernels::simd() == crate::kernels::Simd::Avx512 {
            // SAFETY: simd() reports only extensions this CPU has.
            return unsafe { sp::many_avx512(z, out) };
        }
    }
    for (o, &v) in out.iter_mut().zip(z) {
        *o = sp::scalar(v);
    }
}

/// The softplus arithmetic, once per lane type: the same IEEE operations in the same order.
mod sp {
    pub(super) const LOG2E: f64 = std::f64::consts::LOG2_E;
    // ln 2 split: HI has 32 trailing zero bits, so k * HI is exact for |k| < 2^20
    pub(super) const LN2_HI: f64 = 6.931_471_803_691_238e-1;
    pub(super) const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
    /// 1 / i! for i = 13 down to 0: e^r for |r| <= ln2 / 2 to below 1e-17 relative.
    pub(super) const EXP: [f64; 14] = [
        1.0 / 6_227_020_800.0,
        1.0 / 479_001_600.0,
        1.0 / 39_916_800.0,
        1.0 / 3_628_800.0,
        1.0 / 362_880.0,
        1.0 / 40_320.0,
        1.0 / 5_040.0,
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ];
    // fdlibm's __ieee754_log kernel
    pub(super) const LG: [f64; 7] = [
        0.6666666666666735,
        0.3999999999940942,
        0.2857142874366239,
        0.22222198432149784,
        0.1818357216161805,
        0.15313837699209373,
        0.14798198605116586,
    ];
    pub(super) const SQRT2: f64 = std::f64::consts::SQRT_2;
    /// Below this, exp(-|z|) is taken as 0.
    pub(super) const LOW: f64 = -708.0;

    #[inline(always)]
    pub(super) fn scalar(z: f64) -> f64 {
        let pos = if z > 0.0 { z } else { 0.0 };
        let x = -z.abs();
        if z.is_nan() {
            return z;
        }
        if x < LOW {
            // below LOW the log1p term is under 1e-307
            return pos;
        }
        // e^x = 2^k e^r
        let k = (x * LOG2E).round_ties_even();
        let r = (x - k * LN2_HI) - k * LN2_LO;
        let mut p = EXP[0];
        for &c in &EXP[1..] {
            p = p * r + c;
        }
        let t = p * f64::from_bits(((k as i64 + 1023) as u64) << 52);
        // log1p(t), t in (0, 1]: u = 1 + t (u - 1 exact), c = the rounding of 1 + t
        let u = 1.0 + t;
        let cu = (t - (u - 1.0)) / u;
        let big = u > SQRT2;
        let m = if big { u * 0.5 } else { u };
        let dk = if big { 1.0 } else { 0.0 };
        let f = m - 1.0;
        let s = f / (2.0 + f);
        let zz = s * s;
        let w = zz * zz;
        let t1 = w * (LG[1] + w * (LG[3] + w * LG[5]));
        let t2 = zz * (LG[0] + w * (LG[2] + w * (LG[4] + w * LG[6])));
        let rr = t2 + t1;
        let hfsq = 0.5 * f * f;
        let l = dk * LN2_HI - ((hfsq - (s * (hfsq + rr) + (dk * LN2_LO + cu))) - f);
        pos + l
    }

    /// [`scalar`] on eight lanes at a time.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn many_avx512(z: &[f64], out: &mut [f64]) {
        use std::arch::x86_64::*;
        let n = z.len();
        let mut c = 0;
        let set = _mm512_set1_pd;
        while c < n {
            let k8 = (n - c).min(8);
            let tail: u8 = if k8 == 8 {
                0xff
            } else {
                ((1u32 << k8) - 1) as u8
            };
            // SAFETY: the masked lanes are inside z and out.
            let zv = unsafe { _mm512_maskz_loadu_pd(tail, z.as_ptr().add(c)) };
            let zero = _mm512_setzero_pd();
            let pos = _mm512_maskz_mov_pd(_mm512_cmp_pd_mask::<_CMP_GT_OQ>(zv, zero), zv);
            let x = _mm512_sub_pd(zero, _mm512_abs_pd(zv));
            let k = _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(
                _mm512_mul_pd(x, set(LOG2E)),
            );
            let r = _mm512_sub_pd(
                _mm512_sub_pd(x, _mm512_mul_pd(k, set(LN2_HI))),
                _mm512_mul_pd(k, set(LN2_LO)),
            );
            let mut p = set(EXP[0]);
            for &e in &EXP[1..] {
                p = _mm512_add_pd(_mm512_mul_pd(p, r), set(e));
            }
            let t = _mm512_scalef_pd(p, k);
            let one = set(1.0);
            let u = _mm512_add_pd(one, t);
            let cu = _mm512_div_pd(_mm512_sub_pd(t, _mm512_sub_pd(u, one)), u);
            let big = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(u, set(SQRT2));
            let m = _mm512_mask_mul_pd(u, big, u, set(0.5));
            let dk = _mm512_maskz_mov_pd(big, one);
            let f = _mm512_sub_pd(m, one);
            let s = _mm512_div_pd(f, _mm512_add_pd(set(2.0), f));
            let zz = _mm512_mul_pd(s, s);
            let w = _mm512_mul_pd(zz, zz);
            let mad = |a: __m512d, b: __m512d, c: f64| _mm512_add_pd(set(c), _mm512_mul_pd(a, b));
            // t1 = w * (LG1 + w * (LG3 + w * LG5))
            let t1 = _mm512_mul_pd(w, mad(w, mad(w, set(LG[5]), LG[3]), LG[1]));
            let t2 = _mm512_mul_pd(zz, mad(w, mad(w, mad(w, set(LG[6]), LG[4]), LG[2]), LG[0]));
            let rr = _mm512_add_pd(t2, t1);
            let hfsq = _mm512_mul_pd(_mm512_mul_pd(set(0.5), f), f);
            let inner = _mm512_add_pd(
                _mm512_mul_pd(s, _mm512_add_pd(hfsq, rr)),
                _mm512_add_pd(_mm512_mul_pd(dk, set(LN2_LO)), cu),
            );
            let l = _mm512_sub_pd(
                _mm512_mul_pd(dk, set(LN2_HI)),
                _mm512_sub_pd(_mm512_sub_pd(hfsq, inner), f),
            );
            let v = _mm512_add_pd(pos, l);
            // SAFETY: as above.
            unsafe { _mm512_mask_storeu_pd(out.as_mut_ptr().add(c), tail, v) };
            // lanes outside the polynomial's range (rare): one at a time
            let low = _mm512_mask_cmp_pd_mask::<_CMP_NGE_UQ>(tail, x, set(LOW));
            if low != 0 {
                for lane in 0..k8 {
                    if low & (1 << lane) != 0 {
                        out[c + lane] = scalar(z[c + lane]);
                    }
                }
            }
            c += 8;
        }
    }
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
            lt[j * s + i] = raw[k];
            k += 1;
        }
    }
    // the diagonal through softplus, up to 32 values in one call (its vector iterations are
    // independent: they overlap, where a call per 8 would run one after the other); its raw
    // values are in place
    let mut diag = [0.0f64; 32];
    let mut out = [0.0f64; 32];
    for c in (0..d).step_by(32) {
        let m = (d - c).min(32);
        for i in 0..m {
            diag[i] = lt[(c + i) * s + c + i];
        }
        softplus_many(&diag[..m], &mut out[..m]);
        for i in 0..m {
            lt[(c + i) * s + c + i] = out[i] + 1e-5;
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
    /// `M` (zero padding). Row i of M is `sum_{c <= i} L_ic (row c of L^T)` on the 8-wide
    /// chunks from the one that holds the diagonal on (the upper triangle, about half the
    /// work of whole rows for d = 23), each entry summed over c in order; the chunks before
    /// it are copied from the rows above (the same bits as summing them: their extra terms
    /// are exact zeros), since the pullback's `M2 a2` reads whole rows.
    pub fn metric_from_raw / metric_from_raw_on = metric_g(raw: &[f64], d: usize, lt: &mut [f64], m: &mut [f64])
}

/// Row i of `M` = `sum_{c <= i} L_ic (row c of L^T)` on the chunks of stride `s` from
/// `8 floor(i / 8)` on, then the columns before that chunk from the transposed entries of
/// the rows above (`M_ij = M_ji`, exact copies).
#[inline(always)]
fn lower_times_upper<R: Rows>(v: R, s: usize, d: usize, lt: &[f64], m: &mut [f64]) {
    for (i, row) in m[..d * s].chunks_exact_mut(s).enumerate() {
        let k0 = i / 8 * 8;
        let row = &mut row[k0..];
        match s - k0 {
            8 => upper_row::<R, 8>(v, s, i, k0, lt, row),
            16 => upper_row::<R, 16>(v, s, i, k0, lt, row),
            24 => upper_row::<R, 24>(v, s, i, k0, lt, row),
            32 => upper_row::<R, 32>(v, s, i, k0, lt, row),
            _ => {
                row.fill(0.0);
                for c in 0..=i {
                    v.axpy(row, lt[c * s + i], &lt[c * s + k0..(c + 1) * s]);
                }
            }
        }
    }
    for i in 8..d {
        let (above, below) = m.split_at_mut(i * s);
        for (j, x) in below[..i / 8 * 8].iter_mut().enumerate() {
            *x = above[j * s + i];
        }
    }
}

/// One row's upper chunks (`L` values from `k0`), summed in a local array (registers, not
/// a store and a reload per term), then stored: the same additions in the same order.
#[inline(always)]
fn upper_row<R: Rows, const L: usize>(
    v: R,
    s: usize,
    i: usize,
    k0: usize,
    lt: &[f64],
    out: &mut [f64],
) {
    let mut acc = [0.0f64; L];
    for c in 0..=i {
        let x = &lt[c * s + k0..c * s + k0 + L];
        v.axpy(&mut acc, lt[c * s + i], x);
    }
    out[..L].copy_from_slice(&acc);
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
        assert_eq!(softplus(800.0), 800.0);
        assert!(softplus(f64::NAN).is_nan());
    }

    #[test]
    fn softplus_is_the_formula_to_an_ulp_and_many_equals_one() {
        // against libm's exp and log1p, and one value against many, on a wide grid
        let z: Vec<f64> = (-40_000..=40_000)
            .map(|i| i as f64 * 1.7e-3)
            .chain((-720..=720).map(|i| i as f64))
            .chain([1e-300, -1e-300, 0.0, -0.0, 36.7, -36.7])
            .collect();
        let mut many = vec![0.0; z.len()];
        softplus_many(&z, &mut many);
        for (&v, &m) in z.iter().zip(&many) {
            let ours = softplus(v);
            assert_eq!(ours.to_bits(), m.to_bits(), "{v}");
            let want = v.max(0.0) + (-v.abs()).exp().ln_1p();
            let ulp = f64::EPSILON * want.abs().max(f64::MIN_POSITIVE);
            let tol = if v < -700.0 { 1e-300 } else { 2.0 * ulp };
            assert!((ours - want).abs() <= tol, "{v}: {ours} vs {want}");
        }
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
        for d in [1, 7, 8, 9, 16, 23, 24, 31, 33, 40] {
            let raw: Vec<f64> = (0..tril_len(d))
                .map(|k| ((k * 37) % 11) as f64 * 0.3 - 1.4)
                .collect();
            let s = padded(d);
            let mut out = Vec::new();
            for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                let (mut l, mut m) = (vec![0.0; d * s], vec![0.0; d * s]);
                metric_from_raw_on(simd, &raw, d, &mut l, &mut m);
                // the bits of whole rows, every entry summed over c <= i in order (the
                // product before it was restricted to the upper triangle)
                let mut whole = vec![0.0; d * s];
                for i in 0..d {
                    for c in 0..=i {
                        for j in 0..s {
                            whole[i * s + j] += l[c * s + i] * l[c * s + j];
                        }
                    }
                }
                assert!(m
                    .iter()
                    .zip(&whole)
                    .all(|(a, b)| a.to_bits() == b.to_bits()));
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
