//! Reverse mode of Algorithm 1 (training engine): given the adjoint of one acceleration
//! `qdd(q, qd, p)`, the adjoints of `q`, `qd` and of every network parameter.
//!
//! It reads the intermediates that [`Policy::evaluate`] left in its [`PolicyTape`] (the
//! forward pass is the runtime's own, not a copy): network activations, the metrics and their
//! factors, the factorised `Mt` and the two solutions. Every derivative is exact:
//!
//! * solve: `X = Mt^-1 F` gives `F_bar = Mt^-1 X_bar` (the same factor) and
//!   `Mt_bar = -F_bar X^T`;
//! * pullback: `Mt = c J1^T M1 J1 + M2` (c = 2 for NGF, whose potential metric is `Mt_1`),
//!   `ft = J1^T M1 v + M2 a2`, `ft_f = J1^T M1 v_f`;
//! * metrics: `M = L L^T` gives `L_bar = (M_bar + M_bar^T) L`; softplus' derivative is the
//!   logistic function;
//! * the potential `g = d |h_task|_e / d x1` by [`Mlp::norm_gradient_backward`];
//! * the task map by [`PointChain::backward`] (palm) and the constant hand rows.

use nalgebra::Vector3;

use crate::dense;
use crate::kernels::padded;
use crate::kinematics_grad::PointChainScratch;
use crate::metric::tril_len;
use crate::mlp_grad::MlpGradScratch;
use crate::policy::{dot, matvec, Policy, PolicyTape};
use crate::policy_file::{Network, PolicyKind};

/// Where each network's parameters sit in a flat parameter (or gradient) vector: the kind's
/// networks in file order, per layer `weight` (outputs x inputs) then `bias`.
#[derive(Debug, Clone)]
pub struct ParameterLayout {
    /// Start of each network's slice, in the kind's network order.
    pub offsets: Vec<usize>,
    /// Total number of parameters.
    pub len: usize,
}

impl ParameterLayout {
    /// The layout of `policy`'s networks.
    pub fn of(policy: &Policy) -> Self {
        let mut offsets = Vec::new();
        let mut len = 0;
        for &which in policy.networks() {
            offsets.push(len);
            len += policy.net(which).parameter_count();
        }
        ParameterLayout { offsets, len }
    }

    /// The slice range of network `which`.
    pub fn range(&self, which: Network) -> std::ops::Range<usize> {
        let slot = which.slot();
        let end = self.offsets.get(slot + 1).copied().unwrap_or(self.len);
        self.offsets[slot]..end
    }
}

/// Every buffer of one reverse step (allocated once; the step allocates nothing).
pub struct PolicyGradScratch {
    nets: Vec<MlpGradScratch>,
    chain: PointChainScratch,
    /// Input adjoints per network (its input width).
    u_bar: Vec<Vec<f64>>,
    x1_bar: Vec<f64>,
    xd1_bar: Vec<f64>,
    jd1_bar: Vec<f64>,
    j1_bar: Vec<f64>,
    raw1_bar: Vec<f64>,
    raw2_bar: Vec<f64>,
    /// `[X_bar | ...]` then, solved in place, `F_bar`, column-major n x 2.
    f_bar: Vec<f64>,
    w_bar: Vec<f64>,
    wf_bar: Vec<f64>,
    y0: Vec<f64>,
    y1: Vec<f64>,
    z0: Vec<f64>,
    z1: Vec<f64>,
    v1: Vec<f64>,
    vf1: Vec<f64>,
    v_bar: Vec<f64>,
    vf_bar: Vec<f64>,
    a2: Vec<f64>,
    a2_x0: Vec<f64>,
    neg_x1: Vec<f64>,
    a2_bar: Vec<f64>,
    lt_u: Vec<f64>,
    h_bar: Vec<f64>,
    /// The two right-hand sides of the adjoint solve, padded.
    fb: [Vec<f64>; 2],
}

