//! The networks' forward kernel, `y += sum_{j in active} x[j] W^T[j, :]`, in float64 and
//! float32, with the outputs held in registers: a tile of up to 16 vectors of outputs is
//! loaded once, every listed input adds its row's slice of the tile, and the tile is stored
//! once (each weight is read once and no output goes through memory per input). Each output
//! accumulates its inputs in the order listed, one multiplication and one addition each (no
//! FMA): the AVX-512, AVX2 and portable variants give the same bits.

use std::ops::{Add, Div, Mul};

use crate::kernels::{has_avx2, has_avx512, simd, Simd};

/// The element types of the networks' arithmetic: f64 (the spec's) and f32 (the option).
pub trait Real:
    Copy
    + Default
    + PartialEq
    + PartialOrd
    + Add<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + 'static
{
    /// Zero.
    const ZERO: Self;
    /// From f64 (rounded to nearest).
    fn from_f64(x: f64) -> Self;
    /// To f64 (exact).
    fn to_f64(self) -> f64;
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self
    }
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    #[inline(always)]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn to_f64(self) -> f64 {
        self as f64
    }
}

/// One vector register of `T`: the operations the tile kernel needs.
trait Vector<T: Real>: Copy {
    const LANES: usize;
    /// Vectors per tile (what the register file holds besides the inputs).
    const TILE: usize;
    /// Vectors per row in a tile of [`ROWS`] rows ([`ROWS`] times this, plus the rows' inputs
    /// and one weight vector, fit the register file).
    const TILE_ROWS: usize;
    /// # Safety
    /// `p` valid for `LANES` reads (`n` for `load_n`), and the CPU has the extension.
    unsafe fn load(p: *const T) -> Self;
    unsafe fn load_n(p: *const T, n: usize) -> Self;
    /// # Safety
    /// `p` valid for `LANES` writes (`n` for `store_n`), and the CPU has the extension.
    unsafe fn store(self, p: *mut T);
    unsafe fn store_n(self, p: *mut T, n: usize);
    /// # Safety
    /// The CPU has the extension.
    unsafe fn splat(x: T) -> Self;
    /// `self + w * x`, rounded twice.
    unsafe fn mul_add(self, w: Self, x: Self) -> Self;
}

/// Scalar "vectors" of one lane (the portable variant).
#[derive(Clone, Copy)]
struct One<T>(T);

