//! The hand-designed geometric fabric (issue 14): each term against its formula (closed forms
//! written out again here, Jacobians and curvatures by finite differences), symmetric PSD
//! metrics, HD2 geometries, the pullback and the energy step against a dense reference, and
//! rollouts from the home posture: 50 reachable palm targets, targets outside the workspace,
//! a fast start, with every limit and clearance checked at every step.

// Index loops mirror the formulas (q[i], M[i][j]).
#![allow(clippy::needless_range_loop)]

mod common;

use fabric_core::fabric::{Fabric, FabricConfig, RowRecord, Term};
use fabric_core::{forward_kinematics, point_jacobian, Data, EvalError, Model};
use nalgebra::{DMatrix, DVector, Matrix3, UnitQuaternion};

fn cfg() -> FabricConfig {
    FabricConfig::kuka_allegro()
}

fn fabric(model: &Model) -> Fabric {
    Fabric::new(model, cfg()).unwrap()
}

fn home() -> Vec<f64> {
    cfg().default_config
}

/// `(x, y, z, qw, qx, qy, qz)` of the palm at `q`.
fn palm_pose(model: &Model, q: &[f64]) -> Vec<f64> {
    let mut d = Data::new(model);
    forward_kinematics(model, &mut d, q).unwrap();
    let f = model.frame_id("palm").unwrap().0;
    let r: Matrix3<f64> = d.rot[f];
    let uq = UnitQuaternion::from_matrix(&r);
    let p = d.pos[f];
    vec![p.x, p.y, p.z, uq.w, uq.i, uq.j, uq.k]
}

fn rows_of(rows: &[RowRecord], term: Term) -> Vec<&RowRecord> {
    rows.iter().filter(|r| r.term == term).collect()
}

fn find(rows: &[RowRecord], term: Term, id: usize) -> Option<&RowRecord> {
    rows.iter().find(|r| r.term == term && r.id == id)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol * (1.0 + b.abs()),
        "{what}: {a} vs {b} (tol {tol})"
    );
}

/// A state near home with some velocity, and a target 10-20 cm away.
fn state(model: &Model, seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut rng = common::Rng(seed);
    let mut q = home();
    for v in q.iter_mut() {
        *v += rng.uniform(-0.2, 0.2);
    }
    let q = common::inside_limits(model, q);
    let qd = rng.vec(model.dof(), -0.5, 0.5);
    let mut t = palm_pose(model, &home());
    t[0] += 0.1;
    t[1] -= 0.12;
    t[2] -= 0.05;
    let r = UnitQuaternion::from_euler_angles(0.3, -0.2, 0.4)
        * UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(t[3], t[4], t[5], t[6]));
    t[3..7].copy_from_slice(&[r.w, r.i, r.j, r.k]);
    (q, qd, t)
}

/// Finite-difference checks of a row family: `J` against `dx/dq` (central differences of the
/// row's `x`), `xd = J qd`, and the curvature against `d(J qd)/dt` along `qd`.
fn check_kinematics(f: &Fabric, term: Term, q: &[f64], qd: &[f64], target: &[f64], tol: f64) {
    let n = q.len();
    let rows = f.rows(q, qd, target, None).unwrap();
    let mine = rows_of(&rows, term);
    assert!(!mine.is_empty(), "{term:?}: no rows at this state");
    let h = 1e-6;
    let shifted = |dq: &[f64], s: f64| -> Vec<RowRecord> {
        let qs: Vec<f64> = q.iter().zip(dq).map(|(a, b)| a + s * b).collect();
        f.rows(&qs, qd, target, None).unwrap()
    };
    for r in &mine {
        close(
            r.row.xd,
            dot(&r.jacobian, qd),
            1e-12,
            &format!("{term:?} {} xd", r.id),
        );
        // J column by column
        for c in 0..n {
            let mut e = vec![0.0; n];
            e[c] = 1.0;
            let (p, m) = (shifted(&e, h), shifted(&e, -h));
            let (Some(rp), Some(rm)) = (find(&p, term, r.id), find(&m, term, r.id)) else {
                continue; // the row disengaged at the shifted state (at a boundary)
            };
            let fd = (rp.row.x - rm.row.x) / (2.0 * h);
            close(r.jacobian[c], fd, tol, &format!("{term:?} {} J[{c}]", r.id));
        }
        // curvature: d/de [J(q + e qd) qd] at e = 0
        let (p, m) = (shifted(qd, h), shifted(qd, -h));
        if let (Some(rp), Some(rm)) = (find(&p, term, r.id), find(&m, term, r.id)) {
            let fd = (dot(&rp.jacobian, qd) - dot(&rm.jacobian, qd)) / (2.0 * h);
            close(
                r.row.curvature,
                fd,
                tol,
                &format!("{term:?} {} curvature", r.id),
            );
        }
    }
}

