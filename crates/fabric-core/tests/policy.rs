//! The policy runtime on random-weight files written by an independent writer (tests/common).

mod common;

use fabric_core::{rollout, Policy, PolicyError};

#[test]
fn all_kinds_evaluate_finite_and_deterministic() {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(5);
    for kind in ["ngf", "rmp", "nn"] {
        let bytes = common::random_policy(&model, kind, &[128, 64], 11, 1.0);
        let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
        let (q, qd, p) = (
            rng.vec(23, -1.0, 1.0),
            rng.vec(23, -1.0, 1.0),
            rng.vec(14, -1.0, 1.0),
        );
        let mut d1 = policy.data();
        let mut d2 = policy.data();
        policy.acceleration(&mut d1, &q, &qd, &p).unwrap();
        // A dirty workspace gives the same bits.
        policy
            .acceleration(
                &mut d2,
                &p.iter().chain(&q).take(23).copied().collect::<Vec<_>>(),
                &q,
                &p,
            )
            .unwrap();
        policy.acceleration(&mut d2, &q, &qd, &p).unwrap();
        assert!(d1.qdd.iter().all(|v| v.is_finite()), "{kind}");
        assert!(d1.qdd.iter().any(|v| *v != 0.0), "{kind}");
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&d1.qdd), bits(&d2.qdd), "{kind}");
    }
}

#[test]
fn rollout_is_explicit_euler() {
    let model = common::kuka_allegro();
    let bytes = common::random_policy(&model, "ngf", &[32, 16], 3, 1.0);
    let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
    let mut rng = common::Rng(8);
    let (q0, qd0, p) = (
        rng.vec(23, -0.5, 0.5),
        rng.vec(23, -0.5, 0.5),
        rng.vec(14, -1.0, 1.0),
    );
    let steps = 20;
    let dt = 0.01;
    let (mut qs, mut qds) = (vec![0.0; (steps + 1) * 23], vec![0.0; (steps + 1) * 23]);
    let mut d = policy.data();
    rollout(&policy, &mut d, &q0, &qd0, &p, steps, dt, &mut qs, &mut qds).unwrap();
    assert_eq!(&qs[..23], &q0[..]);
    let (mut q, mut qd) = (q0.clone(), qd0.clone());
    for s in 0..steps {
        policy.acceleration(&mut d, &q, &qd, &p).unwrap();
        for i in 0..23 {
            q[i] += qd[i] * dt;
            qd[i] += d.qdd[i] * dt;
        }
        assert_eq!(&qs[(s + 1) * 23..(s + 2) * 23], &q[..]);
        assert_eq!(&qds[(s + 1) * 23..(s + 2) * 23], &qd[..]);
    }
}

#[test]
fn bad_files_are_refused_with_a_reason() {
    let model = common::kuka_allegro();
    let good = common::random_policy(&model, "ngf", &[8], 1, 1.0);
    let msg = |b: &[u8]| match Policy::from_bytes(b, &model, None) {
        Err(PolicyError::Invalid(m)) | Err(PolicyError::Robot(m)) => m,
        other => panic!("expected a refusal, got {other:?}"),
    };
    assert!(msg(&good[..good.len() / 2]).contains("safetensors"));
    assert!(msg(b"definitely not a policy").contains("safetensors"));
    let other = fabric_core::Model::from_urdf_str(
        r#"<robot name="r"><link name="a"/><link name="b"/><joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>"#,
    )
    .unwrap();
    match Policy::from_bytes(&good, &other, None) {
        Err(PolicyError::Robot(m)) => assert!(m.contains("dof mismatch"), "{m}"),
        other => panic!("{other:?}"),
    }
}

