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
