//! Multi-layer perceptrons with sizes fixed at construction (the RTNeural pattern): weights live
//! in an immutable [`Mlp`], activations in a preallocated [`MlpScratch`]; `forward` allocates
//! nothing.
//!
//! Semantics (spec: "Building blocks"): `z0 = (u - in_mean) / in_std`, `z_{i+1} = W_i z_i + b_i`,
//! ReLU after every layer but the last. Weights are stored transposed (inputs x outputs), so the
//! forward product is a sequence of contiguous axpy updates that the compiler vectorises
//! without reordering any sum (each output accumulates its inputs in index order).

/// One affine layer, weights stored transposed: `w_t[j * outputs + o] = W[o][j]`.
#[derive(Debug, Clone)]
pub struct Layer {
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
    w_t: Vec<f64>,
    bias: Vec<f64>,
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
        Layer { inputs, outputs, w_t, bias: bias.to_vec() }
    }

    #[inline]
    fn forward(&self, x: &[f64], y: &mut [f64]) {
        y.copy_from_slice(&self.bias);
        for (j, &xj) in x.iter().enumerate() {
            let row = &self.w_t[j * self.outputs..(j + 1) * self.outputs];
            for (yo, &w) in y.iter_mut().zip(row) {
                *yo += w * xj;
            }
        }
    }

    /// `g_in = W^T g_out`.
    #[inline]
    fn backward(&self, g_out: &[f64], g_in: &mut [f64]) {
        for (j, gi) in g_in.iter_mut().enumerate() {
            let row = &self.w_t[j * self.outputs..(j + 1) * self.outputs];
            let mut acc = 0.0;
            for (&w, &g) in row.iter().zip(g_out) {
                acc += w * g;
            }
            *gi = acc;
        }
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

/// Activations of one [`Mlp`]: `acts[0]` is the normalised input, `acts[i + 1]` the output of
/// layer i (after its ReLU, except for the last).
#[derive(Debug, Clone)]
pub struct MlpScratch {
    acts: Vec<Vec<f64>>,
    grad: Vec<Vec<f64>>,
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

    /// A scratch sized for this network.
    pub fn scratch(&self) -> MlpScratch {
        let mut widths = vec![self.inputs()];
        widths.extend(self.layers.iter().map(|l| l.outputs));
        MlpScratch {
            acts: widths.iter().map(|&w| vec![0.0; w]).collect(),
            grad: widths.iter().map(|&w| vec![0.0; w]).collect(),
        }
    }

    /// Evaluates the network on `u`; the output stays in the scratch (see [`MlpScratch::output`]).
    pub fn forward(&self, u: &[f64], s: &mut MlpScratch) {
        debug_assert_eq!(u.len(), self.inputs());
        for ((z, &x), (&m, &sd)) in s.acts[0].iter_mut().zip(u).zip(self.in_mean.iter().zip(&self.in_std)) {
            *z = (x - m) / sd;
        }
        let last = self.layers.len().saturating_sub(1);
        for (i, layer) in self.layers.iter().enumerate() {
            let (done, rest) = s.acts.split_at_mut(i + 1);
            let y = &mut rest[0];
            layer.forward(&done[i], y);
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
        let nl = self.layers.len();
        let h = &s.acts[nl];
        let norm = (h.iter().map(|v| v * v).sum::<f64>() + 1e-12).sqrt();
        for (g, &v) in s.grad[nl].iter_mut().zip(h.iter()) {
            *g = v / norm;
        }
        for i in (0..nl).rev() {
            let (below, above) = s.grad.split_at_mut(i + 1);
            self.layers[i].backward(&above[0], &mut below[i]);
            if i > 0 {
                // ReLU of layer i-1: gradient passes where its output was positive.
                for (g, &a) in below[i].iter_mut().zip(&s.acts[i]) {
                    if a <= 0.0 {
                        *g = 0.0;
                    }
                }
            }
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
        self.acts.last().map_or(&[], |v| v.as_slice())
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