impl Policy {
    /// A scratch for [`Policy::acceleration_backward`] that adds weight gradients at once.
    /// Errors where the engine cannot differentiate this robot's task map (a prismatic joint
    /// on the palm's path).
    pub fn grad_scratch(&self) -> Result<PolicyGradScratch, String> {
        self.grad_scratch_for(0)
    }

    /// A scratch that records the weight gradients of up to `steps` reverse steps and adds
    /// them at [`Policy::flush_gradient`] (one matrix product per layer).
    pub fn grad_scratch_for(&self, steps: usize) -> Result<PolicyGradScratch, String> {
        let (n, d1) = (self.n, self.d1);
        if self.file.kind != PolicyKind::Nn {
            self.palm_chain.check_revolute(&self.model)?;
        }
        let chain = self.palm_chain.scratch();
        Ok(PolicyGradScratch {
            // h_task records two rows per step (its potential is a second derivative)
            nets: self
                .networks()
                .iter()
                .map(|&x| {
                    let twice = x == Network::HTask;
                    self.net(x)
                        .grad_scratch_batched(if twice { 2 * steps } else { steps })
                })
                .collect(),
            chain,
            u_bar: self
                .networks()
                .iter()
                .map(|&x| vec![0.0; self.net(x).inputs()])
                .collect(),
            x1_bar: vec![0.0; d1],
            xd1_bar: vec![0.0; d1],
            jd1_bar: vec![0.0; d1],
            j1_bar: vec![0.0; d1 * n],
            raw1_bar: vec![0.0; tril_len(d1)],
            raw2_bar: vec![0.0; tril_len(n)],
            f_bar: vec![0.0; 2 * n],
            w_bar: vec![0.0; d1],
            wf_bar: vec![0.0; d1],
            y0: vec![0.0; d1],
            y1: vec![0.0; d1],
            z0: vec![0.0; d1],
            z1: vec![0.0; d1],
            v1: vec![0.0; d1],
            vf1: vec![0.0; d1],
            v_bar: vec![0.0; d1],
            vf_bar: vec![0.0; d1],
            a2: vec![0.0; n],
            a2_x0: vec![0.0; n],
            neg_x1: vec![0.0; n],
            a2_bar: vec![0.0; n],
            lt_u: vec![0.0; 4 * n.max(d1)],
            h_bar: vec![0.0; d1.max(n)],
            fb: [vec![0.0; padded(n)], vec![0.0; padded(n)]],
        })
    }

    /// Adds the weight-gradient rows recorded in `s` to `grad`.
    pub fn flush_gradient(
        &self,
        layout: &ParameterLayout,
        grad: &mut [f64],
        s: &mut PolicyGradScratch,
    ) {
        for &which in self.networks() {
            self.net(which)
                .flush_gradient(&mut grad[layout.range(which)], &mut s.nets[which.slot()]);
        }
    }

    /// Reverse mode of the [`Policy::evaluate`] at `(q, qd)` whose intermediates are in `d`: given `a_bar`, the adjoint of `qdd`, *writes* the adjoints of `q` and `qd`
    /// into `q_bar`, `qd_bar` and *adds* the parameter gradient to `grad` (laid out by
    /// [`ParameterLayout`], weights transposed as in [`crate::mlp_grad`]). Allocation-free.
    #[allow(clippy::too_many_arguments)]
    pub fn acceleration_backward(
        &self,
        d: &PolicyTape,
        q: &[f64],
        qd: &[f64],
        a_bar: &[f64],
        layout: &ParameterLayout,
        grad: &mut [f64],
        q_bar: &mut [f64],
        qd_bar: &mut [f64],
        s: &mut PolicyGradScratch,
    ) {
        let n = self.n;
        q_bar.fill(0.0);
        qd_bar.fill(0.0);
        if self.file.kind == PolicyKind::Nn {
            let x = Network::Accel;
            let u = &mut s.u_bar[x.slot()][..2 * n];
            self.net(x).backward(
                d.net(x),
                a_bar,
                &mut grad[layout.range(x)],
                u,
                &mut s.nets[x.slot()],
            );
            q_bar.copy_from_slice(&u[..n]);
            qd_bar.copy_from_slice(&u[n..2 * n]);
            return;
        }
        self.fabric_backward(d, q, qd, a_bar, layout, grad, q_bar, qd_bar, s);
    }

