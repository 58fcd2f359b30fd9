//! Reverse mode of the terms whose rows are joint coordinates (limits, speed limits, posture,
//! fingers), of the palm attractors and of the table; each recomputes its rows as the forward
//! ([`super::super`]'s term modules) did and pulls their adjoints back.

use nalgebra::{Matrix3, Vector3};

use super::kin::{
    point_columns_backward, point_motion, point_motion_backward, point_row_backward,
    rigid_point_backward, KinBar,
};
use super::{attractor_backward, barrier_backward, Pull};
use crate::fabric::{collision, Fabric, Row, Work};
use crate::jacobian::for_each_point_column;
use crate::model::JointKind;

type V3 = Vector3<f64>;

/// Buffers the terms share.
pub(crate) struct Scratch<'a> {
    pub(crate) row: &'a mut [f64],
    pub(crate) jb: &'a mut [f64],
    pub(crate) jb6: &'a mut [f64],
    pub(crate) prims: &'a mut [collision::WorldPrim],
    pub(crate) target_rot_bar: &'a mut Matrix3<f64>,
}

/// Palm position (see [`crate::fabric::attractor`]).
pub(crate) fn position(
    f: &Fabric,
    w: &Work,
    pull: &Pull,
    sc: &mut Scratch,
    kb: &mut KinBar,
    palm_bar: &mut [f64],
) {
    let p = &f.cfg.position;
    if !p.enabled {
        return;
    }
    let n = f.dof();
    let pal = f.palm.0;
    let kin = &w.kin;
    let e = kin.pos[pal] - w.palm_target;
    let (v, c) = (kin.vel[pal], kin.acc[pal]);
    let (ee, eed) = ([e.x, e.y, e.z], [v.x, v.y, v.z]);
    let mut a = [0.0; 3];
    let g = p.eval(&ee, &eed, &mut a);
    let (mut g_b, mut a_b, mut c_b) = (0.0, [0.0; 3], V3::zeros());
    for r in 0..3 {
        for &col in &f.palm_cols {
            sc.row[col] = w.jac6[(r, col)];
        }
        let row = Row {
            x: e[r],
            xd: v[r],
            g,
            a_geo: 0.0,
            a_force: a[r],
            curvature: c[r],
        };
        let b = pull.row(&row, sc.row, &f.palm_cols, &mut sc.jb6[r * n..(r + 1) * n]);
        g_b += b.g;
        a_b[r] = b.force;
        c_b[r] = b.curvature();
    }
    let (mut e_b, mut ed_b) = ([0.0; 3], [0.0; 3]);
    attractor_backward(p, &ee, &a_b, g_b, &mut e_b, &mut ed_b);
    let e_b = V3::from(e_b);
    kb.pos[pal] += e_b;
    for r in 0..3 {
        palm_bar[r] -= e_b[r];
    }
    kb.vel[pal] += V3::from(ed_b);
    kb.acc[pal] += c_b;
    let jb = &*sc.jb6;
    let x = kin.pos[pal];
    let p_b = point_columns_backward(
        &f.model,
        kin,
        pal,
        x,
        |col| V3::new(jb[col], jb[n + col], jb[2 * n + col]),
        kb,
    );
    kb.pos[pal] += p_b;
}

/// Row `c` of `w -> w x u` (as in [`crate::fabric::orientation`]).
#[inline]
fn cross_row(u: &V3, c: usize) -> [f64; 3] {
    match c {
        0 => [0.0, u.z, -u.y],
        1 => [-u.z, 0.0, u.x],
        _ => [u.y, -u.x, 0.0],
    }
}