/// Checks `a_geo` is HD2 and the metric and force do not depend on the speed scale, for the
/// rows of `term` (a term whose rows are engaged by position only).
fn check_hd2(f: &Fabric, term: Term, q: &[f64], qd: &[f64], target: &[f64]) {
    let base = f.rows(q, qd, target, None).unwrap();
    for s in [0.5, 2.0, 3.0] {
        let qs: Vec<f64> = qd.iter().map(|v| v * s).collect();
        let scaled = f.rows(q, &qs, target, None).unwrap();
        for r in rows_of(&base, term) {
            let o = find(&scaled, term, r.id).expect("the same rows at every speed");
            close(
                o.row.a_geo,
                s * s * r.row.a_geo,
                1e-12,
                &format!("{term:?} a_geo HD2"),
            );
            close(
                o.row.curvature,
                s * s * r.row.curvature,
                1e-9,
                &format!("{term:?} curvature HD2"),
            );
            close(o.row.g, r.row.g, 1e-12, &format!("{term:?} metric HD0"));
        }
    }
}

/// The pulled-back metric of a term's rows is symmetric positive semi-definite.
fn check_psd(rows: &[RowRecord], term: Term, n: usize) {
    let mut m = DMatrix::<f64>::zeros(n, n);
    for r in rows_of(rows, term) {
        assert!(
            r.row.g >= 0.0 && r.row.g.is_finite(),
            "{term:?}: metric {}",
            r.row.g
        );
        let j = DVector::from_column_slice(&r.jacobian);
        m += r.row.g * &j * j.transpose();
    }
    let asym = (&m - m.transpose()).amax();
    assert!(
        asym <= 1e-14 * m.amax().max(1.0),
        "{term:?}: pulled-back metric not symmetric ({asym})"
    );
    let ev = m.symmetric_eigenvalues();
    let scale = ev.amax().max(1.0);
    assert!(
        ev.iter().all(|&e| e >= -1e-12 * scale),
        "{term:?}: eigenvalues {ev}"
    );
}

fn conical(p: &fabric_core::fabric::AttractorParams, e: &[f64], ed: &[f64]) -> (f64, Vec<f64>) {
    let r = e.iter().map(|v| v * v).sum::<f64>().sqrt();
    let a = e
        .iter()
        .zip(ed)
        .map(|(x, v)| -p.gain * (p.sharpness * r).tanh() * x / r - p.damping * v)
        .collect();
    let g = p.metric_far + (p.metric_near - p.metric_far) * (-(r / p.metric_radius).powi(2)).exp();
    (g, a)
}

fn barrier(p: &fabric_core::fabric::BarrierParams, x: f64, xd: f64) -> (f64, f64, f64) {
    let xt = x.max(p.floor);
    let s = p.engage / xt - 1.0;
    let approach = if xd < 0.0 { xd * xd / xt } else { 0.0 };
    (
        p.metric * s * s,
        p.bending * approach,
        p.repulsion * s + p.braking * approach - p.damping * xd,
    )
}

