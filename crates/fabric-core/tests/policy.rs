//! The policy runtime on random-weight files written by an independent writer (tests/common).

mod common;

use fabric_core::{rollout, Policy, PolicyError};

#[test]
fn all_kinds_evaluate_finite_and_deterministic() {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(5);
    for kind in ["ngf", "rmp", "nn", "ngf_energy"] {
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

/// A file's `integrator` "semi_implicit_euler": `rollout` and `rollout_batch` step
/// `qd' = qd + qdd dt`, `q' = q + qd' dt`; an unknown value is refused, naming the field.
#[test]
fn rollout_is_semi_implicit_euler_where_the_file_says_so() {
    let model = common::kuka_allegro();
    let plain = common::random_policy(&model, "ngf", &[32, 16], 3, 1.0);
    let bytes = common::with_metadata(&plain, "integrator", "semi_implicit_euler".into());
    let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
    let mut rng = common::Rng(8);
    let q0 = common::inside_limits(&model, rng.vec(23, -0.5, 0.5));
    let (qd0, p) = (rng.vec(23, -0.5, 0.5), rng.vec(14, -1.0, 1.0));
    let steps = 12;
    let (mut qs, mut qds) = (vec![0.0; (steps + 1) * 23], vec![0.0; (steps + 1) * 23]);
    let mut d = policy.data();
    rollout(
        &policy, &mut d, &q0, &qd0, &p, steps, 0.01, &mut qs, &mut qds,
    )
    .unwrap();
    let (mut q, mut qd) = (q0.clone(), qd0.clone());
    let mut single = policy.data();
    for s in 1..=steps {
        policy.acceleration(&mut single, &q, &qd, &p).unwrap();
        for i in 0..23 {
            qd[i] += single.qdd[i] * 0.01;
            q[i] += qd[i] * 0.01;
        }
        assert_eq!(&qs[s * 23..(s + 1) * 23], &q[..], "step {s}");
        assert_eq!(&qds[s * 23..(s + 1) * 23], &qd[..], "step {s}");
    }
    let (q4, qd4) = (q0.repeat(4), qd0.repeat(4));
    let len = (steps + 1) * 23;
    let (mut bq, mut bqd) = (vec![0.0; 4 * len], vec![0.0; 4 * len]);
    let mut bd = policy.batch_data(1);
    policy
        .rollout_batch(&mut bd, &q4, &qd4, &p, steps, 0.01, &mut bq, &mut bqd)
        .unwrap();
    assert_eq!(&bq[3 * len..], &qs[..]);
    let bad = common::with_metadata(&plain, "integrator", "rk4".into());
    let e = Policy::from_bytes(&bad, &model, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("integrator") && e.contains("rk4"), "{e}");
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
    for kind in ["ngf", "rmp", "nn", "ngf_energy"] {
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
    for kind in ["ngf", "rmp", "nn", "ngf_energy"] {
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
        ("ngf_energy", Precision::F64),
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

/// This test's own evaluation of a file's network `net` at input `u`, from its tensors:
/// `z0 = (u - in_mean) / in_std`, `z_{i+1} = W_i z_i + b_i`, ReLU between layers.
fn network(st: &safetensors::SafeTensors<'_>, net: &str, u: &[f64]) -> Vec<f64> {
    let get = |name: String| -> Vec<f64> {
        let t = st.tensor(&name).unwrap();
        t.data()
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    };
    let (mean, std) = (get(format!("{net}.in_mean")), get(format!("{net}.in_std")));
    let mut z: Vec<f64> = (0..u.len()).map(|i| (u[i] - mean[i]) / std[i]).collect();
    for i in 0.. {
        let Ok(t) = st.tensor(&format!("{net}.layers.{i}.weight")) else {
            break;
        };
        if i > 0 {
            z.iter_mut().for_each(|v| *v = v.max(0.0));
        }
        let (outputs, w, b) = (
            t.shape()[0],
            get(format!("{net}.layers.{i}.weight")),
            get(format!("{net}.layers.{i}.bias")),
        );
        z = (0..outputs)
            .map(|o| b[o] + (0..z.len()).map(|c| w[o * z.len() + c] * z[c]).sum::<f64>())
            .collect();
    }
    z
}

/// `M = L L^T` (d x d, row-major) from raw entries in `torch.tril_indices` order, the diagonal
/// of L `softplus(.) + 1e-5`.
fn metric(raw: &[f64], d: usize) -> Vec<f64> {
    let mut l = vec![0.0; d * d];
    let mut it = raw.iter();
    for r in 0..d {
        for c in 0..=r {
            let v = *it.next().unwrap();
            l[r * d + c] = if r == c {
                v.max(0.0) + (-v.abs()).exp().ln_1p() + 1e-5
            } else {
                v
            };
        }
    }
    assert!(it.next().is_none());
    let mut m = vec![0.0; d * d];
    for r in 0..d {
        for c in 0..d {
            m[r * d + c] = (0..d).map(|j| l[r * d + j] * l[c * d + j]).sum();
        }
    }
    m
}

/// Solves `a x = b` (n x n, row-major) by Gaussian elimination with partial pivoting.
fn solve(mut a: Vec<f64>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for c in 0..n {
        let p = (c..n)
            .max_by(|&i, &j| a[i * n + c].abs().total_cmp(&a[j * n + c].abs()))
            .unwrap();
        for j in 0..n {
            a.swap(c * n + j, p * n + j);
        }
        b.swap(c, p);
        for r in c + 1..n {
            let f = a[r * n + c] / a[c * n + c];
            for j in c..n {
                a[r * n + j] -= f * a[c * n + j];
            }
            b[r] -= f * b[c];
        }
    }
    for c in (0..n).rev() {
        b[c] = (b[c] - (c + 1..n).map(|j| a[c * n + j] * b[j]).sum::<f64>()) / a[c * n + c];
    }
    b
}

/// The rmp acceleration of a policy whose task space is the palm alone (no hand joints,
/// k = 0), computed here from the file's tensors and the palm's positions only: J1 by central
/// differences of the palm position, Jd1 qd by its second difference along qd, then
/// `qdd = -(J1^T M1 J1 + M2)^-1 (J1^T M1 (a1 + Jd1 qd) + M2 a2)`.
fn palm_only_rmp(
    bytes: &[u8],
    model: &fabric_core::Model,
    q: &[f64],
    qd: &[f64],
    p: &[f64],
) -> Vec<f64> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let n = q.len();
    let palm = model.frame_id("palm").unwrap();
    let mut data = fabric_core::Data::new(model);
    let mut x = |q: &[f64]| -> [f64; 3] {
        fabric_core::forward_kinematics(model, &mut data, q).unwrap();
        let v = data.pos[palm.0];
        [v[0], v[1], v[2]]
    };
    let along =
        |v: &[f64], t: f64| -> Vec<f64> { q.iter().zip(v).map(|(a, b)| a + t * b).collect() };
    let x0 = x(q);
    let (h, h2) = (1e-6, 1e-4);
    let mut j = vec![0.0; 3 * n];
    for c in 0..n {
        let e: Vec<f64> = (0..n).map(|i| if i == c { 1.0 } else { 0.0 }).collect();
        let (xp, xm) = (x(&along(&e, h)), x(&along(&e, -h)));
        for r in 0..3 {
            j[r * n + c] = (xp[r] - xm[r]) / (2.0 * h);
        }
    }
    let (xp, xm) = (x(&along(qd, h2)), x(&along(qd, -h2)));
    let jd: Vec<f64> = (0..3)
        .map(|r| (xp[r] - 2.0 * x0[r] + xm[r]) / (h2 * h2))
        .collect();
    let xd: Vec<f64> = (0..3)
        .map(|r| (0..n).map(|c| j[r * n + c] * qd[c]).sum())
        .collect();
    let task: Vec<f64> = x0.iter().chain(&xd).chain(p).copied().collect();
    let config: Vec<f64> = q.iter().chain(qd).chain(p).copied().collect();
    let (a1, a2) = (
        network(&st, "a_task", &task),
        network(&st, "a_config", &config),
    );
    let m1 = metric(&network(&st, "metric_task", &task), 3);
    let m2 = metric(&network(&st, "metric_config", &config), n);
    let w: Vec<f64> = (0..3).map(|r| a1[r] + jd[r]).collect();
    let (mut mt, mut ft) = (m2.clone(), vec![0.0; n]);
    for a in 0..n {
        ft[a] = (0..n).map(|b| m2[a * n + b] * a2[b]).sum();
        for r in 0..3 {
            for s in 0..3 {
                ft[a] += j[r * n + a] * m1[r * 3 + s] * w[s];
                for b in 0..n {
                    mt[a * n + b] += j[r * n + a] * m1[r * 3 + s] * j[s * n + b];
                }
            }
        }
    }
    solve(mt, ft).iter().map(|v| -v).collect()
}

/// An arm without a hand (no hand joints, k = 0: the task space is the palm alone, a
/// `hand_pca.basis` of shape [0, 0]): the file loads; its rmp acceleration equals this test's
/// own computation; ngf and rmp are finite and deterministic, float32 tracks float64, and
/// batches equal single calls.
#[test]
fn an_arm_without_a_hand_has_the_palm_as_its_task_space() {
    use fabric_core::Precision;
    let model = common::arm_alone();
    let mut rng = common::Rng(41);
    let file =
        |kind: &str| common::random_policy_on(&model, kind, &[32, 16], 17, 1.0, &[], 0, "palm");
    let rmp = file("rmp");
    let policy = Policy::from_bytes(&rmp, &model, None).unwrap();
    let mut worst = 0.0f64;
    for _ in 0..8 {
        let q = common::inside_limits(&model, rng.vec(7, -1.0, 1.0));
        let (qd, p) = (rng.vec(7, -1.0, 1.0), rng.vec(14, -1.0, 1.0));
        let mut d = policy.data();
        policy.acceleration(&mut d, &q, &qd, &p).unwrap();
        let want = palm_only_rmp(&rmp, &model, &q, &qd, &p);
        let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        assert!(
            scale > 1e-3,
            "the comparison is not between two near-zero vectors"
        );
        worst = (0..7).fold(worst, |m, i| m.max((d.qdd[i] - want[i]).abs() / scale));
    }
    assert!(
        worst < 1e-6,
        "rmp, k = 0: {worst:e} of the largest entry from this test's computation"
    );
    println!("rmp, k = 0: {worst:.2e} of the largest entry from this test's computation");
    for kind in ["ngf", "rmp"] {
        let policy = Policy::from_bytes(&file(kind), &model, None).unwrap();
        let (q, qd, p) = (
            rng.vec(7, -1.0, 1.0),
            rng.vec(7, -1.0, 1.0),
            rng.vec(14, -1.0, 1.0),
        );
        let (mut a, mut b) = (policy.data(), policy.data());
        policy.acceleration(&mut a, &q, &qd, &p).unwrap();
        policy.acceleration(&mut b, &qd, &q, &p).unwrap();
        policy.acceleration(&mut b, &q, &qd, &p).unwrap();
        assert!(
            a.qdd.iter().all(|v| v.is_finite()) && a.qdd.iter().any(|v| *v != 0.0),
            "{kind}"
        );
        assert_eq!(a.qdd, b.qdd, "{kind}: a dirty workspace");
        let f32p = policy.clone().with_precision(Precision::F32);
        let mut c = f32p.data();
        f32p.acceleration(&mut c, &q, &qd, &p).unwrap();
        let scale = a.qdd.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        let err = a
            .qdd
            .iter()
            .zip(&c.qdd)
            .fold(0.0f64, |m, (x, y)| m.max((x - y).abs()));
        assert!(err / scale < 1e-5, "{kind}: float32 {err:e}");
        let rows = fabric_core::batch::ROWS + 3;
        let (qs, qds) = (rng.vec(rows * 7, -1.0, 1.0), rng.vec(rows * 7, -1.0, 1.0));
        let mut out = vec![0.0; rows * 7];
        let mut bd = policy.batch_data(2);
        policy
            .acceleration_batch(&mut bd, &qs, &qds, &p, &mut out)
            .unwrap();
        for r in 0..rows {
            let s = r * 7..(r + 1) * 7;
            policy
                .acceleration(&mut a, &qs[s.clone()], &qds[s.clone()], &p)
                .unwrap();
            assert_eq!(a.qdd, out[s], "{kind}: batch row {r}");
        }
    }
}

/// With no hand joints the basis must be [0, 0]; with hand joints k >= 1: other shapes are
/// refused, naming the shape and the rule.
#[test]
fn a_hand_basis_that_does_not_fit_the_hand_joints_is_refused() {
    let arm = common::arm_alone();
    let model = common::kuka_allegro();
    let hand = common::hand_joints(&model);
    let msg =
        |bytes: &[u8], model: &fabric_core::Model| match Policy::from_bytes(bytes, model, None) {
            Err(PolicyError::Invalid(m)) => m,
            other => panic!("expected a refusal, got {other:?}"),
        };
    // no hand joints, basis [0, 1]: a policy file of k = 1 on an empty hand
    let m = msg(
        &common::random_policy_on(&arm, "ngf", &[8], 2, 1.0, &[], 1, "palm"),
        &arm,
    );
    assert!(
        m.contains("has shape [0, 1], expected [0, 0]: with no hand joints k = 0"),
        "{m}"
    );
    // two hand joints, basis [2, 0]
    let m = msg(
        &common::random_policy_on(&model, "rmp", &[8], 2, 1.0, &hand[..2], 0, "palm"),
        &model,
    );
    assert!(
        m.contains("has shape [2, 0], expected [2, k] with 1 <= k <= 2"),
        "{m}"
    );
    // and the good ones load
    Policy::from_bytes(
        &common::random_policy_on(&arm, "ngf", &[8], 2, 1.0, &[], 0, "palm"),
        &arm,
        None,
    )
    .unwrap();
    Policy::from_bytes(
        &common::random_policy_on(&model, "rmp", &[8], 2, 1.0, &hand[..2], 2, "palm"),
        &model,
        None,
    )
    .unwrap();
}