/// Palm orientation (see [`crate::fabric::orientation`]).
pub(crate) fn orientation(f: &Fabric, w: &Work, pull: &Pull, sc: &mut Scratch, kb: &mut KinBar) {
    let p = &f.cfg.orientation;
    if !p.attractor.enabled {
        return;
    }
    let n = f.dof();
    let pal = f.palm.0;
    let kin = &w.kin;
    let rot = kin.rot[pal];
    let (om, al) = (kin.omega[pal], kin.alpha[pal]);
    let l = p.length;
    let (mut e, mut ed, mut curv) = ([0.0; 6], [0.0; 6], [0.0; 6]);
    for (k, axis) in [0usize, 2].into_iter().enumerate() {
        let u: V3 = rot.column(axis).into_owned();
        let t: V3 = w.target_rot.column(axis).into_owned();
        let ud = om.cross(&u);
        let ua = al.cross(&u) + om.cross(&ud);
        for c in 0..3 {
            e[3 * k + c] = l * (u[c] - t[c]);
            ed[3 * k + c] = l * ud[c];
            curv[3 * k + c] = l * ua[c];
        }
    }
    let mut a = [0.0; 6];
    let g = p.attractor.eval(&e, &ed, &mut a);
    let (mut g_b, mut a_b, mut c_b) = (0.0, [0.0; 6], [0.0; 6]);
    for (k, axis) in [0usize, 2].into_iter().enumerate() {
        let u: V3 = rot.column(axis).into_owned();
        for c in 0..3 {
            let coef = cross_row(&u, c);
            for &col in &f.palm_cols {
                sc.row[col] = l
                    * (coef[0] * w.jac6[(3, col)]
                        + coef[1] * w.jac6[(4, col)]
                        + coef[2] * w.jac6[(5, col)]);
            }
            let i = 3 * k + c;
            let row = Row {
                x: e[i],
                xd: ed[i],
                g,
                a_geo: 0.0,
                a_force: a[i],
                curvature: curv[i],
            };
            let b = pull.row(&row, sc.row, &f.palm_cols, &mut sc.jb6[i * n..(i + 1) * n]);
            g_b += b.g;
            a_b[i] = b.force;
            c_b[i] = b.curvature();
        }
    }
    let (mut e_b, mut ed_b) = ([0.0; 6], [0.0; 6]);
    attractor_backward(&p.attractor, &e, &a_b, g_b, &mut e_b, &mut ed_b);
    let (mut om_b, mut al_b) = (V3::zeros(), V3::zeros());
    for (k, axis) in [0usize, 2].into_iter().enumerate() {
        let u: V3 = rot.column(axis).into_owned();
        let eb = V3::new(e_b[3 * k], e_b[3 * k + 1], e_b[3 * k + 2]);
        let edb = V3::new(ed_b[3 * k], ed_b[3 * k + 1], ed_b[3 * k + 2]);
        let cb = V3::new(c_b[3 * k], c_b[3 * k + 1], c_b[3 * k + 2]);
        // e = l (u - t)
        let mut u_b = eb * l;
        let t_b = -eb * l;
        // ed = l w x u
        om_b += u.cross(&edb) * l;
        u_b += edb.cross(&om) * l;
        // curvature = l (alpha x u + w x (w x u))
        al_b += u.cross(&cb) * l;
        u_b += cb.cross(&al) * l;
        let v = om.cross(&u);
        om_b += v.cross(&cb) * l;
        let v_b = cb.cross(&om) * l;
        om_b += u.cross(&v_b);
        u_b += v_b.cross(&om);
        // rows: column j of the three rows is l (a_j x u)
        let jb = &*sc.jb6;
        let base = 3 * k * n;
        for s in f.model.support_of(pal) {
            if f.model.links[s.link].kind != JointKind::Revolute {
                continue;
            }
            let c = s.coord;
            let gc = V3::new(jb[base + c], jb[base + n + c], jb[base + 2 * n + c]);
            let a = kin.axis[s.link] * s.multiplier;
            kb.axis[s.link] += u.cross(&gc) * (l * s.multiplier);
            u_b += gc.cross(&a) * l;
        }
        for r in 0..3 {
            kb.rot[pal][(r, axis)] += u_b[r];
            sc.target_rot_bar[(r, axis)] += t_b[r];
        }
    }
    kb.omega[pal] += om_b;
    kb.alpha[pal] += al_b;
}

/// Joint limits (see [`crate::fabric::limits`]).
pub(crate) fn limits(
    f: &Fabric,
    q: &[f64],
    qd: &[f64],
    pull: &Pull,
    q_bar: &mut [f64],
    qd_bar: &mut [f64],
) {
    let p = &f.cfg.limits;
    if !p.enabled {
        return;
    }
    let m = &f.model;
    for i in 0..q.len() {
        for (sign, x) in [(1.0, q[i] - m.lower[i]), (-1.0, m.upper[i] - q[i])] {
            if !x.is_finite() {
                continue;
            }
            let xd = sign * qd[i];
            if let Some(v) = p.eval(x, xd) {
                let row = Row {
                    x,
                    xd,
                    g: v.g,
                    a_geo: v.a_geo,
                    a_force: v.a_force,
                    curvature: 0.0,
                };
                let (x_b, xd_b) = barrier_backward(p, x, xd, pull.coord(i, sign, &row));
                q_bar[i] += sign * x_b;
                qd_bar[i] += sign * xd_b;
            }
        }
    }
}

