//! Reverse mode of self-collision (see [`crate::fabric::collision`]): the pair distance between
//! the closest points of two segments, its rate, its Jacobian row and its curvature (closest
//! points sliding along their segments), pulled back through the closest points' parameters
//! (per branch of the clamped solution) to the segments' ends and the links' kinematics.

use nalgebra::Vector3;

use super::kin::{point_motion, point_motion_backward, point_row_backward, rigid_point_backward};
use super::terms::Scratch;
use super::{barrier_backward, KinBar, Pull};
use crate::fabric::collision::WorldPrim;
use crate::fabric::{Fabric, Row, Work};
use crate::jacobian::for_each_point_column;

type V3 = Vector3<f64>;

const EPS: f64 = 1e-18;

/// Adjoints of the segment ends `(p1, q1, p2, q2)`.
#[derive(Debug, Default, Clone, Copy)]
struct Ends {
    p1: V3,
    q1: V3,
    p2: V3,
    q2: V3,
}

/// Reverse of `collision::closest_points` (`pa = p1 + s d1`, `pb = p2 + t d2`, `(s, t)` by the clamped
/// solution's branch): adds the ends' adjoints from those of `pa` and `pb`.
fn closest_points_backward(p1: V3, q1: V3, p2: V3, q2: V3, pa_b: V3, pb_b: V3, out: &mut Ends) {
    let (d1, d2, r) = (q1 - p1, q2 - p2, p1 - p2);
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    // the forward's branch and parameters
    let interior = |v: f64| v > 0.0 && v < 1.0;
    let (mut a_b, mut e_b, mut f_b, mut c_b, mut b_b) = (0.0, 0.0, 0.0, 0.0, 0.0);
    let (s, t);
    // (s_raw, which formula) recorded so the reverse can follow it
    enum S {
        Const,
        MinusCOverA(f64),
        BMinusCOverA(f64),
        Free { raw: f64, denom: f64 },
    }
    enum T {
        Const,
        FOverE(f64),
        Line,
    }
    let (s_kind, t_kind);
    if a <= EPS && e <= EPS {
        (s, t) = (0.0, 0.0);
        (s_kind, t_kind) = (S::Const, T::Const);
    } else if a <= EPS {
        s = 0.0;
        let raw = f / e;
        t = raw.clamp(0.0, 1.0);
        (s_kind, t_kind) = (S::Const, T::FOverE(raw));
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            t = 0.0;
            let raw = -c / a;
            s = raw.clamp(0.0, 1.0);
            (s_kind, t_kind) = (S::MinusCOverA(raw), T::Const);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let (s0, s0_kind) = if denom > EPS {
                let raw = (b * f - c * e) / denom;
                (raw.clamp(0.0, 1.0), S::Free { raw, denom })
            } else {
                (0.0, S::Const)
            };
            let t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t = 0.0;
                let raw = -c / a;
                s = raw.clamp(0.0, 1.0);
                (s_kind, t_kind) = (S::MinusCOverA(raw), T::Const);
            } else if t0 > 1.0 {
                t = 1.0;
                let raw = (b - c) / a;
                s = raw.clamp(0.0, 1.0);
                (s_kind, t_kind) = (S::BMinusCOverA(raw), T::Const);
            } else {
                (s, t) = (s0, t0);
                (s_kind, t_kind) = (s0_kind, T::Line);
            }
        }
    }
    // pa = p1 + s d1, pb = p2 + t d2
    let mut d1_b = pa_b * s;
    let mut d2_b = pb_b * t;
    let mut s_b = d1.dot(&pa_b);
    let t_b = d2.dot(&pb_b);
    out.p1 += pa_b;
    out.p2 += pb_b;
    match t_kind {
        T::Const => {}
        T::FOverE(raw) => {
            if interior(raw) {
                f_b += t_b / e;
                e_b -= t_b * t / e;
            }
        }
        T::Line => {
            // t = (b s0 + f) / e, s0 = s
            let b = d1.dot(&d2);
            b_b += t_b * s / e;
            s_b += t_b * b / e;
            f_b += t_b / e;
            e_b -= t_b * t / e;
        }
    }
    match s_kind {
        S::Const => {}
        S::MinusCOverA(raw) => {
            if interior(raw) {
                c_b -= s_b / a;
                a_b -= s_b * s / a;
            }
        }
        S::BMinusCOverA(raw) => {
            if interior(raw) {
                b_b += s_b / a;
                c_b -= s_b / a;
                a_b -= s_b * s / a;
            }
        }
        S::Free { raw, denom } => {
            if interior(raw) {
                let b = d1.dot(&d2);
                let c = d1.dot(&r);
                let num_b = s_b / denom;
                let den_b = -s_b * raw / denom;
                b_b += num_b * f;
                f_b += num_b * b;
                c_b -= num_b * e;
                e_b -= num_b * c;
                a_b += den_b * e;
                e_b += den_b * a;
                b_b -= 2.0 * b * den_b;
            }
        }
    }
    // a = d1.d1, e = d2.d2, f = d2.r, c = d1.r, b = d1.d2
    let r_b = d2 * f_b + d1 * c_b;
    d1_b += d1 * (2.0 * a_b) + r * c_b + d2 * b_b;
    d2_b += d2 * (2.0 * e_b) + r * f_b + d1 * b_b;
    // r = p1 - p2, d1 = q1 - p1, d2 = q2 - p2
    out.p1 += r_b - d1_b;
    out.p2 -= r_b + d2_b;
    out.q1 += d1_b;
    out.q2 += d2_b;
}