impl<T: Real> Vector<T> for One<T> {
    const LANES: usize = 1;
    const TILE: usize = 8;
    const TILE_ROWS: usize = 4;
    #[inline(always)]
    unsafe fn load(p: *const T) -> Self {
        One(unsafe { *p })
    }
    #[inline(always)]
    unsafe fn load_n(p: *const T, _n: usize) -> Self {
        One(unsafe { *p })
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut T) {
        unsafe { *p = self.0 }
    }
    #[inline(always)]
    unsafe fn store_n(self, p: *mut T, _n: usize) {
        unsafe { *p = self.0 }
    }
    #[inline(always)]
    unsafe fn splat(x: T) -> Self {
        One(x)
    }
    #[inline(always)]
    unsafe fn mul_add(self, w: Self, x: Self) -> Self {
        One(self.0 + w.0 * x.0)
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Vector;
    use std::arch::x86_64::*;

    #[derive(Clone, Copy)]
    pub(super) struct F64x8(__m512d);
    #[derive(Clone, Copy)]
    pub(super) struct F32x16(__m512);
    #[derive(Clone, Copy)]
    pub(super) struct F64x4(__m256d);
    #[derive(Clone, Copy)]
    pub(super) struct F32x8(__m256);

    #[inline(always)]
    fn mask(n: usize) -> u16 {
        ((1u32 << n) - 1) as u16
    }

    impl Vector<f64> for F64x8 {
        const LANES: usize = 8;
        const TILE: usize = 16;
        const TILE_ROWS: usize = 6;
        #[inline(always)]
        unsafe fn load(p: *const f64) -> Self {
            F64x8(unsafe { _mm512_loadu_pd(p) })
        }
        #[inline(always)]
        unsafe fn load_n(p: *const f64, n: usize) -> Self {
            F64x8(unsafe { _mm512_maskz_loadu_pd(mask(n) as u8, p) })
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f64) {
            unsafe { _mm512_storeu_pd(p, self.0) }
        }
        #[inline(always)]
        unsafe fn store_n(self, p: *mut f64, n: usize) {
            unsafe { _mm512_mask_storeu_pd(p, mask(n) as u8, self.0) }
        }
        #[inline(always)]
        unsafe fn splat(x: f64) -> Self {
            F64x8(unsafe { _mm512_set1_pd(x) })
        }
        #[inline(always)]
        unsafe fn mul_add(self, w: Self, x: Self) -> Self {
            F64x8(unsafe { _mm512_add_pd(self.0, _mm512_mul_pd(w.0, x.0)) })
        }
    }

    impl Vector<f32> for F32x16 {
        const LANES: usize = 16;
        const TILE: usize = 16;
        const TILE_ROWS: usize = 6;
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            F32x16(unsafe { _mm512_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn load_n(p: *const f32, n: usize) -> Self {
            F32x16(unsafe { _mm512_maskz_loadu_ps(mask(n), p) })
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            unsafe { _mm512_storeu_ps(p, self.0) }
        }
        #[inline(always)]
        unsafe fn store_n(self, p: *mut f32, n: usize) {
            unsafe { _mm512_mask_storeu_ps(p, mask(n), self.0) }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            F32x16(unsafe { _mm512_set1_ps(x) })
        }
        #[inline(always)]
        unsafe fn mul_add(self, w: Self, x: Self) -> Self {
            F32x16(unsafe { _mm512_add_ps(self.0, _mm512_mul_ps(w.0, x.0)) })
        }
    }

    /// AVX2 masks: lane i is on where i < n.
    #[inline(always)]
    unsafe fn mask_epi64(n: usize) -> __m256i {
        let i = unsafe { _mm256_setr_epi64x(0, 1, 2, 3) };
        unsafe { _mm256_cmpgt_epi64(_mm256_set1_epi64x(n as i64), i) }
    }

    #[inline(always)]
    unsafe fn mask_epi32(n: usize) -> __m256i {
        let i = unsafe { _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7) };
        unsafe { _mm256_cmpgt_epi32(_mm256_set1_epi32(n as i32), i) }
    }

    impl Vector<f64> for F64x4 {
        const LANES: usize = 4;
        const TILE: usize = 12;
        const TILE_ROWS: usize = 2;
        #[inline(always)]
        unsafe fn load(p: *const f64) -> Self {
            F64x4(unsafe { _mm256_loadu_pd(p) })
        }
        #[inline(always)]
        unsafe fn load_n(p: *const f64, n: usize) -> Self {
            F64x4(unsafe { _mm256_maskload_pd(p, mask_epi64(n)) })
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f64) {
            unsafe { _mm256_storeu_pd(p, self.0) }
        }
        #[inline(always)]
        unsafe fn store_n(self, p: *mut f64, n: usize) {
            unsafe { _mm256_maskstore_pd(p, mask_epi64(n), self.0) }
        }
        #[inline(always)]
        unsafe fn splat(x: f64) -> Self {
            F64x4(unsafe { _mm256_set1_pd(x) })
        }
        #[inline(always)]
        unsafe fn mul_add(self, w: Self, x: Self) -> Self {
            F64x4(unsafe { _mm256_add_pd(self.0, _mm256_mul_pd(w.0, x.0)) })
        }
    }

    impl Vector<f32> for F32x8 {
        const LANES: usize = 8;
        const TILE: usize = 12;
        const TILE_ROWS: usize = 2;
        #[inline(always)]
        unsafe fn load(p: *const f32) -> Self {
            F32x8(unsafe { _mm256_loadu_ps(p) })
        }
        #[inline(always)]
        unsafe fn load_n(p: *const f32, n: usize) -> Self {
            F32x8(unsafe { _mm256_maskload_ps(p, mask_epi32(n)) })
        }
        #[inline(always)]
        unsafe fn store(self, p: *mut f32) {
            unsafe { _mm256_storeu_ps(p, self.0) }
        }
        #[inline(always)]
        unsafe fn store_n(self, p: *mut f32, n: usize) {
            unsafe { _mm256_maskstore_ps(p, mask_epi32(n), self.0) }
        }
        #[inline(always)]
        unsafe fn splat(x: f32) -> Self {
            F32x8(unsafe { _mm256_set1_ps(x) })
        }
        #[inline(always)]
        unsafe fn mul_add(self, w: Self, x: Self) -> Self {
            F32x8(unsafe { _mm256_add_ps(self.0, _mm256_mul_ps(w.0, x.0)) })
        }
    }
}

/// One tile of `NV` vectors: outputs `[col, col + width)`, `width` in
/// `((NV - 1) LANES, NV LANES]`.
///
/// # Safety
/// `y` holds `outputs` values, `col + width <= outputs`; the CPU has `V`'s extension. (The
/// rows of `w_t` and the entries of `x` that `active` names are bounds-checked.)
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn tile<T: Real, V: Vector<T>, const NV: usize>(
    w_t: &[T],
    outputs: usize,
    col: usize,
    width: usize,
    x: &[T],
    active: &[usize],
    init: *const T,
    y: *mut T,
) {
    let last = width - (NV - 1) * V::LANES;
    let mut acc = [unsafe { V::splat(T::ZERO) }; NV];
    unsafe {
        for (v, a) in acc.iter_mut().enumerate() {
            let p = init.add(col + v * V::LANES);
            *a = if v + 1 < NV {
                V::load(p)
            } else {
                V::load_n(p, last)
            };
        }
        for &j in active {
            // checked: row j of the weights and x[j] exist
            let xs = V::splat(x[j]);
            let row = w_t[j * outputs + col..j * outputs + col + width].as_ptr();
            for (v, a) in acc.iter_mut().enumerate() {
                let p = row.add(v * V::LANES);
                let w = if v + 1 < NV {
                    V::load(p)
                } else {
                    V::load_n(p, last)
                };
                *a = a.mul_add(w, xs);
            }
        }
        for (v, a) in acc.iter().enumerate() {
            let p = y.add(col + v * V::LANES);
            if v + 1 < NV {
                a.store(p)
            } else {
                a.store_n(p, last)
            }
        }
    }
}

/// Every tile of the outputs.
///
/// # Safety
/// The CPU has `V`'s extension.
#[inline(always)]
unsafe fn tiles<T: Real, V: Vector<T>>(
    w_t: &[T],
    x: &[T],
    active: &[usize],
    init: Option<&[T]>,
    y: &mut [T],
) {
    let outputs = y.len();
    let span = V::TILE * V::LANES;
    let ip = match init {
        Some(i) => i.as_ptr(),
        None => y.as_ptr(),
    };
    let yp = y.as_mut_ptr();
    let mut col = 0;
    while col < outputs {
        let width = span.min(outputs - col);
        let nv = width.div_ceil(V::LANES);
        macro_rules! go {
            ($($k:literal)*) => {
                match nv {
                    $($k => unsafe { tile::<T, V, $k>(w_t, outputs, col, width, x, active, ip, yp) },)*
                    _ => unreachable!(),
                }
            };
        }
        go!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
        col += width;
    }
}

/// The number of states the multi-row kernel evaluates together.
pub const ROWS: usize = 4;

/// [`tile`] for [`ROWS`] rows at once: every weight vector loaded once is used by every row.
/// Each row adds `w_t[j, :] x_r[j]` for every `j` in `union` (ascending): a row whose
/// `x_r[j]` is zero adds zeros, so each output sums the same products in the same order as
/// the one-row kernel over that row's own non-zero inputs (the same bits, up to the sign of
/// an exact zero).
///
/// # Safety
/// As [`tile`], for every row's `y`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
unsafe fn tile_rows<T: Real, V: Vector<T>, const NV: usize>(
    w_t: &[T],
    outputs: usize,
    col: usize,
    width: usize,
    xs: &[&[T]; ROWS],
    union: &[usize],
    ys: &[*mut T; ROWS],
) {
    let last = width - (NV - 1) * V::LANES;
    let mut acc = [[unsafe { V::splat(T::ZERO) }; NV]; ROWS];
    unsafe {
        for (r, row_acc) in acc.iter_mut().enumerate() {
            for (v, a) in row_acc.iter_mut().enumerate() {
                let p = ys[r].add(col + v * V::LANES);
                *a = if v + 1 < NV {
                    V::load(p)
                } else {
                    V::load_n(p, last)
                };
            }
        }
        for &j in union {
            // checked: row j of the weights and every x_r[j] exist
            let xv: [V; ROWS] = std::array::from_fn(|r| V::splat(xs[r][j]));
            let row = w_t[j * outputs + col..j * outputs + col + width].as_ptr();
            for v in 0..NV {
                let p = row.add(v * V::LANES);
                let w = if v + 1 < NV {
                    V::load(p)
                } else {
                    V::load_n(p, last)
                };
                for r in 0..ROWS {
                    acc[r][v] = acc[r][v].mul_add(w, xv[r]);
                }
            }
        }
        for (r, row_acc) in acc.iter().enumerate() {
            for (v, a) in row_acc.iter().enumerate() {
                let p = ys[r].add(col + v * V::LANES);
                if v + 1 < NV {
                    a.store(p)
                } else {
                    a.store_n(p, last)
                }
            }
        }
    }
}

/// Every tile of the outputs, for [`ROWS`] rows.
///
/// # Safety
/// The CPU has `V`'s extension; every `ys[r]` holds `outputs` values.
#[inline(always)]
unsafe fn tiles_rows<T: Real, V: Vector<T>>(
    w_t: &[T],
    outputs: usize,
    xs: &[&[T]; ROWS],
    union: &[usize],
    ys: &[*mut T; ROWS],
) {
    let span = V::TILE_ROWS * V::LANES;
    let mut col = 0;
    while col < outputs {
        let width = span.min(outputs - col);
        let nv = width.div_ceil(V::LANES);
        macro_rules! go {
            ($($k:literal)*) => {
                match nv {
                    $($k => unsafe {
                        tile_rows::<T, V, $k>(w_t, outputs, col, width, xs, union, ys)
                    },)*
                    _ => unreachable!(),
                }
            };
        }
        go!(1 2 3 4 5 6);
        col += width;
    }
}

macro_rules! rows_variant {
    ($name:ident, $feature:literal, $t:ty, $v:ty) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $feature)]
        unsafe fn $name(
            w_t: &[$t],
            outputs: usize,
            xs: &[&[$t]; ROWS],
            union: &[usize],
            ys: &[*mut $t; ROWS],
        ) {
            unsafe { tiles_rows::<$t, $v>(w_t, outputs, xs, union, ys) }
        }
    };
}
rows_variant!(accumulate_rows_avx512_f64, "avx512f", f64, x86::F64x8);
rows_variant!(accumulate_rows_avx512_f32, "avx512f", f32, x86::F32x16);
rows_variant!(accumulate_rows_avx2_f64, "avx2", f64, x86::F64x4);
rows_variant!(accumulate_rows_avx2_f32, "avx2", f32, x86::F32x8);