/// Joint speed limits (see [`crate::fabric::speed`]).
pub(crate) fn speed(f: &Fabric, qd: &[f64], pull: &Pull, qd_bar: &mut [f64]) {
    let p = &f.cfg.speed_limits;
    if !p.enabled {
        return;
    }
    for i in 0..qd.len() {
        let v = f.model.velocity[i];
        let Some((g, a)) = p.eval(qd[i], v) else {
            continue;
        };
        let row = Row {
            x: 1.0 - qd[i].abs() / v,
            xd: qd[i],
            g,
            a_geo: 0.0,
            a_force: a,
            curvature: 0.0,
        };
        let b = pull.coord(i, 1.0, &row);
        let y_raw = 1.0 - qd[i].abs() / v;
        let y = y_raw.max(p.floor);
        let s = p.engage / y - 1.0;
        let sign = qd[i].signum();
        let s_b = 2.0 * p.metric * s * b.g - sign * p.deceleration * v * b.force;
        if y_raw > p.floor {
            let y_b = -s_b * p.engage / (y * y);
            qd_bar[i] -= y_b * sign / v;
        }
    }
}

/// Posture (see [`crate::fabric::posture`]).
pub(crate) fn posture(f: &Fabric, q: &[f64], qd: &[f64], pull: &Pull, q_bar: &mut [f64]) {
    let p = &f.cfg.posture;
    if !p.enabled {
        return;
    }
    for &i in &f.posture_idx {
        let x = q[i] - f.cfg.default_config[i];
        let row = Row {
            x,
            xd: qd[i],
            g: p.metric,
            a_geo: 0.0,
            a_force: -p.gain * x,
            curvature: 0.0,
        };
        q_bar[i] -= p.gain * pull.coord(i, 1.0, &row).force;
    }
}

/// Finger targets (see [`crate::fabric::fingers`]).
#[allow(clippy::too_many_arguments)]
pub(crate) fn fingers(
    f: &Fabric,
    w: &Work,
    q: &[f64],
    qd: &[f64],
    pull: &Pull,
    q_bar: &mut [f64],
    qd_bar: &mut [f64],
    hand_bar: &mut [f64],
) {
    let p = &f.cfg.fingers;
    if !p.enabled {
        return;
    }
    let mut a = [0.0];
    for (j, &i) in f.hand_idx.iter().enumerate() {
        let e = q[i] - w.hand_target[j];
        let g = p.eval(&[e], &[qd[i]], &mut a);
        let row = Row {
            x: e,
            xd: qd[i],
            g,
            a_geo: 0.0,
            a_force: a[0],
            curvature: 0.0,
        };
        let b = pull.coord(i, 1.0, &row);
        let (mut e_b, mut ed_b) = ([0.0], [0.0]);
        attractor_backward(p, &[e], &[b.force], b.g, &mut e_b, &mut ed_b);
        q_bar[i] += e_b[0];
        hand_bar[j] -= e_b[0];
        qd_bar[i] += ed_b[0];
    }
}

/// The table plane (see [`crate::fabric::collision`]).
pub(crate) fn table(f: &Fabric, w: &Work, pull: &Pull, sc: &mut Scratch, kb: &mut KinBar) {
    let cp = &f.cfg.collision;
    let set = &f.collision;
    if !cp.table.enabled || set.prims.is_empty() {
        return;
    }
    let (model, kin) = (&f.model, &w.kin);
    set.world(kin, sc.prims);
    let ez = V3::z();
    for i in 0..set.prims.len() {
        if !set.prims[i].table {
            continue;
        }
        let (p, r) = set.lowest(kin, sc.prims, i);
        let x = p.z - r - cp.table_height;
        let link = set.prims[i].link;
        let (v, _) = point_motion(kin, link, p);
        let Some(b) = cp.table.eval(x, v.z) else {
            continue;
        };
        let (_, acc) = point_motion(kin, link, p);
        let cols = set.cols_of(i);
        for &c in cols {
            sc.row[c] = 0.0;
        }
        for_each_point_column(model, kin, link, p, |c, lin, _| sc.row[c] += lin.z);
        let row = Row {
            x,
            xd: v.z,
            g: b.g,
            a_geo: b.a_geo,
            a_force: b.a_force,
            curvature: acc.z,
        };
        let rb = pull.row(&row, sc.row, cols, sc.jb);
        let (x_b, xd_b) = barrier_backward(&cp.table, x, v.z, rb);
        let mut p_b = V3::new(0.0, 0.0, x_b);
        p_b += point_motion_backward(
            kin,
            link,
            p,
            V3::new(0.0, 0.0, xd_b),
            V3::new(0.0, 0.0, rb.curvature()),
            kb,
        );
        p_b += point_row_backward(model, kin, link, p, ez, 1.0, sc.jb, kb).0;
        rigid_point_backward(kin, link, p, p_b, kb);
    }
}
