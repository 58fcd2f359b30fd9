//! Reverse mode of the hand-designed fabric (issue 14 part 3, what EEF-GF trains through):
//! vector-Jacobian products of `qdd = fabric(q, qd, palm_target, hand_target)` against central
//! finite differences, for every term alone (each in states where it is engaged) and for the
//! whole bundled fabric; and the kinematics sweep's reverse on its own.

// Index loops mirror the formulas.
#![allow(clippy::needless_range_loop)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, s: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, s) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

use fabric_core::fabric::grad::kin::{sweep_backward, KinBar};
use fabric_core::fabric::{Fabric, FabricConfig, Term};
use fabric_core::{forward_kinematics, forward_velocities, Data, Model};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

fn palm_pose(model: &Model, q: &[f64]) -> Vec<f64> {
    let mut d = Data::new(model);
    forward_kinematics(model, &mut d, q).unwrap();
    let f = model.frame_id("palm").unwrap().0;
    let r: Matrix3<f64> = d.rot[f];
    let uq = UnitQuaternion::from_matrix(&r);
    let p = d.pos[f];
    vec![p.x, p.y, p.z, uq.w, uq.i, uq.j, uq.k]
}

/// Only `keep` (and the base metric, energy and damping, which are always on) enabled.
fn only(keep: Option<Term>) -> FabricConfig {
    let mut c = FabricConfig::kuka_allegro();
    let on = |t: Term| keep.is_none_or(|k| k == t);
    c.position.enabled = on(Term::Position);
    c.orientation.attractor.enabled = on(Term::Orientation);
    c.limits.enabled = on(Term::Limits);
    c.speed_limits.enabled = on(Term::SpeedLimits);
    c.posture.enabled = on(Term::Posture);
    c.fingers.enabled = on(Term::Fingers);
    c.collision.table.enabled = on(Term::Table);
    c.collision.pairs.enabled = on(Term::SelfCollision);
    c
}

/// Everything the VJP is checked at.
struct Case {
    q: Vec<f64>,
    qd: Vec<f64>,
    palm: Vec<f64>,
    hand: Vec<f64>,
}

/// A state around home (`spread` rad), speeds in +-`speed` rad/s, a target 10-20 cm off with
/// a turned orientation and a non-unit quaternion, a hand target.
fn random_case(model: &Model, rng: &mut common::Rng, spread: f64, speed: f64) -> Case {
    let home = FabricConfig::kuka_allegro().default_config;
    let q: Vec<f64> = home
        .iter()
        .map(|v| v + rng.uniform(-spread, spread))
        .collect();
    let q = common::inside_limits(model, q);
    let qd = rng.vec(model.dof(), -speed, speed);
    let mut t = palm_pose(model, &home);
    for v in &mut t[..3] {
        *v += rng.uniform(-0.15, 0.15);
    }
    let r = UnitQuaternion::from_euler_angles(
        rng.uniform(-0.5, 0.5),
        rng.uniform(-0.5, 0.5),
        rng.uniform(-0.5, 0.5),
    ) * UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(t[3], t[4], t[5], t[6]));
    let scale = rng.uniform(0.7, 1.4);
    t[3..7].copy_from_slice(&[r.w * scale, r.i * scale, r.j * scale, r.k * scale]);
    let hand = q[7..].iter().map(|v| v + rng.uniform(-0.3, 0.3)).collect();
    Case {
        q,
        qd,
        palm: t,
        hand,
    }
}

fn accel(f: &Fabric, c: &Case) -> Vec<f64> {
    let mut d = f.data();
    f.acceleration(&mut d, &c.q, &c.qd, &c.palm, Some(&c.hand))
        .unwrap();
    d.qdd.clone()
}

fn count_rows(f: &Fabric, c: &Case, term: Term) -> usize {
    f.rows(&c.q, &c.qd, &c.palm, Some(&c.hand))
        .unwrap()
        .iter()
        .filter(|r| r.term == term)
        .count()
}

