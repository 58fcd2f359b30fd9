//! Collision avoidance: the robot's URDF collision primitives against the table plane and
//! against each other.
//!
//! **Primitives.** Every `<collision>` element of the URDF (meshes aside) becomes swept
//! spheres (capsules): a segment `[a, b]` in its link's frame and a radius, which together
//! contain the element: a sphere is a zero-length segment, a capsule itself, a cylinder the
//! capsule of its axis and radius, and a box of edges `l >= m >= s` is `ceil(m / s)` capsules
//! along its longest edge, side by side along the middle one, each of radius
//! `sqrt(s^2 + (m / ceil(m / s))^2) / 2` (the half diagonal of its slab's cross-section).
//!
//! **Table** (`z = table_height`, the root frame's z up): per primitive on a moving link, the
//! distance of its lowest point, `x = p_z - r - table_height` with `p` the lower segment end
//! and `r` its radius; for a box its exact lowest corner (`r = 0`). Row: `J = e_z^T J(p)`,
//! curvature `e_z . Jd qd(p)` (`p` as a point of its link). A [`super::BarrierParams`]
//! barrier.
//!
//! **Pairs** (self-collision): `x = |p_a - p_b| - r_a - r_b` between the closest points of two
//! primitives' segments; with `n = (p_a - p_b) / |p_a - p_b|`, `J = n^T (J(p_a) - J(p_b))`
//! (the closest points as points of their links) and the exact curvature of the distance,
//! the closest points sliding along their segments ([`pair_curvature`]). Which
//! pairs: every two primitives on links that do not move together, except (1) a link and its
//! ancestors or descendants with at most `neighbour_joints` moving joints between them
//! (neighbours, whose primitives meet around the joints), (2) pairs whose link names start with
//! the two prefixes of an `allow` entry (contacts that are allowed), (3) pairs that already
//! touch in the default configuration. A bounding-sphere test skips pairs that are farther
//! than the engagement distance.

use nalgebra::{Matrix3, Vector3};

use super::barrier::BarrierParams;
use super::{Fabric, FabricInfo, Row, Sink, Term, Work};
use crate::data::Data;
use crate::jacobian::for_each_point_column;
use crate::model::{Model, Shape};

/// Parameters of the collision terms (documented in docs/fabric.md).
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionParams {
    /// The table barrier (`enabled` switches the table term).
    pub table: BarrierParams,
    /// Height of the table plane in the root frame, m.
    pub table_height: f64,
    /// The self-collision barrier (`enabled` switches the pairs term).
    pub pairs: BarrierParams,
    /// Ancestor/descendant links with at most this many moving joints between them are not
    /// checked against each other.
    pub neighbour_joints: usize,
    /// Link-name prefix pairs that are never checked (allowed contacts).
    pub allow: Vec<(String, String)>,
}

/// A collision primitive as the fabric sees it (see the module doc).
#[derive(Debug, Clone)]
pub struct Primitive {
    /// Its link's name.
    pub link_name: String,
    /// Its link (index in the model's links).
    pub link: usize,
    /// Segment ends in the link frame.
    pub a: Vector3<f64>,
    /// See `a`.
    pub b: Vector3<f64>,
    /// Radius of the swept sphere.
    pub radius: f64,
    /// A box's centre, rotation and half edge lengths in the link frame (its exact lowest
    /// corner is used against the table).
    pub cuboid: Option<(Vector3<f64>, Matrix3<f64>, Vector3<f64>)>,
    /// Whether it is checked against the table (moving, and for a box the first of its
    /// capsules, which carries the box).
    pub table: bool,
    /// Whether some joint moves it.
    pub moving: bool,
}

/// A primitive in the root frame after an evaluation's kinematics.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct WorldPrim {
    pub(crate) a: Vector3<f64>,
    pub(crate) b: Vector3<f64>,
    pub(crate) centre: Vector3<f64>,
    pub(crate) bound: f64,
}