/// Inputs of the pair curvature (the forward's `pair_curvature`).
struct Curv {
    d1: V3,
    d2: V3,
    si: bool,
    ti: bool,
    dp: V3,
    n: V3,
    len: f64,
    dv: V3,
    da: V3,
    wa: V3,
    wb: V3,
}

/// The sliding rates of the closest points and the intermediates of their branch (`case` 1:
/// both slide, 2: only `pa`, 3: only `pb`, 0: neither).
struct Rates {
    case: u8,
    sd: f64,
    td: f64,
    r1: f64,
    r2: f64,
    b: f64,
    det: f64,
    w1: V3,
    w2: V3,
}

/// Adjoints of the curvature's inputs.
#[derive(Default)]
struct CurvBar {
    d1: V3,
    d2: V3,
    dp: V3,
    n: V3,
    len: f64,
    dv: V3,
    da: V3,
    wa: V3,
    wb: V3,
}

impl Curv {
    #[allow(clippy::too_many_arguments)]
    fn new(
        wpa: &WorldPrim,
        wpb: &WorldPrim,
        pa: V3,
        pb: V3,
        len: f64,
        dv: V3,
        da: V3,
        wa: V3,
        wb: V3,
    ) -> Self {
        let (d1, d2) = (wpa.b - wpa.a, wpb.b - wpb.a);
        let (e1, e2) = (d1.norm_squared(), d2.norm_squared());
        let inside = |p: V3, a: V3, d: V3, e: f64| {
            e > 1e-18 && {
                let s = (p - a).dot(&d) / e;
                s > 1e-9 && s < 1.0 - 1e-9
            }
        };
        let dp = pa - pb;
        Curv {
            d1,
            d2,
            si: inside(pa, wpa.a, d1, e1),
            ti: inside(pb, wpb.a, d2, e2),
            dp,
            n: dp / len,
            len,
            dv,
            da,
            wa,
            wb,
        }
    }

    /// The branch and `(sd, td)`, with what the reverse needs.
    fn rates(&self) -> Rates {
        let (d1, d2) = (self.d1, self.d2);
        let (e1, e2) = (d1.norm_squared(), d2.norm_squared());
        let (w1, w2) = (self.wa.cross(&d1), self.wb.cross(&d2));
        let r1 = -(w1.dot(&self.dp) + d1.dot(&self.dv));
        let r2 = -(w2.dot(&self.dp) + d2.dot(&self.dv));
        let b = d1.dot(&d2);
        let det = -e1 * e2 + b * b;
        let (mut sd, mut td, mut case) = (0.0, 0.0, 0u8);
        if self.si && self.ti && det.abs() > 1e-12 * e1 * e2 {
            sd = (-e2 * r1 + b * r2) / det;
            td = (e1 * r2 - b * r1) / det;
            case = 1;
        } else if self.si {
            sd = r1 / e1;
            case = 2;
        } else if self.ti {
            td = -r2 / e2;
            case = 3;
        }
        Rates {
            case,
            sd,
            td,
            r1,
            r2,
            b,
            det,
            w1,
            w2,
        }
    }

