//! The small dense kernels of the step's fixed part (Algorithm 1 around its networks): the
//! Cholesky factorisation of the combined metric and its two solves, on row-major matrices
//! whose rows are padded to a multiple of 8 ([`padded`]), so that every row operation is whole
//! 8-wide vectors. Dispatched like the networks' kernels ([`crate::kernels`]): no FMA, no
//! reassociated sums, the same bits on every path. Shared by the runtime and the training
//! engine's reverse mode (one factor, one solve).

use crate::kernels::{dispatched, padded, Rows};

/// Calls `$f(s)` with the padded stride `s` as a literal for the common sizes (n <= 32), so
/// that once inlined every row operation has a compile-time length: whole vectors, no bounds
/// checks. Other strides run the same code with a run-time length (the same bits).
macro_rules! with_stride {
    ($s:expr, $f:expr) => {
        match $s {
            8 => $f(8),
            16 => $f(16),
            24 => $f(24),
            32 => $f(32),
            s => $f(s),
        }
    };
}
pub(crate) use with_stride;

#[inline(always)]
fn cholesky_s<R: Rows>(
    v: R,
    s: usize,
    a: &[f64],
    n: usize,
    l: &mut [f64],
    lt: &mut [f64],
    inv: &mut [f64],
) -> Result<(), usize> {
    lt[..n * s].copy_from_slice(&a[..n * s]);
    l[..n * s].fill(0.0);
    for k in 0..n {
        let (top, below) = lt.split_at_mut((k + 1) * s);
        let row = &mut top[k * s..(k + 1) * s];
        let pivot = row[k];
        if pivot.is_nan() || pivot <= 0.0 {
            return Err(k);
        }
        // The chain from pivot to pivot is one division, not a square root and a division:
        // the rows below are updated with row k before it is scaled, `U_j -= (U_kj / p) U_k`.
        let ip = 1.0 / pivot;
        // trailing update of the rows j > k on the chunks from the one that holds column
        // k + 1 (a fixed length per chunk count: fully unrolled): the columns from j on are
        // the Schur complement's upper triangle; those before j are never read (junk where
        // updated, cleared when j is the pivot), so skipping the chunks wholly before k + 1
        // leaves every value read, and the result, bit for bit as with whole rows
        let c0 = (k + 1) / 8 * 8;
        let rows = below[..(n - k - 1) * s].chunks_exact_mut(s);
        match s - c0 {
            8 => trailing::<R, 8>(v, rows, c0, &row[k + 1..], ip, row),
            16 => trailing::<R, 16>(v, rows, c0, &row[k + 1..], ip, row),
            24 => trailing::<R, 24>(v, rows, c0, &row[k + 1..], ip, row),
            32 => trailing::<R, 32>(v, rows, c0, &row[k + 1..], ip, row),
            _ => {
                for (i, rj) in rows.enumerate() {
                    v.axmy(&mut rj[c0..], row[k + 1 + i] * ip, &row[c0..]);
                }
            }
        }
        // column k of L (`U_k / sqrt(p)` past the diagonal) into row-major L, whose row k is
        // complete now: scaled by its pivot's reciprocal; row k of L^T over its pivot
        // (`U_k / p`), the rest cleared: the factors the solves read
        let ik = 1.0 / pivot.sqrt();
        inv[k] = ik;
        for i in k + 1..n {
            l[i * s + k] = row[i] * ik;
        }
        for x in &mut l[k * s..k * s + k] {
            *x *= ik;
        }
        for (j, x) in row.iter_mut().enumerate() {
            *x = if j > k { *x * ip } else { 0.0 };
        }
    }
    Ok(())
}