/// `y_r += sum_{j in union} x_r[j] w_t[j, :]` for [`ROWS`] rows (`w_t` inputs x outputs,
/// `outputs = y_r.len()`), on the given dispatch path: per row the bits of [`accumulate_on`]
/// over that row's non-zero inputs, where `union` lists (ascending) every input non-zero in
/// some row. The weights are read once for all rows.
pub(crate) fn accumulate_rows_on<T: Kernel>(
    simd: Simd,
    w_t: &[T],
    xs: &[&[T]; ROWS],
    union: &[usize],
    ys: [&mut [T]; ROWS],
) {
    let outputs = ys[0].len();
    let inputs = w_t.len().checked_div(outputs).unwrap_or(0);
    assert!(
        outputs == 0 || w_t.len() == inputs * outputs,
        "weights are not inputs x outputs"
    );
    assert!(
        ys.iter().all(|y| y.len() == outputs),
        "rows of unequal width"
    );
    if outputs == 0 {
        return;
    }
    let ys = ys.map(|y| y.as_mut_ptr());
    T::accumulate_rows(simd, w_t, outputs, xs, union, &ys)
}

/// [`accumulate_rows_on`] with this CPU's widest extension.
#[inline]
pub(crate) fn accumulate_rows<T: Kernel>(
    w_t: &[T],
    xs: &[&[T]; ROWS],
    union: &[usize],
    ys: [&mut [T]; ROWS],
) {
    accumulate_rows_on(simd(), w_t, xs, union, ys)
}