/// The VJP with adjoint `w` against central differences of `w . qdd` in every input
/// coordinate; returns the largest relative error.
fn check_vjp(f: &Fabric, c: &Case, w: &[f64], tol: f64, what: &str) -> f64 {
    let n = f.dof();
    let nh = f.hand_indices().len();
    let mut d = f.data();
    let mut g = f.grad_scratch();
    f.acceleration(&mut d, &c.q, &c.qd, &c.palm, Some(&c.hand))
        .unwrap();
    let (mut qb, mut qdb, mut pb, mut hb) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; 7], vec![0.0; nh]);
    f.acceleration_backward(
        &d, &mut g, &c.q, &c.qd, &c.palm, w, &mut qb, &mut qdb, &mut pb, &mut hb,
    )
    .unwrap();
    let analytic: Vec<f64> = qb
        .iter()
        .chain(&qdb)
        .chain(&pb)
        .chain(&hb)
        .copied()
        .collect();
    let scale = analytic
        .iter()
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(1e-3);
    let loss = |c: &Case| -> f64 { accel(f, c).iter().zip(w).map(|(a, b)| a * b).sum() };
    let mut worst = 0.0f64;
    for k in 0..analytic.len() {
        let h = 1e-6;
        let shifted = |sign: f64| {
            let mut c2 = Case {
                q: c.q.clone(),
                qd: c.qd.clone(),
                palm: c.palm.clone(),
                hand: c.hand.clone(),
            };
            let v = match k {
                k if k < n => &mut c2.q[k],
                k if k < 2 * n => &mut c2.qd[k - n],
                k if k < 2 * n + 7 => &mut c2.palm[k - 2 * n],
                k => &mut c2.hand[k - 2 * n - 7],
            };
            *v += sign * h;
            loss(&c2)
        };
        let fd = (shifted(1.0) - shifted(-1.0)) / (2.0 * h);
        let err = (fd - analytic[k]).abs() / scale;
        worst = worst.max(err);
        assert!(
            err <= tol,
            "{what}: input {k} ({}): analytic {} vs finite differences {fd} (scale {scale})",
            match k {
                k if k < n => format!("q[{k}]"),
                k if k < 2 * n => format!("qd[{}]", k - n),
                k if k < 2 * n + 7 => format!("palm[{}]", k - 2 * n),
                k => format!("hand[{}]", k - 2 * n - 7),
            },
            analytic[k]
        );
    }
    worst
}

/// States in which `term` has rows: found by seeded search.
fn engaged_cases(model: &Model, f: &Fabric, term: Term, count: usize, seed: u64) -> Vec<Case> {
    let mut rng = common::Rng(seed);
    let mut out = Vec::new();
    let mut tries = 0;
    while out.len() < count {
        tries += 1;
        assert!(tries < 20000, "no engaged state found for {term:?}");
        let mut c = match term {
            Term::Table | Term::SelfCollision => random_case(model, &mut rng, 1.2, 0.6),
            _ => random_case(model, &mut rng, 0.3, 0.6),
        };
        match term {
            Term::Limits => {
                // a few joints within the engagement distance, some moving towards the limit
                for _ in 0..4 {
                    let i = (rng.uniform(0.0, model.dof() as f64) as usize).min(model.dof() - 1);
                    let (lo, hi) = (model.lower[i], model.upper[i]);
                    if rng.uniform(0.0, 1.0) < 0.5 {
                        c.q[i] = lo + rng.uniform(0.01, 0.14);
                        c.qd[i] = rng.uniform(-0.5, 0.2);
                    } else {
                        c.q[i] = hi - rng.uniform(0.01, 0.14);
                        c.qd[i] = rng.uniform(-0.2, 0.5);
                    }
                }
            }
            Term::SpeedLimits => {
                for _ in 0..4 {
                    let i = (rng.uniform(0.0, model.dof() as f64) as usize).min(model.dof() - 1);
                    let s = if rng.uniform(0.0, 1.0) < 0.5 {
                        -1.0
                    } else {
                        1.0
                    };
                    c.qd[i] = s * model.velocity[i] * rng.uniform(0.72, 0.95);
                }
            }
            Term::Table => {
                let cl = f.clearances(&c.q).unwrap();
                if !(cl.table > 0.002 && cl.table < 0.028) {
                    continue;
                }
            }
            Term::SelfCollision => {
                let cl = f.clearances(&c.q).unwrap();
                if !(cl.pair > 0.002 && cl.pair < 0.028) {
                    continue;
                }
                // every other case: an engaged pair whose closest points both slide
                if out.len() % 2 == 0 && !sliding_pair(model, f, &c.q) {
                    continue;
                }
            }
            _ => {}
        }
        if count_rows(f, &c, term) > 0 {
            out.push(c);
        }
    }
    out
}

