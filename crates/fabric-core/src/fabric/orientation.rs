//! The palm orientation attractor.
//!
//! Task space (6-D): the palm's x and z axes in the root frame, scaled by `length`, minus the
//! target's: `e = length * [R e_x - R* e_x; R e_z - R* e_z]`. For a unit axis `u = R e_k`,
//! `u' = w x u`, so its rows are `-length [u]_x J_w` (`J_w` the palm's angular Jacobian) and
//! its curvature `length (alpha x u + w x (w x u))` (`alpha` the palm's angular acceleration
//! at qdd = 0). Two axes fix the orientation; `|e| / length` is about the rotation angle
//! (between 1 and sqrt(2) times it, by axis). Force and metric: the conical attractor
//! ([`super::AttractorParams`]) on `e`, in length units.

use nalgebra::Vector3;

use super::attractor::AttractorParams;
use super::{Fabric, FabricInfo, Row, Sink, Term, Work};

/// Parameters of the orientation attractor (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct OrientationParams {
    /// The attractor on the scaled axes (gain in m/s^2 at `length`, sharpness in 1/m).
    pub attractor: AttractorParams,
    /// Length the axes are scaled by, m (turns angles into distances).
    pub length: f64,
}

/// Row `c` of the linear map `w -> w x u`: `(w x u)_c = coef . w`.
#[inline]
fn cross_row(u: &Vector3<f64>, c: usize) -> [f64; 3] {
    match c {
        0 => [0.0, u.z, -u.y],
        1 => [-u.z, 0.0, u.x],
        _ => [u.y, -u.x, 0.0],
    }
}

pub(crate) fn emit<S: Sink>(f: &Fabric, w: &mut Work, sink: &mut S, info: &mut FabricInfo) {
    let p = &f.cfg.orientation;
    let pal = f.palm.0;
    let rot = w.kin.rot[pal];
    // rotation angle between R and R*: cos = (tr(R*^T R) - 1) / 2
    let tr = (w.target_rot.transpose() * rot).trace();
    info.orientation_error = ((tr - 1.0) * 0.5).clamp(-1.0, 1.0).acos();
    if !p.attractor.enabled {
        return;
    }
    let (om, al) = (w.kin.omega[pal], w.kin.alpha[pal]);
    let l = p.length;
    let mut curv = [0.0; 6];
    for (k, axis) in [0usize, 2].into_iter().enumerate() {
        let u: Vector3<f64> = rot.column(axis).into_owned();
        let t: Vector3<f64> = w.target_rot.column(axis).into_owned();
        let ud = om.cross(&u);
        let ua = al.cross(&u) + om.cross(&ud);
        for c in 0..3 {
            w.e[3 * k + c] = l * (u[c] - t[c]);
            w.ed[3 * k + c] = l * ud[c];
            curv[3 * k + c] = l * ua[c];
        }
    }
    let g = p.attractor.eval(&w.e[..6], &w.ed[..6], &mut w.a[..6]);
    for (k, axis) in [0usize, 2].into_iter().enumerate() {
        let u: Vector3<f64> = rot.column(axis).into_owned();
        for c in 0..3 {
            let coef = cross_row(&u, c);
            for &col in &f.palm_cols {
                w.row[col] = l
                    * (coef[0] * w.jac6[(3, col)]
                        + coef[1] * w.jac6[(4, col)]
                        + coef[2] * w.jac6[(5, col)]);
            }
            let i = 3 * k + c;
            let row = Row {
                x: w.e[i],
                xd: w.ed[i],
                g,
                a_geo: 0.0,
                a_force: w.a[i],
                curvature: curv[i],
            };
            sink.row(Term::Orientation, i, &row, &w.row, &f.palm_cols);
        }
    }
}
