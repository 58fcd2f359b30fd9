//! Algorithm 1's fixed part for a group of [`ROWS`] states at once, state `r` in SIMD lane
//! `r`: the configuration metric `M2 = L2 L2^T`, the pullback `Mt = c J1^T M1 J1 + M2` with
//! its right-hand sides, the Cholesky factorisation of `Mt` and the two solves (the pieces
//! that cost O(n^2) and O(n^3); what [`crate::batch`] evaluates for a group after its
//! networks). The O(n) pieces (M1, the task forces, the energisation) stay per state on the
//! single-state code.
//!
//! Why a second implementation of these pieces: for one state they are chains of short
//! dependent steps on 23 x 23 matrices (a pivot's reciprocal and square root, then its row;
//! a substitution's previous entry), bound by latency and using a fraction of the vector
//! units; with one state per lane, every scalar step of the chain does the work of the whole
//! group. Each entry is computed by the operations of the single-state kernels
//! ([`crate::metric::metric_from_raw`], [`crate::dense::pullback`], [`crate::dense::cholesky`],
//! [`crate::dense::solve2`]) in their order, without the terms those add that are exact
//! zeros (J1's structural zeros, the triangles' other halves): for finite values adding an
//! exact zero to a sum that started at +0 changes no bit, so the results are the single
//! calls' bits (`tests/policy.rs` holds the batch to them). No FMA, as everywhere.

use crate::kernels::{dispatched, Rows};
use crate::lanes::ROWS;
use crate::metric::softplus_many;

/// One value per state of the group.
pub(crate) type Lane = [f64; ROWS];

/// The group's inputs and scratch, sized at construction (n joints, d1 task coordinates).
/// Matrices are row-major over lanes, unpadded: entry (i, j) of an a x b matrix at `i b + j`.
#[derive(Clone)]
pub(crate) struct GroupFixed {
    n: usize,
    d1: usize,
    /// Per row of J1, its non-zero columns `[c0, c1)` (the policy's chunks, clipped to n).
    j1_cols: Vec<(usize, usize)>,
    /// Inputs, filled per state by the caller: J1
    /// (d1 x n), M1 (d1 x d1), a2 (n), the task forces w, wf (d1).
    j1: Vec<Lane>,
    m1: Vec<Lane>,
    a2: Vec<Lane>,
    w: Vec<Lane>,
    wf: Vec<Lane>,
    /// L2 (n x n, lower), M2 (n x n, whole), M1 J1 (d1 x n), Mt (n x n, upper); the factor
    /// transposed, unscaled and scaled by its pivots (n x n, lower), the scaled lower factor
    /// transposed (n x n, upper), its diagonal's reciprocals (n); the right-hand sides and,
    /// solved in place, the solutions (n each).
    l2: Vec<Lane>,
    m2: Vec<Lane>,
    m1j1: Vec<Lane>,
    u: Vec<Lane>,
    ut: Vec<Lane>,
    ltt: Vec<Lane>,
    l2t: Vec<Lane>,
    inv: Vec<Lane>,
    x0: Vec<Lane>,
    x1: Vec<Lane>,
    /// Per column of Mt, its J1 rows' coefficients `c J1_ri` and where their M1 J1 rows
    /// start (at most d1 each).
    coef: Vec<Lane>,
    src: Vec<usize>,
    /// The diagonal's raw values and softplus, all lanes together (one vectorised call).
    diag_raw: Vec<f64>,
    diag: Vec<f64>,
}

impl GroupFixed {
    /// Scratch for `n` joints and `d1` task coordinates; `j1_chunks` as in the policy.
    pub(crate) fn new(n: usize, d1: usize, j1_chunks: &[(usize, usize)]) -> Self {
        let z = |len: usize| vec![[0.0; ROWS]; len];
        GroupFixed {
            n,
            d1,
            j1_cols: j1_chunks
                .iter()
                .map(|&(a, b)| (a.min(n), b.min(n)))
                .collect(),
            j1: z(d1 * n),
            m1: z(d1 * d1),
            a2: z(n),
            w: z(d1),
            wf: z(d1),
            l2: z(n * n),
            m2: z(n * n),
            m1j1: z(d1 * n),
            u: z(n * n),
            ut: z(n * n),
            ltt: z(n * n),
            l2t: z(n * n),
            inv: z(n),
            x0: z(n),
            x1: z(n),
            coef: z(d1),
            src: vec![0; d1],
            diag_raw: vec![0.0; ROWS * n],
            diag: vec![0.0; ROWS * n],
        }
    }

