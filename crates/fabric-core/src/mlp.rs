//! Multi-layer perceptrons with sizes fixed at construction (the RTNeural pattern): weights live
//! in an immutable [`Mlp`], activations in a preallocated [`MlpScratch`]; `forward` allocates
//! nothing.
//!
//! Semantics (spec: "Building blocks"): `z0 = (u - in_mean) / in_std`, `z_{i+1} = W_i z_i + b_i`,
//! ReLU after every layer but the last. Weights are stored transposed (inputs x outputs), so the
//! forward product is a sequence of contiguous row updates ([`crate::lanes`]) that keep a tile
//! of outputs in registers without reordering any sum (each output accumulates its inputs in a
//! fixed order).
//!
//! What the forward pass evaluates: the first layer with the normalisation folded in
//! (`W0' = W0 diag(1 / in_std)`, `b0' = b0 - W0' in_mean`, made at construction and by
//! [`Mlp::refold`]), so the raw input goes straight into it; its sum runs over the bias, then
//! the last [`Mlp::cached_tail`] inputs (the task features `p` of a policy's networks), then the
//! others, so that the partial sum after the tail can be kept and reused while the tail does not
//! change (the same bits either way). Optionally a float32 copy of every layer.

use crate::lanes::{self, Kernel};

/// One affine layer, weights stored transposed: `w_t[j * outputs + o] = W[o][j]`.
#[derive(Debug, Clone)]
pub struct Layer<T = f64> {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    pub(crate) w_t: Vec<T>,
    pub(crate) bias: Vec<T>,
}

impl Layer {
    /// From torch `nn.Linear` layout: `weight` row-major (outputs x inputs), `bias` (outputs).
    pub fn from_torch(weight: &[f64], bias: &[f64], outputs: usize, inputs: usize) -> Self {
        assert_eq!(weight.len(), outputs * inputs);
        assert_eq!(bias.len(), outputs);
        let mut w_t = vec![0.0; inputs * outputs];
        for o in 0..outputs {
            for j in 0..inputs {
                w_t[j * outputs + o] = weight[o * inputs + j];
            }
        }
        Layer {
            inputs,
            outputs,
            w_t,
            bias: bias.to_vec(),
        }
    }

    /// Replaces the weights (torch layout, outputs x inputs) and bias; sizes must match. (On
    /// a layer of an [`Mlp`], use [`Mlp::set_layer`], which keeps the folded copy in step.)
    pub fn set_parameters(&mut self, weight: &[f64], bias: &[f64]) {
        assert_eq!(weight.len(), self.outputs * self.inputs);
        assert_eq!(bias.len(), self.outputs);
        self.bias.copy_from_slice(bias);
        for o in 0..self.outputs {
            for j in 0..self.inputs {
                self.w_t[j * self.outputs + o] = weight[o * self.inputs + j];
            }
        }
    }

    /// The weights in torch layout (outputs x inputs).
    pub fn weight_torch(&self, out: &mut [f64]) {
        for o in 0..self.outputs {
            for j in 0..self.inputs {
                out[o * self.inputs + j] = self.w_t[j * self.outputs + o];
            }
        }
    }

    fn to_f32(&self) -> Layer<f32> {
        Layer {
            inputs: self.inputs,
            outputs: self.outputs,
            w_t: self.w_t.iter().map(|&v| v as f32).collect(),
            bias: self.bias.iter().map(|&v| v as f32).collect(),
        }
    }
}

impl<T: Kernel> Layer<T> {
    /// `g_in[j] = (W^T g_out)[j]` for the inputs `j` in `active`, 0 elsewhere: dot products
    /// over the forward layout, so a layer's weights are stored (and cached) once. Callers
    /// list the inputs whose gradient is needed (a ReLU's active units, the state inputs).
    #[inline]
    pub(crate) fn backward(&self, g_out: &[T], g_in: &mut [T], active: &[usize]) {
        T::transposed(&self.w_t, self.outputs, g_out, active, g_in);
    }
}