#[test]
fn the_bundled_config_parses_round_trips_and_refuses_mistakes() {
    let c = cfg();
    assert_eq!(FabricConfig::from_json(&c.to_json()).unwrap(), c);
    let base = fabric_core::fabric::KUKA_ALLEGRO_JSON;
    let over =
        FabricConfig::from_json_with(base, r#"{"position": {"gain": 5.0}, "dt": 0.02}"#).unwrap();
    assert_eq!(
        (over.position.gain, over.dt, over.orientation.length),
        (5.0, 0.02, c.orientation.length)
    );
    for (doc, needle) in [
        (
            r#"{"position": {"gian": 5.0}}"#,
            "unknown key \"position.gian\"",
        ),
        (
            r#"{"limits": {"engage": -1}}"#,
            "\"limits.engage\" must be > 0",
        ),
        (r#"{"limits": {"floor": 0.5}}"#, "\"limits.floor\""),
        (
            r#"{"energy": {"regulation_start": 1.5}}"#,
            "\"energy.regulation_start\" must be in (0, 1)",
        ),
        (
            r#"{"self_collision": {"allow": [["a"]]}}"#,
            "pairs of link-name prefixes",
        ),
        (
            r#"{"hand_joints": [1, 2]}"#,
            "\"hand_joints\" must be a list of strings",
        ),
        (r#"{"position": 3}"#, "\"position\" must be an object"),
    ] {
        let e = FabricConfig::from_json_with(base, doc)
            .unwrap_err()
            .to_string();
        assert!(e.contains(needle), "{doc}: {e}");
    }
    let e = FabricConfig::from_json(r#"{"palm_frame": "palm"}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("is missing"), "{e}");
    let model = common::kuka_allegro();
    for (doc, needle) in [
        (r#"{"palm_frame": "hand"}"#, "no frame \"hand\""),
        (
            r#"{"hand_joints": ["index_joint_0", "index_joint_0"]}"#,
            "named twice",
        ),
        (
            r#"{"hand_joints": ["pinky_joint_0"]}"#,
            "no joint \"pinky_joint_0\"",
        ),
        (r#"{"default_config": [0.0]}"#, "has 1 values, the robot 23"),
    ] {
        let c = FabricConfig::from_json_with(base, doc).unwrap();
        let e = Fabric::new(&model, c).unwrap_err().to_string();
        assert!(e.contains(needle), "{doc}: {e}");
    }
    let mut c = cfg();
    c.default_config[3] = 3.0;
    let e = Fabric::new(&model, c).unwrap_err().to_string();
    assert!(
        e.contains("iiwa_joint_4") && e.contains("outside its limits"),
        "{e}"
    );
}

#[test]
fn collision_primitives_and_pairs_follow_the_stated_rules() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let prims = f.primitives();
    // 8 capsules/spheres on the arm and fingertips... every URDF element is represented
    assert!(prims.len() >= model.collisions.len());
    let c = cfg();
    for &(i, j) in f.pairs() {
        let (a, b) = (&prims[i].link_name, &prims[j].link_name);
        assert_ne!(a, b);
        for (u, v) in &c.collision.allow {
            let hit = (a.starts_with(u.as_str()) && b.starts_with(v.as_str()))
                || (a.starts_with(v.as_str()) && b.starts_with(u.as_str()));
            assert!(!hit, "allowed pair {a} / {b} is checked");
        }
    }
    let names: Vec<(&str, &str)> = f
        .pairs()
        .iter()
        .map(|&(i, j)| (prims[i].link_name.as_str(), prims[j].link_name.as_str()))
        .collect();
    let has = |a: &str, b: &str| {
        names
            .iter()
            .any(|&(x, y)| (x == a && y == b) || (x == b && y == a))
    };
    assert!(has("iiwa_link_1", "iiwa_link_5"), "4 joints apart: checked");
    assert!(
        !has("iiwa_link_1", "iiwa_link_4"),
        "3 joints apart: neighbours"
    );
    assert!(has("iiwa_link_2", "index_tip"));
    assert!(
        has("palm_link", "index_tip"),
        "a fingertip curled into the palm is checked"
    );
    assert!(
        !has("palm_link", "index_link_2"),
        "3 joints apart: neighbours"
    );
    assert!(
        !has("index_tip", "thumb_tip"),
        "finger-finger contacts are allowed"
    );
    assert!(!has("iiwa_link_0", "iiwa_link_1"));
    // the home posture is clear of the table and of every checked pair
    let cl = f.clearances(&home()).unwrap();
    assert!(cl.table > 0.05 && cl.pair > 0.0, "{cl:?}");
}

#[test]
fn attractors_match_their_formulas() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let c = cfg();
    let n = model.dof();
    let (q, qd, t) = state(&model, 3);
    let rows = f.rows(&q, &qd, &t, None).unwrap();
    // position: e = palm - target, J the palm's point Jacobian
    let mut d = Data::new(&model);
    fabric_core::forward_velocities(&model, &mut d, &q, &qd).unwrap();
    let palm = model.frame_id("palm").unwrap();
    let mut jp = DMatrix::zeros(3, n);
    point_jacobian(&model, &d, palm, &mut jp).unwrap();
    let pos = rows_of(&rows, Term::Position);
    assert_eq!(pos.len(), 3);
    let e: Vec<f64> = (0..3).map(|k| d.pos[palm.0][k] - t[k]).collect();
    let ed: Vec<f64> = (0..3).map(|k| d.vel[palm.0][k]).collect();
    let (g, a) = conical(&c.position, &e, &ed);
    for r in &pos {
        let k = r.id;
        close(r.row.x, e[k], 1e-12, "position x");
        close(r.row.g, g, 1e-12, "position metric");
        close(r.row.a_force, a[k], 1e-12, "position force");
        assert_eq!(r.row.a_geo, 0.0);
        close(
            r.row.curvature,
            d.acc[palm.0][k],
            1e-12,
            "position curvature",
        );
        for col in 0..n {
            close(r.jacobian[col], jp[(k, col)], 1e-12, "position J");
        }
    }
    // orientation: e = length (R e_k - R* e_k) for the x and z axes
    let rot = d.rot[palm.0];
    let tq = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(t[3], t[4], t[5], t[6]));
    let trot = tq.to_rotation_matrix().into_inner();
    let l = c.orientation.length;
    let ori = rows_of(&rows, Term::Orientation);
    assert_eq!(ori.len(), 6);
    let e: Vec<f64> = [0usize, 2]
        .iter()
        .flat_map(|&k| (0..3).map(move |i| l * (rot[(i, k)] - trot[(i, k)])))
        .collect();
    let ed: Vec<f64> = ori.iter().map(|r| r.row.xd).collect();
    let (g, a) = conical(&c.orientation.attractor, &e, &ed);
    for r in &ori {
        close(r.row.x, e[r.id], 1e-12, "orientation x");
        close(r.row.g, g, 1e-12, "orientation metric");
        close(r.row.a_force, a[r.id], 1e-12, "orientation force");
    }
    // fingers: the attractor on each hand joint's error, J = e_i
    let hand = f.hand_indices();
    let fin = rows_of(&rows, Term::Fingers);
    assert_eq!(fin.len(), hand.len());
    for &i in hand {
        let (g, a) = conical(&c.fingers, &[q[i] - c.default_config[i]], &[qd[i]]);
        let r = find(&rows, Term::Fingers, i).unwrap();
        close(r.row.a_force, a[0], 1e-12, "finger force");
        close(r.row.g, g, 1e-12, "finger metric");
        assert_eq!(r.jacobian[i], 1.0);
    }
    // posture: a = -gain (q - q0), metric constant, on every non-hand joint
    let post = rows_of(&rows, Term::Posture);
    assert_eq!(post.len(), n - hand.len());
    for r in post {
        let i = r.id;
        close(
            r.row.a_force,
            -c.posture.gain * (q[i] - c.default_config[i]),
            1e-12,
            "posture",
        );
        assert_eq!(r.row.g, c.posture.metric);
    }
    // kinematics by finite differences
    check_kinematics(&f, Term::Position, &q, &qd, &t, 1e-6);
    check_kinematics(&f, Term::Orientation, &q, &qd, &t, 1e-6);
    for term in [
        Term::Position,
        Term::Orientation,
        Term::Fingers,
        Term::Posture,
    ] {
        check_psd(&rows, term, n);
        check_hd2(&f, term, &q, &qd, &t);
    }
    // a hand target replaces the default hand
    let h: Vec<f64> = hand.iter().map(|&i| c.default_config[i] + 0.3).collect();
    let rows = f.rows(&q, &qd, &t, Some(&h)).unwrap();
    let r = find(&rows, Term::Fingers, hand[0]).unwrap();
    close(r.row.x, q[hand[0]] - h[0], 1e-12, "hand target");
}

#[test]
fn limits_and_speed_limits_match_their_formulas() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let c = cfg();
    let n = model.dof();
    let mut q = home();
    let mut qd = vec![0.0; n];
    // joint 0 5 cm from its lower limit, approaching; joint 3 past... 0.02 below its upper
    q[0] = model.lower[0] + 0.05;
    qd[0] = -0.4;
    q[3] = model.upper[3] - 0.02;
    qd[3] = 0.3;
    q[9] = model.lower[9] + 0.0005; // inside the floor
    qd[1] = 0.9 * model.velocity[1]; // speed limit engaged
    qd[12] = -0.8 * model.velocity[12];
    let t = palm_pose(&model, &home());
    let rows = f.rows(&q, &qd, &t, None).unwrap();
    for (id, x, xd, sign) in [
        (0, 0.05, -0.4, 1.0),
        (7, 0.02, -0.3, -1.0),
        (18, 0.0005, 0.0, 1.0),
    ] {
        let r = find(&rows, Term::Limits, id).unwrap_or_else(|| panic!("limit row {id}"));
        let (g, geo, force) = barrier(&c.limits, x, xd);
        close(r.row.x, x, 1e-9, "limit x");
        close(r.row.xd, xd, 1e-12, "limit xd");
        close(r.row.g, g, 1e-9, "limit metric");
        close(r.row.a_geo, geo, 1e-9, "limit geometry");
        close(r.row.a_force, force, 1e-9, "limit force");
        assert_eq!(r.jacobian[id / 2], sign);
    }
    // nothing else engaged: every other joint is farther than `engage` from its limits
    for r in rows_of(&rows, Term::Limits) {
        assert!([0, 7, 18].contains(&r.id), "unexpected limit row {}", r.id);
    }
    for (i, v) in [(1usize, 0.9f64), (12, -0.8)] {
        let r = find(&rows, Term::SpeedLimits, i).unwrap();
        let y = 1.0 - v.abs();
        let s = c.speed_limits.engage / y - 1.0;
        close(r.row.g, c.speed_limits.metric * s * s, 1e-9, "speed metric");
        let want = -v.signum() * c.speed_limits.deceleration * model.velocity[i] * s;
        close(r.row.a_force, want, 1e-9, "speed force");
    }
    assert_eq!(rows_of(&rows, Term::SpeedLimits).len(), 2);
    check_psd(&rows, Term::Limits, n);
    check_psd(&rows, Term::SpeedLimits, n);
    check_hd2(&f, Term::Limits, &q, &qd, &t);
}

/// A configuration near home with some primitive within `reach` of the table / of a pair.
fn near_contact(model: &Model, f: &Fabric, table: bool, reach: f64) -> Vec<f64> {
    let mut rng = common::Rng(if table { 11 } else { 12 });
    for _ in 0..200_000 {
        let mut q = home();
        for (i, v) in q.iter_mut().enumerate() {
            let spread = if i < 7 { 1.2 } else { 1.5 };
            *v = (*v + rng.uniform(-spread, spread))
                .clamp(model.lower[i] + 0.2, model.upper[i] - 0.2);
        }
        let c = f.clearances(&q).unwrap();
        let x = if table { c.table } else { c.pair };
        if x > 0.004 && x < reach && (table || c.table > 0.05) {
            return q;
        }
    }
    panic!("no configuration near contact found");
}

#[test]
fn collision_rows_match_their_formulas() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let c = cfg();
    let n = model.dof();
    let t = palm_pose(&model, &home());
    for (term, table) in [(Term::Table, true), (Term::SelfCollision, false)] {
        let p = if table {
            &c.collision.table
        } else {
            &c.collision.pairs
        };
        let q = near_contact(&model, &f, table, 0.8 * p.engage);
        let mut rng = common::Rng(5);
        let qd = rng.vec(n, -0.5, 0.5);
        let rows = f.rows(&q, &qd, &t, None).unwrap();
        let mine = rows_of(&rows, term);
        assert!(!mine.is_empty(), "{term:?}: nothing engaged");
        let cl = f.clearances(&q).unwrap();
        let smallest = mine.iter().map(|r| r.row.x).fold(f64::INFINITY, f64::min);
        close(
            smallest,
            if table { cl.table } else { cl.pair },
            1e-12,
            "row distance = clearance",
        );
        for r in &mine {
            let (g, geo, force) = barrier(p, r.row.x, r.row.xd);
            close(r.row.g, g, 1e-9, "collision metric");
            close(r.row.a_geo, geo, 1e-9, "collision geometry");
            close(r.row.a_force, force, 1e-9, "collision force");
        }
        check_kinematics(&f, term, &q, &qd, &t, 1e-5);
        check_psd(&rows, term, n);
        check_hd2(&f, term, &q, &qd, &t);
    }
}

/// The acceleration from the rows by a dense reference: M, the two right-hand sides, nalgebra's
/// Cholesky, then the energy step as docs/fabric.md writes it.
fn reference(f: &Fabric, model: &Model, q: &[f64], qd: &[f64], t: &[f64]) -> Vec<f64> {
    let c = cfg();
    let n = q.len();
    let rows = f.rows(q, qd, t, None).unwrap();
    let mut m = DMatrix::<f64>::identity(n, n) * c.base_metric;
    let (mut rg, mut rf) = (DVector::<f64>::zeros(n), DVector::<f64>::zeros(n));
    for r in &rows {
        let j = DVector::from_column_slice(&r.jacobian);
        m += r.row.g * &j * j.transpose();
        rg += r.row.g * (r.row.a_geo - r.row.curvature) * &j;
        rf += r.row.g * r.row.a_force * &j;
    }
    let ch = m.cholesky().unwrap();
    let (yg, yf) = (ch.solve(&rg), ch.solve(&rf));
    let qdv = DVector::from_column_slice(qd);
    let qq = qdv.dot(&qdv);
    let ae = if qq > 1e-12 {
        &yg - &qdv * (qdv.dot(&yg) / qq)
    } else {
        yg.clone()
    };
    let e_palm = rows_of(&rows, Term::Position)
        .iter()
        .map(|r| r.row.x * r.row.x)
        .sum::<f64>()
        .sqrt();
    let beta_b =
        c.damping.base + c.damping.goal * (-(e_palm / c.damping.goal_radius).powi(2)).exp();
    let a0 = &ae + &yf - &qdv * beta_b;
    let w: Vec<f64> = model.velocity.iter().map(|v| 1.0 / (v * v)).collect();
    let k: f64 = (0..n).map(|i| 0.5 * w[i] * qd[i] * qd[i]).sum();
    let p: f64 = (0..n).map(|i| w[i] * qd[i] * a0[i]).sum();
    let (s, on) = (
        c.energy.execution_speed,
        c.energy.regulation_start * c.energy.execution_speed,
    );
    let u = ((2.0 * k).sqrt() - on) / (s - on);
    let u = u.clamp(0.0, 1.0);
    let gate = u * u * (3.0 - 2.0 * u);
    let beta_e = if gate > 0.0 {
        gate * (p + c.energy.regulation_rate * (k - 0.5 * s * s)).max(0.0) / (2.0 * k)
    } else {
        0.0
    };
    let beta = (beta_b + beta_e).min(c.damping.max.max(beta_b));
    (0..n).map(|i| a0[i] - (beta - beta_b) * qd[i]).collect()
}

#[test]
fn the_acceleration_is_the_pullback_solved_and_energised() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let mut d = f.data();
    for seed in 0..6 {
        let (q, mut qd, t) = state(&model, 20 + seed);
        if seed == 1 {
            qd.iter_mut().for_each(|v| *v = 0.0);
        }
        if seed >= 4 {
            // fast: the speed control and the speed limits act
            for (i, v) in qd.iter_mut().enumerate() {
                *v = 0.6 * model.velocity[i] * if i % 2 == 0 { 1.0 } else { -1.0 };
            }
        }
        f.acceleration(&mut d, &q, &qd, &t, None).unwrap();
        let want = reference(&f, &model, &q, &qd, &t);
        for i in 0..q.len() {
            close(d.qdd[i], want[i], 1e-8, &format!("seed {seed} qdd[{i}]"));
        }
        // the speed control: above the execution speed, K decays at least at the stated rate
        let c = cfg();
        let k = d.info.execution_energy;
        let target = 0.5 * c.energy.execution_speed.powi(2);
        let dk: f64 = (0..q.len())
            .map(|i| qd[i] * d.qdd[i] / model.velocity[i].powi(2))
            .sum();
        if k > target && d.info.damping < c.damping.max {
            let want = -c.energy.regulation_rate * (k - target);
            assert!(
                dk <= want + 1e-9 * want.abs(),
                "seed {seed}: dK/dt {dk} vs {want}"
            );
        }
    }
}