/// The features' first-layer cache: changing p and changing it back gives the bits of a fresh
/// workspace, for every kind and both precisions.
#[test]
fn the_feature_cache_gives_the_bits_of_a_fresh_workspace() {
    use fabric_core::Precision;
    let model = common::kuka_allegro();
    let mut rng = common::Rng(21);
    for kind in ["ngf", "rmp", "nn"] {
        for precision in [Precision::F64, Precision::F32] {
            let bytes = common::random_policy(&model, kind, &[64, 32], 12, 1.0);
            let policy = Policy::from_bytes(&bytes, &model, None)
                .unwrap()
                .with_precision(precision);
            let (q, qd) = (rng.vec(23, -1.0, 1.0), rng.vec(23, -1.0, 1.0));
            let (p1, p2) = (rng.vec(14, -1.0, 1.0), rng.vec(14, -1.0, 1.0));
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            let fresh = |p: &[f64]| {
                let mut d = policy.data();
                policy.acceleration(&mut d, &q, &qd, p).unwrap();
                bits(&d.qdd)
            };
            let mut d = policy.data();
            for p in [&p1, &p1, &p2, &p1, &p2, &p2] {
                policy.acceleration(&mut d, &q, &qd, p).unwrap();
                assert_eq!(bits(&d.qdd), fresh(p), "{kind} {precision:?}");
            }
            // a workspace is tied to its policy: another policy's weights recompute the cache
            let other = Policy::from_bytes(
                &common::random_policy(&model, kind, &[64, 32], 13, 1.0),
                &model,
                None,
            )
            .unwrap()
            .with_precision(precision);
            let mut e = other.data();
            other.acceleration(&mut e, &q, &qd, &p1).unwrap();
            let want = bits(&e.qdd);
            other.acceleration(&mut d, &q, &qd, &p1).unwrap();
            assert_eq!(
                bits(&d.qdd),
                want,
                "{kind} {precision:?}: a foreign workspace"
            );
        }
    }
}

/// float32 networks track float64 over a rollout: the acceleration at every state of the
/// float64 rollout, and the two rollouts themselves.
#[test]
fn float32_networks_track_float64() {
    use fabric_core::Precision;
    let model = common::kuka_allegro();
    let mut rng = common::Rng(22);
    for kind in ["ngf", "rmp", "nn"] {
        let bytes = common::random_policy(&model, kind, &[128, 64], 14, 1.0);
        let f64p = Policy::from_bytes(&bytes, &model, None).unwrap();
        let f32p = f64p.clone().with_precision(Precision::F32);
        assert_eq!(f32p.precision(), Precision::F32);
        let (q0, qd0, p) = (
            common::inside_limits(&model, rng.vec(23, -0.5, 0.5)),
            rng.vec(23, -0.3, 0.3),
            rng.vec(14, -1.0, 1.0),
        );
        let steps = 120;
        let dt = 1.0 / 60.0;
        let (mut q64, mut qd64) = (vec![0.0; (steps + 1) * 23], vec![0.0; (steps + 1) * 23]);
        let (mut q32, mut qd32) = (q64.clone(), qd64.clone());
        let (mut a, mut b) = (f64p.data(), f32p.data());
        rollout(&f64p, &mut a, &q0, &qd0, &p, steps, dt, &mut q64, &mut qd64).unwrap();
        rollout(&f32p, &mut b, &q0, &qd0, &p, steps, dt, &mut q32, &mut qd32).unwrap();
        let mut worst = 0.0f64;
        for s in 0..steps {
            let (q, qd) = (&q64[s * 23..(s + 1) * 23], &qd64[s * 23..(s + 1) * 23]);
            f64p.acceleration(&mut a, q, qd, &p).unwrap();
            f32p.acceleration(&mut b, q, qd, &p).unwrap();
            let scale = a.qdd.iter().fold(1.0f64, |m, v| m.max(v.abs()));
            for (x, y) in a.qdd.iter().zip(&b.qdd) {
                worst = worst.max((x - y).abs() / scale);
            }
        }
        assert!(
            worst < 1e-5,
            "{kind}: acceleration error {worst:e} of its largest entry"
        );
        let drift = q64
            .iter()
            .zip(&q32)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(drift < 1e-5, "{kind}: rollouts {drift:e} rad apart");
        println!("{kind}: float32 acceleration error {worst:.2e}, rollout drift {drift:.2e} rad");
    }
}

