//! Finger joint targets: a conical attractor of the hand joints towards the hand target (the
//! default configuration's hand when none is given).
//!
//! Task space: the hand joints' errors `e = q_h - h*` (J = the hand's coordinate rows, no
//! curvature); force and metric of [`super::AttractorParams`] over the whole hand vector, no
//! geometry.

use super::{Fabric, Row, Sink, Term, Work};

pub(crate) fn emit<S: Sink>(f: &Fabric, w: &mut Work, q: &[f64], qd: &[f64], sink: &mut S) {
    let p = &f.cfg.fingers;
    let nh = f.hand_idx.len();
    if !p.enabled || nh == 0 {
        return;
    }
    for (j, &i) in f.hand_idx.iter().enumerate() {
        w.e[j] = q[i] - w.hand_target[j];
        w.ed[j] = qd[i];
    }
    let g = p.eval(&w.e[..nh], &w.ed[..nh], &mut w.a[..nh]);
    for (j, &i) in f.hand_idx.iter().enumerate() {
        let row = Row {
            x: w.e[j],
            xd: w.ed[j],
            g,
            a_geo: 0.0,
            a_force: w.a[j],
            curvature: 0.0,
        };
        sink.coord(Term::Fingers, i, i, 1.0, &row);
    }
}
