//! The training engine's reverse mode against central finite differences (the independent
//! check inside Rust; tests/test_engine.py checks it against torch autograd).

mod common;

use fabric_core::kinematics_grad::PointChain;
use fabric_core::{
    forward_velocities, point_jacobian, Data, InitialVelocity, Policy, TrainError, TrainingBatch,
};
use nalgebra::{DMatrix, Vector3};

const FRAMES: [&str; 5] = ["palm", "index_tip", "middle_tip", "ring_tip", "thumb_tip"];

#[test]
fn closed_form_jdot_qdot_equals_the_sweep() {
    let model = common::kuka_allegro();
    let palm = model.frame_id("palm").unwrap();
    let chain = PointChain::new(&model, palm);
    chain.check_revolute(&model).unwrap();
    let mut s = chain.scratch();
    let mut data = Data::new(&model);
    let mut state = vec![Vector3::zeros(); chain.state_len()];
    let mut rng = common::Rng(3);
    for _ in 0..20 {
        let (q, qd) = (rng.vec(23, -2.0, 2.0), rng.vec(23, -3.0, 3.0));
        forward_velocities(&model, &mut data, &q, &qd).unwrap();
        chain.record(&data, &mut state);
        let got = chain.jdot_qdot(&state, &qd, &mut s);
        assert!(
            (got - data.acc[palm.0]).norm() < 1e-12,
            "{got} vs {}",
            data.acc[palm.0]
        );
    }
}

/// phi(q, qd) = xb . x + <Jb, J> + jb . Jd qd of the palm: its gradient by the chain's reverse
/// mode against central differences.
#[test]
fn point_chain_backward_matches_finite_differences() {
    let model = common::kuka_allegro();
    let n = model.dof();
    let palm = model.frame_id("palm").unwrap();
    let chain = PointChain::new(&model, palm);
    let mut s = chain.scratch();
    let mut data = Data::new(&model);
    let mut jm = DMatrix::zeros(3, n);
    let mut rng = common::Rng(9);
    let xb = Vector3::new(0.3, -1.1, 0.7);
    let jb = rng.vec(3 * n, -1.0, 1.0);
    let jdb = Vector3::new(-0.4, 0.9, 0.25);
    let (q, qd) = (rng.vec(n, -1.5, 1.5), rng.vec(n, -2.0, 2.0));
    let mut phi = |q: &[f64], qd: &[f64]| {
        forward_velocities(&model, &mut data, q, qd).unwrap();
        point_jacobian(&model, &data, palm, &mut jm).unwrap();
        let mut v = xb.dot(&data.pos[palm.0]) + jdb.dot(&data.acc[palm.0]);
        for r in 0..3 {
            for c in 0..n {
                v += jb[r * n + c] * jm[(r, c)];
            }
        }
        v
    };
    let mut data2 = Data::new(&model);
    forward_velocities(&model, &mut data2, &q, &qd).unwrap();
    let mut state = vec![Vector3::zeros(); chain.state_len()];
    chain.record(&data2, &mut state);
    let (mut qb, mut qdb) = (vec![0.0; n], vec![0.0; n]);
    chain.backward(&state, &qd, xb, &jb, jdb, &mut qb, &mut qdb, &mut s);
    let h = 1e-6;
    for j in 0..n {
        let (mut qp, mut qm) = (q.clone(), q.clone());
        qp[j] += h;
        qm[j] -= h;
        let fd = (phi(&qp, &qd) - phi(&qm, &qd)) / (2.0 * h);
        assert!(
            (fd - qb[j]).abs() < 1e-6 * (1.0 + fd.abs()),
            "q[{j}]: fd {fd} vs {}",
            qb[j]
        );
        let (mut vp, mut vm) = (qd.clone(), qd.clone());
        vp[j] += h;
        vm[j] -= h;
        let fd = (phi(&q, &vp) - phi(&q, &vm)) / (2.0 * h);
        assert!(
            (fd - qdb[j]).abs() < 1e-6 * (1.0 + fd.abs()),
            "qd[{j}]: fd {fd} vs {}",
            qdb[j]
        );
    }
}

/// Short smooth demonstrations of unequal lengths near a random posture.
fn demos(n: usize, lengths: &[usize], seed: u64) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let mut rng = common::Rng(seed);
    let mut qs = Vec::new();
    let mut ps = Vec::new();
    for &t in lengths {
        let start = rng.vec(n, -0.8, 0.8);
        let vel = rng.vec(n, -0.6, 0.6);
        let mut q = Vec::new();
        for s in 0..=t {
            let tau = s as f64 / 60.0;
            q.extend(
                start
                    .iter()
                    .zip(&vel)
                    .map(|(a, v)| a + v * tau + 0.5 * v * tau * tau),
            );
        }
        qs.push(q);
        ps.push(rng.vec(14, -1.0, 1.0));
    }
    (qs, ps)
}

fn batch(kind: &str, threads: usize) -> TrainingBatch {
    batch_with(kind, threads, None)
}