#[test]
fn each_term_alone_drives_its_own_task() {
    // one term (plus the base metric and the damping) at a time, from rest: the first
    // acceleration points the task coordinate down its force
    let model = common::kuka_allegro();
    let base = fabric_core::fabric::KUKA_ALLEGRO_JSON;
    let off = r#"{"position": {"enabled": false}, "orientation": {"enabled": false},
        "limits": {"enabled": false}, "speed_limits": {"enabled": false},
        "posture": {"enabled": false}, "fingers": {"enabled": false},
        "table": {"enabled": false}, "self_collision": {"enabled": false}}"#;
    let n = model.dof();
    let (q, _, t) = state(&model, 9);
    let zero = vec![0.0; n];
    for term in [
        Term::Position,
        Term::Orientation,
        Term::Posture,
        Term::Fingers,
    ] {
        let mut c = FabricConfig::from_json_with(base, off).unwrap();
        match term {
            Term::Position => c.position.enabled = true,
            Term::Orientation => c.orientation.attractor.enabled = true,
            Term::Posture => c.posture.enabled = true,
            _ => c.fingers.enabled = true,
        }
        let f = Fabric::new(&model, c).unwrap();
        let mut d = f.data();
        f.acceleration(&mut d, &q, &zero, &t, None).unwrap();
        let rows = f.rows(&q, &zero, &t, None).unwrap();
        assert!(rows.iter().all(|r| r.term == term));
        // task acceleration J qdd along the force: positive projection
        let (mut along, mut norm) = (0.0, 0.0);
        for r in &rows {
            along += dot(&r.jacobian, &d.qdd) * r.row.a_force;
            norm += r.row.a_force * r.row.a_force;
        }
        assert!(along > 0.5 * norm, "{term:?}: {along} vs {norm}");
    }
    // with every term off, the base metric alone: at rest nothing moves; moving, only
    // damping acts (the energised geometry is empty)
    let f = Fabric::new(&model, FabricConfig::from_json_with(base, off).unwrap()).unwrap();
    let mut d = f.data();
    f.acceleration(&mut d, &q, &zero, &t, None).unwrap();
    assert!(d.qdd.iter().all(|&a| a == 0.0));
}

