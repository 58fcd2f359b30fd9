//! Frame Jacobians from the joint axes and positions of the last forward sweep.

use nalgebra::{Dim, Matrix, RawStorage, StorageMut, Vector3};

use crate::data::Data;
use crate::error::EvalError;
use crate::kinematics::check_frame;
use crate::model::{FrameId, JointKind, Model};

fn check_shape<R: Dim, C: Dim, S: RawStorage<f64, R, C>>(
    what: &'static str,
    out: &Matrix<f64, R, C, S>,
    rows: usize,
    cols: usize,
) -> Result<(), EvalError> {
    if out.shape() == (rows, cols) {
        Ok(())
    } else {
        Err(EvalError::Shape {
            what,
            expected: (rows, cols),
            got: out.shape(),
        })
    }
}

/// Zeroes `out` by index: nalgebra's `fill` on a generically strided matrix goes through an
/// iterator that costs several times more than these 3n or 6n stores.
#[inline]
fn zero<R: Dim, C: Dim, S: StorageMut<f64, R, C>>(out: &mut Matrix<f64, R, C, S>) {
    let (rows, cols) = out.shape();
    for c in 0..cols {
        for r in 0..rows {
            out[(r, c)] = 0.0;
        }
    }
}

/// Visits the column contributions `(column, linear, angular)` of every movable joint that
/// supports `frame`; a mimic joint contributes to its master's column, scaled.
#[inline]
fn for_each_column(
    model: &Model,
    data: &Data,
    f: usize,
    visit: impl FnMut(usize, Vector3<f64>, Vector3<f64>),
) {
    for_each_point_column(model, data, f, data.pos[f], visit)
}

/// [`for_each_column`] for the world point `x` moving rigidly with link `f` (not only its
/// origin): the columns of that point's Jacobian.
#[inline]
pub(crate) fn for_each_point_column(
    model: &Model,
    data: &Data,
    f: usize,
    x: Vector3<f64>,
    mut visit: impl FnMut(usize, Vector3<f64>, Vector3<f64>),
) {
    for s in model.support_of(f) {
        let a = data.axis[s.link] * s.multiplier;
        match model.links[s.link].kind {
            JointKind::Revolute => visit(s.coord, a.cross(&(x - data.pos[s.link])), a),
            JointKind::Prismatic => visit(s.coord, a, Vector3::zeros()),
            JointKind::Fixed => {}
        }
    }
}

/// 6 x n Jacobian of `frame`: rows 0-2 the linear velocity of its origin, rows 3-5 its angular
/// velocity, world axes. Valid after [`crate::forward_kinematics`] (or `forward_velocities`).
/// `out` may be any 6 x n matrix or view (e.g. a row-major buffer).
pub fn frame_jacobian<R: Dim, C: Dim, S: StorageMut<f64, R, C>>(
    model: &Model,
    data: &Data,
    frame: FrameId,
    out: &mut Matrix<f64, R, C, S>,
) -> Result<(), EvalError> {
    let f = check_frame(model, frame)?;
    check_shape("jacobian", out, 6, model.dof())?;
    zero(out);
    for_each_column(model, data, f, |c, lin, ang| {
        for k in 0..3 {
            out[(k, c)] += lin[k];
            out[(k + 3, c)] += ang[k];
        }
    });
    Ok(())
}

/// 3 x n point Jacobian of the origin of `frame` (the linear rows of [`frame_jacobian`]).
pub fn point_jacobian<R: Dim, C: Dim, S: StorageMut<f64, R, C>>(
    model: &Model,
    data: &Data,
    frame: FrameId,
    out: &mut Matrix<f64, R, C, S>,
) -> Result<(), EvalError> {
    let f = check_frame(model, frame)?;
    check_shape("point jacobian", out, 3, model.dof())?;
    zero(out);
    for_each_column(model, data, f, |c, lin, _| {
        for k in 0..3 {
            out[(k, c)] += lin[k];
        }
    });
    Ok(())
}