/// Whether some engaged pair at `q` has both closest points strictly inside their segments
/// (the curvature's branch where both slide).
fn sliding_pair(model: &Model, f: &Fabric, q: &[f64]) -> bool {
    let mut d = Data::new(model);
    forward_kinematics(model, &mut d, q).unwrap();
    let prims = f.primitives();
    let world = |i: usize| {
        let p = &prims[i];
        let (r, o) = (d.rot[p.link], d.pos[p.link]);
        (o + r * p.a, o + r * p.b, p.radius)
    };
    f.pairs().iter().any(|&(i, j)| {
        let ((p1, q1, ra), (p2, q2, rb)) = (world(i), world(j));
        let (d1, d2, r) = (q1 - p1, q2 - p2, p1 - p2);
        let (a, e, b) = (d1.dot(&d1), d2.dot(&d2), d1.dot(&d2));
        let (c, g) = (d1.dot(&r), d2.dot(&r));
        let den = a * e - b * b;
        if a < 1e-12 || e < 1e-12 || den < 1e-12 {
            return false;
        }
        let s = (b * g - c * e) / den;
        let t = (b * s + g) / e;
        let inside = |v: f64| v > 0.01 && v < 0.99;
        inside(s) && inside(t) && {
            let x = (p1 + d1 * s - p2 - d2 * t).norm() - ra - rb;
            x > 0.002 && x < 0.015
        }
    })
}

fn term_check(term: Term, cases: usize, seed: u64) {
    let model = common::kuka_allegro();
    let f = Fabric::new(&model, only(Some(term))).unwrap();
    let mut rng = common::Rng(seed + 100);
    let mut worst = 0.0f64;
    for (i, c) in engaged_cases(&model, &f, term, cases, seed)
        .iter()
        .enumerate()
    {
        let w = rng.vec(model.dof(), -1.0, 1.0);
        worst = worst.max(check_vjp(&f, c, &w, 2e-6, &format!("{term:?} case {i}")));
    }
    eprintln!("{term:?}: worst relative error {worst:.2e}");
}

#[test]
fn vjp_position() {
    term_check(Term::Position, 6, 1);
}

#[test]
fn vjp_orientation() {
    term_check(Term::Orientation, 6, 2);
}

#[test]
fn vjp_limits() {
    term_check(Term::Limits, 6, 3);
}

#[test]
fn vjp_speed_limits() {
    term_check(Term::SpeedLimits, 6, 4);
}

#[test]
fn vjp_posture() {
    term_check(Term::Posture, 4, 5);
}

#[test]
fn vjp_fingers() {
    term_check(Term::Fingers, 4, 6);
}

#[test]
fn vjp_table() {
    term_check(Term::Table, 6, 7);
}

#[test]
fn vjp_self_collision() {
    term_check(Term::SelfCollision, 10, 8);
}

