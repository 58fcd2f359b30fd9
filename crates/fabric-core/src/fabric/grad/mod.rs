//! Reverse mode of the fabric (the training engine of EEF-GF): given the adjoint `qdd_bar` of
//! one acceleration `qdd = fabric(q, qd, palm_target, hand_target)`, the adjoints of `q`,
//! `qd`, the palm target `(x, y, z, qw, qx, qy, qz)` and the hand target. Exact, from the
//! forward evaluation's own buffers ([`FabricData`]: kinematics, the factor of `M`, the two
//! solutions), every step written out:
//!
//! 1. **energy** ([`energy_backward`]): the reverse of [`super::energy::finish`]
//!    (energisation, goal damping, speed control with its gate and caps, taken on the branch
//!    the forward took), giving the adjoints of `y_geo`, `y_force`, `qd` and the palm error;
//! 2. **solve**: `u_k = M^-1 y_k_bar` with the forward's factor and
//!    `M_bar = -(u_0 y_geo^T + u_1 y_force^T)` (rank 2, never formed);
//! 3. **pullback**, per row `(J, g, w = a_geo - Jd qd, a_force)` ([`Pull`]):
//!    `g_bar = (J u0) w + (J u1) a_force - (J u0)(J y0) - (J u1)(J y1)`,
//!    `w_bar = g (J u0)`, `a_force_bar = g (J u1)` and
//!    `J_bar = g (w u0 + a_force u1 - u0 (J y0) - y0 (J u0) - u1 (J y1) - y1 (J u1))`;
//! 4. **terms** ([`terms`], [`pairs`]): each term recomputes its rows' locals and pulls the row
//!    adjoints back through its metric, forces and geometry to its task coordinates, then to the
//!    link quantities they were built from (positions, rotations, axes, velocities, bias
//!    accelerations), collected in a [`KinBar`];
//! 5. **kinematics** ([`kin::sweep_backward`]): the reverse of the forward sweep, from the links'
//!    adjoints to `q` and `qd`.
//!
//! Where the forward is piecewise (a barrier engaging, the closest points of two segments
//! changing branch, the speed control's gate and caps, `max` floors) the derivative is that of
//! the branch the forward took. [`FabricGrad`] holds every buffer: after
//! [`Fabric::grad_scratch`], [`Fabric::acceleration_backward`] allocates nothing.

pub mod kin;
pub(crate) mod pairs;
pub(crate) mod terms;

use nalgebra::{Matrix3, Vector3};

use super::attractor::AttractorParams;
use super::barrier::BarrierParams;
use super::energy::{DampingParams, EnergyParams};
use super::{collision, Fabric, FabricData, Row};
use crate::dense;
use crate::error::EvalError;
use crate::kernels::padded;
use crate::kinematics::check_len;
pub use kin::KinBar;

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;

/// Every buffer of [`Fabric::acceleration_backward`] (allocated once).
pub struct FabricGrad {
    pub(crate) kb: KinBar,
    /// The adjoints of `y_geo` / `y_force`, then (solved in place) `u0`, `u1`; padded.
    pub(crate) u0: Vec<f64>,
    pub(crate) u1: Vec<f64>,
    /// One row's Jacobian, and its adjoint (only the row's columns are meaningful).
    pub(crate) row: Vec<f64>,
    pub(crate) jb: Vec<f64>,
    /// The attractors' row adjoints, 6 rows of n.
    pub(crate) jb6: Vec<f64>,
    pub(crate) prims: Vec<collision::WorldPrim>,
    /// Adjoint of the target rotation matrix.
    pub(crate) target_rot_bar: M3,
}

/// The pullback's adjoint context: `u0 = M^-1 y_geo_bar`, `u1 = M^-1 y_force_bar` and the
/// solutions `y0 = y_geo`, `y1 = y_force`.
pub(crate) struct Pull<'a> {
    pub(crate) u0: &'a [f64],
    pub(crate) u1: &'a [f64],
    pub(crate) y0: &'a [f64],
    pub(crate) y1: &'a [f64],
}

/// Adjoints of one row's `(g, w = a_geo - curvature, a_force)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RowBar {
    pub(crate) g: f64,
    pub(crate) w: f64,
    pub(crate) force: f64,
}

