//! Minimum-of-runs timing of the NGF step's parts (robust to a busy machine):
//! `cargo run --release -p fabric-core --example parts_min [hidden sizes] [spin|spin32]`
//! (`spin`: steps only, for a profiler; `spin32` in float32).
use fabric_core::{Part, Policy};
use std::time::Instant;

#[path = "../tests/common/mod.rs"]
mod common;

fn main() {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(1);
    let (q, qd, p) = (
        rng.vec(23, -1.0, 1.0),
        rng.vec(23, -1.0, 1.0),
        rng.vec(14, -1.0, 1.0),
    );
    let args: Vec<String> = std::env::args().skip(1).collect();
    let spin = args.iter().any(|a| a == "spin");
    let spin32 = args.iter().any(|a| a == "spin32");
    let hidden: Vec<usize> = args
        .iter()
        .filter(|a| !a.starts_with("spin"))
        .map(|a| a.parse().unwrap())
        .collect();
    let hidden = if hidden.is_empty() {
        vec![128, 64]
    } else {
        hidden
    };
    let bytes = common::random_policy(&model, "ngf", &hidden, 7, 1.0);
    let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
    let mut d = policy.data();
    policy.acceleration(&mut d, &q, &qd, &p).unwrap();
    if spin || spin32 {
        // `parts_min spin` (`spin32`: float32): steps only, for a profiler
        let policy = if spin32 {
            policy.clone().with_precision(fabric_core::Precision::F32)
        } else {
            policy.clone()
        };
        let mut d = policy.data();
        for _ in 0..300_000 {
            policy.acceleration(&mut d, &q, &qd, &p).unwrap();
        }
        return;
    }
    let mut parts: Vec<(String, Option<Part>)> = vec![("step".into(), None)];
    parts.push(("kinematics".into(), Some(Part::Kinematics)));
    for (slot, name) in policy.network_names().iter().enumerate() {
        parts.push((format!("net_{name}"), Some(Part::Network(slot))));
    }
    for (n, pt) in [
        ("potential", Part::Potential),
        ("metrics", Part::Metrics),
        ("pullback", Part::Pullback),
        ("factorise", Part::Factorise),
        ("solve", Part::Solve),
        ("energise", Part::Energise),
    ] {
        parts.push((n.into(), Some(pt)));
    }
    let floor = || {
        let t = Instant::now();
        std::hint::black_box(policy.weights_sum());
        t.elapsed().as_nanos()
    };
    let mut rows = Vec::new();
    for (name, part) in &parts {
        let mut best = u128::MAX;
        for _ in 0..400 {
            let t = Instant::now();
            for _ in 0..20 {
                match part {
                    None => policy.acceleration(&mut d, &q, &qd, &p).unwrap(),
                    Some(pt) => policy.run_part(&mut d, *pt, &q, &qd, &p).unwrap(),
                }
            }
            best = best.min(t.elapsed().as_nanos() / 20);
        }
        rows.push((name.clone(), best));
    }
    let mut fl = u128::MAX;
    for _ in 0..2000 {
        fl = fl.min(floor());
    }
    // float32 networks: the step and its floor
    let single = policy.clone().with_precision(fabric_core::Precision::F32);
    let mut d32 = single.data();
    let mut best32 = u128::MAX;
    for _ in 0..400 {
        let t = Instant::now();
        for _ in 0..20 {
            single.acceleration(&mut d32, &q, &qd, &p).unwrap();
        }
        best32 = best32.min(t.elapsed().as_nanos() / 20);
    }
    let mut fl32 = u128::MAX;
    for _ in 0..2000 {
        let t = Instant::now();
        std::hint::black_box(single.weights_sum());
        fl32 = fl32.min(t.elapsed().as_nanos());
    }
    let fixed: u128 = rows
        .iter()
        .filter(|(n, _)| !n.starts_with("net_") && n != "step" && n != "potential")
        .map(|r| r.1)
        .sum();
    println!("simd {}; min over runs, ns:", fabric_core::simd_name());
    for (n, t) in rows {
        println!("{n:>20} {t:>8}");
    }
    println!("{:>20} {fl:>8}", "floor");
    println!("{:>20} {best32:>8}", "step f32");
    println!("{:>20} {fl32:>8}", "floor f32");
    println!("{:>20} {fixed:>8}", "fixed part (sum)");
}