/// The ascending indices `start + j` of the entries non-zero (NaN included) in some row of
/// `xs`, into the front of `out`; returns how many.
pub(crate) fn union_nonzero<T: Real>(xs: &[&[T]; ROWS], start: usize, out: &mut [usize]) -> usize {
    let len = xs[0].len();
    let mut m = 0;
    for j in 0..len {
        if xs.iter().any(|x| x[j] != T::ZERO) {
            out[m] = start + j;
            m += 1;
        }
    }
    m
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn accumulate_avx512_f64(
    w_t: &[f64],
    x: &[f64],
    active: &[usize],
    init: Option<&[f64]>,
    y: &mut [f64],
) {
    unsafe { tiles::<f64, x86::F64x8>(w_t, x, active, init, y) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn accumulate_avx512_f32(
    w_t: &[f32],
    x: &[f32],
    active: &[usize],
    init: Option<&[f32]>,
    y: &mut [f32],
) {
    unsafe { tiles::<f32, x86::F32x16>(w_t, x, active, init, y) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_avx2_f64(
    w_t: &[f64],
    x: &[f64],
    active: &[usize],
    init: Option<&[f64]>,
    y: &mut [f64],
) {
    unsafe { tiles::<f64, x86::F64x4>(w_t, x, active, init, y) }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn accumulate_avx2_f32(
    w_t: &[f32],
    x: &[f32],
    active: &[usize],
    init: Option<&[f32]>,
    y: &mut [f32],
) {
    unsafe { tiles::<f32, x86::F32x8>(w_t, x, active, init, y) }
}

fn accumulate_portable<T: Real>(
    w_t: &[T],
    x: &[T],
    active: &[usize],
    init: Option<&[T]>,
    y: &mut [T],
) {
    // SAFETY: scalar code; the bounds are checked by `accumulate_on`.
    unsafe { tiles::<T, One<T>>(w_t, x, active, init, y) }
}

/// `relu_index` in AVX-512 registers: eight (f64) or sixteen (f32) entries at a time, the
/// indices of the non-zero ones stored by a compressing store.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn relu_index_avx512_f64(
    y: &mut [f64],
    relu: bool,
    start: usize,
    out: &mut [usize],
) -> usize {
    use std::arch::x86_64::*;
    let n = y.len();
    assert!(out.len() >= n);
    let (yp, op) = (y.as_mut_ptr(), out.as_mut_ptr() as *mut i64);
    let lane = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);
    let zero = _mm512_setzero_pd();
    let mut m = 0usize;
    let mut c = 0;
    while c < n {
        let k = (n - c).min(8);
        let tail: u8 = if k == 8 {
            0xff
        } else {
            ((1u32 << k) - 1) as u8
        };
        // SAFETY: the masked lanes are inside y; out has room for n indices.
        unsafe {
            let v = _mm512_maskz_loadu_pd(tail, yp.add(c));
            let keep = if relu {
                let pos = _mm512_mask_cmp_pd_mask::<_CMP_GT_OQ>(tail, v, zero);
                _mm512_mask_storeu_pd(yp.add(c), tail, _mm512_maskz_mov_pd(pos, v));
                pos
            } else {
                _mm512_mask_cmp_pd_mask::<_CMP_NEQ_UQ>(tail, v, zero)
            };
            let idx = _mm512_add_epi64(lane, _mm512_set1_epi64((start + c) as i64));
            _mm512_mask_compressstoreu_epi64(op.add(m) as *mut _, keep, idx);
            m += keep.count_ones() as usize;
        }
        c += 8;
    }
    m
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn relu_index_avx512_f32(
    y: &mut [f32],
    relu: bool,
    start: usize,
    out: &mut [usize],
) -> usize {
    use std::arch::x86_64::*;
    let n = y.len();
    assert!(out.len() >= n);
    let (yp, op) = (y.as_mut_ptr(), out.as_mut_ptr() as *mut i64);
    let lane = _mm512_setr_epi64(0, 1, 2, 3, 4, 5, 6, 7);
    let zero = _mm512_setzero_ps();
    let mut m = 0usize;
    let mut c = 0;
    while c < n {
        let k = (n - c).min(16);
        let tail: u16 = if k == 16 {
            0xffff
        } else {
            ((1u32 << k) - 1) as u16
        };
        // SAFETY: the masked lanes are inside y; out has room for n indices.
        unsafe {
            let v = _mm512_maskz_loadu_ps(tail, yp.add(c));
            let keep = if relu {
                let pos = _mm512_mask_cmp_ps_mask::<_CMP_GT_OQ>(tail, v, zero);
                _mm512_mask_storeu_ps(yp.add(c), tail, _mm512_maskz_mov_ps(pos, v));
                pos
            } else {
                _mm512_mask_cmp_ps_mask::<_CMP_NEQ_UQ>(tail, v, zero)
            };
            for half in 0..2 {
                let bits = (keep >> (8 * half)) as u8;
                let idx = _mm512_add_epi64(lane, _mm512_set1_epi64((start + c + 8 * half) as i64));
                _mm512_mask_compressstoreu_epi64(op.add(m) as *mut _, bits, idx);
                m += bits.count_ones() as usize;
            }
        }
        c += 16;
    }
    m
}

/// The portable `relu_index`.
#[inline(always)]
fn relu_index_portable<T: Real>(y: &mut [T], relu: bool, start: usize, out: &mut [usize]) -> usize {
    if relu {
        for v in y.iter_mut() {
            // not "> 0" (NaN included): 0
            *v = if *v > T::ZERO { *v } else { T::ZERO };
        }
    }
    crate::kernels::nonzero_indices_from(y, start, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relu_index_avx2<T: Real>(
    y: &mut [T],
    relu: bool,
    start: usize,
    out: &mut [usize],
) -> usize {
    relu_index_portable(y, relu, start, out)
}

/// With `relu`, `y = max(y, 0)` (entries not above zero, NaN included, become 0); then the
/// indices (`start +` position) of `y`'s non-zero entries, ascending, into the front of `out`
/// (at least `y.len()` long); returns how many. What the next layer's kernel visits.
#[inline]
pub(crate) fn relu_index<T: Kernel>(
    y: &mut [T],
    relu: bool,
    start: usize,
    out: &mut [usize],
) -> usize {
    T::relu_index(simd(), y, relu, start, out)
}

/// The element types the kernels are compiled for.
pub trait Kernel: Real {
    /// [`accumulate_on`] for this type.
    fn accumulate(
        simd: Simd,
        w_t: &[Self],
        x: &[Self],
        active: &[usize],
        init: Option<&[Self]>,
        y: &mut [Self],
    );
    /// `out[j] = sum_o w_t[j, o] d[o]` for `j` in `active`, 0 elsewhere (eight lanes and a
    /// fixed reduction tree, as [`crate::kernels::transposed_product`]).
    fn transposed(w_t: &[Self], outputs: usize, d: &[Self], active: &[usize], out: &mut [Self]);
    /// `sqrt`.
    fn sqrt(self) -> Self;
    /// [`relu_index`] on the given dispatch path.
    fn relu_index(simd: Simd, y: &mut [Self], relu: bool, start: usize, out: &mut [usize])
        -> usize;
    /// [`accumulate_rows_on`] for this type (`ys` checked to hold `outputs` values each).
    fn accumulate_rows(
        simd: Simd,
        w_t: &[Self],
        outputs: usize,
        xs: &[&[Self]; ROWS],
        union: &[usize],
        ys: &[*mut Self; ROWS],
    );
}

impl Kernel for f64 {
    #[inline]
    fn accumulate_rows(
        simd: Simd,
        w_t: &[f64],
        outputs: usize,
        xs: &[&[f64]; ROWS],
        union: &[usize],
        ys: &[*mut f64; ROWS],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each variant runs only where this CPU has its extension; the rows'
            // lengths were checked by the caller, the weights' rows and x_r[j] are checked.
            if simd == Simd::Avx512 && has_avx512() {
                return unsafe { accumulate_rows_avx512_f64(w_t, outputs, xs, union, ys) };
            }
            if simd == Simd::Avx2 && has_avx2() {
                return unsafe { accumulate_rows_avx2_f64(w_t, outputs, xs, union, ys) };
            }
        }
        let _ = simd;
        // SAFETY: scalar code; as above.
        unsafe { tiles_rows::<f64, One<f64>>(w_t, outputs, xs, union, ys) }
    }
    #[inline]
    fn accumulate(
        simd: Simd,
        w_t: &[f64],
        x: &[f64],
        active: &[usize],
        init: Option<&[f64]>,
        y: &mut [f64],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each variant runs only where this CPU has its extension; the bounds
            // were checked by the caller.
            if simd == Simd::Avx512 && has_avx512() {
                return unsafe { accumulate_avx512_f64(w_t, x, active, init, y) };
            }
            if simd == Simd::Avx2 && has_avx2() {
                return unsafe { accumulate_avx2_f64(w_t, x, active, init, y) };
            }
        }
        let _ = simd;
        accumulate_portable(w_t, x, active, init, y)
    }
    #[inline]
    fn transposed(w_t: &[f64], outputs: usize, d: &[f64], active: &[usize], out: &mut [f64]) {
        crate::kernels::transposed_product(w_t, outputs, d, active, out)
    }
    #[inline(always)]
    fn sqrt(self) -> f64 {
        f64::sqrt(self)
    }
    #[inline]
    fn relu_index(simd: Simd, y: &mut [f64], relu: bool, start: usize, out: &mut [usize]) -> usize {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each variant runs only where this CPU has its extension.
            if simd == Simd::Avx512 && has_avx512() {
                return unsafe { relu_index_avx512_f64(y, relu, start, out) };
            }
            if simd == Simd::Avx2 && has_avx2() {
                return unsafe { relu_index_avx2(y, relu, start, out) };
            }
        }
        let _ = simd;
        relu_index_portable(y, relu, start, out)
    }
}

/// [`crate::kernels::transposed_generic`] for float32 with explicit 8-lane (ymm) vectors,
/// four rows at a time: lane k accumulates exactly the products the portable `dot8`'s lane k
/// does, in the same order, and the same reduction tree follows (the same bits).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn transposed_avx2_f32(
    w_t: &[f32],
    outputs: usize,
    d: &[f32],
    active: &[usize],
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    out.fill(0.0);
    let full = outputs / 8 * 8;
    assert!(d.len() >= outputs);
    let dp = d.as_ptr();
    let reduce = |l: &[f32; 8], tail: f32| {
        ((l[0] + l[1]) + (l[2] + l[3])) + ((l[4] + l[5]) + (l[6] + l[7])) + tail
    };
    let tail_dot = |row: &[f32]| {
        let mut t = 0.0f32;
        for k in full..outputs {
            t += row[k] * d[k];
        }
        t
    };
    let mut lanes = [[0.0f32; 8]; 4];
    let mut blocks = active.chunks_exact(4);
    for b in &mut blocks {
        let rows = [b[0], b[1], b[2], b[3]].map(|j| &w_t[j * outputs..(j + 1) * outputs]);
        let mut acc = [_mm256_setzero_ps(); 4];
        let mut c = 0;
        while c < full {
            // SAFETY: c + 8 <= full <= outputs = the length of each row, and of d (asserted).
            let dv = unsafe { _mm256_loadu_ps(dp.add(c)) };
            for r in 0..4 {
                let wv = unsafe { _mm256_loadu_ps(rows[r].as_ptr().add(c)) };
                acc[r] = _mm256_add_ps(acc[r], _mm256_mul_ps(wv, dv));
            }
            c += 8;
        }
        for r in 0..4 {
            // SAFETY: lanes[r] has 8 values.
            unsafe { _mm256_storeu_ps(lanes[r].as_mut_ptr(), acc[r]) };
            out[b[r]] = reduce(&lanes[r], tail_dot(rows[r]));
        }
    }
    for &j in blocks.remainder() {
        let row = &w_t[j * outputs..(j + 1) * outputs];
        let mut acc = _mm256_setzero_ps();
        let mut c = 0;
        while c < full {
            // SAFETY: as above.
            unsafe {
                acc = _mm256_add_ps(
                    acc,
                    _mm256_mul_ps(
                        _mm256_loadu_ps(row.as_ptr().add(c)),
                        _mm256_loadu_ps(dp.add(c)),
                    ),
                );
            }
            c += 8;
        }
        // SAFETY: lanes[0] has 8 values.
        unsafe { _mm256_storeu_ps(lanes[0].as_mut_ptr(), acc) };
        out[j] = reduce(&lanes[0], tail_dot(row));
    }
}

impl Kernel for f32 {
    #[inline]
    fn accumulate_rows(
        simd: Simd,
        w_t: &[f32],
        outputs: usize,
        xs: &[&[f32]; ROWS],
        union: &[usize],
        ys: &[*mut f32; ROWS],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each variant runs only where this CPU has its extension; the rows'
            // lengths were checked by the caller, the weights' rows and x_r[j] are checked.
            if simd == Simd::Avx512 && has_avx512() {
                return unsafe { accumulate_rows_avx512_f32(w_t, outputs, xs, union, ys) };
            }
            if simd == Simd::Avx2 && has_avx2() {
                return unsafe { accumulate_rows_avx2_f32(w_t, outputs, xs, union, ys) };
            }
        }
        let _ = simd;
        // SAFETY: scalar code; as above.
        unsafe { tiles_rows::<f32, One<f32>>(w_t, outputs, xs, union, ys) }
    }
    #[inline]
    fn accumulate(
        simd: Simd,
        w_t: &[f32],
        x: &[f32],
        active: &[usize],
        init: Option<&[f32]>,
        y: &mut [f32],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: as for f64.
            if simd == Simd::Avx512 && has_avx512() {
                return unsafe { accumulate_avx512_f32(w_t, x, active, init, y) };
            }
            if simd == Simd::Avx2 && has_avx2() {
                return unsafe { accumulate_avx2_f32(w_t, x, active, init, y) };
            }
        }
        let _ = simd;
        accumulate_portable(w_t, x, active, init, y)
    }
    #[inline]
    fn transposed(w_t: &[f32], outputs: usize, d: &[f32], active: &[usize], out: &mut [f32]) {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each variant runs only where this CPU has its extension.
            if matches!(simd(), Simd::Avx512 | Simd::Avx2) {
                return unsafe { transposed_avx2_f32(w_t, outputs, d, active, out) };
            }
        }
        crate::kernels::transposed_generic(w_t, outputs, d, active, out)
    }
    #[inline(always)]
    fn sqrt(self) -> f32 {
        f32::sqrt(self)
    }
    #[inline]
    fn relu_index(simd: Simd, y: &mut [f32], relu: bool, start: usize, out: &mut [usize]) -> usize {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: each variant runs only where this CPU has its extension.
            if simd == Simd::Avx512 && has_avx512() {
                return unsafe { relu_index_avx512_f32(y, relu, start, out) };
            }
            if simd == Simd::Avx2 && has_avx2() {
                return unsafe { relu_index_avx2(y, relu, start, out) };
            }
        }
        let _ = simd;
        relu_index_portable(y, relu, start, out)
    }
}

