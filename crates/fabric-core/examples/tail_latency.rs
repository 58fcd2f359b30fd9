//! Tail latency of one NGF step: every call timed individually into an HDR histogram.
//!
//! `cargo run --release -p fabric-core --example tail_latency -- [steps] [policy.safetensors|-] [controller]`
//!
//! Default: 1 000 000 steps of a random-weight NGF (hidden (128, 64), k = 5, 14 features) on
//! the bundled 23-DOF robot, along a rollout so the states change like they do in control.
//! Prints p50, p99, p99.9, max, twice: on a plain thread, and on a thread under the real-time
//! setup (`fabric_core::rt::RealtimeSetup::full`: pinned to one CPU, SCHED_FIFO, memory
//! locked, stack pre-faulted, each where the system permits it; the lines above the table say
//! which were refused). With `controller`, times whole controller ticks (policy step +
//! gravity + PD + safety) instead. Target (issue 15): the tick's p99.9 <= 3x its median under
//! the real-time setup.

use std::time::Instant;

use fabric_core::rt::RealtimeSetup;
use fabric_core::Policy;
use hdrhistogram::Histogram;

#[path = "../tests/common/mod.rs"]
mod common;

fn main() {
    let mut args = std::env::args().skip(1);
    let steps: usize = args
        .next()
        .map(|s| s.parse().expect("steps: an integer"))
        .unwrap_or(1_000_000);
    let model = common::kuka_allegro();
    let policy = match args.next().filter(|a| a != "-") {
        Some(path) => Policy::from_file(&path, &model, None).expect("a valid policy file"),
        None => Policy::from_bytes(
            &common::random_policy(&model, "ngf", &[128, 64], 7, 1.0),
            &model,
            None,
        )
        .unwrap(),
    };
    let controller_mode = args.next().as_deref() == Some("controller");
    let us = |v: u64| v as f64 / 1000.0;
    let what = if controller_mode {
        "controller tick"
    } else {
        "policy step"
    };
    println!("{what}, {steps} calls ({} policy):", policy.kind().as_str());
    println!("| setup | p50 | p99 | p99.9 | max | p99.9 / p50 |");
    println!("|---|---:|---:|---:|---:|---:|");
    let mut tails = Vec::new();
    for (name, setup) in [
        ("plain thread", RealtimeSetup::none()),
        ("real-time setup", RealtimeSetup::full()),
    ] {
        // a thread of its own: the scheduler and the affinity end with it
        let (hist, lines, seconds, timer) = std::thread::scope(|s| {
            s.spawn(|| {
                let (lines, _guard) = setup.apply();
                let before = local_timer_interrupts();
                let t0 = Instant::now();
                let hist = measure(&policy, &model, steps, controller_mode);
                let seconds = t0.elapsed().as_secs_f64();
                let after = local_timer_interrupts();
                let timer = before.zip(after).map(|(b, a)| {
                    // per CPU: the largest count is the CPU this thread ran on most
                    a.iter().zip(&b).map(|(a, b)| a - b).max().unwrap_or(0)
                });
                (hist, lines, seconds, timer)
            })
            .join()
            .expect("the measuring thread")
        });
        for line in lines {
            eprintln!("  {name}: {line}");
        }
        println!(
            "| {name} | {:.2} us | {:.2} us | {:.2} us | {:.2} us | {:.1} |",
            us(hist.value_at_quantile(0.5)),
            us(hist.value_at_quantile(0.99)),
            us(hist.value_at_quantile(0.999)),
            us(hist.max()),
            hist.value_at_quantile(0.999) as f64 / hist.value_at_quantile(0.5) as f64
        );
        tails.push((name, hist, seconds, timer));
    }
    // What sets the tail: calls slower than 3x the median, per second, beside the local timer
    // interrupts the busiest CPU took per second meanwhile (one per 1/HZ s even on a busy
    // CPU without nohz_full; each costs a VM exit here).
    for (name, hist, seconds, timer) in tails {
        let slow = hist.count_between(3 * hist.value_at_quantile(0.5), hist.max());
        let timer = timer.map_or("unknown".into(), |t| format!("{:.0}", t as f64 / seconds));
        println!(
            "{name}: {slow} calls above 3x p50 ({:.0} per second); local timer interrupts \
             {timer} per second",
            slow as f64 / seconds
        );
    }
}

/// The "LOC" (local timer interrupt) counts of /proc/interrupts, one per CPU (Linux x86).
fn local_timer_interrupts() -> Option<Vec<u64>> {
    let text = std::fs::read_to_string("/proc/interrupts").ok()?;
    let line = text.lines().find(|l| l.trim_start().starts_with("LOC:"))?;
    let counts: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .map_while(|w| w.parse().ok())
        .collect();
    (!counts.is_empty()).then_some(counts)
}

/// Every call of `steps` timed into a histogram (ns), along restarted rollouts.
fn measure(
    policy: &Policy,
    model: &fabric_core::Model,
    steps: usize,
    controller_mode: bool,
) -> Histogram<u64> {
    let mut data = policy.data();
    let mut ctl = fabric_core::Controller::new(
        policy.clone(),
        fabric_core::ControllerConfig::defaults(model),
    )
    .unwrap();
    let mut rng = common::Rng(3);
    let (mut q, mut qd) = (
        common::inside_limits(model, rng.vec(23, -0.5, 0.5)),
        rng.vec(23, -0.2, 0.2),
    );
    let p = rng.vec(policy.n_features(), -1.0, 1.0);
    let (q0, qd0) = (q.clone(), qd.clone());
    let mut hist = Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).unwrap();
    let dt = 1e-3;
    for i in 0..steps {
        if i % 10_000 == 0 {
            // Restart the rollout now and then so it explores without drifting far.
            q.copy_from_slice(&q0);
            qd.copy_from_slice(&qd0);
        }
        if controller_mode {
            if i % 10_000 == 0 {
                ctl.reset(&q, &qd, &p).unwrap();
            }
            let t0 = Instant::now();
            let cmd = ctl.step(&q, &qd, None);
            let ns = t0.elapsed().as_nanos() as u64;
            hist.saturating_record(ns.max(1));
            q.copy_from_slice(&cmd.q);
            qd.copy_from_slice(&cmd.qd);
            continue;
        }
        let t0 = Instant::now();
        policy
            .acceleration(&mut data, &q, &qd, &p)
            .expect("finite step");
        let ns = t0.elapsed().as_nanos() as u64;
        hist.saturating_record(ns.max(1));
        for j in 0..23 {
            q[j] += qd[j] * dt;
            qd[j] += data.qdd[j] * dt;
        }
    }
    hist
}
