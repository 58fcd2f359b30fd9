//! Reverse mode of the MLP (training engine): the gradient of a scalar with respect to a
//! network's parameters and inputs, from the activations its forward pass left in an
//! [`MlpRecord`], and the reverse mode of [`Mlp::norm_gradient`] (a second derivative, needed
//! because the NGF potential is the gradient of `|h_task|_e`).
//!
//! Gradient layout (one network's slice of a flat gradient vector): for each layer, the weight
//! gradient *transposed* (inputs x outputs, like the forward weights `w_t`), then the bias
//! gradient. ReLU masks are constants (the derivative of ReLU at 0 is taken as 0, as torch
//! does).
//!
//! Weight gradients `dW += d x^T` are either added at once (a scratch without row capacity)
//! or, over a rollout, recorded as rows `(x, d)` and added by one matrix product per layer at
//! [`Mlp::flush_gradient`]: the per-step work then touches only the network's weights, not a
//! gradient buffer as large as they are, and the product runs at matrix-multiply speed.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

use crate::kernels::{self, nonzero_indices};
use crate::lanes;
use crate::mlp::{Mlp, MlpRecord};

/// Recorded `(input, output adjoint)` rows of one layer.
#[derive(Debug, Clone)]
struct LayerRows {
    x: Vec<f64>,
    d: Vec<f64>,
    count: usize,
    capacity: usize,
}

/// Adjoints of one network's activations (sizes fixed at construction).
#[derive(Debug, Clone)]
pub struct MlpGradScratch {
    /// `d[i]`: adjoint of `acts[i]` (backward) or of `grad[i]` (norm-gradient backward).
    d: Vec<Vec<f64>>,
    active: Vec<usize>,
    /// The normalised input `(u - in_mean) / in_std` (the record keeps the raw one).
    z0: Vec<f64>,
    rows: Vec<LayerRows>,
}

impl Mlp {
    /// Number of parameters (weights and biases), the length of this network's gradient.
    pub fn parameter_count(&self) -> usize {
        self.layers
            .iter()
            .map(|l| l.inputs * l.outputs + l.outputs)
            .sum()
    }

    /// A gradient scratch sized for this network that adds weight gradients at once.
    pub fn grad_scratch(&self) -> MlpGradScratch {
        self.grad_scratch_batched(0)
    }

    /// A gradient scratch that records up to `rows` weight-gradient rows per layer before
    /// they must be flushed ([`Mlp::flush_gradient`]; a full buffer flushes itself).
    pub fn grad_scratch_batched(&self, rows: usize) -> MlpGradScratch {
        let mut widths = vec![self.inputs()];
        widths.extend(self.layers.iter().map(|l| l.outputs));
        let widest = widths.iter().copied().max().unwrap_or(0);
        MlpGradScratch {
            d: widths.iter().map(|&w| vec![0.0; w]).collect(),
            active: vec![0; widest],
            z0: vec![0.0; self.inputs()],
            rows: self
                .layers
                .iter()
                .map(|l| LayerRows {
                    x: vec![0.0; rows * l.inputs],
                    d: vec![0.0; rows * l.outputs],
                    count: 0,
                    capacity: rows,
                })
                .collect(),
        }
    }

    /// Adds the recorded weight-gradient rows of every layer to `g` (this network's slice).
    pub fn flush_gradient(&self, g: &mut [f64], b: &mut MlpGradScratch) {
        let mut off = 0;
        for (l, layer) in self.layers.iter().enumerate() {
            let (i, o) = (layer.inputs, layer.outputs);
            flush_rows(&mut b.rows[l], &mut g[off..off + i * o], i, o);
            off += i * o + o;
        }
    }

    /// Back-propagates `out_grad` (the adjoint of the output of the forward pass held in `s`):
    /// adds the parameter gradients to `g` (this network's slice, see the module doc) and
    /// writes the adjoint of the first `u_grad.len()` raw inputs `u` into `u_grad` (inputs
    /// after those, such as the task features, get none).
    pub fn backward(
        &self,
        s: &MlpRecord,
        out_grad: &[f64],
        g: &mut [f64],
        u_grad: &mut [f64],
        b: &mut MlpGradScratch,
    ) {
        let nl = self.layers.len();
        b.d[nl].copy_from_slice(out_grad);
        let mut end = g.len();
        for l in (0..nl).rev() {
            let layer = &self.layers[l];
            let (i, o) = (layer.inputs, layer.outputs);
            let (gw, gb) = g[end - i * o - o..end].split_at_mut(i * o);
            end -= i * o + o;
            let (below, above) = b.d.split_at_mut(l + 1);
            let delta = &above[0];
            for (gv, &dv) in gb.iter_mut().zip(delta.iter()) {
                *gv += dv;
            }
            let x = if l == 0 {
                for ((z, &u), (&m, &sd)) in
                    b.z0.iter_mut()
                        .zip(&s.acts[0])
                        .zip(self.in_mean.iter().zip(&self.in_std))
                {
                    *z = (u - m) / sd;
                }
                &b.z0
            } else {
                &s.acts[l]
            };
            weight_gradient(&mut b.rows[l], gw, x, delta, &mut b.active);
            // adjoint of this layer's input, W^T delta: below a ReLU only its active units
            // get one; at the input only the first u_grad.len() (the callers' state inputs).
            let m = if l > 0 {
                nonzero_indices(&s.acts[l], &mut b.active)
            } else {
                for (k, a) in b.active[..u_grad.len()].iter_mut().enumerate() {
                    *a = k;
                }
                u_grad.len()
            };
            layer.backward(delta, &mut below[l], &b.active[..m]);
        }
        for ((ug, &dv), &sd) in u_grad.iter_mut().zip(&b.d[0]).zip(&self.in_std) {
            *ug = dv / sd;
        }
    }