/// An MLP with input normalisation.
#[derive(Debug, Clone)]
pub struct Mlp {
    /// Input normalisation mean.
    pub in_mean: Vec<f64>,
    /// Input normalisation scale (all > 0).
    pub in_std: Vec<f64>,
    /// Layers, input first (the parameters; the training engine's reverse mode reads them).
    pub layers: Vec<Layer>,
    /// Layer 0 with the normalisation folded in: what the forward pass evaluates.
    pub(crate) first: Layer,
    /// Trailing inputs whose first-layer sum is accumulated first (see the module doc).
    pub(crate) tail: usize,
    /// Float32 copies of every layer (the first folded), for float32 evaluation.
    pub(crate) single: Option<Vec<Layer<f32>>>,
}

/// What one evaluation of an [`Mlp`] leaves behind: `acts[0]` is the raw input, `acts[i + 1]`
/// the output of layer i (after its ReLU, except for the last); the training engine's reverse
/// mode reads it.
#[derive(Debug, Clone)]
pub struct MlpRecord<T = f64> {
    pub(crate) acts: Vec<Vec<T>>,
    /// After [`Mlp::norm_gradient`]: `grad[L]` = h / |h|_e, `grad[i]` (0 < i < L) the
    /// back-propagated vector at the output of layer i - 1 (after its ReLU mask), `grad[0]`
    /// the gradient with respect to the raw input (on the asked-for entries). Empty where not
    /// asked for.
    pub(crate) grad: Vec<Vec<T>>,
}

impl<T> MlpRecord<T> {
    /// The output of the last forward pass.
    pub fn output(&self) -> &[T] {
        self.acts.last().map_or(&[], |v| v.as_slice())
    }
}

/// A record plus the index and zero buffers the kernels use: everything one evaluation needs.
#[derive(Debug, Clone)]
pub struct MlpScratch {
    pub(crate) rec: MlpRecord,
    pub(crate) active: Vec<usize>,
    pub(crate) zeros: Vec<f64>,
}

/// The element types an [`Mlp`] evaluates in: the layers each one reads.
pub(crate) trait Element: Kernel {
    /// The folded first layer and the others.
    fn layers(m: &Mlp) -> (&Layer<Self>, &[Layer<Self>]);
}

impl Element for f64 {
    #[inline]
    fn layers(m: &Mlp) -> (&Layer, &[Layer]) {
        (&m.first, &m.layers[1..])
    }
}

impl Element for f32 {
    #[inline]
    fn layers(m: &Mlp) -> (&Layer<f32>, &[Layer<f32>]) {
        let s = m
            .single
            .as_deref()
            .expect("float32 layers: made by Mlp::make_single");
        (&s[0], &s[1..])
    }
}

impl Mlp {
    /// A network from its normalisation and layers (at least one).
    pub fn new(in_mean: Vec<f64>, in_std: Vec<f64>, layers: Vec<Layer>) -> Self {
        assert!(!layers.is_empty(), "an MLP has at least one layer");
        let first = layers[0].clone();
        let mut m = Mlp {
            in_mean,
            in_std,
            layers,
            first,
            tail: 0,
            single: None,
        };
        m.refold();
        m
    }

    /// Recomputes what the forward pass evaluates from `layers` and the normalisation: the
    /// folded first layer (and the float32 copies, where made). Allocation-free.
    pub fn refold(&mut self) {
        let l0 = &self.layers[0];
        let o = l0.outputs;
        let f = &mut self.first;
        f.bias.copy_from_slice(&l0.bias);
        for j in 0..l0.inputs {
            let inv = 1.0 / self.in_std[j];
            let mean = self.in_mean[j];
            for k in 0..o {
                let w = l0.w_t[j * o + k] * inv;
                f.w_t[j * o + k] = w;
                f.bias[k] -= w * mean;
            }
        }
        if let Some(single) = self.single.as_mut() {
            for (s, l) in single
                .iter_mut()
                .zip(std::iter::once(&self.first).chain(&self.layers[1..]))
            {
                for (a, &b) in s.w_t.iter_mut().zip(&l.w_t) {
                    *a = b as f32;
                }
                for (a, &b) in s.bias.iter_mut().zip(&l.bias) {
                    *a = b as f32;
                }
            }
        }
    }

    /// Replaces layer `l`'s parameters (torch layout) and refolds.
    pub fn set_layer(&mut self, l: usize, weight: &[f64], bias: &[f64]) {
        self.layers[l].set_parameters(weight, bias);
        self.refold();
    }