    /// Lane `r`'s inputs from one state's evaluation so far: M2's raw outputs (tril order),
    /// J1 (row-major d1 x n), M1 (rows padded to `s1`), `a2` (at least n), `w`, `wf` (d1).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn fill_lane(
        &mut self,
        r: usize,
        raw2: &[f64],
        j1: &[f64],
        m1: &[f64],
        s1: usize,
        a2: &[f64],
        w: &[f64],
        wf: &[f64],
    ) {
        let (n, d1) = (self.n, self.d1);
        let mut k = 0;
        for i in 0..n {
            for (x, &v) in self.l2[i * n..i * n + i + 1].iter_mut().zip(&raw2[k..]) {
                x[r] = v;
            }
            self.diag_raw[r * n + i] = raw2[k + i];
            k += i + 1;
        }
        for (x, &v) in self.j1.iter_mut().zip(&j1[..d1 * n]) {
            x[r] = v;
        }
        for i in 0..d1 {
            for j in 0..d1 {
                self.m1[i * d1 + j][r] = m1[i * s1 + j];
            }
        }
        for (x, &v) in self.a2.iter_mut().zip(&a2[..n]) {
            x[r] = v;
        }
        for (x, &v) in self.w.iter_mut().zip(&w[..d1]) {
            x[r] = v;
        }
        for (x, &v) in self.wf.iter_mut().zip(&wf[..d1]) {
            x[r] = v;
        }
    }

    /// Lane `r`'s solutions into `rhs` (`[Mt^-1 ft | Mt^-1 ft_f]`, 2 n).
    pub(crate) fn solutions(&self, r: usize, rhs: &mut [f64]) {
        let n = self.n;
        for i in 0..n {
            rhs[i] = self.x0[i][r];
            rhs[n + i] = self.x1[i][r];
        }
    }

    /// From the inputs: M2, the pullback (`scale` = c; `weighted`: solve for `J1^T wf` too,
    /// else the second right-hand side is zero), the factorisation and the solutions
    /// `Mt^-1 ft`, `Mt^-1 ft_f` into `x0`, `x1`. `Err(k)` where pivot k is not positive (or
    /// not a number) in some lane.
    pub(crate) fn run(&mut self, scale: f64, weighted: bool) -> Result<(), usize> {
        self.metric();
        group_fixed(self, scale, weighted)
    }

    /// L2's diagonal through softplus (all lanes in one call: the same bits as one value at
    /// a time); its other entries are the raw outputs ([`GroupFixed::fill_lane`]).
    fn metric(&mut self) {
        let n = self.n;
        softplus_many(&self.diag_raw, &mut self.diag);
        for i in 0..n {
            for r in 0..ROWS {
                self.l2[i * n + i][r] = self.diag[r * n + i] + 1e-5;
            }
        }
    }
}

/// Entries computed together in registers: independent sums in flight, so that the chains
/// of additions overlap.
const B: usize = 4;

#[inline(always)]
fn mul(a: Lane, b: Lane) -> Lane {
    let mut o = [0.0; ROWS];
    for r in 0..ROWS {
        o[r] = a[r] * b[r];
    }
    o
}

/// `y += a b` (`SUB`: `y -= a b`), lane by lane.
#[inline(always)]
fn fma_lane<const SUB: bool>(y: &mut Lane, a: Lane, b: Lane) {
    for r in 0..ROWS {
        if SUB {
            y[r] -= a[r] * b[r];
        } else {
            y[r] += a[r] * b[r];
        }
    }
}

/// `acc[t] += sum_c a[c] b[t][c]` (`SUB`: `-=`), each over c in order, for `T` entries at
/// once (`b[t]` at least as long as `a`).
#[inline(always)]
fn dots<const SUB: bool, const T: usize>(acc: &mut [Lane; T], a: &[Lane], b: [&[Lane]; T]) {
    let len = a.len();
    let b = b.map(|r| &r[..len]);
    for c in 0..len {
        for t in 0..T {
            fma_lane::<SUB>(&mut acc[t], a[c], b[t][c]);
        }
    }
}