impl RowBar {
    /// The adjoint of `a_geo` (`w = a_geo - curvature`).
    #[inline]
    pub(crate) fn a_geo(&self) -> f64 {
        self.w
    }

    /// The adjoint of the curvature `Jd qd`.
    #[inline]
    pub(crate) fn curvature(&self) -> f64 {
        -self.w
    }
}

impl Pull<'_> {
    /// A row with Jacobian `jac` on `cols`: its adjoints, and `J_bar` into `jb` on `cols`.
    #[inline]
    pub(crate) fn row(&self, r: &Row, jac: &[f64], cols: &[usize], jb: &mut [f64]) -> RowBar {
        let (mut ju0, mut ju1, mut jy0, mut jy1) = (0.0, 0.0, 0.0, 0.0);
        for &c in cols {
            let j = jac[c];
            ju0 += j * self.u0[c];
            ju1 += j * self.u1[c];
            jy0 += j * self.y0[c];
            jy1 += j * self.y1[c];
        }
        let w = r.a_geo - r.curvature;
        let af = r.a_force;
        for &c in cols {
            jb[c] = r.g
                * (w * self.u0[c] + af * self.u1[c]
                    - self.u0[c] * jy0
                    - self.y0[c] * ju0
                    - self.u1[c] * jy1
                    - self.y1[c] * ju1);
        }
        RowBar {
            g: ju0 * w + ju1 * af - ju0 * jy0 - ju1 * jy1,
            w: r.g * ju0,
            force: r.g * ju1,
        }
    }

    /// A row on joint coordinate `i` (`J = sign e_i`, constant): its adjoints.
    #[inline]
    pub(crate) fn coord(&self, i: usize, sign: f64, r: &Row) -> RowBar {
        let (ju0, ju1) = (sign * self.u0[i], sign * self.u1[i]);
        let (jy0, jy1) = (sign * self.y0[i], sign * self.y1[i]);
        let w = r.a_geo - r.curvature;
        RowBar {
            g: ju0 * w + ju1 * r.a_force - ju0 * jy0 - ju1 * jy1,
            w: r.g * ju0,
            force: r.g * ju1,
        }
    }
}

/// `(d pull / d r) / r` of the conical attractor (`pull = gain tanh(k r) / r`), with its
/// series near `r = 0`.
#[inline]
fn dpull_over_r(p: &AttractorParams, r: f64) -> f64 {
    let k = p.sharpness;
    let x = k * r;
    if x < 1e-3 {
        p.gain * k * k * k * (-2.0 / 3.0 + 8.0 / 15.0 * x * x)
    } else {
        let t = x.tanh();
        p.gain * (x * (1.0 - t * t) - t) / (r * r * r)
    }
}

/// Reverse of [`AttractorParams::eval`] at error `e`: given the adjoints of the force (`a_b`)
/// and of the metric (`g_b`), adds those of `e` and `ed`.
pub(crate) fn attractor_backward(
    p: &AttractorParams,
    e: &[f64],
    a_b: &[f64],
    g_b: f64,
    e_b: &mut [f64],
    ed_b: &mut [f64],
) {
    let r = e.iter().map(|v| v * v).sum::<f64>().sqrt();
    let pull = if r > 1e-12 {
        p.gain * (p.sharpness * r).tanh() / r
    } else {
        p.gain * p.sharpness
    };
    let mut ae = 0.0;
    for i in 0..e.len() {
        ae += a_b[i] * e[i];
        e_b[i] -= pull * a_b[i];
        ed_b[i] -= p.damping * a_b[i];
    }
    let w = (-(r / p.metric_radius).powi(2)).exp();
    let dg_over_r =
        (p.metric_near - p.metric_far) * w * (-2.0 / (p.metric_radius * p.metric_radius));
    let coef = -ae * dpull_over_r(p, r) + g_b * dg_over_r;
    for i in 0..e.len() {
        e_b[i] += coef * e[i];
    }
}

