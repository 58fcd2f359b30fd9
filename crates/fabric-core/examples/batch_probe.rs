//! Per-call medians of four single steps against one batched group of four (robust to a
//! shared machine's preemption): `cargo run --release -p fabric-core --example batch_probe`.
use fabric_core::Policy;
use std::time::Instant;
#[path = "../tests/common/mod.rs"]
mod common;
fn median(mut v: Vec<u128>) -> f64 {
    v.sort_unstable();
    v[v.len() / 2] as f64 / 1000.0
}
fn main() {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(5);
    let rows = fabric_core::batch::ROWS;
    let q: Vec<f64> = (0..rows)
        .flat_map(|_| common::inside_limits(&model, rng.vec(23, -0.5, 0.5)))
        .collect();
    let qd = rng.vec(rows * 23, -0.3, 0.3);
    let p = rng.vec(14, -1.0, 1.0);
    for (kind, hidden) in [("ngf", &[128, 64][..]), ("nn", &[512, 256][..])] {
        let bytes = common::random_policy(&model, kind, hidden, 7, 1.0);
        let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
        let mut single = policy.data();
        let mut d = policy.batch_data(1);
        let mut out = vec![0.0; rows * 23];
        let (mut a, mut b) = (Vec::new(), Vec::new());
        for _ in 0..20000 {
            let t = Instant::now();
            for r in 0..rows {
                let s = r * 23..(r + 1) * 23;
                policy
                    .acceleration(&mut single, &q[s.clone()], &qd[s], &p)
                    .unwrap();
            }
            a.push(t.elapsed().as_nanos());
            let t = Instant::now();
            policy
                .acceleration_batch(&mut d, &q, &qd, &p, &mut out)
                .unwrap();
            b.push(t.elapsed().as_nanos());
        }
        if kind == "ngf" {
            use fabric_core::Part;
            let (q1, qd1) = (&q[..23], &qd[..23]);
            policy.acceleration(&mut single, q1, qd1, &p).unwrap();
            let mut parts = vec![("kinematics", Part::Kinematics)];
            for s in 0..5 {
                parts.push(("net", Part::Network(s)));
            }
            parts.extend([
                ("potential", Part::Potential),
                ("metrics", Part::Metrics),
                ("pullback", Part::Pullback),
                ("factorise", Part::Factorise),
                ("solve", Part::Solve),
                ("energise", Part::Energise),
            ]);
            for (name, part) in parts {
                let mut t = Vec::new();
                for _ in 0..20000 {
                    let t0 = Instant::now();
                    policy.run_part(&mut single, part, q1, qd1, &p).unwrap();
                    t.push(t0.elapsed().as_nanos());
                }
                println!("  part {name} {part:?}: {:.2} us", median(t));
            }
        }
        let (sa, sb) = (median(a), median(b));
        println!(
            "{kind}: {rows} single steps {sa:.1} us, one group {sb:.1} us: {:.2}x",
            sa / sb
        );
    }
}