    #[allow(clippy::too_many_arguments)]
    fn fabric_backward(
        &self,
        d: &PolicyTape,
        q: &[f64],
        qd: &[f64],
        a_bar: &[f64],
        layout: &ParameterLayout,
        grad: &mut [f64],
        q_bar: &mut [f64],
        qd_bar: &mut [f64],
        s: &mut PolicyGradScratch,
    ) {
        let _ = q;
        let (n, d1, k) = (self.n, self.d1, self.k);
        let ngf = self.file.kind.is_ngf();
        // ngf_energy: the forcing is J1^T g (below), not Mt^-1 ft_f, whose branch is zero
        let plain_forcing = self.file.kind == PolicyKind::NgfEnergy;
        let (x0, x1) = d.rhs.split_at(n);
        let qq = dot(qd, qd);

        // qdd = -P_e a_geo - a_f - b qd (NGF) or -a (RMP): adjoints of the two solutions.
        if ngf {
            let moving = qq > 1e-12;
            let c = dot(a_bar, qd);
            let b = d.damping;
            for i in 0..n {
                s.f_bar[i] = -a_bar[i] + if moving { qd[i] * c / qq } else { 0.0 };
                s.f_bar[n + i] = if plain_forcing { 0.0 } else { -a_bar[i] };
                qd_bar[i] -= b * a_bar[i];
            }
            if moving {
                let proj = dot(qd, x0) / qq;
                for i in 0..n {
                    qd_bar[i] += a_bar[i] * proj + c * (x0[i] - 2.0 * proj * qd[i]) / qq;
                }
            }
            // b = softplus(raw): d b / d raw = logistic(raw)
            let x = Network::Damping;
            let raw = d.net(x).output()[0];
            let raw_bar = -c / (1.0 + (-raw).exp());
            let u = &mut s.u_bar[x.slot()][..2 * n];
            self.net(x).backward(
                d.net(x),
                &[raw_bar],
                &mut grad[layout.range(x)],
                u,
                &mut s.nets[x.slot()],
            );
            for i in 0..n {
                q_bar[i] += u[i];
                qd_bar[i] += u[n + i];
            }
        } else {
            for i in 0..n {
                s.f_bar[i] = -a_bar[i];
                s.f_bar[n + i] = 0.0;
            }
        }

        // Solve: F_bar = Mt^-1 X_bar (same factor), Mt_bar = -(F_bar_0 X_0^T + F_bar_1 X_1^T).
        {
            let [b0, b1] = &mut s.fb;
            b0[..n].copy_from_slice(&s.f_bar[..n]);
            b1[..n].copy_from_slice(&s.f_bar[n..]);
            dense::solve2(&d.mt, &d.mt_t, &d.mt_inv, n, b0, b1);
            s.f_bar[..n].copy_from_slice(&b0[..n]);
            s.f_bar[n..].copy_from_slice(&b1[..n]);
        }
        let (ft_bar, ftf_bar) = s.f_bar.split_at(n);

        // Mt_bar = -(F_bar_0 X_0^T + F_bar_1 X_1^T) has rank 2, and so has every adjoint
        // below it: nothing n x n is formed. With c the pullback's scale:
        //   ft = J1^T w + M2 a2, ft_f = J1^T w_f, w = M1 v, w_f = M1 v_f,
        //   Mt = c J1^T M1 J1 + M2;
        //   M2_bar = F_bar_0 a2^T + Mt_bar = F_bar_0 (a2 - X_0)^T - F_bar_1 X_1^T,
        //   M1_bar = w_bar v^T + w_f_bar v_f^T + c J1 Mt_bar J1^T
        //          = w_bar (v - c J1 X_0)^T + w_f_bar (v_f - c J1 X_1)^T,
        //   J1_bar = w ft_bar^T + w_f ftf_bar^T + c M1 J1 (Mt_bar + Mt_bar^T),
        // with w_bar = J1 F_bar_0, w_f_bar = J1 F_bar_1, and M1 J1 F_bar_k = M1 w(_f)_bar.
        let j1 = &d.j1;
        let scale = if ngf { 2.0 } else { 1.0 };
        for r in 0..d1 {
            let row = &j1[r * n..(r + 1) * n];
            s.w_bar[r] = dot(row, ft_bar);
            s.wf_bar[r] = if ngf { dot(row, ftf_bar) } else { 0.0 };
            s.y0[r] = dot(row, x0);
            s.y1[r] = if ngf { dot(row, x1) } else { 0.0 };
        }
        let speed1 = dot(&d.xd1, &d.xd1);
        // NGF: the geometry h1 (pi1 = h1 |xd1|^2); RMP: the task acceleration a1
        let h1 = d
            .net(if ngf { Network::HTask } else { Network::ATask })
            .output();
        let vf = &d.grad; // NGF: g + Jd1 qd (unused for RMP)
        for r in 0..d1 {
            let v = if ngf { h1[r] * speed1 } else { h1[r] } + d.jd1[r];
            s.v1[r] = v - scale * s.y0[r];
            s.vf1[r] = if ngf { vf[r] - scale * s.y1[r] } else { 0.0 };
        }
        let s1 = padded(d1);
        matvec(&d.m1, s1, &s.w_bar, &mut s.v_bar);
        matvec(&d.m1, s1, &s.wf_bar, &mut s.vf_bar);
        matvec(&d.m1, s1, &s.y0, &mut s.z0);
        matvec(&d.m1, s1, &s.y1, &mut s.z1);
        for r in 0..d1 {
            let (wr, wfr) = (d.w[r], if ngf { d.wf[r] } else { 0.0 });
            let (a, b) = (-scale * s.v_bar[r], -scale * s.z0[r]);
            let (c, e) = (-scale * s.vf_bar[r], -scale * s.z1[r]);
            let row = &mut s.j1_bar[r * n..(r + 1) * n];
            for i in 0..n {
                row[i] = wr * ft_bar[i]
                    + wfr * ftf_bar[i]
                    + a * x0[i]
                    + b * ft_bar[i]
                    + c * x1[i]
                    + e * ftf_bar[i];
            }
        }
        for r in 0..d1 {
            s.jd1_bar[r] = s.v_bar[r] + s.vf_bar[r];
        }
        let a2_net = d
            .net(if ngf {
                Network::HConfig
            } else {
                Network::AConfig
            })
            .output();
        for i in 0..n {
            s.a2[i] = if ngf { a2_net[i] * qq } else { a2_net[i] };
            s.a2_x0[i] = s.a2[i] - x0[i];
            s.neg_x1[i] = -x1[i];
        }
        // a2_bar = M2 ft_bar = L2 (L2^T ft_bar), from the factor the tape keeps
        lower_times_upper(&d.l2, n, ft_bar, &mut s.lt_u[..n], &mut s.a2_bar);

        // Metrics -> raw network outputs -> the metric networks.
        s.x1_bar.fill(0.0);
        s.xd1_bar.fill(0.0);
        raw_adjoint_rank2(
            [(&s.w_bar, &s.v1), (&s.wf_bar, &s.vf1)],
            &d.l1,
            d.net(Network::MetricTask).output(),
            d1,
            &mut s.raw1_bar,
            &mut s.lt_u,
        );
        {
            let x = Network::MetricTask;
            let u = &mut s.u_bar[x.slot()][..2 * d1];
            self.net(x).backward(
                d.net(x),
                &s.raw1_bar,
                &mut grad[layout.range(x)],
                u,
                &mut s.nets[x.slot()],
            );
            for r in 0..d1 {
                s.x1_bar[r] += u[r];
                s.xd1_bar[r] += u[d1 + r];
            }
        }
        raw_adjoint_rank2(
            [(ft_bar, &s.a2_x0), (ftf_bar, &s.neg_x1)],
            &d.l2,
            d.net(Network::MetricConfig).output(),
            n,
            &mut s.raw2_bar,
            &mut s.lt_u,
        );
        {
            let x = Network::MetricConfig;
            let u = &mut s.u_bar[x.slot()][..2 * n];
            self.net(x).backward(
                d.net(x),
                &s.raw2_bar,
                &mut grad[layout.range(x)],
                u,
                &mut s.nets[x.slot()],
            );
            for i in 0..n {
                q_bar[i] += u[i];
                qd_bar[i] += u[n + i];
            }
        }

        // ngf_energy's forcing f = J1^T g: g_bar = J1 f_bar, J1_bar += g f_bar^T with
        // f_bar = -a_bar; g_bar goes where ngf's (M1 w_f_bar, zero here) goes: to h_task
        if plain_forcing {
            let g = &d.grad;
            for r in 0..d1 {
                let row = &j1[r * n..(r + 1) * n];
                let mut gb = 0.0;
                for i in 0..n {
                    gb -= row[i] * a_bar[i];
                }
                s.vf_bar[r] = gb;
                let jb = &mut s.j1_bar[r * n..(r + 1) * n];
                for i in 0..n {
                    jb[i] -= g[r] * a_bar[i];
                }
            }
        }

        // Geometries (NGF) or task / configuration accelerations (RMP).
        if ngf {
            // pi1 = h1 |xd1|^2 (adjoint v_bar), g = potential (adjoint vf_bar)
            let hb = &mut s.h_bar[..d1];
            for r in 0..d1 {
                hb[r] = s.v_bar[r] * speed1;
            }
            let c1 = 2.0 * dot(&s.v_bar, h1);
            for r in 0..d1 {
                s.xd1_bar[r] += c1 * d.xd1[r];
            }
            let x = Network::HTask;
            let range = layout.range(x);
            self.net(x).norm_gradient_backward(
                d.net(x),
                0,
                &s.vf_bar,
                &mut grad[range.clone()],
                hb,
                &mut s.nets[x.slot()],
            );
            let u = &mut s.u_bar[x.slot()][..d1];
            self.net(x)
                .backward(d.net(x), hb, &mut grad[range], u, &mut s.nets[x.slot()]);
            for r in 0..d1 {
                s.x1_bar[r] += u[r];
            }
            // pi2 = h2 |qd|^2
            let hb = &mut s.h_bar[..n];
            for i in 0..n {
                hb[i] = s.a2_bar[i] * qq;
            }
            let c2 = 2.0 * dot(&s.a2_bar, a2_net);
            for i in 0..n {
                qd_bar[i] += c2 * qd[i];
            }
            let x = Network::HConfig;
            let u = &mut s.u_bar[x.slot()][..n];
            self.net(x).backward(
                d.net(x),
                hb,
                &mut grad[layout.range(x)],
                u,
                &mut s.nets[x.slot()],
            );
            for i in 0..n {
                q_bar[i] += u[i];
            }
        } else {
            let x = Network::ATask;
            let u = &mut s.u_bar[x.slot()][..2 * d1];
            self.net(x).backward(
                d.net(x),
                &s.v_bar,
                &mut grad[layout.range(x)],
                u,
                &mut s.nets[x.slot()],
            );
            for r in 0..d1 {
                s.x1_bar[r] += u[r];
                s.xd1_bar[r] += u[d1 + r];
            }
            let x = Network::AConfig;
            let u = &mut s.u_bar[x.slot()][..2 * n];
            self.net(x).backward(
                d.net(x),
                &s.a2_bar,
                &mut grad[layout.range(x)],
                u,
                &mut s.nets[x.slot()],
            );
            for i in 0..n {
                q_bar[i] += u[i];
                qd_bar[i] += u[n + i];
            }
        }

        // xd1 = J1 qd
        for r in 0..d1 {
            let xb = s.xd1_bar[r];
            if xb != 0.0 {
                let row = &mut s.j1_bar[r * n..(r + 1) * n];
                for i in 0..n {
                    row[i] += xb * qd[i];
                    qd_bar[i] += j1[r * n + i] * xb;
                }
            }
        }

        // Task map: the hand eigenspace rows are constant; the palm rows go through the chain.
        let basis = &self.file.pca_basis;
        for (i, &h) in self.hand_idx.iter().enumerate() {
            let mut acc = 0.0;
            for r in 0..k {
                acc += basis[i * k + r] * s.x1_bar[3 + r];
            }
            q_bar[h] += acc;
        }
        self.palm_chain.backward(
            &d.chain,
            qd,
            Vector3::new(s.x1_bar[0], s.x1_bar[1], s.x1_bar[2]),
            &s.j1_bar[..3 * n],
            Vector3::new(s.jd1_bar[0], s.jd1_bar[1], s.jd1_bar[2]),
            q_bar,
            qd_bar,
            &mut s.chain,
        );
    }
}

