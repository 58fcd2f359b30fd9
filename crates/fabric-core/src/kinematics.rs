//! Forward kinematics: link poses, velocities and bias accelerations in one root-to-leaves sweep.

use nalgebra::{Matrix3, Vector3};

use crate::data::Data;
use crate::error::EvalError;
use crate::model::{AxisKind, FrameId, JointKind, Model};

pub(crate) fn check_len(what: &'static str, v: &[f64], n: usize) -> Result<(), EvalError> {
    if v.len() == n {
        Ok(())
    } else {
        Err(EvalError::Length {
            what,
            expected: n,
            got: v.len(),
        })
    }
}

pub(crate) fn check_frame(model: &Model, frame: FrameId) -> Result<usize, EvalError> {
    if frame.0 < model.nframes() {
        Ok(frame.0)
    } else {
        Err(EvalError::Frame(frame.0))
    }
}

/// `m * R(axis, angle)`: for a coordinate axis only two columns of `m` mix.
#[inline]
fn rotate(m: &Matrix3<f64>, kind: AxisKind, axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let (m0, m1, m2) = (
        m.column(0).into_owned(),
        m.column(1).into_owned(),
        m.column(2).into_owned(),
    );
    match kind {
        AxisKind::X(sign) => {
            let s = sign * s;
            Matrix3::from_columns(&[m0, m1 * c + m2 * s, m2 * c - m1 * s])
        }
        AxisKind::Y(sign) => {
            let s = sign * s;
            Matrix3::from_columns(&[m0 * c - m2 * s, m1, m0 * s + m2 * c])
        }
        AxisKind::Z(sign) => {
            let s = sign * s;
            Matrix3::from_columns(&[m0 * c + m1 * s, m1 * c - m0 * s, m2])
        }
        AxisKind::General => m * axis_angle(axis, angle),
    }
}

/// Rotation by `angle` about the unit `axis` (Rodrigues).
#[inline]
fn axis_angle(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    Matrix3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

/// The one sweep behind every evaluation. `qd`/`qdd` absent means zero; `base_acc` is the
/// linear acceleration given to the root (`-gravity` turns RNEA's sweep into one with gravity).
#[inline]
pub(crate) fn sweep(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    qd: Option<&[f64]>,
    qdd: Option<&[f64]>,
    base_acc: Vector3<f64>,
) {
    sweep_links(model, data, model.links.len(), q, qd, qdd, base_acc)
}

/// [`sweep`] over the first `count` links only: links are in topological order, so every
/// ancestor of link `count - 1` is among them (what a task map that needs one frame uses).
#[inline]
pub(crate) fn sweep_links(
    model: &Model,
    data: &mut Data,
    count: usize,
    q: &[f64],
    qd: Option<&[f64]>,
    qdd: Option<&[f64]>,
    base_acc: Vector3<f64>,
) {
    let with_motion = qd.is_some() || qdd.is_some();
    for (i, link) in model.links[..count].iter().enumerate() {
        let Some(p) = link.parent else {
            data.rot[i] = Matrix3::identity();
            data.pos[i] = Vector3::zeros();
            data.omega[i] = Vector3::zeros();
            data.vel[i] = Vector3::zeros();
            data.alpha[i] = Vector3::zeros();
            data.acc[i] = base_acc;
            continue;
        };
        let rp = data.rot[p];
        let joint_rot = if link.origin_is_identity {
            rp
        } else {
            rp * link.origin_rot
        };
        let mut pos = data.pos[p] + rp * link.origin_pos;
        let axis = joint_rot * link.axis;
        let (value, rate, accel) = match link.coord {
            Some(c) => (
                link.multiplier * q[c] + link.offset,
                qd.map_or(0.0, |v| link.multiplier * v[c]),
                qdd.map_or(0.0, |v| link.multiplier * v[c]),
            ),
            None => (0.0, 0.0, 0.0),
        };
        data.rot[i] = match link.kind {
            JointKind::Revolute => rotate(&joint_rot, link.axis_kind, &link.axis, value),
            _ => joint_rot,
        };
        if link.kind == JointKind::Prismatic {
            pos += axis * value;
        }
        data.pos[i] = pos;
        data.axis[i] = axis;
        if !with_motion && base_acc == Vector3::zeros() {
            continue;
        }
        let (wp, vp, ap, accp) = (data.omega[p], data.vel[p], data.alpha[p], data.acc[p]);
        let r = pos - data.pos[p];
        let wxr = wp.cross(&r);
        let mut omega = wp;
        let mut vel = vp + wxr;
        let mut alpha = ap;
        let mut acc = accp + ap.cross(&r) + wp.cross(&wxr);
        match link.kind {
            JointKind::Revolute => {
                let w = axis * rate;
                omega += w;
                alpha += wp.cross(&w) + axis * accel;
            }
            JointKind::Prismatic => {
                let v = axis * rate;
                vel += v;
                acc += 2.0 * wp.cross(&v) + axis * accel;
            }
            JointKind::Fixed => {}
        }
        data.omega[i] = omega;
        data.vel[i] = vel;
        data.alpha[i] = alpha;
        data.acc[i] = acc;
    }
}

/// Link poses for configuration `q` into `data.rot` / `data.pos` (and joint axes into
/// `data.axis`): all that Jacobians need.
pub fn forward_kinematics(model: &Model, data: &mut Data, q: &[f64]) -> Result<(), EvalError> {
    check_len("q", q, model.dof())?;
    sweep(model, data, q, None, None, Vector3::zeros());
    Ok(())
}

/// Poses, velocities and the bias accelerations at qdd = 0 (so `data.acc[f]` = Jd*qd of the
/// origin of frame f), in one sweep.
pub fn forward_velocities(
    model: &Model,
    data: &mut Data,
    q: &[f64],
    qd: &[f64],
) -> Result<(), EvalError> {
    check_len("q", q, model.dof())?;
    check_len("qd", qd, model.dof())?;
    sweep(model, data, q, Some(qd), None, Vector3::zeros());
    Ok(())
}

/// [`forward_velocities`] for the links up to and including `frame` in topological order
/// (its whole path from the root among them); the other links' entries are left as they
/// were. Valid for `frame` and its ancestors.
pub fn forward_velocities_to(
    model: &Model,
    data: &mut Data,
    frame: FrameId,
    q: &[f64],
    qd: &[f64],
) -> Result<(), EvalError> {
    check_len("q", q, model.dof())?;
    check_len("qd", qd, model.dof())?;
    let f = check_frame(model, frame)?;
    sweep_links(model, data, f + 1, q, Some(qd), None, Vector3::zeros());
    Ok(())
}

/// Jd*qd of the origin of `frame`: its classical linear acceleration at qdd = 0. Valid after
/// [`forward_velocities`].
pub fn point_jdot_qdot(
    model: &Model,
    data: &Data,
    frame: FrameId,
) -> Result<Vector3<f64>, EvalError> {
    let f = check_frame(model, frame)?;
    Ok(data.acc[f])
}
