//! Joint-limit avoidance on both bounds of every joint with finite limits: a
//! [`super::BarrierParams`] barrier on `x = q_i - lower_i` (J = e_i) and on
//! `x = upper_i - q_i` (J = -e_i); no curvature (the maps are linear).

use super::{Fabric, Row, Sink, Term};

pub(crate) fn emit<S: Sink>(f: &Fabric, q: &[f64], qd: &[f64], sink: &mut S) {
    let p = &f.cfg.limits;
    if !p.enabled {
        return;
    }
    let m = &f.model;
    for i in 0..q.len() {
        for (side, sign, x) in [(0, 1.0, q[i] - m.lower[i]), (1, -1.0, m.upper[i] - q[i])] {
            if !x.is_finite() {
                continue; // a continuous joint has no limit on this side
            }
            let xd = sign * qd[i];
            if let Some(b) = p.eval(x, xd) {
                let row = Row {
                    x,
                    xd,
                    g: b.g,
                    a_geo: b.a_geo,
                    a_force: b.a_force,
                    curvature: 0.0,
                };
                sink.coord(Term::Limits, 2 * i + side, i, sign, &row);
            }
        }
    }
}
