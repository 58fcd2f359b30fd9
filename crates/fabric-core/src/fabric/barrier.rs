//! The one-dimensional barrier shared by the joint limits and the collision terms: a distance
//! `x > 0` to something not to touch, and its rate `xd`.
//!
//! With `x~ = max(x, floor)` and the engagement ratio `s = engage / x~ - 1` (zero at
//! `x = engage`, growing like `1/x` towards the obstacle), an engaged barrier (`x~ < engage`)
//! has
//!
//! - metric `g = metric * s^2` (zero with zero slope at the engagement distance, growing like
//!   `1/x^2`: near the obstacle the barrier outweighs every other term);
//! - geometry `a_geo = bending * xd^2 / x~` while approaching (`xd < 0`), else 0: HD2, so it
//!   bends paths away from the obstacle without changing the speed once energised;
//! - force `a_force = repulsion * s + braking * xd^2 / x~ - damping * xd` (the braking part
//!   while approaching only): the gradient of the barrier potential
//!   `repulsion * engage * (log(engage / x~) + x~ / engage - 1)`, infinite at the obstacle; a
//!   braking that is not energised away (HD2 too: alone, `xd` decays like `x^braking`, so an
//!   approach at any speed slows down geometrically and never arrives); and a damping of the
//!   distance's rate, so a state pressed against the barrier settles instead of bouncing (the
//!   barrier is stiff: with explicit Euler at step `dt`, `damping` should exceed about its
//!   stiffness times `dt`).
//!
//! Beyond the engagement distance the barrier is inactive (no row at all).

/// Parameters of a barrier (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct BarrierParams {
    /// Whether the term takes part.
    pub enabled: bool,
    /// Distance at which the barrier engages (rad for joint limits, m for collisions).
    pub engage: f64,
    /// Metric scale.
    pub metric: f64,
    /// Repulsive force scale, per s^2 (rad/s^2 or m/s^2 at `s = 1`, i.e. half the engagement
    /// distance).
    pub repulsion: f64,
    /// Geometry gain (dimensionless): `a_geo = bending * xd^2 / x`.
    pub bending: f64,
    /// Braking gain (dimensionless) of the forcing side: `braking * xd^2 / x`.
    pub braking: f64,
    /// Damping of the distance's rate while engaged, 1/s.
    pub damping: f64,
    /// Smallest distance the formulas use (a barrier already crossed pushes at its largest).
    pub floor: f64,
}

/// One engaged barrier: `(metric, a_geo, a_force)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarrierValue {
    /// Metric `g`.
    pub g: f64,
    /// Geometry acceleration (HD2).
    pub a_geo: f64,
    /// Forcing acceleration.
    pub a_force: f64,
}

impl BarrierParams {
    /// The barrier at distance `x`, rate `xd`; `None` when it is not engaged.
    #[inline]
    pub fn eval(&self, x: f64, xd: f64) -> Option<BarrierValue> {
        let xt = x.max(self.floor);
        if xt >= self.engage {
            return None;
        }
        let s = self.engage / xt - 1.0;
        let approach = if xd < 0.0 { xd * xd / xt } else { 0.0 };
        Some(BarrierValue {
            g: self.metric * s * s,
            a_geo: self.bending * approach,
            a_force: self.repulsion * s + self.braking * approach - self.damping * xd,
        })
    }
}