/// Every state of a rollout inside the joint limits and below the velocity limits, and clear
/// of the table and of the checked pairs; returns the smallest clearances seen.
fn check_trajectory(f: &Fabric, model: &Model, qs: &[f64], qds: &[f64], what: &str) -> (f64, f64) {
    let n = model.dof();
    let (mut table, mut pair) = (f64::INFINITY, f64::INFINITY);
    for s in 0..qs.len() / n {
        let (q, qd) = (&qs[s * n..(s + 1) * n], &qds[s * n..(s + 1) * n]);
        for i in 0..n {
            assert!(
                q[i].is_finite() && qd[i].is_finite(),
                "{what}: NaN at step {s}"
            );
            assert!(
                q[i] > model.lower[i] && q[i] < model.upper[i],
                "{what}: joint {i} at {} outside [{}, {}] at step {s}",
                q[i],
                model.lower[i],
                model.upper[i]
            );
            assert!(
                qd[i].abs() < model.velocity[i],
                "{what}: joint {i} at {} rad/s over its limit {} at step {s}",
                qd[i],
                model.velocity[i]
            );
        }
        let c = f.clearances(q).unwrap();
        assert!(
            c.table > 0.0,
            "{what}: {} touches the table at step {s} ({})",
            c.table_link,
            c.table
        );
        assert!(
            c.pair > 0.0,
            "{what}: {:?} touch at step {s} ({})",
            c.pair_links,
            c.pair
        );
        table = table.min(c.table);
        pair = pair.min(c.pair);
    }
    (table, pair)
}