    /// The number of trailing inputs whose first-layer sum comes first (0 by default; a
    /// policy sets it to its features' count, the part it may cache).
    pub fn cached_tail(&self) -> usize {
        self.tail
    }

    pub(crate) fn set_cached_tail(&mut self, tail: usize) {
        assert!(tail <= self.inputs());
        self.tail = tail;
    }

    /// Makes the float32 copies of the layers (for float32 evaluation).
    pub(crate) fn make_single(&mut self) {
        let mut single = vec![self.first.to_f32()];
        single.extend(self.layers[1..].iter().map(Layer::to_f32));
        self.single = Some(single);
    }

    /// Input width.
    pub fn inputs(&self) -> usize {
        self.in_mean.len()
    }

    /// Output width.
    pub fn outputs(&self) -> usize {
        self.layers.last().map_or(self.inputs(), |l| l.outputs)
    }

    fn widths(&self) -> Vec<usize> {
        let mut widths = vec![self.inputs()];
        widths.extend(self.layers.iter().map(|l| l.outputs));
        widths
    }

    /// The widest activation: the size of the `active` and `zeros` buffers the kernels use.
    pub fn widest(&self) -> usize {
        self.widths().into_iter().max().unwrap_or(0)
    }

    /// A record sized for this network (`with_grad`: room for [`Mlp::norm_gradient`]).
    pub fn record(&self, with_grad: bool) -> MlpRecord {
        self.record_t(with_grad)
    }

    pub(crate) fn record_t<T: Copy + Default>(&self, with_grad: bool) -> MlpRecord<T> {
        let widths = self.widths();
        MlpRecord {
            acts: widths.iter().map(|&w| vec![T::default(); w]).collect(),
            grad: if with_grad {
                widths.iter().map(|&w| vec![T::default(); w]).collect()
            } else {
                Vec::new()
            },
        }
    }

    /// The first layer's width (the size of a cache for [`Mlp::forward_cached`]).
    pub fn first_width(&self) -> usize {
        self.layers[0].outputs
    }

    /// A scratch sized for this network.
    pub fn scratch(&self) -> MlpScratch {
        MlpScratch {
            rec: self.record(true),
            active: vec![0; self.widest()],
            zeros: vec![0.0; self.widest()],
        }
    }

    /// Evaluates the network on `u`; the output stays in the scratch (see [`MlpScratch::output`]).
    pub fn forward(&self, u: &[f64], s: &mut MlpScratch) {
        self.forward_record(u, &mut s.rec, &mut s.active)
    }

    /// [`Mlp::forward`] into a record, with `active` (at least [`Mlp::widest`] long) as the
    /// kernels' index buffer.
    pub fn forward_record(&self, u: &[f64], rec: &mut MlpRecord, active: &mut [usize]) {
        self.forward_cached(u, rec, active, None)
    }

    /// [`Mlp::forward_record`] with a cache of the first layer's partial sum over the bias
    /// and the last [`Mlp::cached_tail`] inputs: `Some((cache, true))` reuses it (the caller
    /// vouches that those inputs and the weights are unchanged since it was filled),
    /// `Some((cache, false))` fills it first. The same bits as without a cache.
    pub fn forward_cached(
        &self,
        u: &[f64],
        rec: &mut MlpRecord,
        active: &mut [usize],
        cache: Option<(&mut [f64], bool)>,
    ) {
        self.forward_t(u, rec, active, cache)
    }

