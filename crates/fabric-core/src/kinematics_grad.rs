//! Reverse mode of a point's kinematics (training engine): the adjoints of its position
//! `x(q)`, point Jacobian `J(q)` and curvature term `Jd(q, qd) qd`, pulled back to `q` and `qd`.
//! Exact, in closed form, from a few vectors of one forward sweep ([`PointChain::record`]:
//! the world axes and origins of the joints on the point's path, and the point).
//!
//! For the revolute joints `s = 1..m` on the path to the point (root first) with world axes
//! `e_s` (scaled by the mimic multiplier), origins `p_s`, rates `rho_s = qd[coord_s]` and
//! `r_s = x - p_s`:
//!
//! * `J[:, coord_s] += t_s = e_s x r_s`;
//! * `Jd qd = sum_s rho_s [(w_s^- x e_s) x r_s + e_s x (v_s^+ + w_s^- x r_s)]`, with the
//!   angular velocity above joint s, `w_s^- = sum_{k<s} rho_k e_k`, and
//!   `v_s^+ = sum_{k>=s} rho_k t_k` (what equals the sweep's classical acceleration at qdd = 0);
//! * every world vector below joint i turns with it: `d e_j / d q = e_i x e_j`,
//!   `d p_j / d q = e_i x (p_j - p_i)` (j after i), `d x / d q = e_i x (x - p_i)`.
//!
//! Reverse mode of the explicit expressions gives adjoints of `e`, `p`, `x` and `rho`; the last
//! rule turns them into `q_bar[coord_i] += e_i . (sum_{j>i} e_j x e_bar_j + (p_j - p_i) x p_bar_j
//! + (x - p_i) x x_bar)`, a suffix sum. Prismatic joints are refused at construction (no
//! task-space point of a real arm rides on one; the loss's fingertips need only `J`, which
//! [`crate::point_jacobian`] gives for any joint).

use nalgebra::Vector3;

use crate::data::Data;
use crate::model::{FrameId, JointKind, Model};

type V3 = Vector3<f64>;

/// One joint on the path to the point.
#[derive(Debug, Clone, Copy)]
struct Entry {
    link: usize,
    coord: usize,
    multiplier: f64,
    revolute: bool,
}

/// The joints that move a frame's origin, resolved once.
#[derive(Debug, Clone)]
pub struct PointChain {
    frame: usize,
    entries: Vec<Entry>,
}

/// Per-joint buffers of [`PointChain::backward`] (sized at construction).
#[derive(Debug, Clone)]
pub struct PointChainScratch {
    e: Vec<V3>,
    r: Vec<V3>,
    t: Vec<V3>,
    w_minus: Vec<V3>,
    v_plus: Vec<V3>,
    e_bar: Vec<V3>,
    r_bar: Vec<V3>,
    t_bar: Vec<V3>,
    w_minus_bar: Vec<V3>,
    v_plus_bar: Vec<V3>,
    rho_bar: Vec<f64>,
}

impl PointChain {
    /// The chain of `frame`.
    pub fn new(model: &Model, frame: FrameId) -> Self {
        let mut entries: Vec<Entry> = model
            .support_of(frame.0)
            .map(|s| Entry {
                link: s.link,
                coord: s.coord,
                multiplier: s.multiplier,
                revolute: model.links[s.link].kind == JointKind::Revolute,
            })
            .collect();
        entries.reverse(); // root first
        PointChain {
            frame: frame.0,
            entries,
        }
    }

    /// Whether [`PointChain::backward`] applies: every joint on the path is revolute (the
    /// message names the first that is not).
    pub fn check_revolute(&self, model: &Model) -> Result<(), String> {
        match self.entries.iter().find(|e| !e.revolute) {
            None => Ok(()),
            Some(e) => Err(format!(
                "joint {:?} on the path to frame {:?} is prismatic: the training engine's \
                 task-space kinematics support revolute joints only",
                model.links[e.link].joint_name, model.links[self.frame].name
            )),
        }
    }

    /// Length of a recorded state: `2 m + 1` vectors for `m` joints.
    pub fn state_len(&self) -> usize {
        2 * self.entries.len() + 1
    }

    /// Copies what the reverse mode needs from a forward sweep: the joints' world axes, their
    /// origins, then the point (`out` has [`PointChain::state_len`] entries).
    pub fn record(&self, data: &Data, out: &mut [V3]) {
        let m = self.entries.len();
        for (i, e) in self.entries.iter().enumerate() {
            out[i] = data.axis[e.link];
            out[m + i] = data.pos[e.link];
        }
        out[2 * m] = data.pos[self.frame];
    }

    /// A scratch for [`PointChain::backward`].
    pub fn scratch(&self) -> PointChainScratch {
        let m = self.entries.len();
        let v = vec![V3::zeros(); m];
        PointChainScratch {
            e: v.clone(),
            r: v.clone(),
            t: v.clone(),
            w_minus: v.clone(),
            v_plus: v.clone(),
            e_bar: v.clone(),
            r_bar: v.clone(),
            t_bar: v.clone(),
            w_minus_bar: v.clone(),
            v_plus_bar: v,
            rho_bar: vec![0.0; m],
        }
    }

