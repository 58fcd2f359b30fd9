//! The palm position attractor, and the conical attractor it shares with the orientation and
//! finger terms.
//!
//! Task space: the error `e = x - x*` (the palm origin minus its target, in the root frame),
//! `ed = J qd`. With `r = |e|`:
//!
//! - force `a = -gain * tanh(sharpness * r) * e / r - damping * ed`: the negative gradient of
//!   the potential `(gain / sharpness) * log cosh(sharpness * r)` (conical far away: a constant
//!   pull of `gain`; quadratic near the target: stiffness `gain * sharpness`), plus an optional
//!   damping of the error's rate;
//! - metric `g I`, `g = metric_far + (metric_near - metric_far) * exp(-(r / metric_radius)^2)`
//!   (isotropic; heavier near the target, so the palm wins over posture there);
//! - geometry: none (`a_geo = 0`: straight lines in the task space; only the map's curvature
//!   `Jd qd` enters, on the geometry side).

/// Parameters of a conical attractor (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct AttractorParams {
    /// Whether the term takes part.
    pub enabled: bool,
    /// Largest pull (task units / s^2).
    pub gain: f64,
    /// 1 / the radius where the pull turns from linear to constant (1 / task units).
    pub sharpness: f64,
    /// Metric far from the target.
    pub metric_far: f64,
    /// Metric at the target.
    pub metric_near: f64,
    /// Radius of the switch between the two (task units).
    pub metric_radius: f64,
    /// Damping of the error's rate (1/s); 0 leaves damping to the fabric's.
    pub damping: f64,
}

impl AttractorParams {
    /// Writes the force of error `e` (rate `ed`) into `a` and returns the metric `g`.
    #[inline]
    pub fn eval(&self, e: &[f64], ed: &[f64], a: &mut [f64]) -> f64 {
        let r = e.iter().map(|v| v * v).sum::<f64>().sqrt();
        // tanh(k r) / r, its limit k at r = 0
        let pull = if r > 1e-12 {
            self.gain * (self.sharpness * r).tanh() / r
        } else {
            self.gain * self.sharpness
        };
        for i in 0..e.len() {
            a[i] = -pull * e[i] - self.damping * ed[i];
        }
        let w = (-(r / self.metric_radius).powi(2)).exp();
        self.metric_far + (self.metric_near - self.metric_far) * w
    }
}

use super::{Fabric, FabricInfo, Row, Sink, Term, Work};

/// The palm position rows: `e = x_palm - x*`, `J` the palm origin's point Jacobian,
/// curvature `Jd qd` of the palm origin.
pub(crate) fn emit_position<S: Sink>(
    f: &Fabric,
    w: &mut Work,
    sink: &mut S,
    info: &mut FabricInfo,
) {
    let p = &f.cfg.position;
    let pal = f.palm.0;
    let e = w.kin.pos[pal] - w.palm_target;
    info.position_error = e.norm();
    if !p.enabled {
        return;
    }
    let v = w.kin.vel[pal];
    let c = w.kin.acc[pal];
    for r in 0..3 {
        w.e[r] = e[r];
        w.ed[r] = v[r];
    }
    let g = p.eval(&w.e[..3], &w.ed[..3], &mut w.a[..3]);
    for r in 0..3 {
        for &col in &f.palm_cols {
            w.row[col] = w.jac6[(r, col)];
        }
        let row = Row {
            x: e[r],
            xd: v[r],
            g,
            a_geo: 0.0,
            a_force: w.a[r],
            curvature: c[r],
        };
        sink.row(Term::Position, r, &row, &w.row, &f.palm_cols);
    }
}