/// Rows `i .. i + T` of the row-major `m` (row length `n`), each from column 0 on.
#[inline(always)]
fn rows_from<const T: usize>(m: &[Lane], n: usize, i: usize) -> [&[Lane]; T] {
    std::array::from_fn(|t| &m[(i + t) * n..(i + t + 1) * n])
}

#[inline(always)]
fn group_fixed_g<R: Rows>(
    _v: R,
    g: &mut GroupFixed,
    scale: f64,
    weighted: bool,
) -> Result<(), usize> {
    let (n, d1) = (g.n, g.d1);
    let z = [0.0; ROWS];
    // M2 = L2 L2^T: entry (i, j), j >= i, summed over c <= i in order from +0, mirrored
    for i in 0..n {
        let li = &g.l2[i * n..i * n + i + 1];
        let mut j = i;
        while j + B <= n {
            let mut acc = [z; B];
            dots::<false, B>(&mut acc, li, rows_from(&g.l2, n, j));
            for t in 0..B {
                g.m2[i * n + j + t] = acc[t];
                g.m2[(j + t) * n + i] = acc[t];
            }
            j += B;
        }
        for j in j..n {
            let mut acc = [z; 1];
            dots::<false, 1>(&mut acc, li, rows_from(&g.l2, n, j));
            g.m2[i * n + j] = acc[0];
            g.m2[j * n + i] = acc[0];
        }
    }
    // M1 J1: entry (r, c) summed over q in order (J1's structural zeros included: exact
    // zeros, bit-neutral)
    for r in 0..d1 {
        let m1r = &g.m1[r * d1..(r + 1) * d1];
        let mut c = 0;
        while c + B <= n {
            let mut acc = [z; B];
            for (q, &a) in m1r.iter().enumerate() {
                let x = &g.j1[q * n + c..q * n + c + B];
                for t in 0..B {
                    fma_lane::<false>(&mut acc[t], a, x[t]);
                }
            }
            g.m1j1[r * n + c..r * n + c + B].copy_from_slice(&acc);
            c += B;
        }
        for c in c..n {
            let mut acc = z;
            for (q, &a) in m1r.iter().enumerate() {
                fma_lane::<false>(&mut acc, a, g.j1[q * n + c]);
            }
            g.m1j1[r * n + c] = acc;
        }
    }
    // Mt's upper triangle: M2's, then scale J1_ri (M1 J1)_rj over the rows r that hold
    // column i, in order (the coefficient rounded first, as the single kernel does)
    for i in 0..n {
        let mut terms = 0;
        for (r, &(c0, c1)) in g.j1_cols.iter().enumerate() {
            if (c0..c1).contains(&i) {
                g.coef[terms] = mul([scale; ROWS], g.j1[r * n + i]);
                g.src[terms] = r * n;
                terms += 1;
            }
        }
        let (coef, src) = (&g.coef[..terms], &g.src[..terms]);
        let row = &mut g.u[i * n..(i + 1) * n];
        let mut j = i;
        while j + B <= n {
            let mut acc: [Lane; B] = std::array::from_fn(|t| g.m2[i * n + j + t]);
            for (&a, &o) in coef.iter().zip(src) {
                let x = &g.m1j1[o + j..o + j + B];
                for t in 0..B {
                    fma_lane::<false>(&mut acc[t], a, x[t]);
                }
            }
            row[j..j + B].copy_from_slice(&acc);
            j += B;
        }
        for j in j..n {
            let mut acc = g.m2[i * n + j];
            for (&a, &o) in coef.iter().zip(src) {
                fma_lane::<false>(&mut acc, a, g.m1j1[o + j]);
            }
            row[j] = acc;
        }
    }
    // ft = M2 a2 + J1^T w, ft_f = J1^T wf, each entry from +0 in the single kernel's order
    // (M2's rows are its columns)
    for i in 0..n {
        let mut f0 = [z; 1];
        dots::<false, 1>(&mut f0, &g.a2, rows_from(&g.m2, n, i));
        let mut f0 = f0[0];
        let mut f1 = z;
        for (r, &(c0, c1)) in g.j1_cols.iter().enumerate() {
            if (c0..c1).contains(&i) {
                fma_lane::<false>(&mut f0, g.w[r], g.j1[r * n + i]);
                if weighted {
                    fma_lane::<false>(&mut f1, g.wf[r], g.j1[r * n + i]);
                }
            }
        }
        g.x0[i] = f0;
        g.x1[i] = f1;
    }
    // Cholesky as dense::cholesky, in its left-looking form: dense::cholesky updates row j
    // of the upper factor U with each pivot row k < j in turn, `U_jc -= (U_kj / p_k) U_kc`;
    // here entry U_jc takes the same terms in the same order from the rows above at once
    // (`U_kj / p_k` is the scaled factor's entry, the same product). Stored transposed
    // (`ut[c][k] = U_kc`, `ltt[c][k] = U_kc / p_k`, `l2t[k][c]` = the scaled lower factor's
    // `(c, k)`), so that every sum runs along a row.
    for j in 0..n {
        let a = &g.ltt[j * n..j * n + j];
        let mut c = j;
        while c + B <= n {
            let mut acc: [Lane; B] = std::array::from_fn(|t| g.u[j * n + c + t]);
            dots::<true, B>(&mut acc, a, rows_from(&g.ut, n, c));
            for t in 0..B {
                g.ut[(c + t) * n + j] = acc[t];
            }
            c += B;
        }
        for c in c..n {
            let mut acc = [g.u[j * n + c]];
            dots::<true, 1>(&mut acc, a, rows_from(&g.ut, n, c));
            g.ut[c * n + j] = acc[0];
        }
        let pivot = g.ut[j * n + j];
        if pivot.iter().any(|p| p.is_nan() || *p <= 0.0) {
            return Err(j);
        }
        let mut ip = z;
        let mut ik = z;
        for r in 0..ROWS {
            ip[r] = 1.0 / pivot[r];
            ik[r] = 1.0 / pivot[r].sqrt();
        }
        g.inv[j] = ik;
        for c in j + 1..n {
            let u = g.ut[c * n + j];
            g.ltt[c * n + j] = mul(u, ip);
            g.l2t[j * n + c] = mul(u, ik);
        }
        for k in 0..j {
            g.l2t[k * n + j] = mul(g.l2t[k * n + j], ik);
        }
    }
    // the two substitutions, as dense::solve2 (entry i of the first: minus the solved
    // entries before it, in order; of the second: minus those after it, from the last)
    for i in 0..n {
        let a = &g.ltt[i * n..i * n + i];
        let mut acc = [g.x0[i], g.x1[i]];
        dots::<true, 2>(&mut acc, a, [&g.x0, &g.x1]);
        g.x0[i] = acc[0];
        g.x1[i] = acc[1];
    }
    for i in 0..n {
        g.x0[i] = mul(g.x0[i], g.inv[i]);
        g.x1[i] = mul(g.x1[i], g.inv[i]);
    }
    for c in (0..n).rev() {
        let (mut a0, mut a1) = (g.x0[c], g.x1[c]);
        for i in (c + 1..n).rev() {
            let l = g.l2t[c * n + i];
            fma_lane::<true>(&mut a0, g.x0[i], l);
            fma_lane::<true>(&mut a1, g.x1[i], l);
        }
        g.x0[c] = a0;
        g.x1[c] = a1;
    }
    for i in 0..n {
        g.x0[i] = mul(g.x0[i], g.inv[i]);
        g.x1[i] = mul(g.x1[i], g.inv[i]);
    }
    Ok(())
}