/// No term at all: the base metric, energy, goal damping and speed control alone (at speeds
/// where the speed control acts).
#[test]
fn vjp_energy_and_damping() {
    let model = common::kuka_allegro();
    let mut cfg = only(Some(Term::Position));
    cfg.position.enabled = false;
    // the goal damping still reads the palm error: keep it visible with the position term off
    let f = Fabric::new(&model, cfg).unwrap();
    let mut rng = common::Rng(9);
    for i in 0..6 {
        let speed = [0.05, 0.5, 1.0, 1.5, 2.0, 3.0][i];
        let c = random_case(&model, &mut rng, 0.3, speed);
        let w = rng.vec(model.dof(), -1.0, 1.0);
        check_vjp(&f, &c, &w, 2e-6, &format!("energy case {i}"));
    }
    // The speed control acting: fingers pulled hard towards far targets and moving there, at
    // normalised speeds inside the gate's ramp (0.4-0.5, the regulation's smoothstep), and far
    // above it against a low damping cap (`max`).
    let mut cfg = only(Some(Term::Fingers));
    cfg.fingers.damping = 0.0;
    cfg.damping.base = 0.5;
    cfg.damping.goal = 0.0;
    for (ramp, max) in [(true, 60.0), (false, 3.0)] {
        cfg.damping.max = max;
        // at the cap the goal damping's dependence on the palm error is what is left
        cfg.position.enabled = !ramp;
        cfg.damping.goal = if ramp { 0.0 } else { 1.0 };
        let f = Fabric::new(&model, cfg.clone()).unwrap();
        let mut found = 0;
        let mut tries = 0;
        while found < 4 {
            tries += 1;
            assert!(
                tries < 2000,
                "no state with the speed control acting (ramp {ramp})"
            );
            let mut c = random_case(&model, &mut rng, 0.3, 1.0);
            for (k, &i) in f.hand_indices().iter().enumerate() {
                let s = if rng.uniform(0.0, 1.0) < 0.5 {
                    -1.0
                } else {
                    1.0
                };
                c.hand[k] = c.q[i] + 0.8 * s;
                c.qd[i] = s * rng.uniform(0.2, 1.0);
            }
            for i in 0..7 {
                c.qd[i] = 0.0;
            }
            let u_target = if ramp {
                rng.uniform(0.41, 0.49)
            } else {
                rng.uniform(3.0, 6.0)
            };
            let u: f64 =
                c.qd.iter()
                    .zip(&model.velocity)
                    .map(|(a, v)| (a / v) * (a / v))
                    .sum::<f64>()
                    .sqrt();
            for v in c.qd.iter_mut() {
                *v *= u_target / u;
            }
            let mut d = f.data();
            f.acceleration(&mut d, &c.q, &c.qd, &c.palm, Some(&c.hand))
                .unwrap();
            let acting = if ramp {
                d.info.damping > cfg.damping.base + 1e-9
            } else if d.info.position_error > 0.2 {
                false // keep the goal damping's slope visible
            } else {
                (d.info.damping - max).abs() < 1e-12
            };
            if !acting {
                continue;
            }
            found += 1;
            let w = rng.vec(model.dof(), -1.0, 1.0);
            check_vjp(&f, &c, &w, 2e-6, &format!("speed control (ramp {ramp})"));
        }
    }
    // with the position term on, the goal damping depends on the palm error
    let f = Fabric::new(&model, only(Some(Term::Position))).unwrap();
    for i in 0..4 {
        let c = random_case(&model, &mut rng, 0.3, 1.5);
        let w = rng.vec(model.dof(), -1.0, 1.0);
        check_vjp(&f, &c, &w, 2e-6, &format!("energy + position case {i}"));
    }
}

/// The bundled fabric, every term on, at random states (some near the table, some near
/// self-collision, some fast).
#[test]
fn vjp_whole_step() {
    let model = common::kuka_allegro();
    let f = Fabric::new(&model, FabricConfig::kuka_allegro()).unwrap();
    let mut rng = common::Rng(10);
    let mut cases: Vec<Case> = (0..6)
        .map(|_| random_case(&model, &mut rng, 0.4, 0.8))
        .collect();
    cases.extend(engaged_cases(&model, &f, Term::Table, 3, 11));
    cases.extend(engaged_cases(&model, &f, Term::SelfCollision, 3, 12));
    cases.extend(engaged_cases(&model, &f, Term::SpeedLimits, 2, 13));
    cases.extend(engaged_cases(&model, &f, Term::Limits, 2, 14));
    let mut worst = 0.0f64;
    for (i, c) in cases.iter().enumerate() {
        let w = rng.vec(model.dof(), -1.0, 1.0);
        worst = worst.max(check_vjp(&f, c, &w, 2e-6, &format!("whole step case {i}")));
    }
    eprintln!("whole step: worst relative error {worst:.2e}");
}