    pub(crate) fn forward_t<T: Element>(
        &self,
        u: &[f64],
        rec: &mut MlpRecord<T>,
        active: &mut [usize],
        cache: Option<(&mut [T], bool)>,
    ) {
        debug_assert_eq!(u.len(), self.inputs());
        let (first, rest) = T::layers(self);
        let head = self.inputs() - self.tail;
        for (z, &x) in rec.acts[0].iter_mut().zip(u) {
            *z = T::from_f64(x);
        }
        let (done, later) = rec.acts.split_at_mut(1);
        let (x, y) = (&mut done[0], &mut later[0]);
        let fill = |c: &mut [T], x: &mut [T], active: &mut [usize]| {
            c.copy_from_slice(&first.bias);
            let m = lanes::relu_index(&mut x[head..], false, head, active);
            lanes::accumulate(&first.w_t, x, &active[..m], c);
        };
        // the rest of the first layer starts from the cached partial sum where there is
        // one (no copy into y first: the same bits)
        let c = match cache {
            Some((c, ok)) => {
                if !ok {
                    fill(c, x, active);
                }
                Some(c)
            }
            None => {
                fill(y, x, active);
                None
            }
        };
        let m = lanes::relu_index(&mut x[..head], false, 0, active);
        match c {
            Some(c) => lanes::accumulate_from(&first.w_t, x, &active[..m], c, y),
            None => lanes::accumulate(&first.w_t, x, &active[..m], y),
        }
        // each layer's ReLU and the list of its non-zero outputs (the next layer's inputs)
        let mut m = if rest.is_empty() {
            0
        } else {
            lanes::relu_index(y, true, 0, active)
        };
        for (i, layer) in rest.iter().enumerate() {
            let (done, later) = rec.acts.split_at_mut(i + 2);
            let y = &mut later[0];
            lanes::accumulate_from(&layer.w_t, &done[i + 1], &active[..m], &layer.bias, y);
            if i + 1 < rest.len() {
                m = lanes::relu_index(y, true, 0, active);
            }
        }
    }

    /// [`Mlp::forward_t`] with its cache for [`lanes::ROWS`] states at once: each row's
    /// cached first-layer part filled where stale, then every layer's weights read once for
    /// all rows ([`lanes::accumulate_rows`]). Each row's record holds the bits `forward_t`
    /// gives that row (up to the sign of an exact zero).
    pub(crate) fn forward_rows_t<T: Element>(
        &self,
        us: [&[f64]; lanes::ROWS],
        mut recs: [&mut MlpRecord<T>; lanes::ROWS],
        caches: [(&mut [T], bool); lanes::ROWS],
        active: &mut [usize],
        union: &mut [usize],
    ) {
        let (first, rest) = T::layers(self);
        let head = self.inputs() - self.tail;
        for ((rec, u), (c, ok)) in recs.iter_mut().zip(us).zip(caches) {
            debug_assert_eq!(u.len(), self.inputs());
            for (z, &x) in rec.acts[0].iter_mut().zip(u) {
                *z = T::from_f64(x);
            }
            let (done, later) = rec.acts.split_at_mut(1);
            if !ok {
                c.copy_from_slice(&first.bias);
                let m = lanes::relu_index(&mut done[0][head..], false, head, active);
                lanes::accumulate(&first.w_t, &done[0], &active[..m], c);
            }
            later[0].copy_from_slice(c);
        }
        let layers = 1 + rest.len();
        for l in 0..layers {
            let (w_t, bias_of) = if l == 0 {
                (&first.w_t, None)
            } else {
                (&rest[l - 1].w_t, Some(&rest[l - 1].bias))
            };
            let (xs, mut ys) = split_layer(&mut recs, l);
            if let Some(bias) = bias_of {
                for y in ys.iter_mut() {
                    y.copy_from_slice(bias);
                }
            }
            let width = if l == 0 { head } else { xs[0].len() };
            let m = lanes::union_nonzero(&std::array::from_fn(|r| &xs[r][..width]), 0, union);
            lanes::accumulate_rows(w_t, &xs, &union[..m], ys.each_mut().map(|y| &mut **y));
            if l + 1 < layers {
                for y in ys {
                    lanes::relu_index(y, true, 0, active);
                }
            }
        }
    }

    /// Gradient of `|h|_e = sqrt(h.h + 1e-12)` of the last [`Mlp::forward`] output with respect
    /// to the raw inputs `u[start..start + out.len()]` (back-propagation through the ReLU masks
    /// and the input normalisation). Writes into `out`; returns `|h|_e`.
    pub fn norm_gradient(&self, s: &mut MlpScratch, start: usize, out: &mut [f64]) -> f64 {
        self.norm_gradient_record(&mut s.rec, &mut s.active, &s.zeros, start, out)
    }

