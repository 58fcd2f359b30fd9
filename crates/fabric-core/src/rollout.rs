//! Algorithm 2: motion generation by explicit Euler (spec "Motion generation"), or by the
//! semi-implicit Euler step a file may ask for ([`Integrator`]).

use crate::error::EvalError;
use crate::policy::{Policy, PolicyData};
pub use crate::policy_file::Integrator;

/// A `steps`-step rollout from `(q0, qd0)`: rows of `q_out` / `qd_out` (row-major,
/// `(steps + 1) x n`) are the states, the first the initial one. Allocation-free.
#[allow(clippy::too_many_arguments)]
pub fn rollout(
    policy: &Policy,
    data: &mut PolicyData,
    q0: &[f64],
    qd0: &[f64],
    p: &[f64],
    steps: usize,
    dt: f64,
    q_out: &mut [f64],
    qd_out: &mut [f64],
) -> Result<(), EvalError> {
    let n = policy.dof();
    crate::kinematics::check_len("q0", q0, n)?;
    crate::kinematics::check_len("qd0", qd0, n)?;
    crate::kinematics::check_len("q_out", q_out, (steps + 1) * n)?;
    crate::kinematics::check_len("qd_out", qd_out, (steps + 1) * n)?;
    q_out[..n].copy_from_slice(q0);
    qd_out[..n].copy_from_slice(qd0);
    for s in 0..steps {
        let (done_q, next_q) = q_out.split_at_mut((s + 1) * n);
        let (done_qd, next_qd) = qd_out.split_at_mut((s + 1) * n);
        let (q, qd) = (&done_q[s * n..], &done_qd[s * n..]);
        policy.acceleration(data, q, qd, p)?;
        let integrator = policy.file.integrator;
        advance(
            integrator,
            q,
            qd,
            &data.qdd,
            dt,
            &mut next_q[..n],
            &mut next_qd[..n],
        );
    }
    Ok(())
}

/// Algorithm 2's update from `(q, qd)` with acceleration `qdd`: explicit Euler `q' = q + qd
/// dt`, `qd' = qd + qdd dt` (the new position uses the old velocity), or semi-implicit Euler
/// `qd' = qd + qdd dt`, `q' = q + qd' dt`.
#[inline]
pub(crate) fn advance(
    integrator: Integrator,
    q: &[f64],
    qd: &[f64],
    qdd: &[f64],
    dt: f64,
    next_q: &mut [f64],
    next_qd: &mut [f64],
) {
    match integrator {
        Integrator::ExplicitEuler => {
            for i in 0..next_q.len() {
                next_q[i] = q[i] + qd[i] * dt;
                next_qd[i] = qd[i] + qdd[i] * dt;
            }
        }
        Integrator::SemiImplicitEuler => {
            for i in 0..next_q.len() {
                next_qd[i] = qd[i] + qdd[i] * dt;
                next_q[i] = q[i] + next_qd[i] * dt;
            }
        }
    }
}