    fn prepare(&self, state: &[V3], qd: &[f64], s: &mut PointChainScratch) {
        let m = self.entries.len();
        let x = state[2 * m];
        let mut w = V3::zeros();
        for (i, en) in self.entries.iter().enumerate() {
            s.e[i] = state[i] * en.multiplier;
            s.r[i] = x - state[m + i];
            s.t[i] = s.e[i].cross(&s.r[i]);
            s.w_minus[i] = w;
            w += s.e[i] * qd[en.coord];
        }
        let mut v = V3::zeros();
        for i in (0..m).rev() {
            v += s.t[i] * qd[self.entries[i].coord];
            s.v_plus[i] = v;
        }
    }

    /// `Jd qd` of the point in closed form from a recorded state (equals the sweep's
    /// `data.acc[frame]`; for tests). Revolute chains only.
    pub fn jdot_qdot(&self, state: &[V3], qd: &[f64], s: &mut PointChainScratch) -> V3 {
        self.prepare(state, qd, s);
        let mut out = V3::zeros();
        for (i, en) in self.entries.iter().enumerate() {
            let a = s.w_minus[i].cross(&s.e[i]);
            let b = s.v_plus[i] + s.w_minus[i].cross(&s.r[i]);
            out += (a.cross(&s.r[i]) + s.e[i].cross(&b)) * qd[en.coord];
        }
        out
    }

    /// Adds to `q_bar` and `qd_bar` the pull-back of the adjoints `x_bar` (of the position),
    /// `j_bar` (of the 3 x n point Jacobian, row-major) and `jd_bar` (of `Jd qd`). `state` is
    /// [`PointChain::record`] of a forward sweep at `(q, qd)`. Revolute chains only
    /// ([`PointChain::check_revolute`]).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        state: &[V3],
        qd: &[f64],
        x_bar: V3,
        j_bar: &[f64],
        jd_bar: V3,
        q_bar: &mut [f64],
        qd_bar: &mut [f64],
        s: &mut PointChainScratch,
    ) {
        let n = qd.len();
        let m = self.entries.len();
        self.prepare(state, qd, s);
        let mut x_bar = x_bar;
        for (i, en) in self.entries.iter().enumerate() {
            let rho = qd[en.coord];
            let (e, r, wm) = (s.e[i], s.r[i], s.w_minus[i]);
            let a = wm.cross(&e);
            let b = s.v_plus[i] + wm.cross(&r);
            s.rho_bar[i] = jd_bar.dot(&(a.cross(&r) + e.cross(&b)));
            let g = jd_bar * rho;
            let a_bar = r.cross(&g);
            let b_bar = g.cross(&e);
            s.r_bar[i] = g.cross(&a) + b_bar.cross(&wm);
            s.e_bar[i] = b.cross(&g) + a_bar.cross(&wm);
            s.w_minus_bar[i] = e.cross(&a_bar) + r.cross(&b_bar);
            s.v_plus_bar[i] = b_bar;
            s.t_bar[i] = V3::new(
                j_bar[en.coord],
                j_bar[n + en.coord],
                j_bar[2 * n + en.coord],
            );
        }
        // v_s^+ = sum_{k >= s} rho_k t_k: prefix sums of its adjoint; w_s^- = sum_{k < s}
        // rho_k e_k: suffix sums of its adjoint.
        let mut pre = V3::zeros();
        for i in 0..m {
            pre += s.v_plus_bar[i];
            let rho = qd[self.entries[i].coord];
            s.rho_bar[i] += s.t[i].dot(&pre);
            s.t_bar[i] += pre * rho;
        }
        let mut suf = V3::zeros();
        for i in (0..m).rev() {
            let rho = qd[self.entries[i].coord];
            s.rho_bar[i] += s.e[i].dot(&suf);
            s.e_bar[i] += suf * rho;
            suf += s.w_minus_bar[i];
        }
        for i in 0..m {
            // t = e x r
            s.e_bar[i] += s.r[i].cross(&s.t_bar[i]);
            let rb = s.t_bar[i].cross(&s.e[i]);
            s.r_bar[i] += rb;
            x_bar += s.r_bar[i];
            qd_bar[self.entries[i].coord] += s.rho_bar[i];
        }
        // p_bar_i = -r_bar_i; rotation rule as a suffix sum from the point back to the root.
        let x = state[2 * m];
        let mut sum_e = V3::zeros();
        let mut sum_p = x_bar;
        let mut sum_px = x.cross(&x_bar);
        for i in (0..m).rev() {
            let p = state[m + i];
            let e = s.e[i];
            q_bar[self.entries[i].coord] += e.dot(&(sum_e + sum_px - p.cross(&sum_p)));
            let p_bar = -s.r_bar[i];
            sum_e += e.cross(&s.e_bar[i]);
            sum_p += p_bar;
            sum_px += p.cross(&p_bar);
        }
    }
}