/// Batched calls equal the single-state calls bit for bit, for any number of workers, with
/// one feature row for all states or one per state; batched rollouts equal single rollouts;
/// a failing row is named.
#[test]
fn batches_equal_single_calls() {
    use fabric_core::Precision;
    let model = common::kuka_allegro();
    let mut rng = common::Rng(31);
    for (kind, precision) in [
        ("ngf", Precision::F64),
        ("ngf", Precision::F32),
        ("rmp", Precision::F64),
        ("nn", Precision::F64),
    ] {
        let bytes = common::random_policy(&model, kind, &[32, 16], 15, 1.0);
        let policy = Policy::from_bytes(&bytes, &model, None)
            .unwrap()
            .with_precision(precision);
        // three whole groups of fabric_core::batch::ROWS and a partial one
        let rows = 3 * fabric_core::batch::ROWS + 1;
        let q = rng.vec(rows * 23, -1.0, 1.0);
        let qd = rng.vec(rows * 23, -1.0, 1.0);
        let p_rows = rng.vec(rows * 14, -1.0, 1.0);
        let p_one = rng.vec(14, -1.0, 1.0);
        let mut single = policy.data();
        for p in [&p_rows, &p_one] {
            let feat = |b: usize| -> &[f64] {
                if p.len() == 14 {
                    p
                } else {
                    &p[b * 14..(b + 1) * 14]
                }
            };
            let mut want = vec![0.0; rows * 23];
            for b in 0..rows {
                let r = b * 23..(b + 1) * 23;
                policy
                    .acceleration(&mut single, &q[r.clone()], &qd[r.clone()], feat(b))
                    .unwrap();
                want[r].copy_from_slice(&single.qdd);
            }
            let steps = 9;
            let len = (steps + 1) * 23;
            let (mut wq, mut wqd) = (vec![0.0; rows * len], vec![0.0; rows * len]);
            for b in 0..rows {
                let r = b * 23..(b + 1) * 23;
                rollout(
                    &policy,
                    &mut single,
                    &q[r.clone()],
                    &qd[r],
                    feat(b),
                    steps,
                    0.01,
                    &mut wq[b * len..(b + 1) * len],
                    &mut wqd[b * len..(b + 1) * len],
                )
                .unwrap();
            }
            for threads in [1, 2, 3, 16] {
                let mut d = policy.batch_data(threads);
                let mut out = vec![0.0; rows * 23];
                policy
                    .acceleration_batch(&mut d, &q, &qd, p, &mut out)
                    .unwrap();
                assert_eq!(
                    out.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    "{kind} {precision:?} {threads} threads"
                );
                let (mut bq, mut bqd) = (vec![0.0; rows * len], vec![0.0; rows * len]);
                policy
                    .rollout_batch(&mut d, &q, &qd, p, steps, 0.01, &mut bq, &mut bqd)
                    .unwrap();
                assert_eq!(bq, wq, "{kind} {threads} threads: rollouts");
                assert_eq!(bqd, wqd, "{kind} {threads} threads: rollouts");
            }
        }
        // the lowest failing row is named (an arm joint that is not a number: the metric is
        // not positive definite; the ReLUs of nn absorb it); a bad shape is refused
        let mut d = policy.batch_data(3);
        let mut out = vec![0.0; rows * 23];
        if kind != "nn" {
            let mut bad = q.clone();
            // two failing rows in one group, the later one failing first in the group's order
            // of work (kinematics) where the earlier one fails later (the factorisation)
            bad[5 * 23 + 3] = f64::NAN;
            bad[6 * 23] = f64::INFINITY;
            let e = policy
                .acceleration_batch(&mut d, &bad, &qd, &p_one, &mut out)
                .unwrap_err();
            assert_eq!(e.row, 5, "{e}");
            let mut single = policy.data();
            let r5 = 5 * 23..6 * 23;
            let want = policy
                .acceleration(&mut single, &bad[r5.clone()], &qd[r5], &p_one)
                .unwrap_err();
            assert_eq!(e.error, want, "the single call's error");
        }
        assert!(policy
            .acceleration_batch(&mut d, &q, &qd, &p_one[..13], &mut out)
            .is_err());
    }
}