/// [`batch`] of a file whose metadata `integrator` is `integrator` (None: absent).
fn batch_with(kind: &str, threads: usize, integrator: Option<&str>) -> TrainingBatch {
    let model = common::kuka_allegro();
    let mut bytes = common::random_policy(&model, kind, &[16, 8], 21, 1.0);
    if let Some(name) = integrator {
        bytes = common::with_metadata(&bytes, "integrator", name.into());
    }
    let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
    let (qs, ps) = demos(model.dof(), &[7, 4, 6], 2);
    let qr: Vec<&[f64]> = qs.iter().map(|v| v.as_slice()).collect();
    let pr: Vec<&[f64]> = ps.iter().map(|v| v.as_slice()).collect();
    TrainingBatch::new(
        policy,
        &qr,
        &pr,
        0.1,
        InitialVelocity::Difference,
        &FRAMES,
        threads,
    )
    .unwrap()
}

/// The engine's gradient of `b`'s loss against central finite differences, on a spread of
/// parameters over every network: every 97th, plus a few random ones.
fn check_gradient(kind: &str, b: &mut TrainingBatch) {
    let len = b.parameter_count();
    let mut params = vec![0.0; len];
    b.parameters(&mut params);
    let mut grad = vec![0.0; len];
    let base = b.evaluate(&params, &mut grad).unwrap();
    assert!(base.loss > 0.0 && base.delta > 0.0);
    let mut scratch = vec![0.0; len];
    let mut rng = common::Rng(77);
    let mut checked = 0;
    let picks: Vec<usize> = (0..len)
        .step_by(97)
        .chain((0..10).map(|_| (rng.uniform(0.0, 1.0) * len as f64) as usize))
        .collect();
    for &i in &picks {
        let h = 1e-6 * (1.0 + params[i].abs());
        let mut p = params.clone();
        p[i] += h;
        let lp = b.evaluate(&p, &mut scratch).unwrap().loss;
        p[i] -= 2.0 * h;
        let lm = b.evaluate(&p, &mut scratch).unwrap().loss;
        let fd = (lp - lm) / (2.0 * h);
        let tol = 1e-6 * (fd.abs() + grad[i].abs()) + 1e-10;
        assert!(
            (fd - grad[i]).abs() < tol,
            "{kind} parameter {i}: finite differences {fd}, engine {}",
            grad[i]
        );
        checked += 1;
    }
    assert!(checked > 10);
    assert!(grad.iter().any(|g| *g != 0.0));
}

/// Semi-implicit Euler (the file's `integrator`): the reverse sweep is that of its forward
/// (finite differences), it is a different rollout from explicit Euler's, and "explicit_euler"
/// named is the key's absence, bit for bit.
#[test]
fn semi_implicit_euler_gradient_matches_finite_differences() {
    for kind in ["nn", "ngf", "ngf_energy"] {
        let mut semi = batch_with(kind, 1, Some("semi_implicit_euler"));
        check_gradient(kind, &mut semi);
        let mut plain = batch(kind, 1);
        let mut named = batch_with(kind, 1, Some("explicit_euler"));
        let len = plain.parameter_count();
        let mut params = vec![0.0; len];
        plain.parameters(&mut params);
        let (mut g1, mut g2, mut g3) = (vec![0.0; len], vec![0.0; len], vec![0.0; len]);
        let a = plain.evaluate(&params, &mut g1).unwrap();
        let b = named.evaluate(&params, &mut g2).unwrap();
        let c = semi.evaluate(&params, &mut g3).unwrap();
        assert_eq!(a.loss.to_bits(), b.loss.to_bits(), "{kind}");
        assert_eq!(g1, g2, "{kind}");
        assert!(
            (a.loss - c.loss).abs() > 1e-9 * a.loss,
            "{kind}: the same rollout?"
        );
    }
}