    /// Reverse mode of [`Mlp::norm_gradient`] (whose results must still be in `s`): given
    /// `g_bar`, the adjoint of the norm gradient with respect to `u[start..start + g_bar.len()]`,
    /// adds the parameter gradients to `g` and the adjoint of the network output to `h_grad`.
    ///
    /// The norm gradient is the linear chain `grad[i] = mask_i (W_i^T grad[i + 1])` applied to
    /// `grad[L] = h / |h|_e`; this walks it in the other direction (input to output).
    pub fn norm_gradient_backward(
        &self,
        s: &MlpRecord,
        start: usize,
        g_bar: &[f64],
        g: &mut [f64],
        h_grad: &mut [f64],
        b: &mut MlpGradScratch,
    ) {
        let nl = self.layers.len();
        b.d[0].fill(0.0);
        for (k, &gb) in g_bar.iter().enumerate() {
            b.d[0][start + k] = gb / self.in_std[start + k];
        }
        let mut off = 0;
        for l in 0..nl {
            let layer = &self.layers[l];
            let (i, o) = (layer.inputs, layer.outputs);
            let gw = &mut g[off..off + i * o];
            off += i * o + o;
            let (below, above) = b.d.split_at_mut(l + 1);
            let xi = &mut below[l];
            if l > 0 {
                for (v, &a) in xi.iter_mut().zip(&s.acts[l]) {
                    if a <= 0.0 {
                        *v = 0.0;
                    }
                }
            }
            weight_gradient(&mut b.rows[l], gw, xi, &s.grad[l + 1], &mut b.active);
            let m = nonzero_indices(xi, &mut b.active);
            above[0].fill(0.0);
            lanes::accumulate(&layer.w_t, xi, &b.active[..m], &mut above[0]);
        }
        // grad[L] = h / N with N = sqrt(h.h + 1e-12): d/dh = (I - v v^T) / N
        let h = &s.acts[nl];
        let norm = (h.iter().map(|v| v * v).sum::<f64>() + 1e-12).sqrt();
        let v = &s.grad[nl];
        let zeta = &b.d[nl];
        let vz: f64 = v.iter().zip(zeta).map(|(a, c)| a * c).sum();
        for ((hg, &z), &vv) in h_grad.iter_mut().zip(zeta).zip(v) {
            *hg += (z - vv * vz) / norm;
        }
    }
}

/// `gw += d x^T` (gw transposed, inputs x outputs): at once, or recorded as a row.
fn weight_gradient(
    rows: &mut LayerRows,
    gw: &mut [f64],
    x: &[f64],
    d: &[f64],
    active: &mut [usize],
) {
    let (i, o) = (x.len(), d.len());
    if rows.capacity == 0 {
        let m = nonzero_indices(x, active);
        kernels::outer_accumulate(gw, o, x, &active[..m], d);
        return;
    }
    if rows.count == rows.capacity {
        flush_rows(rows, gw, i, o);
    }
    let c = rows.count;
    rows.x[c * i..(c + 1) * i].copy_from_slice(x);
    rows.d[c * o..(c + 1) * o].copy_from_slice(d);
    rows.count += 1;
}

/// `gw += sum_r d_r x_r^T` over the recorded rows, as one product: with `gw` read as the
/// column-major outputs x inputs matrix `G`, `G += D X^T` where `D` (outputs x rows) and
/// `X` (inputs x rows) are the recorded rows. Sequential, so the same inputs give the same
/// bits (faer's kernels depend only on the CPU and the sizes).
fn flush_rows(rows: &mut LayerRows, gw: &mut [f64], i: usize, o: usize) {
    let c = rows.count;
    if c == 0 {
        return;
    }
    let d = MatRef::from_column_major_slice(&rows.d[..c * o], o, c);
    let x = MatRef::from_column_major_slice(&rows.x[..c * i], i, c);
    let g = MatMut::from_column_major_slice_mut(gw, o, i);
    matmul(g, Accum::Add, d, x.transpose(), 1.0, Par::Seq);
    rows.count = 0;
}

