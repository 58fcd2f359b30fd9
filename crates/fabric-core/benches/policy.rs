//! One NGF step (Algorithm 1) on the bundled 23-DOF robot: hidden (128, 64), k = 5,
//! 14 features. Target: <= 10 us median on one core. Also the baselines, for scale.

use criterion::{criterion_group, criterion_main, Criterion};
use fabric_core::Policy;
use std::hint::black_box;

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(1);
    let (q, qd, p) = (
        rng.vec(23, -1.0, 1.0),
        rng.vec(23, -1.0, 1.0),
        rng.vec(14, -1.0, 1.0),
    );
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
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