/// Reverse of [`BarrierParams::eval`] at `(x, xd)` (an engaged barrier) given the adjoints of
/// its metric, geometry and force: `(x_bar, xd_bar)`.
pub(crate) fn barrier_backward(p: &BarrierParams, x: f64, xd: f64, b: RowBar) -> (f64, f64) {
    let xt = x.max(p.floor);
    let s = p.engage / xt - 1.0;
    let s_b = 2.0 * p.metric * s * b.g + p.repulsion * b.force;
    let mut xd_b = -p.damping * b.force;
    let mut xt_b = -s_b * p.engage / (xt * xt);
    if xd < 0.0 {
        let ap_b = p.bending * b.a_geo() + p.braking * b.force;
        xd_b += ap_b * 2.0 * xd / xt;
        xt_b -= ap_b * xd * xd / (xt * xt);
    }
    (if x > p.floor { xt_b } else { 0.0 }, xd_b)
}

/// Reverse of [`super::energy::finish`]: given `qdd_bar`, writes the adjoints of `y_geo` and
/// `y_force` (into `yg_b`, `yf_b`), adds that of `qd` into `qd_b` and returns that of the palm
/// error (its distance to the target).
#[allow(clippy::too_many_arguments)]
pub(crate) fn energy_backward(
    dp: &DampingParams,
    ep: &EnergyParams,
    qd: &[f64],
    y_geo: &[f64],
    y_force: &[f64],
    inv_v2: &[f64],
    palm_error: f64,
    qdd_b: &[f64],
    yg_b: &mut [f64],
    yf_b: &mut [f64],
    qd_b: &mut [f64],
) -> f64 {
    let n = qd.len();
    // the forward's intermediates
    let qq: f64 = qd.iter().map(|v| v * v).sum();
    let moving = qq > 1e-12;
    let proj = if moving {
        qd.iter().zip(y_geo).map(|(a, b)| a * b).sum::<f64>() / qq
    } else {
        0.0
    };
    let goal_w = (-(palm_error / dp.goal_radius).powi(2)).exp();
    let beta_b = dp.base + dp.goal * goal_w;
    let a0 = |i: usize| y_geo[i] - qd[i] * proj + y_force[i] - beta_b * qd[i];
    let (mut k, mut power) = (0.0, 0.0);
    for i in 0..n {
        k += 0.5 * inv_v2[i] * qd[i] * qd[i];
        power += inv_v2[i] * qd[i] * a0(i);
    }
    let target = 0.5 * ep.execution_speed * ep.execution_speed;
    let u = (2.0 * k).sqrt();
    let on = ep.regulation_start * ep.execution_speed;
    let t = ((u - on) / (ep.execution_speed - on)).clamp(0.0, 1.0);
    let gate = t * t * (3.0 - 2.0 * t);
    let z = power + ep.regulation_rate * (k - target);
    let active = gate > 0.0 && k > 0.0;
    let beta_e = if active {
        gate * z.max(0.0) / (2.0 * k)
    } else {
        0.0
    };
    let cap = dp.max.max(beta_b);
    let beta = (beta_b + beta_e).min(cap);
    let extra = beta - beta_b;

    // qdd = a0 - extra qd
    let mut extra_b = 0.0;
    for i in 0..n {
        extra_b -= qdd_b[i] * qd[i];
        qd_b[i] -= extra * qdd_b[i];
    }
    // beta = min(beta_b + beta_e, max(max, beta_b)), extra = beta - beta_b
    let (mut bb_b, be_b) = if beta_b + beta_e <= cap {
        (0.0, extra_b)
    } else if dp.max >= beta_b {
        (-extra_b, 0.0)
    } else {
        (0.0, 0.0)
    };
    // beta_e = gate max(0, z) / (2 k)
    let (mut power_b, mut k_b) = (0.0, 0.0);
    if active && z > 0.0 && be_b != 0.0 {
        let gate_b = be_b * z / (2.0 * k);
        let z_b = be_b * gate / (2.0 * k);
        k_b -= be_b * gate * z / (2.0 * k * k);
        power_b += z_b;
        k_b += ep.regulation_rate * z_b;
        if t > 0.0 && t < 1.0 {
            // gate = smoothstep(t), t = (u - on) / (es - on), u = sqrt(2 k)
            k_b += gate_b * 6.0 * t * (1.0 - t) / (ep.execution_speed - on) / u;
        }
    }
    // a0 (qdd's adjoint plus the power's), k and power
    let (mut proj_b, mut a0qd) = (0.0, 0.0);
    for i in 0..n {
        let a0_b = qdd_b[i] + power_b * inv_v2[i] * qd[i];
        qd_b[i] += power_b * inv_v2[i] * a0(i) + k_b * inv_v2[i] * qd[i];
        yg_b[i] = a0_b;
        yf_b[i] = a0_b;
        a0qd += a0_b * qd[i];
        qd_b[i] -= (proj + beta_b) * a0_b;
    }
    proj_b -= a0qd;
    bb_b -= a0qd;
    if moving {
        for i in 0..n {
            yg_b[i] += qd[i] * proj_b / qq;
            qd_b[i] += (y_geo[i] - 2.0 * qd[i] * proj) * proj_b / qq;
        }
    }
    bb_b * dp.goal * goal_w * (-2.0 * palm_error / (dp.goal_radius * dp.goal_radius))
}

