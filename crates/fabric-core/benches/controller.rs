//! One controller tick (policy step + gravity + PD + safety) on the 23-DOF robot with an NGF of
//! hidden (128, 64). Target: <= 15 us median on one core.

use criterion::{criterion_group, criterion_main, Criterion};
use fabric_core::controller::{ControllerConfig, Integration};
use fabric_core::{Controller, Policy};
use std::hint::black_box;

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let model = common::kuka_allegro();
    for (name, integration) in [
        ("control_period", Integration::ControlPeriod),
        ("policy_dt", Integration::PolicyDt),
    ] {
        let policy = Policy::from_bytes(
            &common::random_policy(&model, "ngf", &[128, 64], 7, 1.0),
            &model,
            None,
        )
        .unwrap();
        let mut cfg = ControllerConfig::defaults(&model);
        cfg.integration = integration;
        let mut ctl = Controller::new(policy, cfg).unwrap();
        let mut rng = common::Rng(1);
        let (q, qd, p) = (
            common::inside_limits(&model, rng.vec(23, -0.5, 0.5)),
            rng.vec(23, -0.2, 0.2),
            rng.vec(14, -1.0, 1.0),
        );
        ctl.reset(&q, &qd, &p).unwrap();
        assert_eq!(
            ctl.step(&q, &qd, None).fault,
            0,
            "the benchmark must time a working tick"
        );
        c.bench_function(&format!("controller_tick_{name}"), |b| {
            b.iter(|| {
                let cmd = ctl.step(black_box(&q), black_box(&qd), None);
                black_box(cmd.tau[0]);
            })
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
