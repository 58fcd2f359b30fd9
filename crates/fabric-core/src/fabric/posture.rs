//! Redundancy resolution: a weak spring of the arm (every joint that is not a hand joint)
//! towards the default configuration.
//!
//! Task space: each posture joint's coordinate, `x = q_i - q0_i` (J = e_i, no curvature):
//! force `a = -gain * x`, metric `metric` (small: the palm terms outweigh it, so it acts in
//! their null space and only settles the arm's redundant motion), no geometry.

use super::{Fabric, Row, Sink, Term};

/// Parameters of the posture term (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct PostureParams {
    /// Whether the term takes part.
    pub enabled: bool,
    /// Spring stiffness, 1/s^2.
    pub gain: f64,
    /// Metric (weight against the other terms).
    pub metric: f64,
}

pub(crate) fn emit<S: Sink>(f: &Fabric, q: &[f64], qd: &[f64], sink: &mut S) {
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
        sink.coord(Term::Posture, i, i, 1.0, &row);
    }
}