/// The forward sweep's reverse alone: a random linear functional of every link quantity.
#[test]
fn sweep_reverse_matches_finite_differences() {
    let model = common::kuka_allegro();
    let n = model.dof();
    let mut rng = common::Rng(20);
    let nl = model.nframes();
    let mut bar = KinBar::new(&model);
    for l in 0..nl {
        for r in 0..3 {
            for c in 0..3 {
                bar.rot[l][(r, c)] = rng.uniform(-1.0, 1.0);
            }
        }
        for v in [
            &mut bar.pos[l],
            &mut bar.axis[l],
            &mut bar.omega[l],
            &mut bar.vel[l],
            &mut bar.alpha[l],
            &mut bar.acc[l],
        ] {
            *v = Vector3::new(
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
                rng.uniform(-1.0, 1.0),
            );
        }
    }
    for l in 0..nl {
        if model.links[l].coord.is_none() {
            bar.axis[l] = Vector3::zeros();
        }
    }
    let functional = |q: &[f64], qd: &[f64]| -> f64 {
        let mut d = Data::new(&model);
        forward_velocities(&model, &mut d, q, qd).unwrap();
        let mut s = 0.0;
        for l in 0..nl {
            s += bar.rot[l].component_mul(&d.rot[l]).sum()
                + bar.pos[l].dot(&d.pos[l])
                + bar.omega[l].dot(&d.omega[l])
                + bar.vel[l].dot(&d.vel[l])
                + bar.alpha[l].dot(&d.alpha[l])
                + bar.acc[l].dot(&d.acc[l]);
            // (a fixed joint's axis, unused by anything, has a zero adjoint)
            s += bar.axis[l].dot(&d.axis[l]);
        }
        s
    };
    let q = rng.vec(n, -1.0, 1.0);
    let qd = rng.vec(n, -1.0, 1.0);
    let mut d = Data::new(&model);
    forward_velocities(&model, &mut d, &q, &qd).unwrap();
    let (mut qb, mut qdb) = (vec![0.0; n], vec![0.0; n]);
    let mut b = bar.clone();
    sweep_backward(&model, &d, &q, &qd, &mut b, &mut qb, &mut qdb);
    let h = 1e-6;
    for i in 0..2 * n {
        let (mut qp, mut qm, mut qdp, mut qdm) = (q.clone(), q.clone(), qd.clone(), qd.clone());
        if i < n {
            qp[i] += h;
            qm[i] -= h;
        } else {
            qdp[i - n] += h;
            qdm[i - n] -= h;
        }
        let fd = (functional(&qp, &qdp) - functional(&qm, &qdm)) / (2.0 * h);
        let an = if i < n { qb[i] } else { qdb[i - n] };
        assert!(
            (fd - an).abs() <= 1e-6 * (1.0 + an.abs()),
            "input {i}: {an} vs {fd}"
        );
    }
}

/// After the buffers are made, forward and reverse steps allocate nothing (engaged barriers,
/// table and pairs included), and the reverse is deterministic.
#[test]
fn reverse_steps_do_not_allocate() {
    let model = common::kuka_allegro();
    let f = Fabric::new(&model, FabricConfig::kuka_allegro()).unwrap();
    let n = f.dof();
    let nh = f.hand_indices().len();
    let mut cases: Vec<Case> = engaged_cases(&model, &f, Term::SelfCollision, 3, 30);
    cases.extend(engaged_cases(&model, &f, Term::Table, 3, 31));
    cases.extend(engaged_cases(&model, &f, Term::Limits, 2, 32));
    let mut rng = common::Rng(33);
    let w = rng.vec(n, -1.0, 1.0);
    let mut d = f.data();
    let mut g = f.grad_scratch();
    let (mut qb, mut qdb, mut pb, mut hb) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; 7], vec![0.0; nh]);
    let mut first = Vec::new();
    for pass in 0..2 {
        let before = ALLOCS.with(Cell::get);
        let mut sink = 0.0;
        for c in &cases {
            f.acceleration(&mut d, &c.q, &c.qd, &c.palm, Some(&c.hand))
                .unwrap();
            f.acceleration_backward(
                &d, &mut g, &c.q, &c.qd, &c.palm, &w, &mut qb, &mut qdb, &mut pb, &mut hb,
            )
            .unwrap();
            sink += qb.iter().chain(&qdb).chain(&pb).chain(&hb).sum::<f64>();
        }
        assert_eq!(
            ALLOCS.with(Cell::get) - before,
            0,
            "the reverse mode allocated"
        );
        if pass == 0 {
            first.push(sink);
        } else {
            assert_eq!(first[0].to_bits(), sink.to_bits(), "not deterministic");
        }
    }
}
