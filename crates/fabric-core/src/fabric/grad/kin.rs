//! Reverse mode of the forward sweep ([`crate::forward_velocities`]: poses, joint axes,
//! velocities and the bias accelerations at qdd = 0) over the whole tree, and of the point
//! quantities the fabric's terms build from it (a world point moving with a link: its
//! Jacobian columns, velocity and `Jd qd`).
//!
//! The terms put the adjoints of the link quantities they read into a [`KinBar`] (one entry per
//! link: `rot`, `pos`, `axis`, `omega`, `vel`, `alpha`, `acc`); [`sweep_backward`] then walks
//! the links leaves to root and turns them into adjoints of `q` and `qd`. Per link with parent
//! `p`, joint frame `J = R_p R_o`, axis `a = J a_loc`, value `v = m q_c + o` and rate
//! `rho = m qd_c`, the sweep computes
//!
//! ```text
//! pos   = pos_p + R_p o_pos (+ a v, prismatic)        r = pos - pos_p
//! rot   = J R(a_loc, v)   (revolute; J otherwise)
//! omega = w_p + a rho      (revolute)
//! vel   = v_p + w_p x r    (+ a rho, prismatic)
//! alpha = al_p + w_p x (a rho)   (revolute)
//! acc   = acc_p + al_p x r + w_p x (w_p x r)   (+ 2 w_p x (a rho), prismatic)
//! ```
//!
//! and the reverse of each line is written out below (`d(u x v) . b = du . (v x b) + dv .
//! (b x u)`; `d R(a, v) / dv = R [a]_x`).

use nalgebra::{Matrix3, Vector3};

use crate::data::Data;
use crate::model::{JointKind, Model};

type V3 = Vector3<f64>;
type M3 = Matrix3<f64>;

/// Adjoints of the per-link quantities of a [`Data`] (after a forward sweep with velocities).
#[derive(Debug, Clone)]
pub struct KinBar {
    /// Of `Data::rot`.
    pub rot: Vec<M3>,
    /// Of `Data::pos`.
    pub pos: Vec<V3>,
    /// Of `Data::axis` (the unit world axis, before any mimic multiplier).
    pub axis: Vec<V3>,
    /// Of `Data::omega`.
    pub omega: Vec<V3>,
    /// Of `Data::vel`.
    pub vel: Vec<V3>,
    /// Of `Data::alpha`.
    pub alpha: Vec<V3>,
    /// Of `Data::acc`.
    pub acc: Vec<V3>,
}

impl KinBar {
    /// Zero adjoints for `model`'s links.
    pub fn new(model: &Model) -> Self {
        let n = model.nframes();
        let v = vec![V3::zeros(); n];
        KinBar {
            rot: vec![M3::zeros(); n],
            pos: v.clone(),
            axis: v.clone(),
            omega: v.clone(),
            vel: v.clone(),
            alpha: v.clone(),
            acc: v,
        }
    }

    /// Back to zero.
    pub fn clear(&mut self) {
        self.rot.fill(M3::zeros());
        for v in [
            &mut self.pos,
            &mut self.axis,
            &mut self.omega,
            &mut self.vel,
            &mut self.alpha,
            &mut self.acc,
        ] {
            v.fill(V3::zeros());
        }
    }
}

/// `[a]_x`, the matrix of `v -> a x v`.
#[inline]
fn skew(a: &V3) -> M3 {
    M3::new(0.0, -a.z, a.y, a.z, 0.0, -a.x, -a.y, a.x, 0.0)
}