/// `y += sum_{j in active} x[j] w_t[j, :]` for `w_t` row-major (inputs x outputs,
/// `outputs = y.len()`): `W x` over the listed inputs (ascending) added to `y`, each output
/// summing its inputs in the listed order, on the given dispatch path.
#[inline]
pub(crate) fn accumulate_on<T: Kernel>(
    simd: Simd,
    w_t: &[T],
    x: &[T],
    active: &[usize],
    y: &mut [T],
) {
    let outputs = y.len();
    let inputs = w_t.len().checked_div(outputs).unwrap_or(0);
    assert!(
        outputs == 0 || w_t.len() == inputs * outputs,
        "weights are not inputs x outputs"
    );

    if outputs > 0 {
        T::accumulate(simd, w_t, x, active, None, y)
    }
}

/// [`accumulate_on`] with this CPU's widest extension.
#[inline]
pub(crate) fn accumulate<T: Kernel>(w_t: &[T], x: &[T], active: &[usize], y: &mut [T]) {
    accumulate_on(simd(), w_t, x, active, y)
}

/// `y = init + sum_{j in active} x[j] w_t[j, :]`: [`accumulate_on`] starting from `init` (a
/// bias, a cached partial sum) instead of `y`'s own values, so that no separate pass copies
/// it into `y` first; the same bits as copying and then accumulating.
pub(crate) fn accumulate_from_on<T: Kernel>(
    simd: Simd,
    w_t: &[T],
    x: &[T],
    active: &[usize],
    init: &[T],
    y: &mut [T],
) {
    let outputs = y.len();
    assert_eq!(init.len(), outputs, "init and y of unequal width");
    let inputs = w_t.len().checked_div(outputs).unwrap_or(0);
    assert!(
        outputs == 0 || w_t.len() == inputs * outputs,
        "weights are not inputs x outputs"
    );
    if outputs > 0 {
        T::accumulate(simd, w_t, x, active, Some(init), y)
    }
}