    /// The curvature itself (the forward's `pair_curvature`).
    fn value(&self) -> f64 {
        let Rates { sd, td, w1, w2, .. } = self.rates();
        let dpd = self.dv + self.d1 * sd - self.d2 * td;
        let nd = self.n.dot(&dpd);
        self.n.dot(&(self.da + w1 * (2.0 * sd) - w2 * (2.0 * td)))
            + (dpd.norm_squared() - nd * nd) / self.len
    }

    /// Reverse with the adjoint `cb` of the curvature.
    fn backward(&self, cb: f64, out: &mut CurvBar) {
        let (d1, d2, n) = (self.d1, self.d2, self.n);
        let (e1, e2) = (d1.norm_squared(), d2.norm_squared());
        let Rates {
            case,
            sd,
            td,
            r1,
            r2,
            b,
            det,
            w1,
            w2,
        } = self.rates();
        let dpd = self.dv + d1 * sd - d2 * td;
        let nd = n.dot(&dpd);
        let h = self.da + w1 * (2.0 * sd) - w2 * (2.0 * td);
        let tail = (dpd.norm_squared() - nd * nd) / self.len;
        // res = n . h + tail
        out.n += h * cb;
        out.da += n * cb;
        let mut sd_b = cb * 2.0 * n.dot(&w1);
        let mut td_b = -cb * 2.0 * n.dot(&w2);
        let mut w1_b = n * (cb * 2.0 * sd);
        let mut w2_b = n * (-cb * 2.0 * td);
        let dpd_b = (dpd * 2.0 - n * (2.0 * nd)) * (cb / self.len);
        out.n -= dpd * (cb * 2.0 * nd / self.len);
        out.len -= cb * tail / self.len;
        // dpd = dv + d1 sd - d2 td
        out.dv += dpd_b;
        let mut d1_b = dpd_b * sd;
        sd_b += d1.dot(&dpd_b);
        let mut d2_b = -dpd_b * td;
        td_b -= d2.dot(&dpd_b);
        let (mut r1_b, mut r2_b, mut b_b, mut e1_b, mut e2_b) = (0.0, 0.0, 0.0, 0.0, 0.0);
        match case {
            1 => {
                r1_b = (-e2 * sd_b - b * td_b) / det;
                r2_b = (b * sd_b + e1 * td_b) / det;
                e2_b -= r1 * sd_b / det;
                b_b += (r2 * sd_b - r1 * td_b) / det;
                e1_b += r2 * td_b / det;
                let det_b = -(sd * sd_b + td * td_b) / det;
                b_b += 2.0 * b * det_b;
                e1_b -= e2 * det_b;
                e2_b -= e1 * det_b;
            }
            2 => {
                r1_b = sd_b / e1;
                e1_b -= sd * sd_b / e1;
            }
            3 => {
                r2_b = -td_b / e2;
                e2_b -= td * td_b / e2;
            }
            _ => {}
        }
        // r1 = -(w1 . dp + d1 . dv), r2 likewise
        w1_b -= self.dp * r1_b;
        out.dp -= w1 * r1_b + w2 * r2_b;
        d1_b -= self.dv * r1_b;
        out.dv -= d1 * r1_b + d2 * r2_b;
        w2_b -= self.dp * r2_b;
        d2_b -= self.dv * r2_b;
        // b, e1, e2
        d1_b += d2 * b_b + d1 * (2.0 * e1_b);
        d2_b += d1 * b_b + d2 * (2.0 * e2_b);
        // w1 = wa x d1, w2 = wb x d2
        out.wa += d1.cross(&w1_b);
        d1_b += w1_b.cross(&self.wa);
        out.wb += d2.cross(&w2_b);
        d2_b += w2_b.cross(&self.wb);
        out.d1 += d1_b;
        out.d2 += d2_b;
    }
}