/// The primitives, the pairs checked, and the Jacobian columns their rows touch.
#[derive(Debug, Clone, Default)]
pub(crate) struct CollisionSet {
    pub(crate) prims: Vec<Primitive>,
    /// Per primitive, its link's support columns `cols[off..off + len]`.
    prim_cols: Vec<(usize, usize)>,
    /// The checked pairs and their columns (the union of both supports).
    pub(crate) pairs: Vec<(usize, usize)>,
    pair_cols: Vec<(usize, usize)>,
    cols: Vec<usize>,
}

fn support_cols(model: &Model, link: usize) -> Vec<usize> {
    let mut c: Vec<usize> = model.support_of(link).map(|s| s.coord).collect();
    c.sort_unstable();
    c.dedup();
    c
}

/// Moving joints from `desc` up to its ancestor `anc`; `None` when `anc` is not an ancestor.
fn joints_between(model: &Model, anc: usize, desc: usize) -> Option<usize> {
    let mut cur = desc;
    let mut joints = 0;
    while cur != anc {
        let l = &model.links[cur];
        if l.coord.is_some() {
            joints += 1;
        }
        cur = l.parent?;
    }
    Some(joints)
}

/// The primitives of `model` (meshes are skipped; their count is returned).
pub(crate) fn primitives(model: &Model) -> (Vec<Primitive>, usize) {
    let mut out = Vec::new();
    let mut meshes = 0;
    for c in &model.collisions {
        let z = c.rot.column(2).into_owned();
        let moving = model.movable_above[c.link].is_some();
        let (a, b, radius) = match c.shape {
            Shape::Sphere { radius } => (c.pos, c.pos, radius),
            Shape::Capsule { radius, length } | Shape::Cylinder { radius, length } => {
                let h = z * (0.5 * length);
                (c.pos - h, c.pos + h, radius)
            }
            Shape::Box { size } => {
                // longest edge k, then j, then i (shortest): `m` capsules along k, side by
                // side along j, each covering a (size_j / m) x size_i slab
                let mut order = [0usize, 1, 2];
                order.sort_by(|&x, &y| size[y].total_cmp(&size[x]));
                let [k, j, i] = order;
                let m = ((size[j] / size[i].max(1e-9)).ceil() as usize).clamp(1, 8);
                let slab = size[j] / m as f64;
                let r = 0.5 * (size[i] * size[i] + slab * slab).sqrt();
                let h = c.rot.column(k).into_owned() * (0.5 * size[k]);
                let side = c.rot.column(j).into_owned();
                let half = Vector3::new(size[0], size[1], size[2]) * 0.5;
                for s in 0..m {
                    let centre = c.pos + side * ((s as f64 + 0.5) * slab - 0.5 * size[j]);
                    out.push(Primitive {
                        link_name: model.links[c.link].name.clone(),
                        link: c.link,
                        a: centre - h,
                        b: centre + h,
                        radius: r,
                        cuboid: (s == 0).then_some((c.pos, c.rot, half)),
                        table: s == 0 && moving,
                        moving,
                    });
                }
                continue;
            }
            Shape::Mesh => {
                meshes += 1;
                continue;
            }
        };
        out.push(Primitive {
            link_name: model.links[c.link].name.clone(),
            link: c.link,
            a,
            b,
            radius,
            cuboid: None,
            table: moving,
            moving,
        });
    }
    (out, meshes)
}

/// Closest points of segments `[p1, q1]` and `[p2, q2]` (the clamped textbook solution).
pub(crate) fn closest_points(
    p1: Vector3<f64>,
    q1: Vector3<f64>,
    p2: Vector3<f64>,
    q2: Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    const EPS: f64 = 1e-18;
    let (d1, d2, r) = (q1 - p1, q2 - p2, p1 - p2);
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let (s, t);
    if a <= EPS && e <= EPS {
        (s, t) = (0.0, 0.0);
    } else if a <= EPS {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(&r);
        if e <= EPS {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let s0 = if denom > EPS {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            } else {
                (s, t) = (s0, t0);
            }
        }
    }
    (p1 + d1 * s, p2 + d2 * t)
}