#[test]
fn fifty_reachable_targets_converge_within_the_limits() {
    fifty_targets(0.01);
}

/// The same at the demonstrations' 60 Hz (the step EEF-GF rolls the fabric out at).
#[test]
fn fifty_reachable_targets_converge_at_60_hz() {
    fifty_targets(1.0 / 60.0);
}

/// From home, 50 random reachable palm targets: 5 s rollouts converge within 5 mm and
/// 0.05 rad, every state inside the limits and clear of the table and the checked pairs.
fn fifty_targets(dt: f64) {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let c = cfg();
    let mut d = f.data();
    let n = model.dof();
    let q0 = home();
    let mut rng = common::Rng(2024);
    let steps = (5.0 / dt).round() as usize;
    let (mut qs, mut qds) = (vec![0.0; (steps + 1) * n], vec![0.0; (steps + 1) * n]);
    let mut done = 0;
    let (mut worst_p, mut worst_o, mut worst_v): (f64, f64, f64) = (0.0, 0.0, 0.0);
    let mut worst_t = 0usize;
    while done < 50 {
        // the palm pose of a random in-limit configuration near home (arm within +-0.5 rad),
        // kept when it is clear of every barrier's engagement (a target inside one is not
        // reached exactly, by design)
        let mut q = q0.clone();
        for i in 0..7 {
            q[i] += rng.uniform(-0.5, 0.5);
        }
        let inside = (0..n).all(|i| {
            q[i] - model.lower[i] > c.limits.engage && model.upper[i] - q[i] > c.limits.engage
        });
        let cl = f.clearances(&q).unwrap();
        if !inside || cl.table < c.collision.table.engage || cl.pair < c.collision.pairs.engage {
            continue;
        }
        let target = palm_pose(&model, &q);
        f.rollout(
            &mut d,
            &q0,
            &vec![0.0; n],
            &target,
            None,
            steps,
            dt,
            &mut qs,
            &mut qds,
        )
        .unwrap();
        check_trajectory(&f, &model, &qs, &qds, &format!("target {done}"));
        let (last, lastd) = (&qs[steps * n..], &qds[steps * n..]);
        f.acceleration(&mut d, last, lastd, &target, None).unwrap();
        let i = d.info;
        assert!(i.position_error < 0.005, "target {done}: {:?}", i);
        assert!(i.orientation_error < 0.05, "target {done}: {:?}", i);
        // converged: the first step inside both tolerances, then stays there
        let first = (0..=steps)
            .find(|&s| {
                f.acceleration(
                    &mut d,
                    &qs[s * n..(s + 1) * n],
                    &qds[s * n..(s + 1) * n],
                    &target,
                    None,
                )
                .unwrap();
                d.info.position_error < 0.005 && d.info.orientation_error < 0.05
            })
            .unwrap();
        worst_t = worst_t.max(first);
        worst_p = worst_p.max(i.position_error);
        worst_o = worst_o.max(i.orientation_error);
        worst_v = worst_v.max(
            (0..qds.len())
                .map(|k| qds[k].abs() / model.velocity[k % n])
                .fold(0.0, f64::max),
        );
        done += 1;
    }
    println!(
        "50 targets at dt {dt:.4}: worst final error {:.2} mm, {:.4} rad; slowest {:.2} s to 5 mm / 0.05 rad; \
         fastest joint {:.0}% of its limit",
        1e3 * worst_p,
        worst_o,
        worst_t as f64 * dt,
        100.0 * worst_v
    );
}