/// Adds to `q_bar` and `qd_bar` the pull-back of the link adjoints in `b` through the sweep
/// that filled `data` at `(q, qd)` (qdd = 0, no gravity). `b` is consumed: parents accumulate
/// their children's adjoints in it.
pub fn sweep_backward(
    model: &Model,
    data: &Data,
    q: &[f64],
    qd: &[f64],
    b: &mut KinBar,
    q_bar: &mut [f64],
    qd_bar: &mut [f64],
) {
    for i in (0..model.links.len()).rev() {
        let link = &model.links[i];
        let Some(p) = link.parent else { continue };
        let (rot_b, pos_b, om_b, vel_b, al_b, acc_b) = (
            b.rot[i], b.pos[i], b.omega[i], b.vel[i], b.alpha[i], b.acc[i],
        );
        let mut axis_b = b.axis[i];
        let rp = data.rot[p];
        let joint_rot = if link.origin_is_identity {
            rp
        } else {
            rp * link.origin_rot
        };
        let axis = data.axis[i];
        let (value, rate) = match link.coord {
            Some(c) => (
                link.multiplier * q[c] + link.offset,
                link.multiplier * qd[c],
            ),
            None => (0.0, 0.0),
        };
        let r = data.pos[i] - data.pos[p];
        let (wp, ap) = (data.omega[p], data.alpha[p]);
        let (mut wp_b, mut ap_b, mut r_b) = (V3::zeros(), V3::zeros(), V3::zeros());
        let (mut rate_b, mut value_b) = (0.0, 0.0);
        // acc = acc_p + al_p x r + w_p x (w_p x r)
        ap_b += r.cross(&acc_b);
        r_b += acc_b.cross(&ap);
        let u = wp.cross(&r);
        wp_b += u.cross(&acc_b);
        let u_b = acc_b.cross(&wp);
        wp_b += r.cross(&u_b);
        r_b += u_b.cross(&wp);
        // vel = v_p + w_p x r
        wp_b += r.cross(&vel_b);
        r_b += vel_b.cross(&wp);
        match link.kind {
            JointKind::Revolute => {
                // alpha += w_p x (a rho), omega += a rho
                let w = axis * rate;
                wp_b += w.cross(&al_b);
                let w_b = al_b.cross(&wp) + om_b;
                axis_b += w_b * rate;
                rate_b += axis.dot(&w_b);
            }
            JointKind::Prismatic => {
                // acc += 2 w_p x (a rho), vel += a rho
                let v = axis * rate;
                wp_b += 2.0 * v.cross(&acc_b);
                let v_b = 2.0 * acc_b.cross(&wp) + vel_b;
                axis_b += v_b * rate;
                rate_b += axis.dot(&v_b);
            }
            JointKind::Fixed => {}
        }
        wp_b += om_b;
        ap_b += al_b;
        // r = pos - pos_p; pos = pos_p + R_p o_pos (+ a v)
        let pos_eff = pos_b + r_b;
        let mut rp_b = pos_eff * link.origin_pos.transpose();
        if link.kind == JointKind::Prismatic {
            axis_b += pos_eff * value;
            value_b += axis.dot(&pos_eff);
        }
        // rot = J R(a_loc, v)
        let mut jr_b = if link.kind == JointKind::Revolute {
            let rot = data.rot[i];
            value_b += rot_b.component_mul(&(rot * skew(&link.axis))).sum();
            rot_b * rot.transpose() * joint_rot
        } else {
            rot_b
        };
        // a = J a_loc
        jr_b += axis_b * link.axis.transpose();
        rp_b += if link.origin_is_identity {
            jr_b
        } else {
            jr_b * link.origin_rot.transpose()
        };
        if let Some(c) = link.coord {
            q_bar[c] += link.multiplier * value_b;
            qd_bar[c] += link.multiplier * rate_b;
        }
        b.rot[p] += rp_b;
        b.pos[p] += pos_b;
        b.omega[p] += wp_b;
        b.vel[p] += vel_b;
        b.alpha[p] += ap_b;
        b.acc[p] += acc_b;
    }
}