impl CollisionSet {
    /// Builds the set; `default_q` decides which pairs already touch (left out).
    pub(crate) fn new(model: &Model, p: &CollisionParams, default_q: &[f64]) -> (Self, usize) {
        let (prims, meshes) = primitives(model);
        let mut set = CollisionSet {
            prims,
            ..Default::default()
        };
        for pr in &set.prims {
            let c = support_cols(model, pr.link);
            set.prim_cols.push((set.cols.len(), c.len()));
            set.cols.extend(c);
        }
        let mut data = Data::new(model);
        crate::kinematics::forward_kinematics(model, &mut data, default_q)
            .expect("the default configuration was validated");
        let mut world = vec![WorldPrim::default(); set.prims.len()];
        set.world(&data, &mut world);
        let allowed = |x: &str, y: &str| {
            p.allow.iter().any(|(u, v)| {
                (x.starts_with(u.as_str()) && y.starts_with(v.as_str()))
                    || (x.starts_with(v.as_str()) && y.starts_with(u.as_str()))
            })
        };
        for i in 0..set.prims.len() {
            for j in i + 1..set.prims.len() {
                let (a, b) = (&set.prims[i], &set.prims[j]);
                if !(a.moving || b.moving)
                    || model.movable_above[a.link] == model.movable_above[b.link]
                    || allowed(&a.link_name, &b.link_name)
                {
                    continue;
                }
                let near = joints_between(model, a.link, b.link)
                    .or_else(|| joints_between(model, b.link, a.link))
                    .is_some_and(|k| k <= p.neighbour_joints);
                if near || pair_distance(&set.prims, &world, i, j).0 <= 0.0 {
                    continue;
                }
                let mut c: Vec<usize> = set
                    .cols_of(i)
                    .iter()
                    .chain(set.cols_of(j))
                    .copied()
                    .collect();
                c.sort_unstable();
                c.dedup();
                set.pairs.push((i, j));
                set.pair_cols.push((set.cols.len(), c.len()));
                set.cols.extend(c);
            }
        }
        (set, meshes)
    }

    pub(crate) fn cols_of(&self, prim: usize) -> &[usize] {
        let (o, l) = self.prim_cols[prim];
        &self.cols[o..o + l]
    }

    /// The Jacobian columns of pair `k` (the union of both primitives' supports).
    pub(crate) fn pair_cols_of(&self, k: usize) -> &[usize] {
        let (o, l) = self.pair_cols[k];
        &self.cols[o..o + l]
    }

    /// Every primitive in the root frame (`data` after a forward sweep).
    pub(crate) fn world(&self, data: &Data, out: &mut [WorldPrim]) {
        for (pr, w) in self.prims.iter().zip(out.iter_mut()) {
            let (rot, o) = (&data.rot[pr.link], data.pos[pr.link]);
            w.a = o + rot * pr.a;
            w.b = o + rot * pr.b;
            w.centre = (w.a + w.b) * 0.5;
            w.bound = 0.5 * (pr.b - pr.a).norm() + pr.radius;
        }
    }

    /// The lowest point of primitive `i` and the distance it is measured with
    /// (`x = p_z - r - height`).
    pub(crate) fn lowest(&self, data: &Data, world: &[WorldPrim], i: usize) -> (Vector3<f64>, f64) {
        let pr = &self.prims[i];
        match &pr.cuboid {
            Some((c, r, half)) => {
                // the corner farthest down each box axis
                let rot = data.rot[pr.link] * r;
                let mut p = data.pos[pr.link] + data.rot[pr.link] * c;
                for k in 0..3 {
                    let axis = rot.column(k);
                    let s = if axis.z > 0.0 { 1.0 } else { -1.0 };
                    p -= axis * (s * half[k]);
                }
                (p, 0.0)
            }
            None => {
                let w = &world[i];
                (if w.a.z <= w.b.z { w.a } else { w.b }, pr.radius)
            }
        }
    }

