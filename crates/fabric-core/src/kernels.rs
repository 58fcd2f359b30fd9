//! The dense kernels behind every network evaluation and its gradient, shared by the runtime
//! (Algorithm 1) and the training engine (its reverse mode): one kernel set, not two.
//!
//! Each kernel is compiled three times, for the baseline target and, chosen at run time, for
//! AVX2 and AVX-512. No FMA, and every vector lane is one output, so all three give the same
//! bits (the same multiplications and additions in the same order): dispatch only widens the
//! vectors, and results do not change across CPUs. Sums over inputs run in index order.

use crate::lanes::Real;

/// Defines `name(args)` and `name_on(simd, args)` from a generic `body<R: Rows>(rows, args)`:
/// the body compiled three times, for the baseline target and, chosen at run time, for AVX2
/// and AVX-512, each with its [`Rows`] (explicit vectors for the row operations, which the
/// compiler does not vectorise reliably on its own). `name` dispatches on this CPU's widest
/// extension ([`simd`]), `name_on` on a given one (tests run every variant; one the CPU lacks
/// runs the portable body). No FMA and no reassociated sums anywhere, so every variant gives
/// the same bits: dispatch only widens the vectors.
macro_rules! dispatched {
    ($(#[$meta:meta])* $vis:vis fn $name:ident / $on:ident = $body:ident ( $($arg:ident : $ty:ty),* $(,)? ) $(-> $ret:ty)?) => {
        $(#[$meta])*
        #[inline]
        #[allow(clippy::too_many_arguments)]
        $vis fn $name($($arg: $ty),*) $(-> $ret)? {
            $on($crate::kernels::simd(), $($arg),*)
        }

        #[allow(clippy::too_many_arguments, dead_code)]
        pub(crate) fn $on(simd: $crate::kernels::Simd, $($arg: $ty),*) $(-> $ret)? {
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx512f")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn avx512($($arg: $ty),*) $(-> $ret)? {
                // SAFETY: called only where this CPU has AVX-512F.
                $body(unsafe { $crate::kernels::Avx512::new_unchecked() }, $($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            #[target_feature(enable = "avx2")]
            #[allow(clippy::too_many_arguments)]
            unsafe fn avx2($($arg: $ty),*) $(-> $ret)? {
                // SAFETY: called only where this CPU has AVX2.
                $body(unsafe { $crate::kernels::Avx2::new_unchecked() }, $($arg),*)
            }
            #[cfg(target_arch = "x86_64")]
            {
                // SAFETY: each variant runs only where this CPU has its extension.
                if simd == $crate::kernels::Simd::Avx512 && $crate::kernels::has_avx512() {
                    return unsafe { avx512($($arg),*) };
                }
                if simd == $crate::kernels::Simd::Avx2 && $crate::kernels::has_avx2() {
                    return unsafe { avx2($($arg),*) };
                }
            }
            let _ = simd;
            $body($crate::kernels::Portable, $($arg),*)
        }
    };
}
pub(crate) use dispatched;

/// Rounds `n` up to a multiple of 8 (one AVX-512 vector of f64): the row stride of the
/// padded matrices of the step's fixed part.
#[inline]
pub(crate) const fn padded(n: usize) -> usize {
    n.div_ceil(8) * 8
}

/// Elementwise row operations over whole 8-wide chunks (lengths multiples of 8; the shorter
/// of `y` and `x` counts), one implementation per instruction set. Each element is computed
/// by the same two roundings on every one (`a * x[i]`, then the addition or subtraction).
pub(crate) trait Rows: Copy {
    /// `y += a x`.
    fn axpy(self, y: &mut [f64], a: f64, x: &[f64]);
    /// `y -= a x`.
    fn axmy(self, y: &mut [f64], a: f64, x: &[f64]);
}

/// [`Rows`] in plain Rust (the baseline target).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Portable;

impl Rows for Portable {
    #[inline(always)]
    fn axpy(self, y: &mut [f64], a: f64, x: &[f64]) {
        for (yi, xi) in y.iter_mut().zip(x) {
            *yi += a * xi;
        }
    }
    #[inline(always)]
    fn axmy(self, y: &mut [f64], a: f64, x: &[f64]) {
        for (yi, xi) in y.iter_mut().zip(x) {
            *yi -= a * xi;
        }
    }
}

/// [`Rows`] in AVX-512 registers (one per chunk). Exists only where the CPU has AVX-512F.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Avx512(());

#[cfg(target_arch = "x86_64")]
impl Avx512 {
    /// # Safety
    /// The CPU must have AVX-512F.
    #[inline(always)]
    pub(crate) unsafe fn new_unchecked() -> Self {
        Avx512(())
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
fn rows_avx512<const SUB: bool>(y: &mut [f64], a: f64, x: &[f64]) {
    use std::arch::x86_64::*;
    let chunks = y.len().min(x.len()) / 8;
    let av = _mm512_set1_pd(a);
    let (yp, xp) = (y.as_mut_ptr(), x.as_ptr());
    for c in 0..chunks {
        // SAFETY: 8 (c + 1) <= the length of both slices.
        unsafe {
            let yv = _mm512_loadu_pd(yp.add(8 * c));
            let p = _mm512_mul_pd(av, _mm512_loadu_pd(xp.add(8 * c)));
            let r = if SUB {
                _mm512_sub_pd(yv, p)
            } else {
                _mm512_add_pd(yv, p)
            };
            _mm512_storeu_pd(yp.add(8 * c), r);
        }
    }
}

#[cfg(target_arch = "x86_64")]
impl Rows for Avx512 {
    #[inline(always)]
    fn axpy(self, y: &mut [f64], a: f64, x: &[f64]) {
        // SAFETY: an Avx512 exists only where the CPU has AVX-512F.
        unsafe { rows_avx512::<false>(y, a, x) }
    }
    #[inline(always)]
    fn axmy(self, y: &mut [f64], a: f64, x: &[f64]) {
        // SAFETY: as above.
        unsafe { rows_avx512::<true>(y, a, x) }
    }
}

/// [`Rows`] in AVX2 registers (two per chunk). Exists only where the CPU has AVX2.
#[cfg(target_arch = "x86_64")]
#[derive(Debug, Clone, Copy)]
pub(crate) struct Avx2(());

#[cfg(target_arch = "x86_64")]
impl Avx2 {
    /// # Safety
    /// The CPU must have AVX2.
    #[inline(always)]
    pub(crate) unsafe fn new_unchecked() -> Self {
        Avx2(())
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
fn rows_avx2<const SUB: bool>(y: &mut [f64], a: f64, x: &[f64]) {
    use std::arch::x86_64::*;
    let halves = y.len().min(x.len()) / 8 * 2;
    let av = _mm256_set1_pd(a);
    let (yp, xp) = (y.as_mut_ptr(), x.as_ptr());
    for c in 0..halves {
        // SAFETY: 4 (c + 1) <= the length of both slices.
        unsafe {
            let yv = _mm256_loadu_pd(yp.add(4 * c));
            let p = _mm256_mul_pd(av, _mm256_loadu_pd(xp.add(4 * c)));
            let r = if SUB {
                _mm256_sub_pd(yv, p)
            } else {
                _mm256_add_pd(yv, p)
            };
            _mm256_storeu_pd(yp.add(4 * c), r);
        }
    }
}

#[cfg(target_arch = "x86_64")]
impl Rows for Avx2 {
    #[inline(always)]
    fn axpy(self, y: &mut [f64], a: f64, x: &[f64]) {
        // SAFETY: an Avx2 exists only where the CPU has AVX2.
        unsafe { rows_avx2::<false>(y, a, x) }
    }
    #[inline(always)]
    fn axmy(self, y: &mut [f64], a: f64, x: &[f64]) {
        // SAFETY: as above.
        unsafe { rows_avx2::<true>(y, a, x) }
    }
}

/// Writes the indices of the non-zero entries of `x` to the front of `out`; returns how many.
/// Branch-free: which ReLU units are active is data-dependent, so a branch would mispredict
/// about half the time.
#[inline]
pub(crate) fn nonzero_indices<T: Real>(x: &[T], out: &mut [usize]) -> usize {
    nonzero_indices_from(x, 0, out)
}

/// [`nonzero_indices`] of `x`, numbered from `start` (the indices of `x[k]` are `start + k`).
#[inline]
pub(crate) fn nonzero_indices_from<T: Real>(x: &[T], start: usize, out: &mut [usize]) -> usize {
    let mut m = 0;
    for (j, &v) in x.iter().enumerate() {
        out[m] = start + j;
        m += (v != T::ZERO) as usize;
    }
    m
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
fn dot8<T: Real>(a: &[T], b: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let (ca, ta) = a.split_at(a.len() / 8 * 8);
    let (cb, tb) = b[..a.len()].split_at(ca.len());
    for (x, y) in ca.chunks_exact(8).zip(cb.chunks_exact(8)) {
        for k in 0..8 {
            acc[k] = acc[k] + x[k] * y[k];
        }
    }
    let mut tail = T::ZERO;
    for (&x, &y) in ta.iter().zip(tb) {
        tail = tail + x * y;
    }
    reduce8(&acc, tail)
}

#[inline(always)]
pub(crate) fn transposed_generic<T: Real>(
    w_t: &[T],
    outputs: usize,
    d: &[T],
    active: &[usize],
    out: &mut [T],
) {
    out.fill(T::ZERO);
    for &j in active {
        out[j] = dot8(&w_t[j * outputs..(j + 1) * outputs], d);
    }
}

/// The reduction of [`dot8`]'s lanes plus its scalar tail, shared by every variant.
#[inline(always)]
fn reduce8<T: Real>(l: &[T; 8], tail: T) -> T {
    ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7])) + tail
}

#[inline(always)]
fn tail_dot(row: &[f64], d: &[f64], from: usize) -> f64 {
    let mut tail = 0.0;
    for k in from..row.len() {
        tail += row[k] * d[k];
    }
    tail
}

/// [`transposed_generic`] with explicit 8-lane vectors (one zmm register per row), four rows
/// at a time so that four independent sums hide the addition latency. Lane k accumulates
/// exactly the products [`dot8`]'s lane k does, in the same order: the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn transposed_avx512(
    w_t: &[f64],
    outputs: usize,
    d: &[f64],
    active: &[usize],
    out: &mut [f64],
) {
    use std::arch::x86_64::*;
    out.fill(0.0);
    let full = outputs / 8 * 8;
    let dp = d.as_ptr();
    let mut lanes = [[0.0f64; 8]; 4];
    let mut blocks = active.chunks_exact(4);
    for b in &mut blocks {
        let rows = [b[0], b[1], b[2], b[3]].map(|j| &w_t[j * outputs..(j + 1) * outputs]);
        let mut acc = [_mm512_setzero_pd(); 4];
        let mut c = 0;
        while c < full {
            // SAFETY: c + 8 <= full <= outputs = len of d and of each row.
            let dv = unsafe { _mm512_loadu_pd(dp.add(c)) };
            for r in 0..4 {
                let wv = unsafe { _mm512_loadu_pd(rows[r].as_ptr().add(c)) };
                acc[r] = _mm512_add_pd(acc[r], _mm512_mul_pd(wv, dv));
            }
            c += 8;
        }
        for r in 0..4 {
            unsafe { _mm512_storeu_pd(lanes[r].as_mut_ptr(), acc[r]) };
            out[b[r]] = reduce8(&lanes[r], tail_dot(rows[r], d, full));
        }
    }
    for &j in blocks.remainder() {
        out[j] = dot8(&w_t[j * outputs..(j + 1) * outputs], d);
    }
}

/// [`transposed_avx512`] with two 4-lane registers per row: lanes 0-3 and 4-7 of [`dot8`].
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transposed_avx2(
    w_t: &[f64],
    outputs: usize,
    d: &[f64],
    active: &[usize],
    out: &mut [f64],
) {
    use std::arch::x86_64::*;
    out.fill(0.0);
    let full = outputs / 8 * 8;
    let dp = d.as_ptr();
    let mut lanes = [0.0f64; 8];
    let mut blocks = active.chunks_exact(2);
    for b in &mut blocks {
        let rows = [b[0], b[1]].map(|j| &w_t[j * outputs..(j + 1) * outputs]);
        let mut lo = [_mm256_setzero_pd(); 2];
        let mut hi = [_mm256_setzero_pd(); 2];
        let mut c = 0;
        while c < full {
            // SAFETY: c + 8 <= full <= outputs = len of d and of each row.
            let (dl, dh) = unsafe { (_mm256_loadu_pd(dp.add(c)), _mm256_loadu_pd(dp.add(c + 4))) };
            for r in 0..2 {
                let p = rows[r].as_ptr();
                let (wl, wh) =
                    unsafe { (_mm256_loadu_pd(p.add(c)), _mm256_loadu_pd(p.add(c + 4))) };
                lo[r] = _mm256_add_pd(lo[r], _mm256_mul_pd(wl, dl));
                hi[r] = _mm256_add_pd(hi[r], _mm256_mul_pd(wh, dh));
            }
            c += 8;
        }
        for r in 0..2 {
            unsafe {
                _mm256_storeu_pd(lanes.as_mut_ptr(), lo[r]);
                _mm256_storeu_pd(lanes.as_mut_ptr().add(4), hi[r]);
            }
            out[b[r]] = reduce8(&lanes, tail_dot(rows[r], d, full));
        }
    }
    for &j in blocks.remainder() {
        out[j] = dot8(&w_t[j * outputs..(j + 1) * outputs], d);
    }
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
unsafe fn outer_accumulate_avx512(
    g_t: &mut [f64],
    outputs: usize,
    x: &[f64],
    active: &[usize],
    d: &[f64],
) {
    outer_accumulate_generic(g_t, outputs, x, active, d)
}

/// `sum_k x[k]` over 32 fixed lanes (four 8-lane vectors), then a fixed reduction tree: the
/// floor benchmark's pass over a network's weights (every weight read once).
#[inline(always)]
fn sum_generic(x: &[f64]) -> f64 {
    let mut acc = [0.0f64; 32];
    let mut chunks = x.chunks_exact(32);
    for c in &mut chunks {
        for k in 0..32 {
            acc[k] += c[k];
        }
    }
    let mut lanes = [0.0f64; 8];
    for k in 0..8 {
        lanes[k] = (acc[k] + acc[k + 8]) + (acc[k + 16] + acc[k + 24]);
    }
    let tail: f64 = chunks.remainder().iter().sum();
    reduce8(&lanes, tail)
}

/// [`sum_generic`] with explicit vectors: four zmm registers hold its 32 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn sum_avx512(x: &[f64]) -> f64 {
    use std::arch::x86_64::*;
    let full = x.len() / 32 * 32;
    let p = x.as_ptr();
    let mut acc = [_mm512_setzero_pd(); 4];
    let mut c = 0;
    while c < full {
        for r in 0..4 {
            // SAFETY: c + 32 <= full <= x.len().
            acc[r] = _mm512_add_pd(acc[r], unsafe { _mm512_loadu_pd(p.add(c + 8 * r)) });
        }
        c += 32;
    }
    let mut l = [[0.0f64; 8]; 4];
    for r in 0..4 {
        unsafe { _mm512_storeu_pd(l[r].as_mut_ptr(), acc[r]) };
    }
    let mut lanes = [0.0f64; 8];
    for k in 0..8 {
        lanes[k] = (l[0][k] + l[1][k]) + (l[2][k] + l[3][k]);
    }
    reduce8(&lanes, x[full..].iter().sum())
}

/// [`sum_generic`] with explicit vectors: eight ymm registers hold its 32 lanes.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn sum_avx2(x: &[f64]) -> f64 {
    use std::arch::x86_64::*;
    let full = x.len() / 32 * 32;
    let p = x.as_ptr();
    let mut acc = [_mm256_setzero_pd(); 8];
    let mut c = 0;
    while c < full {
        for r in 0..8 {
            // SAFETY: c + 32 <= full <= x.len().
            acc[r] = _mm256_add_pd(acc[r], unsafe { _mm256_loadu_pd(p.add(c + 4 * r)) });
        }
        c += 32;
    }
    let mut l = [0.0f64; 32];
    for r in 0..8 {
        unsafe { _mm256_storeu_pd(l.as_mut_ptr().add(4 * r), acc[r]) };
    }
    let mut lanes = [0.0f64; 8];
    for k in 0..8 {
        lanes[k] = (l[k] + l[k + 8]) + (l[k + 16] + l[k + 24]);
    }
    reduce8(&lanes, x[full..].iter().sum())
}

/// [`sum`] for float32: 64 lanes (four 16-lane AVX-512 vectors) on AVX-512, a plain sum
/// elsewhere (the floor benchmark of float32 weights; its bits are not compared).
pub(crate) fn sum_f32(x: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if simd() == Simd::Avx512 {
            // SAFETY: simd() reports only extensions this CPU has.
            return unsafe { sum_avx512_f32(x) };
        }
    }
    x.iter().sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn sum_avx512_f32(x: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let full = x.len() / 64 * 64;
    let p = x.as_ptr();
    let mut acc = [_mm512_setzero_ps(); 4];
    let mut c = 0;
    while c < full {
        for r in 0..4 {
            // SAFETY: c + 64 <= full <= x.len().
            acc[r] = _mm512_add_ps(acc[r], unsafe { _mm512_loadu_ps(p.add(c + 16 * r)) });
        }
        c += 64;
    }
    let s = _mm512_add_ps(_mm512_add_ps(acc[0], acc[1]), _mm512_add_ps(acc[2], acc[3]));
    _mm512_reduce_add_ps(s) + x[full..].iter().sum::<f32>()
}

/// `sum_k x[k]` with the widest vectors this CPU has (the same bits on every path).
#[inline]
pub(crate) fn sum(x: &[f64]) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: `simd()` reports only extensions this CPU has.
        match simd() {
            Simd::Avx512 => return unsafe { sum_avx512(x) },
            Simd::Avx2 => return unsafe { sum_avx2(x) },
            Simd::Portable => {}
        }
    }
    sum_generic(x)
}

/// The widest vector extension of this CPU that the kernels use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(dead_code)]
pub enum Simd {
    Portable,
    Avx2,
    Avx512,
}

#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

#[cfg(target_arch = "x86_64")]
#[inline]
pub(crate) fn has_avx2() -> bool {
    std::arch::is_x86_feature_detected!("avx2")
}

/// The widest extension this CPU has (`is_x86_feature_detected` caches its answer in an
/// atomic: no lock, no allocation); always [`Simd::Portable`] with the `portable` feature
/// (the forced-fallback build CI tests). Tests run every compiled variant directly.
#[inline]
pub(crate) fn simd() -> Simd {
    #[cfg(all(target_arch = "x86_64", not(feature = "portable")))]
    {
        if has_avx512() {
            return Simd::Avx512;
        }
        if has_avx2() {
            return Simd::Avx2;
        }
    }
    Simd::Portable
}

/// The kernels' dispatch on this CPU (`"avx512"`, `"avx2"` or `"portable"`): what a
/// benchmark's figures depend on.
pub fn simd_name() -> &'static str {
    match simd() {
        Simd::Avx512 => "avx512",
        Simd::Avx2 => "avx2",
        Simd::Portable => "portable",
    }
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
        for (inputs, outputs) in [(1, 1), (5, 3), (13, 7), (37, 19), (70, 64), (9, 276)] {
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
                let mut g2 = w.clone();
                if std::arch::is_x86_feature_detected!("avx2") {
                    unsafe { outer_accumulate_avx2(&mut g2, outputs, &x, &active[..m], &b) };
                    assert_eq!(g2, g1);
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    let mut g3 = w.clone();
                    unsafe { outer_accumulate_avx512(&mut g3, outputs, &x, &active[..m], &b) };
                    assert_eq!(g3, g1);
                }
            }
            // the floor's sum: every variant the same bits
            let s0 = sum_generic(&w);
            assert_eq!(sum(&w), s0);
            #[cfg(target_arch = "x86_64")]
            {
                if std::arch::is_x86_feature_detected!("avx2") {
                    assert_eq!(unsafe { sum_avx2(&w) }, s0);
                }
                if std::arch::is_x86_feature_detected!("avx512f") {
                    assert_eq!(unsafe { sum_avx512(&w) }, s0);
                }
            }
            assert!((s0 - w.iter().sum::<f64>()).abs() < 1e-9);
        }
    }
}
