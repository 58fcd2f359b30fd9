//! Inverse dynamics by the recursive Newton-Euler algorithm, in world axes.
//!
//! Forward sweep: link velocities and accelerations, with the root accelerated by -gravity (the
//! usual trick that adds gravity to every link). Backward sweep: each link's net force and moment
//! about its origin, accumulated into its parent; a joint's torque is its axis dotted with them.

use nalgebra::Vector3;

use crate::data::Data;
use crate::error::EvalError;
use crate::kinematics::{check_len, sweep};
use crate::model::{JointKind, Model, GRAVITY};

/// Net force and moment (about the link origin) that each link needs, from the forward sweep.
fn link_wrenches(model: &Model, data: &mut Data) {
    for (i, l) in model.links.iter().enumerate() {
        let rot = data.rot[i];
        let c = rot * l.com;
        let (w, al) = (data.omega[i], data.alpha[i]);
        let a_com = data.acc[i] + al.cross(&c) + w.cross(&w.cross(&c));
        let f = a_com * l.mass;
        let inertia = rot * l.inertia * rot.transpose();
        let n = inertia * al + w.cross(&(inertia * w));
        data.force[i] = f;
        data.moment[i] = n + c.cross(&f);
    }
}

/// At rest only gravity acts: the wrench is the weight at the centre of mass, no inertia term.
fn static_wrenches(model: &Model, data: &mut Data) {
    let up = -Vector3::from(GRAVITY);
    for (i, l) in model.links.iter().enumerate() {
        let c = data.rot[i] * l.com;
        let f = up * l.mass;
        data.force[i] = f;
        data.moment[i] = c.cross(&f);
    }
}

/// Leaves-to-root accumulation of the wrenches; each joint's torque is its share along its axis.
fn backward(model: &Model, data: &mut Data, tau: &mut [f64]) {
    tau.fill(0.0);
    for i in (0..model.links.len()).rev() {
        let l = &model.links[i];
        let (f, m) = (data.force[i], data.moment[i]);
        if let Some(c) = l.coord {
            let a = data.axis[i];
            let t = match l.kind {
                JointKind::Revolute => a.dot(&m),
                JointKind::Prismatic => a.dot(&f),
                JointKind::Fixed => 0.0,
            };
            tau[c] += l.multiplier * t;
        }
        if let Some(p) = l.parent {
            let r = data.pos[i] - data.pos[p];
            data.force[p] += f;
            data.moment[p] += m + r.cross(&f);
        }
    }
}

/// Joint torques `tau = M(q) qdd + C(q, qd) qd + g(q)` (gravity `GRAVITY`) into `tau`.
pub fn rnea(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    qd: &[f64],
    qdd: &[f64],
    tau: &mut [f64],
) -> Result<(), EvalError> {
    let n = model.dof();
    check_len("q", q, n)?;
    check_len("qd", qd, n)?;
    check_len("qdd", qdd, n)?;
    check_len("tau", tau, n)?;
    sweep(model, data, q, Some(qd), Some(qdd), -Vector3::from(GRAVITY));
    link_wrenches(model, data);
    backward(model, data, tau);
    Ok(())
}

/// Gravity torques `g(q)` (RNEA at qd = qdd = 0) into `tau`. At rest every link's acceleration
/// is the root's, so the forward sweep needs poses only.
pub fn gravity_torques(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    tau: &mut [f64],
) -> Result<(), EvalError> {
    let n = model.dof();
    check_len("q", q, n)?;
    check_len("tau", tau, n)?;
    sweep(model, data, q, None, None, Vector3::zeros());
    static_wrenches(model, data);
    backward(model, data, tau);
    Ok(())
}