    /// `(distance, p_a, p_b)` of pair `(i, j)` (closest segment points).
    pub(crate) fn distance(
        &self,
        world: &[WorldPrim],
        i: usize,
        j: usize,
    ) -> (f64, Vector3<f64>, Vector3<f64>) {
        pair_distance(&self.prims, world, i, j)
    }
}

fn pair_distance(
    prims: &[Primitive],
    world: &[WorldPrim],
    i: usize,
    j: usize,
) -> (f64, Vector3<f64>, Vector3<f64>) {
    let (wa, wb) = (&world[i], &world[j]);
    let (pa, pb) = closest_points(wa.a, wa.b, wb.a, wb.b);
    ((pa - pb).norm() - prims[i].radius - prims[j].radius, pa, pb)
}

/// `d(J qd)/dt` of a pair's distance: the closest points slide along their segments (at
/// `sd`, `td` from the optimality conditions' derivative) where they are interior, so
/// `x'' = n . (da + 2 sd w_a x d1 - 2 td w_b x d2) + (|dp'|^2 - (n . dp')^2) / |dp|` with
/// `dp' = dv + sd d1 - td d2` (`da`, `dv`: the material points' relative acceleration at
/// qdd = 0 and velocity; `d1`, `d2` the segments).
#[allow(clippy::too_many_arguments)]
fn pair_curvature(
    wa: &WorldPrim,
    wb: &WorldPrim,
    pa: Vector3<f64>,
    pb: Vector3<f64>,
    n: Vector3<f64>,
    len: f64,
    dv: Vector3<f64>,
    da: Vector3<f64>,
    data: &Data,
    la: usize,
    lb: usize,
) -> f64 {
    let (d1, d2) = (wa.b - wa.a, wb.b - wb.a);
    let (e1, e2) = (d1.norm_squared(), d2.norm_squared());
    // interior closest points (strictly inside their segment) slide; clamped ones stay
    let inside = |p: Vector3<f64>, a: Vector3<f64>, d: Vector3<f64>, e: f64| {
        e > 1e-18 && {
            let s = (p - a).dot(&d) / e;
            s > 1e-9 && s < 1.0 - 1e-9
        }
    };
    let (si, ti) = (inside(pa, wa.a, d1, e1), inside(pb, wb.a, d2, e2));
    let dp = pa - pb;
    let (w1, w2) = (data.omega[la].cross(&d1), data.omega[lb].cross(&d2));
    // d/dt of d1 . dp = 0 and d2 . dp = 0, dp' = dv + sd d1 - td d2
    let r1 = -(w1.dot(&dp) + d1.dot(&dv));
    let r2 = -(w2.dot(&dp) + d2.dot(&dv));
    let b = d1.dot(&d2);
    let (mut sd, mut td) = (0.0, 0.0);
    let det = -e1 * e2 + b * b;
    if si && ti && det.abs() > 1e-12 * e1 * e2 {
        // [e1, -b; b, -e2] [sd; td] = [r1; r2]
        sd = (-e2 * r1 + b * r2) / det;
        td = (e1 * r2 - b * r1) / det;
    } else if si {
        sd = r1 / e1;
    } else if ti {
        td = -r2 / e2;
    }
    let dpd = dv + d1 * sd - d2 * td;
    let nd = n.dot(&dpd);
    n.dot(&(da + w1 * (2.0 * sd) - w2 * (2.0 * td))) + (dpd.norm_squared() - nd * nd) / len
}

/// Velocity and `Jd qd` of the world point `p` moving with `link`.
#[inline]
fn point_motion(data: &Data, link: usize, p: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let r = p - data.pos[link];
    let (w, al) = (data.omega[link], data.alpha[link]);
    let wr = w.cross(&r);
    (
        data.vel[link] + wr,
        data.acc[link] + al.cross(&r) + w.cross(&wr),
    )
}