/// Self-collision pairs.
pub(crate) fn pairs(f: &Fabric, w: &Work, pull: &Pull, sc: &mut Scratch, kb: &mut KinBar) {
    let cp = &f.cfg.collision;
    let set = &f.collision;
    if !cp.pairs.enabled || set.prims.is_empty() {
        return;
    }
    let (model, kin) = (&f.model, &w.kin);
    // the table term filled sc.prims when enabled; fill them here in any case
    set.world(kin, sc.prims);
    let reach = cp.pairs.engage;
    for (k, &(i, j)) in set.pairs.iter().enumerate() {
        let (wa, wb) = (sc.prims[i], sc.prims[j]);
        let far = wa.bound + wb.bound + reach;
        if (wa.centre - wb.centre).norm_squared() >= far * far {
            continue;
        }
        let (x, pa, pb) = set.distance(sc.prims, i, j);
        let dp = pa - pb;
        let len = dp.norm();
        let ok = len > 1e-12;
        let n = if ok { dp / len } else { V3::z() };
        let (la, lb) = (set.prims[i].link, set.prims[j].link);
        let (va, aa) = point_motion(kin, la, pa);
        let (vb, ab) = point_motion(kin, lb, pb);
        let dv = va - vb;
        let xd = n.dot(&dv);
        let Some(bv) = cp.pairs.eval(x, xd) else {
            continue;
        };
        let curv = ok.then(|| {
            Curv::new(
                &wa,
                &wb,
                pa,
                pb,
                len,
                dv,
                aa - ab,
                kin.omega[la],
                kin.omega[lb],
            )
        });
        let curvature = curv.as_ref().map_or(0.0, Curv::value);
        let cols = set.pair_cols_of(k);
        for &c in cols {
            sc.row[c] = 0.0;
        }
        for_each_point_column(model, kin, la, pa, |c, lin, _| sc.row[c] += n.dot(&lin));
        for_each_point_column(model, kin, lb, pb, |c, lin, _| sc.row[c] -= n.dot(&lin));
        let row = Row {
            x,
            xd,
            g: bv.g,
            a_geo: bv.a_geo,
            a_force: bv.a_force,
            curvature,
        };
        let rb = pull.row(&row, sc.row, cols, sc.jb);
        let (x_b, xd_b) = barrier_backward(&cp.pairs, x, xd, rb);
        let mut cbar = CurvBar {
            len: x_b,
            ..Default::default()
        };
        // xd = n . dv
        cbar.n += dv * xd_b;
        cbar.dv += n * xd_b;
        if let Some(c) = &curv {
            c.backward(rb.curvature(), &mut cbar);
        }
        // the row n^T (J(pa) - J(pb))
        let (mut pa_b, n1) = point_row_backward(model, kin, la, pa, n, 1.0, sc.jb, kb);
        let (mut pb_b, n2) = point_row_backward(model, kin, lb, pb, n, -1.0, sc.jb, kb);
        cbar.n += n1 + n2;
        // dv = va - vb, da = aa - ab
        pa_b += point_motion_backward(kin, la, pa, cbar.dv, cbar.da, kb);
        pb_b += point_motion_backward(kin, lb, pb, -cbar.dv, -cbar.da, kb);
        kb.omega[la] += cbar.wa;
        kb.omega[lb] += cbar.wb;
        // n = dp / len, len = |dp| (x = len - radii)
        if ok {
            let dp_b = (cbar.n - n * n.dot(&cbar.n)) / len + n * cbar.len + cbar.dp;
            pa_b += dp_b;
            pb_b -= dp_b;
        }
        // the closest points, then the segments (d1 = b - a of each)
        let mut ends = Ends::default();
        closest_points_backward(wa.a, wa.b, wb.a, wb.b, pa_b, pb_b, &mut ends);
        ends.q1 += cbar.d1;
        ends.p1 -= cbar.d1;
        ends.q2 += cbar.d2;
        ends.p2 -= cbar.d2;
        rigid_point_backward(kin, la, wa.a, ends.p1, kb);
        rigid_point_backward(kin, la, wa.b, ends.q1, kb);
        rigid_point_backward(kin, lb, wb.a, ends.p2, kb);
        rigid_point_backward(kin, lb, wb.b, ends.q2, kb);
    }
}
