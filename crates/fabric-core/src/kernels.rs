//! The dense kernels behind every network evaluation and its gradient, shared by the runtime
//! (Algorithm 1) and the training engine (its reverse mode): one kernel set, not two.
//!
//! Each kernel is compiled three times, for the baseline target and, chosen at run time, for
//! AVX2 and AVX-512. No FMA, and every vector lane is one output, so all three give the same
//! bits (the same multiplications and additions in the same order): dispatch only widens the
//! vectors, and results do not change across CPUs. Sums over inputs run in index order.

/// Writes the indices of the non-zero entries of `x` to the front of `out`; returns how many.
/// Branch-free: which ReLU units are active is data-dependent, so a branch would mispredict
/// about half the time.
#[inline]
pub(crate) fn nonzero_indices(x: &[f64], out: &mut [usize]) -> usize {
    let mut m = 0;
    for (j, &v) in x.iter().enumerate() {
        out[m] = j;
        m += (v != 0.0) as usize;
    }
    m
}

#[inline(always)]
fn affine_generic(
    w_t: &[f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    bias: &[f64],
    y: &mut [f64],
) {
    y.copy_from_slice(bias);
    let rows = |j: usize| &w_t[j * outputs..(j + 1) * outputs];
    let mut blocks = active.chunks_exact(4);
    for b in &mut blocks {
        let (r0, r1, r2, r3) = (rows(b[0]), rows(b[1]), rows(b[2]), rows(b[3]));
        let (x0, x1, x2, x3) = (x[b[0]], x[b[1]], x[b[2]], x[b[3]]);
        for o in 0..outputs {
            let mut acc = y[o];
            acc += r0[o] * x0;
            acc += r1[o] * x1;
            acc += r2[o] * x2;
            acc += r3[o] * x3;
            y[o] = acc;
        }
    }
    for &j in blocks.remainder() {
        let (r, xj) = (rows(j), x[j]);
        for o in 0..outputs {
            y[o] += r[o] * xj;
        }
    }
}

#[inline(always)]
fn outer_accumulate_generic(
    g_t: &mut [f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    d: &[f64],
) {
    for &j in active {
        let xj = x[j];
        for (g, &dv) in g_t[j * outputs..(j + 1) * outputs].iter_mut().zip(d) {
            *g += xj * dv;
        }
    }
}

/// `sum_k a[k] b[k]` with eight fixed lanes and a fixed reduction tree: the compiler
/// vectorises the lanes without reordering any addition, so every dispatch path gives the
/// same bits.
#[inline(always)]
fn dot8(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let (ca, ta) = a.split_at(a.len() / 8 * 8);
    let (cb, tb) = b[..a.len()].split_at(ca.len());
    for (x, y) in ca.chunks_exact(8).zip(cb.chunks_exact(8)) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut tail = 0.0;
    for (x, y) in ta.iter().zip(tb) {
        tail += x * y;
    }
    ((acc[0] + acc[1]) + (acc[2] + acc[3])) + ((acc[4] + acc[5]) + (acc[6] + acc[7])) + tail
}

#[inline(always)]
fn transposed_generic(w_t: &[f64], outputs: usize, d: &[f64], active: &[usize], out: &mut [f64]) {
    out.fill(0.0);
    for &j in active {
        out[j] = dot8(&w_t[j * outputs..(j + 1) * outputs], d);
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transposed_avx2(
    w_t: &[f64],
    outputs: usize,
    d: &[f64],
    active: &[usize],
    out: &mut [f64],
) {
    transposed_generic(w_t, outputs, d, active, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn transposed_avx512(
    w_t: &[f64],
    outputs: usize,
    d: &[f64],
    active: &[usize],
    out: &mut [f64],
) {
    transposed_generic(w_t, outputs, d, active, out)
}

/// `out[j] = sum_o w_t[j, o] d[o]` for `j` in `active`, 0 elsewhere: `W^T d` on the listed
/// inputs only, from the forward layout (what back-propagation needs where the layer below
/// is a ReLU: its inactive units get no gradient anyway).
#[inline]
pub(crate) fn transposed_product(
    w_t: &[f64],
    outputs: usize,
    d: &[f64],
    active: &[usize],
    out: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `simd()` reports only extensions this CPU has.
        match simd() {
            Simd::Avx512 => return unsafe { transposed_avx512(w_t, outputs, d, active, out) },
            Simd::Avx2 => return unsafe { transposed_avx2(w_t, outputs, d, active, out) },
            Simd::Portable => {}
        }
    }
    transposed_generic(w_t, outputs, d, active, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn affine_avx2(
    w_t: &[f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    bias: &[f64],
    y: &mut [f64],
) {
    affine_generic(w_t, outputs, x, active, bias, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn outer_accumulate_avx2(
    g_t: &mut [f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    d: &[f64],
) {
    outer_accumulate_generic(g_t, outputs, x, active, d)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn affine_avx512(
    w_t: &[f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    bias: &[f64],
    y: &mut [f64],
) {
    affine_generic(w_t, outputs, x, active, bias, y)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn outer_accumulate_avx512(
    g_t: &mut [f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    d: &[f64],
) {
    outer_accumulate_generic(g_t, outputs, x, active, d)
}

/// The widest vector extension of this CPU that the kernels use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Simd {
    Portable,
    Avx2,
    Avx512,
}

/// The widest extension this CPU has (`is_x86_feature_detected` caches its answer in an
/// atomic: no lock, no allocation). Tests run every compiled variant directly.
#[inline]
pub(crate) fn simd() -> Simd {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return Simd::Avx512;
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            return Simd::Avx2;
        }
    }
    Simd::Portable
}

/// `y = bias + sum_{j in active} x[j] * w_t[j, :]` for `w_t` row-major (inputs x outputs):
/// `W x + b` over the listed inputs (the others must be zero, or be meant to be skipped).
#[inline]
pub(crate) fn affine(
    w_t: &[f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    bias: &[f64],
    y: &mut [f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `simd()` reports only extensions this CPU has.
        match simd() {
            Simd::Avx512 => return unsafe { affine_avx512(w_t, outputs, x, active, bias, y) },
            Simd::Avx2 => return unsafe { affine_avx2(w_t, outputs, x, active, bias, y) },
            Simd::Portable => {}
        }
    }
    affine_generic(w_t, outputs, x, active, bias, y)
}

/// `g_t[j, :] += x[j] * d` for every `j` in `active`, `g_t` row-major (inputs x outputs): the
/// gradient of a layer's weights, `dW += d x^T`, stored transposed like the forward weights.
#[inline]
pub(crate) fn outer_accumulate(
    g_t: &mut [f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    d: &[f64],
) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `simd()` reports only extensions this CPU has.
        match simd() {
            Simd::Avx512 => return unsafe { outer_accumulate_avx512(g_t, outputs, x, active, d) },
            Simd::Avx2 => return unsafe { outer_accumulate_avx2(g_t, outputs, x, active, d) },
            Simd::Portable => {}
        }
    }
    outer_accumulate_generic(g_t, outputs, x, active, d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dispatched_kernels_equal_the_portable_ones() {
        // Sizes that are not multiples of the SIMD width, and inputs with exact zeros.
        for (inputs, outputs) in [(1, 1), (5, 3), (13, 7), (37, 19)] {
            let w: Vec<f64> = (0..inputs * outputs)
                .map(|i| ((i * 7919) % 101) as f64 / 37.0 - 1.3)
                .collect();
            let x: Vec<f64> = (0..inputs)
                .map(|i| {
                    if i % 3 == 0 {
                        0.0
                    } else {
                        i as f64 * 0.37 - 2.0
                    }
                })
                .collect();
            let b: Vec<f64> = (0..outputs).map(|o| o as f64 * 0.1).collect();
            let mut active = vec![0; inputs];
            let m = nonzero_indices(&x, &mut active);
            let (mut y0, mut y1) = (vec![0.0; outputs], vec![0.0; outputs]);
            affine(&w, outputs, &x, &active[..m], &b, &mut y0);
            affine_generic(&w, outputs, &x, &active[..m], &b, &mut y1);
            assert_eq!(y0, y1);
            let (mut g0, mut g1) = (w.clone(), w.clone());
            outer_accumulate(&mut g0, outputs, &x, &active[..m], &b);
            outer_accumulate_generic(&mut g1, outputs, &x, &active[..m], &b);
            assert_eq!(g0, g1);
            let (mut t0, mut t1) = (vec![0.0; inputs], vec![0.0; inputs]);
            let d: Vec<f64> = (0..outputs).map(|o| 0.3 - o as f64 * 0.07).collect();
            transposed_product(&w, outputs, &d, &active[..m], &mut t0);
            transposed_generic(&w, outputs, &d, &active[..m], &mut t1);
            assert_eq!(t0, t1);
            for j in 0..inputs {
                let want: f64 = if x[j] != 0.0 {
                    (0..outputs).map(|o| w[j * outputs + o] * d[o]).sum()
                } else {
                    0.0
                };
                assert!((t0[j] - want).abs() < 1e-12);
            }
            #[cfg(target_arch = "x86_64")]
            {
                let mut t2 = vec![0.0; inputs];
                if std::arch::is_x86_feature_detected!("avx2") {
                    unsafe { transposed_avx2(&w, outputs, &d, &active[..m], &mut t2) };
                    assert_eq!(t2, t1);
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    unsafe { transposed_avx512(&w, outputs, &d, &active[..m], &mut t2) };
                    assert_eq!(t2, t1);
                }
            }
            #[cfg(target_arch = "x86_64")]
            {
                // every compiled variant this CPU can run, not only the dispatched one
                let mut y2 = vec![0.0; outputs];
                let mut g2 = w.clone();
                if std::arch::is_x86_feature_detected!("avx2") {
                    unsafe { affine_avx2(&w, outputs, &x, &active[..m], &b, &mut y2) };
                    unsafe { outer_accumulate_avx2(&mut g2, outputs, &x, &active[..m], &b) };
                    assert_eq!(y2, y1);
                    assert_eq!(g2, g1);
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    let mut g3 = w.clone();
                    unsafe { affine_avx512(&w, outputs, &x, &active[..m], &b, &mut y2) };
                    unsafe { outer_accumulate_avx512(&mut g3, outputs, &x, &active[..m], &b) };
                    assert_eq!(y2, y1);
                    assert_eq!(g3, g1);
                }
            }
            // and both are the plain formulas
            for o in 0..outputs {
                let want: f64 = b[o] + (0..inputs).map(|j| w[j * outputs + o] * x[j]).sum::<f64>();
                assert!((y0[o] - want).abs() < 1e-12);
            }
        }
    }
}