/// Copies a network's gradient from the internal layout (weights transposed) to torch's
/// (`layers.{i}.weight` outputs x inputs, then `layers.{i}.bias`), the layout of the file.
pub fn gradient_to_torch_layout(mlp: &Mlp, internal: &[f64], torch: &mut [f64]) {
    let mut off = 0;
    for layer in &mlp.layers {
        let (i, o) = (layer.inputs, layer.outputs);
        for r in 0..o {
            for c in 0..i {
                torch[off + r * i + c] = internal[off + c * o + r];
            }
        }
        torch[off + i * o..off + i * o + o]
            .copy_from_slice(&internal[off + i * o..off + i * o + o]);
        off += i * o + o;
    }
}

#[cfg(test)]
mod tests {
    use crate::mlp::{Layer, Mlp};

    fn net() -> Mlp {
        // 3 -> 4 (ReLU) -> 3 (ReLU) -> 2
        let w0: Vec<f64> = (0..12)
            .map(|i| ((i * 37) % 11) as f64 / 5.0 - 1.0)
            .collect();
        let w1: Vec<f64> = (0..12)
            .map(|i| ((i * 53) % 13) as f64 / 6.0 - 1.0)
            .collect();
        let w2: Vec<f64> = (0..6).map(|i| ((i * 29) % 7) as f64 / 3.0 - 1.0).collect();
        Mlp::new(
            vec![0.1, -0.2, 0.3],
            vec![1.5, 0.7, 2.0],
            vec![
                Layer::from_torch(&w0, &[0.1, -0.1, 0.2, 0.05], 4, 3),
                Layer::from_torch(&w1, &[0.0, 0.3, -0.2], 3, 4),
                Layer::from_torch(&w2, &[0.1, 0.2], 2, 3),
            ],
        )
    }

    /// f(u, theta) = c . h(u) + e . grad_u |h|_e: its gradient by the two backward passes
    /// against central differences in u and in every parameter.
    #[test]
    fn backward_and_norm_gradient_backward_match_finite_differences() {
        let base = net();
        let u = [0.4, -0.3, 0.9];
        let c = [0.7, -1.3];
        let e = [0.5, -0.25, 1.0];
        let f = |m: &Mlp, u: &[f64]| {
            let mut s = m.scratch();
            m.forward(u, &mut s);
            let mut gr = [0.0; 3];
            m.norm_gradient(&mut s, 0, &mut gr);
            c.iter().zip(s.output()).map(|(a, b)| a * b).sum::<f64>()
                + e.iter().zip(&gr).map(|(a, b)| a * b).sum::<f64>()
        };
        let mut s = base.scratch();
        base.forward(&u, &mut s);
        let mut gr = [0.0; 3];
        base.norm_gradient(&mut s, 0, &mut gr);
        let mut b = base.grad_scratch();
        let mut g = vec![0.0; base.parameter_count()];
        let mut hbar = c.to_vec();
        base.norm_gradient_backward(&s.rec, 0, &e, &mut g, &mut hbar, &mut b);
        let mut ubar = [0.0; 3];
        base.backward(&s.rec, &hbar, &mut g, &mut ubar, &mut b);
        // the batched weight gradients (rows, one product at the flush) agree to rounding
        let mut bb = base.grad_scratch_batched(1);
        let mut gb = vec![0.0; g.len()];
        let mut hb2 = c.to_vec();
        base.norm_gradient_backward(&s.rec, 0, &e, &mut gb, &mut hb2, &mut bb);
        base.backward(&s.rec, &hb2, &mut gb, &mut [0.0; 3], &mut bb);
        base.flush_gradient(&mut gb, &mut bb);
        for (a, b) in g.iter().zip(&gb) {
            assert!((a - b).abs() < 1e-14 * (1.0 + a.abs()), "{a} vs {b}");
        }
        let h = 1e-6;
        for k in 0..3 {
            let (mut up, mut um) = (u, u);
            up[k] += h;
            um[k] -= h;
            let fd = (f(&base, &up) - f(&base, &um)) / (2.0 * h);
            assert!((fd - ubar[k]).abs() < 1e-7, "u[{k}]: {fd} vs {}", ubar[k]);
        }
        let mut torch = vec![0.0; g.len()];
        super::gradient_to_torch_layout(&base, &g, &mut torch);
        let mut off = 0;
        for l in 0..base.layers.len() {
            let (i, o) = (base.layers[l].inputs, base.layers[l].outputs);
            for idx in 0..i * o + o {
                let perturbed = |delta: f64| {
                    let mut m = base.clone();
                    let mut w = vec![0.0; i * o];
                    m.layers[l].weight_torch(&mut w);
                    let mut bias = m.layers[l].bias.clone();
                    if idx < i * o {
                        w[idx] += delta;
                    } else {
                        bias[idx - i * o] += delta;
                    }
                    m.set_layer(l, &w, &bias);
                    f(&m, &u)
                };
                let fd = (perturbed(h) - perturbed(-h)) / (2.0 * h);
                let got = torch[off + idx];
                assert!(
                    (fd - got).abs() < 1e-7,
                    "layer {l} param {idx}: {fd} vs {got}"
                );
            }
            off += i * o + o;
        }
    }
}