#[test]
fn targets_outside_the_workspace_are_approached_within_every_limit() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let mut d = f.data();
    let n = model.dof();
    let q0 = home();
    let (steps, dt) = (800, 0.01);
    let (mut qs, mut qds) = (vec![0.0; (steps + 1) * n], vec![0.0; (steps + 1) * n]);
    let home_pose = palm_pose(&model, &q0);
    for (name, p) in [
        ("far in front", [2.5, 0.0, 0.4]),
        ("under the table", [0.55, 0.1, -0.3]),
        ("behind and high", [-1.5, -1.0, 2.0]),
        ("inside the base", [0.0, 0.0, 0.1]),
    ] {
        let target: Vec<f64> = p.iter().chain(&home_pose[3..7]).copied().collect();
        f.rollout(
            &mut d,
            &q0,
            &vec![0.0; n],
            &target,
            None,
            steps,
            dt,
            &mut qs,
            &mut qds,
        )
        .unwrap();
        let (table, pair) = check_trajectory(&f, &model, &qs, &qds, name);
        let (last, lastd) = (&qs[steps * n..], &qds[steps * n..]);
        f.acceleration(&mut d, last, lastd, &target, None).unwrap();
        let start = {
            let h = palm_pose(&model, &q0);
            ((h[0] - p[0]).powi(2) + (h[1] - p[1]).powi(2) + (h[2] - p[2]).powi(2)).sqrt()
        };
        println!(
            "{name}: palm error {:.3} m (from {start:.3}), speed {:.4}, table {table:.4} m, pairs {pair:.4} m",
            d.info.position_error,
            lastd.iter().map(|v| v * v).sum::<f64>().sqrt()
        );
        assert!(d.info.position_error < start, "{name}: no nearer");
        assert!(d.qdd.iter().all(|a| a.is_finite()));
    }
    // the far target without an orientation to keep (the orientation term off): the palm
    // ends about as near as any configuration gets
    let mut c = cfg();
    c.orientation.attractor.enabled = false;
    let f = Fabric::new(&model, c).unwrap();
    let target: Vec<f64> = [2.5, 0.0, 0.4]
        .iter()
        .chain(&home_pose[3..7])
        .copied()
        .collect();
    f.rollout(
        &mut d,
        &q0,
        &vec![0.0; n],
        &target,
        None,
        steps,
        dt,
        &mut qs,
        &mut qds,
    )
    .unwrap();
    let got = palm_pose(&model, &qs[steps * n..]);
    let dist = |p: &[f64]| ((p[0] - 2.5).powi(2) + p[1].powi(2) + (p[2] - 0.4).powi(2)).sqrt();
    let mut rng = common::Rng(77);
    let best = (0..3000)
        .map(|_| {
            let mut q = q0.clone();
            for i in 0..7 {
                q[i] = rng.uniform(model.lower[i] + 0.15, model.upper[i] - 0.15);
            }
            dist(&palm_pose(&model, &q))
        })
        .fold(f64::INFINITY, f64::min);
    assert!(
        dist(&got) < best + 0.02,
        "far target: {} vs the best sampled {best}",
        dist(&got)
    );
}

