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
    // minimum over 400 runs of 20 calls, per part, in float64 and with float32 networks
    let single = policy.clone().with_precision(fabric_core::Precision::F32);
    let mut d32 = single.data();
    let time = |pol: &Policy, d: &mut fabric_core::PolicyData, part: &Option<Part>| {
        let mut best = u128::MAX;
        for _ in 0..400 {
            let t = Instant::now();
            for _ in 0..20 {
                match part {
                    None => pol.acceleration(d, &q, &qd, &p).unwrap(),
                    Some(pt) => pol.run_part(d, *pt, &q, &qd, &p).unwrap(),
                }
            }
            best = best.min(t.elapsed().as_nanos() / 20);
        }
        best
    };
    let mut rows = Vec::new();
    let mut rows32 = Vec::new();
    for (name, part) in &parts {
        rows.push((name.clone(), time(&policy, &mut d, part)));
        rows32.push(time(&single, &mut d32, part));
    }
    let mut fl = u128::MAX;
    for _ in 0..2000 {
        fl = fl.min(floor());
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
    let fixed32: u128 = parts
        .iter()
        .zip(&rows32)
        .filter(|((n, _), _)| !n.starts_with("net_") && n != "step" && n != "potential")
        .map(|(_, t)| *t)
        .sum();
    println!(
        "simd {}; min over runs, ns (networks in float64 | float32):",
        fabric_core::simd_name()
    );
    for ((n, t), t32) in rows.iter().zip(&rows32) {
        println!("{n:>20} {t:>8} {t32:>8}");
    }
    println!("{:>20} {fl:>8} {fl32:>8}", "floor");
    println!("{:>20} {fixed:>8} {fixed32:>8}", "fixed part (sum)");
}
