//! Joint speed limits: per joint, a barrier on the distance to the velocity limit, as a
//! fraction of it: `y = 1 - |qd_i| / v_i`.
//!
//! With `y~ = max(y, floor)` and `s = engage / y~ - 1`, an engaged joint (`y~ < engage`, i.e.
//! faster than `(1 - engage) v_i`) gets a row on its coordinate (J = e_i) with metric
//! `metric * s^2` and force `a = -sign(qd_i) * deceleration * v_i * s` (a braking
//! acceleration that grows without bound towards the limit; `deceleration` in 1/s). Not a
//! geometry, and its metric depends on the speed: it is a safety term that only acts near the
//! limit. Row coordinates: `x = y`, `xd = qd_i`.

use super::{Fabric, Row, Sink, Term};

/// Parameters of the joint speed limits (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct SpeedLimitParams {
    /// Whether the term takes part.
    pub enabled: bool,
    /// Engages above `(1 - engage)` of the velocity limit.
    pub engage: f64,
    /// Metric scale.
    pub metric: f64,
    /// Braking per unit of `s`, in velocity limits per second.
    pub deceleration: f64,
    /// Smallest `y` the formulas use.
    pub floor: f64,
}

impl SpeedLimitParams {
    /// `(metric, force)` of joint speed `qd` against limit `v`; `None` when not engaged.
    #[inline]
    pub fn eval(&self, qd: f64, v: f64) -> Option<(f64, f64)> {
        let y = (1.0 - qd.abs() / v).max(self.floor);
        if y >= self.engage {
            return None;
        }
        let s = self.engage / y - 1.0;
        Some((
            self.metric * s * s,
            -qd.signum() * self.deceleration * v * s,
        ))
    }
}

pub(crate) fn emit<S: Sink>(f: &Fabric, qd: &[f64], sink: &mut S) {
    let p = &f.cfg.speed_limits;
    if !p.enabled {
        return;
    }
    for i in 0..qd.len() {
        let v = f.model.velocity[i];
        if let Some((g, a)) = p.eval(qd[i], v) {
            let row = Row {
                x: 1.0 - qd[i].abs() / v,
                xd: qd[i],
                g,
                a_geo: 0.0,
                a_force: a,
                curvature: 0.0,
            };
            sink.coord(Term::SpeedLimits, i, i, 1.0, &row);
        }
    }
}