/// The trailing update `U_j -= (U_kj / p) U_k` of the rows below pivot k on their last `L`
/// columns (from chunk start `c0`); `coef[i]` is `U_kj` for the i-th row below.
#[inline(always)]
fn trailing<'a, R: Rows, const L: usize>(
    v: R,
    rows: std::slice::ChunksExactMut<'a, f64>,
    c0: usize,
    coef: &[f64],
    ip: f64,
    pivot_row: &[f64],
) {
    let src = &pivot_row[c0..c0 + L];
    for (rj, &u) in rows.zip(coef) {
        v.axmy(&mut rj[c0..c0 + L], u * ip, src);
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn cholesky_g<R: Rows>(
    v: R,
    a: &[f64],
    n: usize,
    l: &mut [f64],
    lt: &mut [f64],
    inv: &mut [f64],
) -> Result<(), usize> {
    with_stride!(padded(n), |s| cholesky_s(v, s, a, n, l, lt, inv))
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn solve2_g<R: Rows>(
    v: R,
    l: &[f64],
    lt: &[f64],
    inv: &[f64],
    n: usize,
    b0: &mut [f64],
    b1: &mut [f64],
) {
    with_stride!(padded(n), |s| solve2_s(v, s, l, lt, inv, n, b0, b1))
}

dispatched! {
    /// Cholesky factorisation `A = L L^T` of the symmetric positive definite `a` (n x n,
    /// row-major with stride `s` = [`padded`]`(n)`; its upper triangle and diagonal are read,
    /// the padding must be zero), scaled for the solves: the strictly lower part of
    /// `diag(L)^-1 L` row-major into `l` and of `L diag(L)^-1` as its transpose, row-major,
    /// into `lt` (both stride `s`, zero on and above the diagonal and in the padding), and
    /// the reciprocals of `L`'s diagonal into `inv`. Right-looking on the rows of
    /// `L^T` (contiguous): after pivot k, each row below is updated with row k.
    /// `Err(k)` where pivot k is not positive (or not a number).
    pub(crate) fn cholesky / cholesky_on = cholesky_g(
        a: &[f64],
        n: usize,
        l: &mut [f64],
        lt: &mut [f64],
        inv: &mut [f64],
    ) -> Result<(), usize>
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn solve2_s<R: Rows>(
    v: R,
    s: usize,
    l: &[f64],
    lt: &[f64],
    inv: &[f64],
    n: usize,
    b0: &mut [f64],
    b1: &mut [f64],
) {
    let (b0, b1) = (&mut b0[..s], &mut b1[..s]);
    // L y = b with y = w / diag(L): w_i -= (L_ij / L_jj) w_j for i > j (row j of the scaled
    // L^T, zero up to j), so the chain from step to step is one multiply-subtract
    for j in 0..n {
        let (w0, w1) = (b0[j], b1[j]);
        let row = &lt[j * s..(j + 1) * s];
        v.axmy(b0, w0, row);
        v.axmy(b1, w1, row);
    }
    for i in 0..n {
        b0[i] *= inv[i];
        b1[i] *= inv[i];
    }
    // L^T x = y likewise, by the rows of the scaled L (zero from the diagonal on)
    for i in (0..n).rev() {
        let (w0, w1) = (b0[i], b1[i]);
        let row = &l[i * s..(i + 1) * s];
        v.axmy(b0, w0, row);
        v.axmy(b1, w1, row);
    }
    for i in 0..n {
        b0[i] *= inv[i];
        b1[i] *= inv[i];
    }
}

dispatched! {
    /// Solves `L L^T x = b` in place for two right-hand sides `b0`, `b1` (each padded to
    /// `s` = [`padded`]`(n)`; the padding stays as it was), with the factor that
    /// [`cholesky`] left in `l`, `lt`, `inv`. Both substitutions are whole-row operations, the
    /// two right-hand sides side by side (each row of the factor is read once).
    pub(crate) fn solve2 / solve2_on = solve2_g(
        l: &[f64],
        lt: &[f64],
        inv: &[f64],
        n: usize,
        b0: &mut [f64],
        b1: &mut [f64],
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pullback_s<R: Rows>(
    v: R,
    s: usize,
    m2: &[f64],
    m1: &[f64],
    j1: &[f64],
    j1_rows: &[(usize, usize)],
    a2: &[f64],
    w: &[f64],
    wf: Option<&[f64]>,
    scale: f64,
    n: usize,
    m1j1: &mut [f64],
    mt: &mut [f64],
    f0: &mut [f64],
    f1: &mut [f64],
) {
    let d1 = w.len();
    let s1 = padded(d1);
    #[inline(always)]
    fn row(m: &[f64], s: usize, r: usize) -> &[f64] {
        &m[r * s..(r + 1) * s]
    }
    for (r, a) in m1j1[..d1 * s].chunks_exact_mut(s).enumerate() {
        a.fill(0.0);
        for (q, &(c0, c1)) in j1_rows.iter().enumerate() {
            v.axpy(&mut a[c0..c1], m1[r * s1 + q], &row(j1, s, q)[c0..c1]);
        }
    }
    // each row from the chunk that holds its diagonal on (a fixed length per chunk count:
    // fully unrolled): the Cholesky reads the upper triangle only, and the chunks before
    // are left as they were
    for (i, out) in mt[..n * s].chunks_exact_mut(s).enumerate() {
        let m1j1 = &*m1j1;
        match s - i / 8 * 8 {
            8 => mt_row::<R, 8>(v, m2, m1j1, j1, s, d1, scale, i, out),
            16 => mt_row::<R, 16>(v, m2, m1j1, j1, s, d1, scale, i, out),
            24 => mt_row::<R, 24>(v, m2, m1j1, j1, s, d1, scale, i, out),
            32 => mt_row::<R, 32>(v, m2, m1j1, j1, s, d1, scale, i, out),
            _ => {
                let k0 = i / 8 * 8;
                let out = &mut out[k0..];
                out.copy_from_slice(&row(m2, s, i)[k0..]);
                for r in 0..d1 {
                    let jri = j1[r * s + i];
                    if jri != 0.0 {
                        v.axpy(out, scale * jri, &row(m1j1, s, r)[k0..]);
                    }
                }
            }
        }
    }
    // M2 a2 (the rows of the symmetric M2 are its columns), then the J1^T terms
    let (f0, f1) = (&mut f0[..s], &mut f1[..s]);
    f0.fill(0.0);
    f1.fill(0.0);
    for j in 0..n {
        v.axpy(f0, a2[j], row(m2, s, j));
    }
    for (r, &(c0, c1)) in j1_rows.iter().enumerate() {
        let jr = &row(j1, s, r)[c0..c1];
        v.axpy(&mut f0[c0..c1], w[r], jr);
        if let Some(wf) = wf {
            v.axpy(&mut f1[c0..c1], wf[r], jr);
        }
    }
}

/// Row i of `Mt` on its last `L` columns (from its diagonal's chunk `k0`): `M2`'s, then
/// `scale J1_ri (M1 J1)_r` for J1's non-zero `J1_ri` in order, summed in registers and stored
/// once (the same additions in the same order as in place); arguments as in [`pullback`].
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn mt_row<R: Rows, const L: usize>(
    v: R,
    m2: &[f64],
    m1j1: &[f64],
    j1: &[f64],
    s: usize,
    d1: usize,
    scale: f64,
    i: usize,
    out: &mut [f64],
) {
    let k0 = s - L;
    let mut acc = [0.0f64; L];
    acc.copy_from_slice(&m2[i * s + k0..(i + 1) * s]);
    for r in 0..d1 {
        let jri = j1[r * s + i];
        if jri != 0.0 {
            v.axpy(&mut acc, scale * jri, &m1j1[r * s + k0..(r + 1) * s]);
        }
    }
    out[k0..].copy_from_slice(&acc);
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pullback_g<R: Rows>(
    v: R,
    m2: &[f64],
    m1: &[f64],
    j1: &[f64],
    j1_rows: &[(usize, usize)],
    a2: &[f64],
    w: &[f64],
    wf: Option<&[f64]>,
    scale: f64,
    n: usize,
    m1j1: &mut [f64],
    mt: &mut [f64],
    f0: &mut [f64],
    f1: &mut [f64],
) {
    with_stride!(padded(n), |s| pullback_s(
        v, s, m2, m1, j1, j1_rows, a2, w, wf, scale, n, m1j1, mt, f0, f1
    ))
}

dispatched! {
    /// The pullback of Algorithm 1 on padded rows (stride `s` = [`padded`]`(n)`): `Mt = M2 +
    /// scale J1^T M1 J1` into `mt` (its upper triangle, the chunks that hold it: what [`cholesky`] reads), with `M1 J1` into `m1j1` (d1 x s), and the
    /// right-hand sides `f0 = M2 a2 + J1^T w`, `f1 = J1^T wf` (zero without `wf`). `m2` is
    /// the whole symmetric M2 (n x s), `m1` M1 (d1 x padded(d1)), `j1` J1 (d1 x s, `d1 = w.len()`) whose row r is
    /// non-zero only on the columns `j1_rows[r]` (whole chunks); only J1's non-zero chunks
    /// and entries are visited (its palm rows touch the arm's columns, its eigenspace rows
    /// the hand's). `a2` is padded.
    pub(crate) fn pullback / pullback_on = pullback_g(
        m2: &[f64],
        m1: &[f64],
        j1: &[f64],
        j1_rows: &[(usize, usize)],
        a2: &[f64],
        w: &[f64],
        wf: Option<&[f64]>,
        scale: f64,
        n: usize,
        m1j1: &mut [f64],
        mt: &mut [f64],
        f0: &mut [f64],
        f1: &mut [f64],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::Simd;

    /// A random SPD matrix (n x n, stride padded(n)) and two right-hand sides.
    fn problem(n: usize, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let s = padded(n);
        let mut x = seed;
        let mut r = || {
            x = x
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
        };
        let b: Vec<f64> = (0..n * n).map(|_| r()).collect();
        let mut a = vec![0.0; n * s];
        for i in 0..n {
            for j in 0..n {
                let mut v = if i == j { 0.5 } else { 0.0 };
                for k in 0..n {
                    v += b[i * n + k] * b[j * n + k];
                }
                a[i * s + j] = v;
            }
        }
        let mut b0 = vec![0.0; s];
        let mut b1 = vec![0.0; s];
        for i in 0..n {
            b0[i] = r();
            b1[i] = r();
        }
        (a, b0, b1)
    }

    #[test]
    fn factor_and_solves_are_exact_and_the_same_on_every_path() {
        for n in [1, 5, 8, 9, 16, 23, 24, 31] {
            let s = padded(n);
            let (a, b0, b1) = problem(n, n as u64);
            let mut results = Vec::new();
            for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                let (mut l, mut lt, mut inv) = (vec![7.0; n * s], vec![7.0; n * s], vec![0.0; n]);
                cholesky_on(simd, &a, n, &mut l, &mut lt, &mut inv).unwrap();
                let (mut x0, mut x1) = (b0.clone(), b1.clone());
                solve2_on(simd, &l, &lt, &inv, n, &mut x0, &mut x1);
                // L L^T = A, and A x = b
                for i in 0..n {
                    for j in 0..=i {
                        // l holds L_ij / L_ii, lt L_ij / L_jj (transposed)
                        let lij = |i: usize, j: usize| {
                            if i == j {
                                1.0 / inv[i]
                            } else {
                                l[i * s + j] / inv[i]
                            }
                        };
                        let v: f64 = (0..=j).map(|k| lij(i, k) * lij(j, k)).sum();
                        assert!((v - a[j * s + i]).abs() < 1e-12 * n as f64, "{n} {i} {j}");
                        if j < i {
                            let want = lij(i, j) * inv[j];
                            assert!((lt[j * s + i] - want).abs() <= 1e-14 * want.abs());
                        }
                    }
                    for j in i..s {
                        assert_eq!(l[i * s + j], 0.0); // zero on and above the diagonal
                    }
                    for j in 0..=i {
                        assert_eq!(lt[i * s + j], 0.0); // L^T: zero on and below the diagonal
                    }
                    // A x = b, A read from its upper triangle
                    let sym = |i: usize, j: usize| a[i.min(j) * s + i.max(j)];
                    let r0: f64 = (0..n).map(|j| sym(i, j) * x0[j]).sum();
                    let r1: f64 = (0..n).map(|j| sym(i, j) * x1[j]).sum();
                    assert!(
                        (r0 - b0[i]).abs() < 1e-9 && (r1 - b1[i]).abs() < 1e-9,
                        "{n} {i}"
                    );
                }
                results.push((l, lt, inv, x0, x1));
            }
            assert!(results.windows(2).all(|w| w[0] == w[1]), "{n}");
        }
    }

    /// The factorisation with every trailing update on whole rows (the form before the
    /// updates were restricted to the chunks from column k + 1), in plain scalar code.
    fn cholesky_whole_rows(a: &[f64], n: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let s = padded(n);
        let (mut lt, mut l, mut inv) = (a.to_vec(), vec![0.0; n * s], vec![0.0; n]);
        for k in 0..n {
            let row: Vec<f64> = lt[k * s..(k + 1) * s].to_vec();
            let ip = 1.0 / row[k];
            for j in k + 1..n {
                let m = row[j] * ip;
                for c in 0..s {
                    lt[j * s + c] -= m * row[c];
                }
            }
            let ik = 1.0 / row[k].sqrt();
            inv[k] = ik;
            for i in k + 1..n {
                l[i * s + k] = row[i] * ik;
            }
            for x in &mut l[k * s..k * s + k] {
                *x *= ik;
            }
            for j in 0..s {
                lt[k * s + j] = if j > k { row[j] * ip } else { 0.0 };
            }
        }
        (l, lt, inv)
    }

    #[test]
    fn restricted_updates_give_the_bits_of_whole_rows() {
        for n in [1, 5, 8, 9, 16, 23, 24, 31, 33] {
            let s = padded(n);
            let (a, _, _) = problem(n, 3 * n as u64 + 1);
            let want = cholesky_whole_rows(&a, n);
            for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                let (mut l, mut lt, mut inv) = (vec![7.0; n * s], vec![7.0; n * s], vec![0.0; n]);
                cholesky_on(simd, &a, n, &mut l, &mut lt, &mut inv).unwrap();
                assert!(l == want.0 && lt == want.1 && inv == want.2, "{n} {simd:?}");
            }
            // the pullback's Mt on its upper triangle, against whole rows
            let d1 = 8.min(n);
            let (m2, _, _) = problem(n, n as u64 + 7);
            let (m1, _, _) = problem(d1, 5);
            let m1p = {
                let (s1, sd) = (padded(d1), padded(d1));
                let mut m = vec![0.0; d1 * s1];
                for r in 0..d1 {
                    m[r * s1..r * s1 + d1].copy_from_slice(&m1[r * sd..r * sd + d1]);
                }
                m
            };
            let mut j1 = vec![0.0; d1 * s];
            let (_, col, _) = problem(d1 * s, 9);
            for r in 0..d1 {
                for c in 0..n {
                    // the reference robot's pattern: some exact zeros
                    if (r + c) % 3 != 0 {
                        j1[r * s + c] = col[r * s + c];
                    }
                }
            }
            let rows: Vec<(usize, usize)> = vec![(0, s); d1];
            let (a2, w, wf) = (vec![0.5; s], vec![0.25; d1], vec![-0.5; d1]);
            for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                let (mut m1j1, mut mt) = (vec![0.0; d1 * s], vec![f64::NAN; n * s]);
                let (mut f0, mut f1) = (vec![0.0; s], vec![0.0; s]);
                pullback_on(
                    simd,
                    &m2,
                    &m1p,
                    &j1,
                    &rows,
                    &a2,
                    &w,
                    Some(&wf),
                    2.0,
                    n,
                    &mut m1j1,
                    &mut mt,
                    &mut f0,
                    &mut f1,
                );
                for i in 0..n {
                    for j in i / 8 * 8..s {
                        let mut v = m2[i * s + j];
                        for r in 0..d1 {
                            let jri = j1[r * s + i];
                            if jri != 0.0 {
                                v += (2.0 * jri) * m1j1[r * s + j];
                            }
                        }
                        assert_eq!(v.to_bits(), mt[i * s + j].to_bits(), "{n} {i} {j}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_non_positive_pivot_is_named() {
        let n = 3;
        let s = padded(n);
        let mut a = vec![0.0; n * s];
        a[0] = 1.0;
        a[s + 1] = -1.0;
        a[2 * s + 2] = 1.0;
        let (mut l, mut lt, mut inv) = (vec![0.0; n * s], vec![0.0; n * s], vec![0.0; n]);
        assert_eq!(cholesky(&a, n, &mut l, &mut lt, &mut inv), Err(1));
        a[s + 1] = f64::NAN;
        assert_eq!(cholesky(&a, n, &mut l, &mut lt, &mut inv), Err(1));
    }
}