/// Reverse of the normalised quaternion's rotation matrix: adds to `q_b` (w, x, y, z) the
/// adjoint of the raw quaternion `quat` from that of its rotation, `r_b`.
fn quaternion_backward(quat: &[f64], r_b: &M3, q_b: &mut [f64]) {
    let norm = quat.iter().map(|v| v * v).sum::<f64>().sqrt();
    let (w, x, y, z) = (
        quat[0] / norm,
        quat[1] / norm,
        quat[2] / norm,
        quat[3] / norm,
    );
    let b = |i: usize, j: usize| r_b[(i, j)];
    let hat = [
        2.0 * (-z * b(0, 1) + y * b(0, 2) + z * b(1, 0) - x * b(1, 2) - y * b(2, 0) + x * b(2, 1)),
        2.0 * (y * b(0, 1) + z * b(0, 2) + y * b(1, 0) - 2.0 * x * b(1, 1) - w * b(1, 2)
            + z * b(2, 0)
            + w * b(2, 1)
            - 2.0 * x * b(2, 2)),
        2.0 * (-2.0 * y * b(0, 0) + x * b(0, 1) + w * b(0, 2) + x * b(1, 0) + z * b(1, 2)
            - w * b(2, 0)
            + z * b(2, 1)
            - 2.0 * y * b(2, 2)),
        2.0 * (-2.0 * z * b(0, 0) - w * b(0, 1) + x * b(0, 2) + w * b(1, 0) - 2.0 * z * b(1, 1)
            + y * b(1, 2)
            + x * b(2, 0)
            + y * b(2, 1)),
    ];
    let u = [w, x, y, z];
    let along: f64 = (0..4).map(|i| u[i] * hat[i]).sum();
    for i in 0..4 {
        q_b[i] += (hat[i] - u[i] * along) / norm;
    }
}

impl Fabric {
    /// The buffers of [`Fabric::acceleration_backward`] (the one allocation).
    pub fn grad_scratch(&self) -> FabricGrad {
        let n = self.dof();
        FabricGrad {
            kb: KinBar::new(&self.model),
            u0: vec![0.0; padded(n)],
            u1: vec![0.0; padded(n)],
            row: vec![0.0; n],
            jb: vec![0.0; n],
            jb6: vec![0.0; 6 * n],
            prims: vec![Default::default(); self.collision.prims.len()],
            target_rot_bar: M3::zeros(),
        }
    }

    /// Reverse mode of the evaluation whose buffers are in `d`: the last
    /// [`Fabric::acceleration`] (or rollout step) at `(q, qd)` towards `palm_target` (the same
    /// 7 values) and the hand target it was given. Given `qdd_bar`, the adjoint of `d.qdd`,
    /// *writes* the adjoints of `q`, `qd`, the palm target (7) and the hand target (one per
    /// hand joint; the default hand's when none was given) into `q_bar`, `qd_bar`, `palm_bar`,
    /// `hand_bar`. Allocation-free.
    #[allow(clippy::too_many_arguments)]
    pub fn acceleration_backward(
        &self,
        d: &FabricData,
        g: &mut FabricGrad,
        q: &[f64],
        qd: &[f64],
        palm_target: &[f64],
        qdd_bar: &[f64],
        q_bar: &mut [f64],
        qd_bar: &mut [f64],
        palm_bar: &mut [f64],
        hand_bar: &mut [f64],
    ) -> Result<(), EvalError> {
        self.backward_links(
            d,
            g,
            q,
            qd,
            palm_target,
            qdd_bar,
            q_bar,
            qd_bar,
            palm_bar,
            hand_bar,
        )?;
        self.backward_sweep(d, g, q, qd, q_bar, qd_bar);
        Ok(())
    }

