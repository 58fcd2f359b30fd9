//! Energisation, damping and speed control: how the two solutions of the combined metric
//! become the acceleration.
//!
//! With `M = base_metric I + sum_k J_k^T G_k J_k` and the two right-hand sides
//! `r_geo = sum_k J_k^T G_k (a_geo,k - Jd_k qd)` (the geometries and every map's curvature:
//! HD2) and `r_force = sum_k J_k^T G_k a_force,k` (potentials, barriers' repulsion, braking),
//! `y_geo = M^-1 r_geo` and `y_force = M^-1 r_force`:
//!
//! 1. **Energise** the geometry with the Euclidean energy `qd^T qd / 2` (the NGF's):
//!    `a_e = y_geo - qd (qd . y_geo) / (qd . qd)` (0 at rest), so it turns paths without
//!    changing the speed;
//! 2. **Damp**: `beta_b = base + goal * exp(-(|e_palm| / goal_radius)^2)`, more damping near
//!    the palm target (`e_palm` the palm position error);
//! 3. **Speed control** with the stated execution energy `K = sum_i (qd_i / v_i)^2 / 2` (speed
//!    as a fraction of the velocity limits `v_i`) and its target
//!    `K* = execution_speed^2 / 2`: with `a_0 = a_e + y_force - beta_b qd` and its power
//!    `P = sum_i qd_i a_0,i / v_i^2`, the extra damping
//!    `beta_e = gate(u) * max(0, P + regulation_rate (K - K*)) / (2 K)` (`u = sqrt(2K)`,
//!    `gate` a smoothstep from 0 at `regulation_start * execution_speed` to 1 at
//!    `execution_speed`) makes `dK/dt = -regulation_rate (K - K*)` above the target speed:
//!    the fabric never runs faster than `execution_speed` for long;
//! 4. `qdd = a_e + y_force - beta qd`, `beta = min(beta_b + beta_e, max(max, beta_b))`.

/// Damping parameters (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct DampingParams {
    /// Damping everywhere, 1/s.
    pub base: f64,
    /// Extra damping at the palm target, 1/s.
    pub goal: f64,
    /// Radius of the extra damping, m.
    pub goal_radius: f64,
    /// Largest total damping, 1/s (with the speed control's).
    pub max: f64,
}

/// Speed-control parameters (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct EnergyParams {
    /// Target execution speed: the norm of `qd_i / v_i` (fraction of the velocity limits).
    pub execution_speed: f64,
    /// Fraction of `execution_speed` where the regulation starts to act.
    pub regulation_start: f64,
    /// Rate at which an execution energy above the target decays, 1/s.
    pub regulation_rate: f64,
}

/// The acceleration from the solutions (see the module doc); returns `(beta, K)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn finish(
    dp: &DampingParams,
    ep: &EnergyParams,
    qd: &[f64],
    y_geo: &[f64],
    y_force: &[f64],
    inv_v2: &[f64],
    palm_error: f64,
    qdd: &mut [f64],
) -> (f64, f64) {
    let n = qd.len();
    let qq: f64 = qd.iter().map(|v| v * v).sum();
    let proj = if qq > 1e-12 {
        qd.iter().zip(y_geo).map(|(a, b)| a * b).sum::<f64>() / qq
    } else {
        0.0
    };
    let beta_b = dp.base + dp.goal * (-(palm_error / dp.goal_radius).powi(2)).exp();
    let (mut k, mut power) = (0.0, 0.0);
    for i in 0..n {
        let a0 = y_geo[i] - qd[i] * proj + y_force[i] - beta_b * qd[i];
        qdd[i] = a0;
        k += 0.5 * inv_v2[i] * qd[i] * qd[i];
        power += inv_v2[i] * qd[i] * a0;
    }
    let target = 0.5 * ep.execution_speed * ep.execution_speed;
    let u = (2.0 * k).sqrt();
    let on = ep.regulation_start * ep.execution_speed;
    let t = ((u - on) / (ep.execution_speed - on)).clamp(0.0, 1.0);
    let gate = t * t * (3.0 - 2.0 * t);
    let beta_e = if gate > 0.0 && k > 0.0 {
        gate * (power + ep.regulation_rate * (k - target)).max(0.0) / (2.0 * k)
    } else {
        0.0
    };
    let beta = (beta_b + beta_e).min(dp.max.max(beta_b));
    let extra = beta - beta_b;
    for i in 0..n {
        qdd[i] -= extra * qd[i];
    }
    (beta, k)
}
