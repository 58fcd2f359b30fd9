//! Finger joint targets: a conical attractor per hand joint towards its target (the default
//! configuration's hand when none is given).
//!
//! Task space: each hand joint's error `e = q_h - h*` (J = e_i, no curvature); force and
//! metric of [`super::AttractorParams`] on that one coordinate (so every joint gets the full
//! pull, however many others also move), no geometry.

use super::{Fabric, Row, Sink, Term, Work};

pub(crate) fn emit<S: Sink>(f: &Fabric, w: &mut Work, q: &[f64], qd: &[f64], sink: &mut S) {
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
        sink.coord(Term::Fingers, i, i, 1.0, &row);
    }
}