/// Adds `sign * n^T J(p)` (p a point of `link`) into `row`.
#[inline]
fn add_point_row(
    model: &Model,
    data: &Data,
    link: usize,
    p: Vector3<f64>,
    n: Vector3<f64>,
    sign: f64,
    row: &mut [f64],
) {
    for_each_point_column(model, data, link, p, |c, lin, _| {
        row[c] += sign * n.dot(&lin)
    });
}

pub(crate) fn emit<S: Sink>(f: &Fabric, w: &mut Work, sink: &mut S, info: &mut FabricInfo) {
    let cp = &f.cfg.collision;
    let set = &f.collision;
    info.min_table_distance = f64::INFINITY;
    info.min_pair_distance = f64::INFINITY;
    if !(cp.table.enabled || cp.pairs.enabled) || set.prims.is_empty() {
        return;
    }
    let (model, data) = (&f.model, &w.kin);
    set.world(data, &mut w.prims);
    if cp.table.enabled {
        let ez = Vector3::z();
        for i in 0..set.prims.len() {
            if !set.prims[i].table {
                continue;
            }
            let (p, r) = set.lowest(data, &w.prims, i);
            let x = p.z - r - cp.table_height;
            info.min_table_distance = info.min_table_distance.min(x);
            let link = set.prims[i].link;
            let (v, acc) = point_motion(data, link, p);
            let Some(b) = cp.table.eval(x, v.z) else {
                continue;
            };
            let cols = set.cols_of(i);
            for &c in cols {
                w.row[c] = 0.0;
            }
            add_point_row(model, data, link, p, ez, 1.0, &mut w.row);
            let row = Row {
                x,
                xd: v.z,
                g: b.g,
                a_geo: b.a_geo,
                a_force: b.a_force,
                curvature: acc.z,
            };
            sink.row(Term::Table, i, &row, &w.row, cols);
        }
    }
    if cp.pairs.enabled {
        let reach = cp.pairs.engage;
        for (k, &(i, j)) in set.pairs.iter().enumerate() {
            let (wa, wb) = (&w.prims[i], &w.prims[j]);
            let far = wa.bound + wb.bound + reach;
            if (wa.centre - wb.centre).norm_squared() >= far * far {
                continue; // bounding spheres farther apart than the engagement distance
            }
            let (x, pa, pb) = pair_distance(&set.prims, &w.prims, i, j);
            info.min_pair_distance = info.min_pair_distance.min(x);
            let dp = pa - pb;
            let len = dp.norm();
            let n = if len > 1e-12 { dp / len } else { Vector3::z() };
            let (la, lb) = (set.prims[i].link, set.prims[j].link);
            let (va, aa) = point_motion(data, la, pa);
            let (vb, ab) = point_motion(data, lb, pb);
            let dv = va - vb;
            let xd = n.dot(&dv);
            let Some(b) = cp.pairs.eval(x, xd) else {
                continue;
            };
            let curvature = if len > 1e-12 {
                pair_curvature(
                    &w.prims[i],
                    &w.prims[j],
                    pa,
                    pb,
                    n,
                    len,
                    dv,
                    aa - ab,
                    data,
                    la,
                    lb,
                )
            } else {
                0.0
            };
            let (o, l) = set.pair_cols[k];
            let cols = &set.cols[o..o + l];
            for &c in cols {
                w.row[c] = 0.0;
            }
            add_point_row(model, data, la, pa, n, 1.0, &mut w.row);
            add_point_row(model, data, lb, pb, n, -1.0, &mut w.row);
            let row = Row {
                x,
                xd,
                g: b.g,
                a_geo: b.a_geo,
                a_force: b.a_force,
                curvature,
            };
            sink.row(Term::SelfCollision, k, &row, &w.row, cols);
        }
    }
}
