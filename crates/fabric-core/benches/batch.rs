//! Batched evaluation against single calls, B = 64 states of the bundled 23-DOF robot (one
//! feature row for all): `Policy::acceleration_batch` on 1 and 2 worker threads and the same
//! 64 `Policy::acceleration` calls in a loop, for the NGF (hidden (128, 64)) and the NN
//! baseline (hidden (512, 256)); and 64 rollouts of 20 steps, batched and single. In one
//! criterion run, so the ratios (per-state throughput) compare like with like:
//! `python bench/criterion_summary.py batch_` prints the medians.

use criterion::{criterion_group, criterion_main, Criterion};
use fabric_core::{rollout, Policy};
use std::hint::black_box;
use std::time::Duration;

#[path = "../tests/common/mod.rs"]
mod common;

const B: usize = 64;
const STEPS: usize = 20;

fn batch(c: &mut Criterion) {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(5);
    let q: Vec<f64> = (0..B)
        .flat_map(|_| common::inside_limits(&model, rng.vec(23, -0.5, 0.5)))
        .collect();
    let qd = rng.vec(B * 23, -0.3, 0.3);
    let p = rng.vec(14, -1.0, 1.0);
    for (kind, hidden) in [("ngf", &[128, 64][..]), ("nn", &[512, 256][..])] {
        let bytes = common::random_policy(&model, kind, hidden, 7, 1.0);
        let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
        let mut single = policy.data();
        let mut out = vec![0.0; B * 23];
        c.bench_function(&format!("batch_{kind}_{B}_single_calls"), |b| {
            b.iter(|| {
                for (r, dst) in out.chunks_exact_mut(23).enumerate() {
                    let s = r * 23..(r + 1) * 23;
                    policy
                        .acceleration(&mut single, black_box(&q[s.clone()]), &qd[s], &p)
                        .unwrap();
                    dst.copy_from_slice(&single.qdd);
                }
                black_box(&out);
            })
        });
        for threads in [1, 2] {
            let mut d = policy.batch_data(threads);
            c.bench_function(&format!("batch_{kind}_{B}_threads{threads}"), |b| {
                b.iter(|| {
                    policy
                        .acceleration_batch(&mut d, black_box(&q), &qd, &p, &mut out)
                        .unwrap();
                    black_box(&out);
                })
            });
        }
        if kind == "ngf" {
            let len = (STEPS + 1) * 23;
            let (mut tq, mut tqd) = (vec![0.0; B * len], vec![0.0; B * len]);
            c.bench_function(&format!("batch_ngf_rollouts_{B}x{STEPS}_single"), |b| {
                b.iter(|| {
                    for r in 0..B {
                        let s = r * 23..(r + 1) * 23;
                        let t = r * len..(r + 1) * len;
                        rollout(
                            &policy,
                            &mut single,
                            &q[s.clone()],
                            &qd[s],
                            &p,
                            STEPS,
                            1e-2,
                            &mut tq[t.clone()],
                            &mut tqd[t],
                        )
                        .unwrap();
                    }
                    black_box(&tq);
                })
            });
            for threads in [1, 2] {
                let mut d = policy.batch_data(threads);
                c.bench_function(
                    &format!("batch_ngf_rollouts_{B}x{STEPS}_threads{threads}"),
                    |b| {
                        b.iter(|| {
                            policy
                                .rollout_batch(&mut d, &q, &qd, &p, STEPS, 1e-2, &mut tq, &mut tqd)
                                .unwrap();
                            black_box(&tq);
                        })
                    },
                );
            }
        }
    }
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
        .sample_size(30)
}

criterion_group! {name = benches; config = config(); targets = batch}
criterion_main!(benches);