    /// [`Fabric::acceleration_backward`] up to the links: the link quantities' adjoints are
    /// left in `g.kb` (a caller may add its own, for quantities at the same `q`, before
    /// [`Fabric::backward_sweep`] pulls them back to `q` and `qd`).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward_links(
        &self,
        d: &FabricData,
        g: &mut FabricGrad,
        q: &[f64],
        qd: &[f64],
        palm_target: &[f64],
        qdd_bar: &[f64],
        q_bar: &mut [f64],
        qd_bar: &mut [f64],
        palm_bar: &mut [f64],
        hand_bar: &mut [f64],
    ) -> Result<(), EvalError> {
        let n = self.dof();
        check_len("q", q, n)?;
        check_len("qd", qd, n)?;
        check_len("palm_target", palm_target, 7)?;
        check_len("qdd_bar", qdd_bar, n)?;
        check_len("q_bar", q_bar, n)?;
        check_len("qd_bar", qd_bar, n)?;
        check_len("palm_bar", palm_bar, 7)?;
        check_len("hand_bar", hand_bar, self.hand_idx.len())?;
        q_bar.fill(0.0);
        qd_bar.fill(0.0);
        palm_bar.fill(0.0);
        hand_bar.fill(0.0);
        let FabricGrad {
            kb,
            u0,
            u1,
            row,
            jb,
            jb6,
            prims,
            target_rot_bar,
        } = g;
        kb.clear();
        *target_rot_bar = M3::zeros();
        let w = &d.work;
        let kin = &w.kin;
        let pal = self.palm.0;
        let (yg, yf) = (&d.rg[..n], &d.rf[..n]);

        // 1. energy
        let e = kin.pos[pal] - w.palm_target;
        let pe = if self.cfg.position.enabled {
            e.norm()
        } else {
            0.0
        };
        u0.fill(0.0);
        u1.fill(0.0);
        let pe_b = energy_backward(
            &self.cfg.damping,
            &self.cfg.energy,
            qd,
            yg,
            yf,
            &self.inv_v2,
            pe,
            qdd_bar,
            &mut u0[..n],
            &mut u1[..n],
            qd_bar,
        );
        if pe_b != 0.0 && pe > 0.0 {
            let e_b: V3 = e * (pe_b / pe);
            kb.pos[pal] += e_b;
            for r in 0..3 {
                palm_bar[r] -= e_b[r];
            }
        }
        // 2. solve
        dense::solve2(&d.l, &d.lt, &d.inv, n, u0, u1);
        let pull = Pull {
            u0: &u0[..n],
            u1: &u1[..n],
            y0: yg,
            y1: yf,
        };
        // 3-4. pullback and terms
        let mut sc = terms::Scratch {
            row,
            jb,
            jb6,
            prims,
            target_rot_bar,
        };
        terms::position(self, w, &pull, &mut sc, kb, palm_bar);
        terms::orientation(self, w, &pull, &mut sc, kb);
        terms::limits(self, q, qd, &pull, q_bar, qd_bar);
        terms::speed(self, qd, &pull, qd_bar);
        terms::posture(self, q, qd, &pull, q_bar);
        terms::fingers(self, w, q, qd, &pull, q_bar, qd_bar, hand_bar);
        terms::table(self, w, &pull, &mut sc, kb);
        pairs::pairs(self, w, &pull, &mut sc, kb);
        if self.cfg.orientation.attractor.enabled {
            quaternion_backward(&palm_target[3..7], target_rot_bar, &mut palm_bar[3..7]);
        }
        Ok(())
    }

    /// Step 5, the kinematics: adds to `q_bar`, `qd_bar` the pull-back of the link adjoints
    /// in `g.kb` through the sweep of `d` (at `(q, qd)`).
    pub(crate) fn backward_sweep(
        &self,
        d: &FabricData,
        g: &mut FabricGrad,
        q: &[f64],
        qd: &[f64],
        q_bar: &mut [f64],
        qd_bar: &mut [f64],
    ) {
        kin::sweep_backward(&self.model, &d.work.kin, q, qd, &mut g.kb, q_bar, qd_bar);
    }
}