    /// [`Mlp::norm_gradient`] on a record (made `with_grad`), with the kernels' buffers.
    pub fn norm_gradient_record(
        &self,
        s: &mut MlpRecord,
        active: &mut [usize],
        zeros: &[f64],
        start: usize,
        out: &mut [f64],
    ) -> f64 {
        let _ = zeros;
        self.norm_gradient_t(s, active, start, out)
    }

    pub(crate) fn norm_gradient_t<T: Element>(
        &self,
        s: &mut MlpRecord<T>,
        active: &mut [usize],
        start: usize,
        out: &mut [f64],
    ) -> f64 {
        let (first, rest) = T::layers(self);
        let nl = self.layers.len();
        let h = &s.acts[nl];
        let mut hh = T::ZERO;
        for &v in h.iter() {
            hh = hh + v * v;
        }
        let norm = (hh + T::from_f64(1e-12)).sqrt();
        for (g, &v) in s.grad[nl].iter_mut().zip(h.iter()) {
            *g = v / norm;
        }
        for i in (0..nl).rev() {
            let (below, above) = s.grad.split_at_mut(i + 1);
            // ReLU of layer i-1: the gradient passes where its output was positive (> 0, i.e.
            // non-zero); at the input, only the asked-for entries are computed.
            if i > 0 {
                let m = lanes::relu_index(&mut s.acts[i], false, 0, active);
                rest[i - 1].backward(&above[0], &mut below[i], &active[..m]);
            } else {
                for (k, a) in active[..out.len()].iter_mut().enumerate() {
                    *a = start + k;
                }
                first.backward(&above[0], &mut below[0], &active[..out.len()]);
            }
        }
        for (k, o) in out.iter_mut().enumerate() {
            *o = s.grad[0][start + k].to_f64();
        }
        norm.to_f64()
    }
}

impl MlpScratch {
    /// The output of the last forward pass.
    pub fn output(&self) -> &[f64] {
        self.rec.output()
    }
}

/// Layer `l`'s inputs and outputs in every row's record.
fn split_layer<'a, T>(
    recs: &'a mut [&mut MlpRecord<T>; lanes::ROWS],
    l: usize,
) -> ([&'a [T]; lanes::ROWS], [&'a mut [T]; lanes::ROWS]) {
    let mut xs: [&[T]; lanes::ROWS] = [&[]; lanes::ROWS];
    let mut ys: [&mut [T]; lanes::ROWS] = Default::default();
    for (r, rec) in recs.iter_mut().enumerate() {
        let (done, later) = rec.acts.split_at_mut(l + 1);
        xs[r] = &done[l];
        ys[r] = &mut later[0];
    }
    (xs, ys)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Mlp {
        // 2 -> 2 (ReLU) -> 1
        Mlp::new(
            vec![1.0, -1.0],
            vec![2.0, 0.5],
            vec![
                Layer::from_torch(&[1.0, 2.0, -3.0, 0.5], &[0.1, -0.2], 2, 2),
                Layer::from_torch(&[0.7, -1.1], &[0.3], 1, 2),
            ],
        )
    }

    #[test]
    fn forward_by_hand() {
        let m = tiny();
        let mut s = m.scratch();
        m.forward(&[3.0, 0.0], &mut s);
        // z0 = (1, 2); layer0 = (1 + 4 + 0.1, -3 + 1 - 0.2) = (5.1, -2.2) -> relu (5.1, 0)
        // out = 0.7 * 5.1 + 0.3 = 3.87
        assert!((s.output()[0] - 3.87).abs() < 1e-15);
    }

    #[test]
    fn norm_gradient_matches_finite_difference() {
        let m = tiny();
        let mut s = m.scratch();
        let u = [3.0, 0.2];
        m.forward(&u, &mut s);
        let mut g = [0.0; 2];
        m.norm_gradient(&mut s, 0, &mut g);
        for k in 0..2 {
            let h = 1e-6;
            let mut up = u;
            up[k] += h;
            let mut um = u;
            um[k] -= h;
            m.forward(&up, &mut s);
            let fp = s.output()[0].abs();
            m.forward(&um, &mut s);
            let fm = s.output()[0].abs();
            assert!(((fp - fm) / (2.0 * h) - g[k]).abs() < 1e-8, "{k}: {g:?}");
        }
    }
}