/// Adjoint of the raw metric outputs from a rank-2 adjoint of `M = L L^T`,
/// `M_bar = u0 v0^T + u1 v1^T`: `L_bar = (M_bar + M_bar^T) L`, i.e.
/// `L_bar_ij = sum_k u_k[i] (L^T v_k)[j] + v_k[i] (L^T u_k)[j]` on the lower triangle, times
/// softplus' derivative (the logistic function) on the diagonal. `lt` holds `L^T` row-major,
/// rows padded (as [`crate::metric::metric_from_raw`] leaves it); `tmp` has room for 4 d values.
fn raw_adjoint_rank2(
    pairs: [(&[f64], &[f64]); 2],
    lt: &[f64],
    raw: &[f64],
    d: usize,
    raw_bar: &mut [f64],
    tmp: &mut [f64],
) {
    let s = padded(d);
    let (ltu, rest) = tmp.split_at_mut(2 * d);
    let ltv = &mut rest[..2 * d];
    for (k, (u, v)) in pairs.iter().enumerate() {
        for j in 0..d {
            // (L^T x)[j] = sum_{m >= j} L_mj x_m, and row j of lt is column j of L
            let col = &lt[j * s + j..j * s + d];
            ltu[k * d + j] = dot(col, &u[j..d]);
            ltv[k * d + j] = dot(col, &v[j..d]);
        }
    }
    let (u0, v0) = pairs[0];
    let (u1, v1) = pairs[1];
    let mut idx = 0;
    for i in 0..d {
        let (a0, b0, a1, b1) = (u0[i], v0[i], u1[i], v1[i]);
        for j in 0..=i {
            let acc = a0 * ltv[j] + b0 * ltu[j] + a1 * ltv[d + j] + b1 * ltu[d + j];
            raw_bar[idx] = if i == j {
                acc / (1.0 + (-raw[idx]).exp())
            } else {
                acc
            };
            idx += 1;
        }
    }
}

/// `out = L (L^T x)` for `lt` = `L^T` row-major (d x d, L lower triangular, rows padded to
/// [`padded`]`(d)`); `tmp` has d values.
fn lower_times_upper(lt: &[f64], d: usize, x: &[f64], tmp: &mut [f64], out: &mut [f64]) {
    let s = padded(d);
    for j in 0..d {
        tmp[j] = dot(&lt[j * s + j..j * s + d], &x[j..d]);
    }
    for i in 0..d {
        let mut acc = 0.0;
        for j in 0..=i {
            acc += lt[j * s + i] * tmp[j];
        }
        out[i] = acc;
    }
}
