//! One fabric step (kinematics, every term, pullback, factorisation, two solves, energy) on the
//! 23-DOF robot, at a state mid-reach. Target: <= 10 us median on one core.

use criterion::{criterion_group, criterion_main, Criterion};
use fabric_core::fabric::{Fabric, FabricConfig};
use std::f64::consts::FRAC_1_SQRT_2;
use std::hint::black_box;

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let model = common::kuka_allegro();
    let cfg = FabricConfig::kuka_allegro();
    let fabric = Fabric::new(&model, cfg.clone()).unwrap();
    let mut d = fabric.data();
    let n = model.dof();
    // a state mid-reach: 0.3 s into a rollout from home towards a target 0.2 m away
    let q0 = cfg.default_config.clone();
    let target = [0.45, 0.15, 0.35, 0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2, 0.0];
    let steps = 30;
    let (mut qs, mut qds) = (vec![0.0; (steps + 1) * n], vec![0.0; (steps + 1) * n]);
    fabric
        .rollout(
            &mut d,
            &q0,
            &vec![0.0; n],
            &target,
            None,
            steps,
            0.01,
            &mut qs,
            &mut qds,
        )
        .unwrap();
    let (q, qd) = (qs[steps * n..].to_vec(), qds[steps * n..].to_vec());
    fabric.acceleration(&mut d, &q, &qd, &target, None).unwrap();
    // per-call times too: their median is robust to the preemption of a shared machine,
    // which inflates criterion's means (it times batches)
    let mut t = Vec::with_capacity(20_000);
    for _ in 0..20_000 {
        let t0 = std::time::Instant::now();
        fabric
            .acceleration(
                &mut d,
                black_box(&q),
                black_box(&qd),
                black_box(&target),
                None,
            )
            .unwrap();
        t.push(t0.elapsed().as_nanos() as f64 / 1e3);
    }
    t.sort_by(f64::total_cmp);
    println!(
        "fabric_step per call: median {:.2} us, p99 {:.2} us ({} rows, {} calls)",
        t[t.len() / 2],
        t[t.len() * 99 / 100],
        d.info.rows,
        t.len()
    );
    // the reverse mode (EEF-GF's training): one backward after the step, per call
    let mut g = fabric.grad_scratch();
    let nh = fabric.hand_indices().len();
    let w: Vec<f64> = (0..n).map(|i| ((i * 7 % 11) as f64 - 5.0) / 5.0).collect();
    let (mut qb, mut qdb, mut pb, mut hb) =
        (vec![0.0; n], vec![0.0; n], vec![0.0; 7], vec![0.0; nh]);
    let mut tb = Vec::with_capacity(20_000);
    for _ in 0..20_000 {
        let t0 = std::time::Instant::now();
        fabric
            .acceleration_backward(
                &d,
                &mut g,
                black_box(&q),
                black_box(&qd),
                black_box(&target),
                black_box(&w),
                &mut qb,
                &mut qdb,
                &mut pb,
                &mut hb,
            )
            .unwrap();
        tb.push(t0.elapsed().as_nanos() as f64 / 1e3);
    }
    tb.sort_by(f64::total_cmp);
    println!(
        "fabric_backward per call: median {:.2} us, p99 {:.2} us ({} calls)",
        tb[tb.len() / 2],
        tb[tb.len() * 99 / 100],
        tb.len()
    );
    c.bench_function("fabric_step", |b| {
        b.iter(|| {
            fabric
                .acceleration(
                    &mut d,
                    black_box(&q),
                    black_box(&qd),
                    black_box(&target),
                    None,
                )
                .unwrap();
            black_box(d.qdd[0]);
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