/// [`accumulate_from_on`] with this CPU's widest extension.
#[inline]
pub(crate) fn accumulate_from<T: Kernel>(
    w_t: &[T],
    x: &[T],
    active: &[usize],
    init: &[T],
    y: &mut [T],
) {
    accumulate_from_on(simd(), w_t, x, active, init, y)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check<T: Kernel + std::fmt::Debug>(tol: f64) {
        for (inputs, outputs) in [
            (1, 1),
            (5, 3),
            (13, 7),
            (37, 19),
            (70, 64),
            (9, 276),
            (60, 128),
            (64, 36),
            (3, 300),
        ] {
            let w: Vec<T> = (0..inputs * outputs)
                .map(|i| T::from_f64(((i * 7919) % 101) as f64 / 37.0 - 1.3))
                .collect();
            let x: Vec<T> = (0..inputs)
                .map(|i| {
                    T::from_f64(if i % 3 == 0 {
                        0.0
                    } else {
                        i as f64 * 0.37 - 2.0
                    })
                })
                .collect();
            let active: Vec<usize> = (0..inputs).filter(|&j| x[j] != T::ZERO).collect();
            let y0: Vec<T> = (0..outputs).map(|o| T::from_f64(o as f64 * 0.1)).collect();
            let mut out = Vec::new();
            for s in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                let mut y = y0.clone();
                accumulate_on(s, &w, &x, &active, &mut y);
                // from a separate start: the same bits, y's old values unread
                let mut z = vec![T::from_f64(f64::NAN); outputs];
                accumulate_from_on(s, &w, &x, &active, &y0, &mut z);
                assert!(
                    z.iter()
                        .zip(&y)
                        .all(|(a, b)| a.to_f64().to_bits() == b.to_f64().to_bits()),
                    "{inputs}x{outputs} {s:?}"
                );
                out.push(y);
            }
            assert!(out.windows(2).all(|p| p[0] == p[1]), "{inputs}x{outputs}");
            // the plain formula, summed in the same order
            for o in 0..outputs {
                let mut want = y0[o];
                for &j in &active {
                    want = want + w[j * outputs + o] * x[j];
                }
                assert_eq!(out[0][o], want);
                let f: f64 = y0[o].to_f64()
                    + (0..inputs)
                        .map(|j| w[j * outputs + o].to_f64() * x[j].to_f64())
                        .sum::<f64>();
                assert!((out[0][o].to_f64() - f).abs() < tol, "{:?} {f}", out[0][o]);
            }
        }
    }

    #[test]
    fn every_variant_equals_the_portable_one() {
        check::<f64>(1e-12);
        check::<f32>(1e-3);
        relu_check::<f64>();
        relu_check::<f32>();
        transposed_check();
        rows_check::<f64>();
        rows_check::<f32>();
    }

    /// The multi-row kernel gives every row the bits of the one-row kernel over that row's
    /// own non-zero inputs, on every dispatch path, for widths off the tiles' multiples.
    fn rows_check<T: Kernel + std::fmt::Debug>() {
        for (inputs, outputs) in [
            (1, 1),
            (5, 3),
            (13, 7),
            (37, 19),
            (70, 64),
            (9, 276),
            (60, 128),
            (64, 49),
            (3, 97),
        ] {
            let w: Vec<T> = (0..inputs * outputs)
                .map(|i| T::from_f64(((i * 7919) % 101) as f64 / 37.0 - 1.3))
                .collect();
            // each row its own zeros (so the union is wider than any row's list)
            let xs: Vec<Vec<T>> = (0..ROWS)
                .map(|r| {
                    (0..inputs)
                        .map(|i| {
                            T::from_f64(if (i + r) % 3 == 0 {
                                0.0
                            } else {
                                i as f64 * 0.37 - 2.0 + r as f64 * 0.11
                            })
                        })
                        .collect()
                })
                .collect();
            let x_refs: [&[T]; ROWS] = std::array::from_fn(|r| xs[r].as_slice());
            let mut union = vec![0; inputs];
            let m = union_nonzero(&x_refs, 0, &mut union);
            let y0: Vec<T> = (0..outputs).map(|o| T::from_f64(o as f64 * 0.1)).collect();
            for s in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                let mut ys: Vec<Vec<T>> = (0..ROWS).map(|_| y0.clone()).collect();
                {
                    let [a, b, c, d] = &mut ys[..] else {
                        unreachable!()
                    };
                    accumulate_rows_on(s, &w, &x_refs, &union[..m], [a, b, c, d]);
                }
                for r in 0..ROWS {
                    let active: Vec<usize> = (0..inputs).filter(|&j| xs[r][j] != T::ZERO).collect();
                    let mut one = y0.clone();
                    accumulate_on(s, &w, &xs[r], &active, &mut one);
                    assert_eq!(ys[r], one, "{inputs}x{outputs} row {r} {s:?}");
                }
            }
        }
    }

    fn transposed_check() {
        for (inputs, outputs) in [
            (1, 1),
            (5, 3),
            (13, 7),
            (37, 19),
            (70, 64),
            (9, 276),
            (64, 8),
        ] {
            let w: Vec<f32> = (0..inputs * outputs)
                .map(|i| ((i * 7919) % 101) as f32 / 37.0 - 1.3)
                .collect();
            let d: Vec<f32> = (0..outputs).map(|o| 0.3 - o as f32 * 0.07).collect();
            let active: Vec<usize> = (0..inputs).filter(|j| j % 3 != 1).collect();
            let (mut a, mut b) = (vec![9.0f32; inputs], vec![7.0f32; inputs]);
            f32::transposed(&w, outputs, &d, &active, &mut a);
            crate::kernels::transposed_generic(&w, outputs, &d, &active, &mut b);
            assert_eq!(a, b, "{inputs}x{outputs}");
        }
    }

    fn relu_check<T: Kernel + std::fmt::Debug>() {
        for n in [1, 7, 8, 9, 16, 17, 31, 64, 128, 276] {
            let y0: Vec<T> = (0..n)
                .map(|i| {
                    T::from_f64(match i % 5 {
                        0 => 0.0,
                        1 => -1.5,
                        2 => f64::NAN,
                        3 => -0.0,
                        _ => i as f64 * 0.25,
                    })
                })
                .collect();
            for relu in [false, true] {
                let mut out = Vec::new();
                for s in [Simd::Portable, Simd::Avx2, Simd::Avx512] {
                    let mut y = y0.clone();
                    let mut idx = vec![0; n];
                    let m = T::relu_index(s, &mut y, relu, 3, &mut idx);
                    let bits: Vec<u64> = y.iter().map(|v| v.to_f64().to_bits()).collect();
                    out.push((bits, idx[..m].to_vec()));
                }
                assert!(out.windows(2).all(|p| p[0] == p[1]), "{n} {relu}");
                let want: Vec<usize> = (0..n)
                    .filter(|&i| {
                        let v = y0[i].to_f64();
                        if relu {
                            v > 0.0
                        } else {
                            v != 0.0
                        }
                    })
                    .map(|i| i + 3)
                    .collect();
                assert_eq!(out[0].1, want);
            }
        }
    }
}
