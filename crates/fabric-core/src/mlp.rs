//! Multi-layer perceptrons with sizes fixed at construction (the RTNeural pattern): weights live
//! in an immutable [`Mlp`], activations in a preallocated [`MlpScratch`]; `forward` allocates
//! nothing.
//!
//! Semantics (spec: "Building blocks"): `z0 = (u - in_mean) / in_std`, `z_{i+1} = W_i z_i + b_i`,
//! ReLU after every layer but the last. Weights are stored transposed (inputs x outputs), so the
//! forward product is a sequence of contiguous axpy updates that the compiler vectorises
//! without reordering any sum (each output accumulates its inputs in index order).

use crate::kernels::{self, nonzero_indices};

/// One affine layer, weights stored transposed: `w_t[j * outputs + o] = W[o][j]`.
#[derive(Debug, Clone)]
pub struct Layer {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    pub(crate) w_t: Vec<f64>,
    pub(crate) bias: Vec<f64>,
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

    /// Replaces the weights (torch layout, outputs x inputs) and bias; sizes must match. The
    /// training engine's way to take each optimiser step's parameters.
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

    /// `y = W x + b`. Inputs that are exactly zero (half of them after a ReLU) are skipped:
    /// they add nothing. The rest go four at a time so that each output is loaded and stored
    /// once per four inputs while still accumulating its terms in input order.
    #[inline]
    fn forward(&self, x: &[f64], y: &mut [f64], active: &mut [usize]) {
        let m = nonzero_indices(x, active);
        kernels::affine(&self.w_t, self.outputs, x, &active[..m], &self.bias, y);
    }

    /// The weights in torch layout (outputs x inputs).
    pub fn weight_torch(&self, out: &mut [f64]) {
        for o in 0..self.outputs {
            for j in 0..self.inputs {
                out[o * self.inputs + j] = self.w_t[j * self.outputs + o];
            }
        }
    }

    /// `g_in[j] = (W^T g_out)[j]` for the inputs `j` in `active`, 0 elsewhere: dot products
    /// over the forward layout, so a layer's weights are stored (and cached) once. Callers
    /// list the inputs whose gradient is needed (a ReLU's active units, the state inputs).
    #[inline]
    pub(crate) fn backward(&self, g_out: &[f64], g_in: &mut [f64], active: &[usize]) {
        kernels::transposed_product(&self.w_t, self.outputs, g_out, active, g_in);
    }
}

/// An MLP with input normalisation.
#[derive(Debug, Clone)]
pub struct Mlp {
    /// Input normalisation mean.
    pub in_mean: Vec<f64>,
    /// Input normalisation scale (all > 0).
    pub in_std: Vec<f64>,
    /// Layers, input first.
    pub layers: Vec<Layer>,
}

/// What one evaluation of an [`Mlp`] leaves behind: `acts[0]` is the normalised input,
/// `acts[i + 1]` the output of layer i (after its ReLU, except for the last); the training
/// engine's reverse mode reads it.
#[derive(Debug, Clone)]
pub struct MlpRecord {
    pub(crate) acts: Vec<Vec<f64>>,
    /// After [`Mlp::norm_gradient`]: `grad[L]` = h / |h|_e, `grad[i]` (0 < i < L) the
    /// back-propagated vector at the output of layer i - 1 (after its ReLU mask), `grad[0]`
    /// the gradient with respect to the normalised input. Empty where not asked for.
    pub(crate) grad: Vec<Vec<f64>>,
}

impl MlpRecord {
    /// The output of the last forward pass.
    pub fn output(&self) -> &[f64] {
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

impl Mlp {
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
        let widths = self.widths();
        MlpRecord {
            acts: widths.iter().map(|&w| vec![0.0; w]).collect(),
            grad: if with_grad {
                widths.iter().map(|&w| vec![0.0; w]).collect()
            } else {
                Vec::new()
            },
        }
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
        debug_assert_eq!(u.len(), self.inputs());
        for ((z, &x), (&m, &sd)) in rec.acts[0]
            .iter_mut()
            .zip(u)
            .zip(self.in_mean.iter().zip(&self.in_std))
        {
            *z = (x - m) / sd;
        }
        let last = self.layers.len().saturating_sub(1);
        for (i, layer) in self.layers.iter().enumerate() {
            let (done, rest) = rec.acts.split_at_mut(i + 1);
            let y = &mut rest[0];
            layer.forward(&done[i], y, active);
            if i < last {
                for v in y.iter_mut() {
                    *v = v.max(0.0);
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
        let nl = self.layers.len();
        let h = &s.acts[nl];
        let norm = (h.iter().map(|v| v * v).sum::<f64>() + 1e-12).sqrt();
        for (g, &v) in s.grad[nl].iter_mut().zip(h.iter()) {
            *g = v / norm;
        }
        let _ = zeros;
        for i in (0..nl).rev() {
            let (below, above) = s.grad.split_at_mut(i + 1);
            // ReLU of layer i-1: the gradient passes where its output was positive (> 0, i.e.
            // non-zero); at the input, only the asked-for entries are computed.
            let m = if i > 0 {
                nonzero_indices(&s.acts[i], active)
            } else {
                for (k, a) in active[..out.len()].iter_mut().enumerate() {
                    *a = start + k;
                }
                out.len()
            };
            self.layers[i].backward(&above[0], &mut below[i], &active[..m]);
        }
        for (k, o) in out.iter_mut().enumerate() {
            *o = s.grad[0][start + k] / self.in_std[start + k];
        }
        norm
    }
}

impl MlpScratch {
    /// The output of the last forward pass.
    pub fn output(&self) -> &[f64] {
        self.rec.output()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> Mlp {
        // 2 -> 2 (ReLU) -> 1
        Mlp {
            in_mean: vec![1.0, -1.0],
            in_std: vec![2.0, 0.5],
            layers: vec![
                Layer::from_torch(&[1.0, 2.0, -3.0, 0.5], &[0.1, -0.2], 2, 2),
                Layer::from_torch(&[0.7, -1.1], &[0.3], 1, 2),
            ],
        }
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
