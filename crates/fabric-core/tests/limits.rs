//! The safety layer on the *measured* state: with wild policies (random large weights) on the
//! simulated plant, no measured joint ever leaves its URDF position limits.
#![allow(clippy::needless_range_loop)]

mod common;

use fabric_core::controller::{ControllerConfig, Integration};
use fabric_core::{Controller, Plant, Policy, SimulatedPlant};

fn home() -> Vec<f64> {
    let mut q = vec![0.0; 23];
    q[..7].copy_from_slice(&[0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]);
    for f in 0..4 {
        q[7 + 4 * f + 1] = 0.3;
        q[7 + 4 * f + 2] = 0.3;
    }
    q[19] = 0.6;
    q
}

/// Worst excursion of the measured position past the URDF limits (> 0: left them), per joint.
fn wild_run(kind: &str, seed: u64, scale: f64, ticks: usize) -> Vec<f64> {
    let model = common::kuka_allegro();
    let bytes = common::random_policy(&model, kind, &[32], seed, scale);
    let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
    let mut cfg = ControllerConfig::defaults(&model);
    cfg.integration = Integration::ControlPeriod;
    let mut c = Controller::new(policy, cfg).unwrap();
    let q0 = home();
    let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
    let mut rng = common::Rng(seed);
    let p = rng.vec(14, -1.0, 1.0);
    c.reset(&q0, &[0.0; 23], &p).unwrap();
    let (mut q, mut qd) = (vec![0.0; 23], vec![0.0; 23]);
    let mut worst = vec![f64::NEG_INFINITY; 23];
    for _ in 0..ticks {
        plant.measure(&mut q, &mut qd);
        for i in 0..23 {
            worst[i] = worst[i]
                .max(q[i] - model.upper[i])
                .max(model.lower[i] - q[i]);
        }
        let tau = c.step(&q, &qd, None).tau.clone();
        plant.apply(&tau);
    }
    worst
}

#[test]
fn wild_policies_never_take_a_measured_joint_past_its_limits() {
    let model = common::kuka_allegro();
    let mut worst_all = [f64::NEG_INFINITY; 23];
    for seed in 0..4 {
        for (kind, scale) in [("nn", 30.0), ("nn", 300.0), ("rmp", 30.0)] {
            let w = wild_run(kind, seed, scale, 1500);
            for i in 0..23 {
                worst_all[i] = worst_all[i].max(w[i]);
            }
        }
    }
    for i in 0..23 {
        println!("{:16} worst {:+.5} rad", model.joint_names[i], worst_all[i]);
    }
    for i in 0..23 {
        assert!(
            worst_all[i] <= 0.0,
            "{} left its limits by {:.5} rad",
            model.joint_names[i],
            worst_all[i]
        );
    }
}

/// Every joint driven at its velocity limit towards each of its limits, from close by (the
/// issue's case: at the velocity limit a joint cannot stop within the position margin on its
/// effort limit with PD alone), under a policy that keeps pushing.
#[test]
fn a_joint_arriving_at_full_speed_stops_inside_its_limits() {
    let model = common::kuka_allegro();
    for i in 0..23 {
        for dir in [1.0, -1.0] {
            let bytes = common::random_policy(&model, "nn", &[8], 3, 0.0); // qdd = 0: coasts
            let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
            let cfg = ControllerConfig::defaults(&model);
            let mut c = Controller::new(policy, cfg).unwrap();
            let mut q0 = home();
            let v = model.velocity[i] * dir;
            let limit = if dir > 0.0 {
                model.upper[i]
            } else {
                model.lower[i]
            };
            let gap = if i < 7 { 0.15 } else { 0.08 };
            q0[i] = limit - dir * gap;
            let mut qd0 = vec![0.0; 23];
            qd0[i] = v;
            let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
            plant.qd.copy_from_slice(&qd0);
            c.reset(&q0, &qd0, &[0.0; 14]).unwrap();
            let (mut q, mut qd) = (vec![0.0; 23], vec![0.0; 23]);
            let mut worst = f64::NEG_INFINITY;
            for _ in 0..600 {
                plant.measure(&mut q, &mut qd);
                worst = worst.max(dir * (q[i] - limit));
                let tau = c.step(&q, &qd, None).tau.clone();
                plant.apply(&tau);
            }
            assert!(
                worst <= 0.0,
                "{} at {v:+.2} rad/s from {gap} rad: past the limit by {worst:.4} rad",
                model.joint_names[i]
            );
            assert!(
                qd[i].abs() < 0.05,
                "{} still moving: {}",
                model.joint_names[i],
                qd[i]
            );
        }
    }
}
