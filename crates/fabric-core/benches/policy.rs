//! One NGF step (Algorithm 1) on the bundled 23-DOF robot: hidden (128, 64), k = 5,
//! 14 features; its parts (each network, the potential, metrics, pullback, factorisation,
//! solves, energisation, kinematics), the floor (one pass reading every weight of the same
//! policy once, with the kernels' SIMD width), the step with features that change every step,
//! the float32 step and its floor, and the baselines, for scale. Everything in one
//! criterion run, so that ratios compare like with like: `bench/criterion_summary.py` prints
//! the medians and the ratios to the floor.

use criterion::{criterion_group, criterion_main, Criterion};
use fabric_core::{Part, Policy, Precision};
use std::hint::black_box;
use std::time::Duration;

#[path = "../tests/common/mod.rs"]
mod common;

fn state() -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut rng = common::Rng(1);
    (
        rng.vec(23, -1.0, 1.0),
        rng.vec(23, -1.0, 1.0),
        rng.vec(14, -1.0, 1.0),
    )
}

fn steps(c: &mut Criterion) {
    let model = common::kuka_allegro();
    let (q, qd, p) = state();
    for kind in ["ngf", "rmp", "nn"] {
        let hidden: &[usize] = if kind == "nn" {
            &[512, 256]
        } else {
            &[128, 64]
        };
        let bytes = common::random_policy(&model, kind, hidden, 7, 1.0);
        let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
        let mut d = policy.data();
        c.bench_function(&format!("{kind}_step_23dof"), |b| {
            b.iter(|| {
                policy
                    .acceleration(&mut d, black_box(&q), black_box(&qd), black_box(&p))
                    .unwrap();
                black_box(&d.qdd);
            })
        });
        if kind == "ngf" {
            c.bench_function("ngf_floor_weights_sum", |b| {
                b.iter(|| black_box(policy.weights_sum()))
            });
            // the features change every step: the first layers' feature sums recomputed
            let p2: Vec<f64> = p.iter().map(|v| v + 1e-3).collect();
            let mut flip = false;
            c.bench_function("ngf_step_23dof_new_p", |b| {
                b.iter(|| {
                    flip = !flip;
                    let pp = if flip { &p2 } else { &p };
                    policy
                        .acceleration(&mut d, black_box(&q), black_box(&qd), black_box(pp))
                        .unwrap();
                    black_box(&d.qdd);
                })
            });
            let single = policy.clone().with_precision(Precision::F32);
            let mut d32 = single.data();
            c.bench_function("ngf_step_23dof_f32", |b| {
                b.iter(|| {
                    single
                        .acceleration(&mut d32, black_box(&q), black_box(&qd), black_box(&p))
                        .unwrap();
                    black_box(&d32.qdd);
                })
            });
            c.bench_function("ngf_floor_weights_sum_f32", |b| {
                b.iter(|| black_box(single.weights_sum()))
            });
        }
    }
}

fn parts(c: &mut Criterion) {
    let model = common::kuka_allegro();
    let (q, qd, p) = state();
    let bytes = common::random_policy(&model, "ngf", &[128, 64], 7, 1.0);
    let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
    let mut d = policy.data();
    policy.acceleration(&mut d, &q, &qd, &p).unwrap();
    let reference = d.qdd.clone();
    let mut parts: Vec<(String, Part)> = vec![("kinematics".into(), Part::Kinematics)];
    for (slot, name) in policy.network_names().iter().enumerate() {
        parts.push((format!("net_{name}"), Part::Network(slot)));
    }
    parts.extend([
        ("potential".into(), Part::Potential),
        ("metrics".into(), Part::Metrics),
        ("pullback".into(), Part::Pullback),
        ("factorise".into(), Part::Factorise),
        ("solve".into(), Part::Solve),
        ("energise".into(), Part::Energise),
    ]);
    for (name, part) in &parts {
        c.bench_function(&format!("ngf_part_{name}"), |b| {
            b.iter(|| {
                policy
                    .run_part(&mut d, *part, black_box(&q), black_box(&qd), black_box(&p))
                    .unwrap();
            })
        });
    }
    // every part, run again in order, gives the step's result
    for (_, part) in &parts {
        policy.run_part(&mut d, *part, &q, &qd, &p).unwrap();
    }
    assert_eq!(d.qdd, reference, "the parts must compose to the step");
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
}

criterion_group! {name = benches; config = config(); targets = steps, parts}
criterion_main!(benches);