/// Reverse of the point Jacobian columns of the world point `p` moving with `link`
/// (`a_j x (p - pos_j)` for a revolute support joint, `a_j` for a prismatic one, `a_j` the
/// axis times the mimic multiplier): `col_bar(c)` is the adjoint of column `c` (3 values);
/// adds the axes' and origins' adjoints into `b` and returns the adjoint of `p`.
#[inline]
pub fn point_columns_backward(
    model: &Model,
    data: &Data,
    link: usize,
    p: V3,
    mut col_bar: impl FnMut(usize) -> V3,
    b: &mut KinBar,
) -> V3 {
    let mut p_bar = V3::zeros();
    for s in model.support_of(link) {
        let g = col_bar(s.coord);
        match model.links[s.link].kind {
            JointKind::Revolute => {
                let a = data.axis[s.link] * s.multiplier;
                let r = p - data.pos[s.link];
                b.axis[s.link] += r.cross(&g) * s.multiplier;
                let r_b = g.cross(&a);
                p_bar += r_b;
                b.pos[s.link] -= r_b;
            }
            JointKind::Prismatic => b.axis[s.link] += g * s.multiplier,
            JointKind::Fixed => {}
        }
    }
    p_bar
}

/// Reverse of the scalar row `sign n^T J(p)` (`p` a world point of `link`) given the adjoint
/// `jb[c]` of each column: adds the axes' and origins' adjoints into `b`, returns
/// `(p_bar, n_bar)`.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn point_row_backward(
    model: &Model,
    data: &Data,
    link: usize,
    p: V3,
    n: V3,
    sign: f64,
    jb: &[f64],
    b: &mut KinBar,
) -> (V3, V3) {
    let mut n_bar = V3::zeros();
    for s in model.support_of(link) {
        let a = data.axis[s.link] * s.multiplier;
        let col = match model.links[s.link].kind {
            JointKind::Revolute => a.cross(&(p - data.pos[s.link])),
            JointKind::Prismatic => a,
            JointKind::Fixed => continue,
        };
        n_bar += col * (sign * jb[s.coord]);
    }
    let p_bar = point_columns_backward(model, data, link, p, |c| n * (sign * jb[c]), b);
    (p_bar, n_bar)
}

/// Velocity and `Jd qd` of the world point `p` moving with `link` (the forward of
/// [`point_motion_backward`]).
#[inline]
pub fn point_motion(data: &Data, link: usize, p: V3) -> (V3, V3) {
    let r = p - data.pos[link];
    let (w, al) = (data.omega[link], data.alpha[link]);
    let wr = w.cross(&r);
    (
        data.vel[link] + wr,
        data.acc[link] + al.cross(&r) + w.cross(&wr),
    )
}

/// Reverse of [`point_motion`] given the adjoints of the velocity (`v_b`) and of `Jd qd`
/// (`a_b`): adds the link's adjoints into `b` and returns the adjoint of `p`.
#[inline]
pub fn point_motion_backward(
    data: &Data,
    link: usize,
    p: V3,
    v_b: V3,
    a_b: V3,
    b: &mut KinBar,
) -> V3 {
    let r = p - data.pos[link];
    let (w, al) = (data.omega[link], data.alpha[link]);
    // v = vel + w x r
    b.vel[link] += v_b;
    let mut w_b = r.cross(&v_b);
    let mut r_b = v_b.cross(&w);
    // a = acc + al x r + w x (w x r)
    b.acc[link] += a_b;
    b.alpha[link] += r.cross(&a_b);
    r_b += a_b.cross(&al);
    let u = w.cross(&r);
    w_b += u.cross(&a_b);
    let u_b = a_b.cross(&w);
    w_b += r.cross(&u_b);
    r_b += u_b.cross(&w);
    b.omega[link] += w_b;
    b.pos[link] -= r_b;
    r_b
}

/// Reverse of `p = pos + R p_loc` (a point fixed in `link`), given `p_bar`.
#[inline]
pub fn rigid_point_backward(data: &Data, link: usize, p: V3, p_bar: V3, b: &mut KinBar) {
    let p_loc = data.rot[link].transpose() * (p - data.pos[link]);
    b.pos[link] += p_bar;
    b.rot[link] += p_bar * p_loc.transpose();
}
