//! Per-call medians of four single steps against one batched group of four, and of 64 single
//! steps against one batch of 64 on 1 and 2 worker threads, interleaved call by call (robust
//! to a shared machine's preemption and to its speed drifting between benchmarks):
//! `cargo run --release -p fabric-core --example batch_probe`.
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
        // B = 64: single calls, batch on 1 thread, on 2 threads, interleaved
        const B: usize = 64;
        let q64: Vec<f64> = (0..B)
            .flat_map(|_| common::inside_limits(&model, rng.vec(23, -0.5, 0.5)))
            .collect();
        let qd64 = rng.vec(B * 23, -0.3, 0.3);
        let mut out64 = vec![0.0; B * 23];
        let mut d1 = policy.batch_data(1);
        let mut d2 = policy.batch_data(2);
        let mut t = [Vec::new(), Vec::new(), Vec::new()];
        for _ in 0..2000 {
            let t0 = Instant::now();
            for r in 0..B {
                let s = r * 23..(r + 1) * 23;
                policy
                    .acceleration(&mut single, &q64[s.clone()], &qd64[s], &p)
                    .unwrap();
            }
            t[0].push(t0.elapsed().as_nanos());
            for (i, d) in [&mut d1, &mut d2].into_iter().enumerate() {
                let t0 = Instant::now();
                policy
                    .acceleration_batch(d, &q64, &qd64, &p, &mut out64)
                    .unwrap();
                t[i + 1].push(t0.elapsed().as_nanos());
            }
        }
        let [s, b1, b2] = t.map(median);
        println!(
            "{kind}: B = {B}, per state: single calls {:.2} us, batch 1 thread {:.2} us ({:.2}x), 2 threads {:.2} us ({:.2}x)",
            s / B as f64,
            b1 / B as f64,
            s / b1,
            b2 / B as f64,
            s / b2
        );
    }
}
