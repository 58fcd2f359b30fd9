//! The dense kernels behind every network evaluation and its gradient, shared by the runtime
//! (Algorithm 1) and the training engine (its reverse mode): one kernel set, not two.
//!
//! Each kernel is compiled twice, for the baseline target and, chosen at run time, for AVX2.
//! No FMA, so both give the same bits (the same multiplications and additions in the same
//! order); AVX2 only widens the vectors. Sums over inputs run in index order.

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

#[inline]
fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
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
        if has_avx2() {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { affine_avx2(w_t, outputs, x, active, bias, y) };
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
        if has_avx2() {
            // SAFETY: the CPU supports AVX2 (checked just above).
            return unsafe { outer_accumulate_avx2(g_t, outputs, x, active, d) };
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
            // and both are the plain formulas
            for o in 0..outputs {
                let want: f64 = b[o] + (0..inputs).map(|j| w[j * outputs + o] * x[j]).sum::<f64>();
                assert!((y0[o] - want).abs() < 1e-12);
            }
        }
    }
}