/// The acceleration penalty: its gradient is that of the loss it adds (finite differences, over
/// both integrators), it adds exactly `mu / (2 S) sum |qdd|^2` (linear in `mu`), and a weight of
/// 0 is the plain loss bit for bit; a negative or non-finite weight is refused by name.
#[test]
fn acceleration_penalty_gradient_matches_finite_differences() {
    for kind in ["nn", "rmp", "ngf", "ngf_energy"] {
        for integrator in [None, Some("semi_implicit_euler")] {
            let mut b = batch_with(kind, 1, integrator)
                .with_acceleration_penalty(1e-3)
                .unwrap();
            check_gradient(kind, &mut b);
        }
        let len = batch(kind, 1).parameter_count();
        let mut params = vec![0.0; len];
        batch(kind, 1).parameters(&mut params);
        let mut g = vec![0.0; len];
        let plain = batch(kind, 1).evaluate(&params, &mut g).unwrap();
        let mut g0 = vec![0.0; len];
        let zero = batch(kind, 1)
            .with_acceleration_penalty(0.0)
            .unwrap()
            .evaluate(&params, &mut g0)
            .unwrap();
        assert_eq!(plain.loss.to_bits(), zero.loss.to_bits(), "{kind}");
        assert_eq!(g, g0, "{kind}");
        let one = |mu: f64| {
            let mut g = vec![0.0; len];
            batch(kind, 1)
                .with_acceleration_penalty(mu)
                .unwrap()
                .evaluate(&params, &mut g)
                .unwrap()
        };
        let (a, b) = (one(1e-3), one(2e-3));
        assert_eq!(
            a.delta.to_bits(),
            plain.delta.to_bits(),
            "{kind}: Delta moved"
        );
        let (da, db) = (a.loss - plain.loss, b.loss - plain.loss);
        assert!(da > 0.0, "{kind}: the penalty added nothing");
        assert!(
            (db - 2.0 * da).abs() < 1e-9 * db,
            "{kind}: {da} {db} not linear in mu"
        );
    }
    for bad in [-1.0, f64::NAN, f64::INFINITY] {
        let err = batch("ngf", 1)
            .with_acceleration_penalty(bad)
            .err()
            .unwrap();
        assert!(err.to_string().contains("acceleration penalty"), "{err}");
    }
}

#[test]
fn batch_gradient_matches_finite_differences() {
    for kind in ["nn", "rmp", "ngf", "ngf_energy"] {
        check_gradient(kind, &mut batch(kind, 1));
    }
}

/// An arm without a hand (no hand joints, k = 0: the task space is the palm alone).
#[test]
fn batch_gradient_matches_finite_differences_without_hand_joints() {
    let model = common::arm_alone();
    let (qs, ps) = demos(model.dof(), &[7, 4, 6], 3);
    let qr: Vec<&[f64]> = qs.iter().map(|v| v.as_slice()).collect();
    let pr: Vec<&[f64]> = ps.iter().map(|v| v.as_slice()).collect();
    for kind in ["rmp", "ngf", "ngf_energy"] {
        let bytes = common::random_policy_on(&model, kind, &[16, 8], 22, 1.0, &[], 0, "palm");
        let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
        let mut b = TrainingBatch::new(
            policy,
            &qr,
            &pr,
            0.1,
            InitialVelocity::Difference,
            &FRAMES,
            1,
        )
        .unwrap();
        check_gradient(kind, &mut b);
    }
}

#[test]
fn gradient_is_bitwise_equal_for_one_and_two_threads() {
    for kind in ["ngf", "rmp", "nn", "ngf_energy"] {
        let mut b1 = batch(kind, 1);
        let mut b2 = batch(kind, 2);
        let len = b1.parameter_count();
        let mut params = vec![0.0; len];
        b1.parameters(&mut params);
        let (mut g1, mut g2) = (vec![0.0; len], vec![0.0; len]);
        let l1 = b1.evaluate(&params, &mut g1).unwrap();
        let l2 = b2.evaluate(&params, &mut g2).unwrap();
        assert_eq!(l1.loss.to_bits(), l2.loss.to_bits(), "{kind}");
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&g1), bits(&g2), "{kind}");
    }
}

#[test]
fn bad_input_is_refused_with_a_message() {
    let model = common::kuka_allegro();
    let bytes = common::random_policy(&model, "ngf", &[8], 1, 1.0);
    let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
    let (mut qs, ps) = demos(23, &[3], 1);
    let pr: Vec<&[f64]> = ps.iter().map(|v| v.as_slice()).collect();
    let make = |qs: &[Vec<f64>], pr: &[&[f64]], frames: &[&str]| {
        let qr: Vec<&[f64]> = qs.iter().map(|v| v.as_slice()).collect();
        TrainingBatch::new(
            policy.clone(),
            &qr,
            pr,
            0.1,
            InitialVelocity::Zero,
            frames,
            1,
        )
        .err()
        .map(|e| e.to_string())
    };
    assert!(make(&[], &[], &FRAMES)
        .unwrap()
        .contains("no demonstrations"));
    assert!(make(&qs, &pr, &["nose"]).unwrap().contains("nose"));
    qs[0][30] = f64::NAN;
    assert!(make(&qs, &pr, &FRAMES).unwrap().contains("not finite"));
    qs[0].truncate(23);
    assert!(make(&qs, &pr, &FRAMES).unwrap().contains("T >= 1"));
    let mut b = batch("nn", 1);
    let mut g = vec![0.0; b.parameter_count()];
    let e = b.evaluate(&[0.0; 3], &mut g).unwrap_err();
    assert!(matches!(e, TrainError::Input(_)));
    // a diverging policy (huge weights) is reported with its demonstration and step
    let mut params = vec![0.0; b.parameter_count()];
    b.parameters(&mut params);
    params.iter_mut().for_each(|p| *p *= 1e150);
    match b.evaluate(&params, &mut g) {
        Err(TrainError::Diverged { .. }) => {}
        other => panic!("expected divergence, got {other:?}"),
    }
}