#[test]
fn a_fast_start_stays_below_the_velocity_limits() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let mut d = f.data();
    let n = model.dof();
    let q0 = home();
    let qd0: Vec<f64> = (0..n)
        .map(|i| 0.95 * model.velocity[i] * if i % 3 == 0 { 1.0 } else { -1.0 })
        .collect();
    let (steps, dt) = (300, 0.005);
    let (mut qs, mut qds) = (vec![0.0; (steps + 1) * n], vec![0.0; (steps + 1) * n]);
    let t = palm_pose(&model, &q0);
    f.rollout(&mut d, &q0, &qd0, &t, None, steps, dt, &mut qs, &mut qds)
        .unwrap();
    check_trajectory(&f, &model, &qs, &qds, "fast start");
    let u_end: f64 = (0..n)
        .map(|i| (qds[steps * n + i] / model.velocity[i]).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(u_end < 0.1, "still fast after 1.5 s: {u_end}");
}

#[test]
fn evaluations_are_deterministic_and_refuse_bad_inputs() {
    let model = common::kuka_allegro();
    let f = fabric(&model);
    let (q, qd, t) = state(&model, 4);
    let (mut a, mut b) = (f.data(), f.data());
    f.acceleration(&mut a, &q, &qd, &t, None).unwrap();
    f.acceleration(&mut b, &q, &qd, &t, None).unwrap();
    f.acceleration(&mut b, &q, &qd, &t, None).unwrap();
    assert_eq!(a.qdd, b.qdd);
    // the features path is the same evaluation
    let p = f.features(&t, None);
    assert_eq!(p.len(), f.n_features());
    f.acceleration_features(&mut b, &q, &qd, &p).unwrap();
    assert_eq!(a.qdd, b.qdd);
    // a non-unit quaternion is normalised
    let mut t2 = t.clone();
    t2[3..7].iter_mut().for_each(|v| *v *= 3.0);
    f.acceleration(&mut b, &q, &qd, &t2, None).unwrap();
    for i in 0..q.len() {
        close(a.qdd[i], b.qdd[i], 1e-12, "normalised quaternion");
    }
    let mut zero = t.clone();
    zero[3..7].fill(0.0);
    assert!(matches!(
        f.acceleration(&mut b, &q, &qd, &zero, None),
        Err(EvalError::Invalid(_))
    ));
    let mut nan = q.clone();
    nan[2] = f64::NAN;
    assert!(matches!(
        f.acceleration(&mut b, &nan, &qd, &t, None),
        Err(EvalError::NonFinite { .. })
    ));
    assert!(matches!(
        f.acceleration(&mut b, &q[1..], &qd, &t, None),
        Err(EvalError::Length { .. })
    ));
    assert!(matches!(
        f.acceleration(&mut b, &q, &qd, &t[..6], None),
        Err(EvalError::Length { .. })
    ));
    assert!(matches!(
        f.acceleration(&mut b, &q, &qd, &t, Some(&[0.0; 3])),
        Err(EvalError::Length { .. })
    ));
    let far = [1e6, -1e6, 1e6, 1.0, 0.0, 0.0, 0.0];
    f.acceleration(&mut b, &q, &qd, &far, None).unwrap();
    assert!(b.qdd.iter().all(|v| v.is_finite()));
}

#[test]
fn the_controller_steps_the_fabric_on_the_simulated_robot() {
    use fabric_core::controller::{ControllerConfig, Integration};
    use fabric_core::{Controller, Plant, SimulatedPlant};
    let model = common::kuka_allegro();
    let q0 = home();
    let n = model.dof();
    let mut target = palm_pose(&model, &q0);
    target[0] -= 0.1;
    target[1] += 0.15;
    target[2] -= 0.1;
    for integration in [Integration::ControlPeriod, Integration::PolicyDt] {
        let mut cfg = ControllerConfig::defaults(&model);
        cfg.integration = integration;
        let mut c = Controller::with_fabric(fabric(&model), cfg).unwrap();
        assert!(c.policy().is_none() && c.fabric().is_some());
        let p = c.fabric().unwrap().features(&target, None);
        assert_eq!(c.n_features(), p.len());
        let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
        c.reset(&q0, &vec![0.0; n], &p).unwrap();
        let (mut q, mut qd) = (vec![0.0; n], vec![0.0; n]);
        for _ in 0..4000 {
            plant.measure(&mut q, &mut qd);
            let cmd = c.step(&q, &qd, None);
            assert_eq!(cmd.fault, 0, "{integration:?}");
            let tau = cmd.tau.clone();
            plant.apply(&tau);
        }
        let got = palm_pose(&model, &q);
        let e = ((0..3).map(|k| (got[k] - target[k]).powi(2)).sum::<f64>()).sqrt();
        assert!(e < 0.01, "{integration:?}: the measured palm is {e} m off");
        // a new target through the features takes effect
        let mut p2 = p.clone();
        p2[2] += 0.05;
        let before = c.step(&q, &qd, Some(&p2)).qdd.clone();
        assert!(before.iter().any(|a| a.abs() > 1e-3));
    }
    // the fabric's dt must fit the control period
    let mut cfg = ControllerConfig::defaults(&model);
    cfg.integration = Integration::PolicyDt;
    cfg.period = 0.1;
    let e = Controller::with_fabric(fabric(&model), cfg).err().unwrap();
    assert_eq!(e.setting, "integration");
}