dispatched! {
    /// [`GroupFixed::run`]'s lane arithmetic, compiled per instruction set.
    fn group_fixed / group_fixed_on = group_fixed_g(g: &mut GroupFixed, scale: f64, weighted: bool) -> Result<(), usize>
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dense::{cholesky, pullback, solve2};
    use crate::kernels::{padded, Simd};
    use crate::metric::{metric_from_raw, tril_len};

    /// Deterministic values in [-1, 1).
    fn values(seed: u64, len: usize) -> Vec<f64> {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..len)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
            })
            .collect()
    }

    /// Every lane of every variant gives the single-state kernels' bits (the metric, the
    /// pullback with J1's structure, the factorisation, both solves), for sizes around the
    /// block and vector widths; a lane whose pivot fails fails the group at that pivot.
    #[test]
    fn lanes_equal_the_single_state_kernels_bit_for_bit() {
        for (n, arm, d1) in [(23, 7, 8), (23, 7, 19), (9, 4, 5), (4, 2, 4), (33, 10, 3)] {
            let s = padded(n);
            let s1 = padded(d1);
            let palm = (0, padded(arm).min(s));
            let hand = (arm / 8 * 8, s);
            let chunks: Vec<(usize, usize)> =
                (0..d1).map(|r| if r < 3 { palm } else { hand }).collect();
            for (scale, weighted) in [(2.0, true), (2.0, false), (1.0, false)] {
                let mut g = GroupFixed::new(n, d1, &chunks);
                let mut want = Vec::new();
                for r in 0..ROWS {
                    let seed = (n * 100 + r) as u64;
                    let raw2: Vec<f64> =
                        values(seed, tril_len(n)).iter().map(|v| 0.6 * v).collect();
                    let raw1 = values(seed + 1, tril_len(d1));
                    let (mut l1, mut m1) = (vec![0.0; d1 * s1], vec![0.0; d1 * s1]);
                    metric_from_raw(&raw1, d1, &mut l1, &mut m1);
                    // J1: the palm rows on the arm's columns, the others on the hand's, with
                    // an exact zero in the structure
                    let mut j1 = vec![0.0; d1 * n];
                    let jv = values(seed + 2, d1 * n);
                    for q in 0..d1 {
                        let cols = if q < 3 { 0..arm } else { arm..n };
                        for c in cols {
                            j1[q * n + c] = if (q + c) % 7 == 0 { 0.0 } else { jv[q * n + c] };
                        }
                    }
                    let mut a2 = values(seed + 3, s);
                    a2[n..].fill(0.0);
                    let w = values(seed + 4, d1);
                    let wf = values(seed + 5, d1);
                    g.fill_lane(r, &raw2, &j1, &m1, s1, &a2, &w, &wf);
                    // the single-state kernels
                    let (mut l2, mut m2) = (vec![0.0; n * s], vec![0.0; n * s]);
                    metric_from_raw(&raw2, n, &mut l2, &mut m2);
                    let mut j1p = vec![0.0; d1 * s];
                    for q in 0..d1 {
                        j1p[q * s..q * s + n].copy_from_slice(&j1[q * n..(q + 1) * n]);
                    }
                    let (mut m1j1, mut mt) = (vec![0.0; d1 * s], vec![0.0; n * s]);
                    let (mut f0, mut f1) = (vec![0.0; s], vec![0.0; s]);
                    pullback(
                        &m2,
                        &m1,
                        &j1p,
                        &chunks,
                        &a2,
                        &w,
                        weighted.then_some(&wf[..]),
                        scale,
                        n,
                        &mut m1j1,
                        &mut mt,
                        &mut f0,
                        &mut f1,
                    );
                    let (mut l, mut lt, mut inv) =
                        (vec![0.0; n * s], vec![0.0; n * s], vec![0.0; n]);
                    cholesky(&mt, n, &mut l, &mut lt, &mut inv).unwrap();
                    solve2(&l, &lt, &inv, n, &mut f0, &mut f1);
                    want.push([f0[..n].to_vec(), f1[..n].to_vec()].concat());
                }
                for simd in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                    let mut g = g.clone();
                    g.metric();
                    group_fixed_on(simd, &mut g, scale, weighted).unwrap();
                    for r in 0..ROWS {
                        let mut rhs = vec![0.0; 2 * n];
                        g.solutions(r, &mut rhs);
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(&rhs), bits(&want[r]), "n {n} lane {r} {simd:?}");
                    }
                }
                // a lane whose metric is not positive definite: pivot 0 in that lane alone
                let mut bad = g.clone();
                bad.diag_raw[2 * n] = f64::NAN;
                assert_eq!(bad.run(scale, weighted), Err(0));
            }
        }
    }
}
