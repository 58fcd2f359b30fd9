//! After construction, evaluations allocate nothing on the heap. A counting global allocator
//! (this test binary's own) proves it.

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use fabric_core::{
    forward_kinematics, forward_velocities, frame_jacobian, gravity_torques, point_jacobian,
    point_jdot_qdot, rnea, Data,
};
use nalgebra::DMatrix;

struct Counting;

thread_local! {
    // Per thread, so tests running in parallel do not count each other's allocations.
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

fn allocations() -> usize {
    ALLOCS.with(Cell::get)
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, s: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, s) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn evaluations_do_not_allocate() {
    let model = common::kuka_allegro();
    let mut data = Data::new(&model);
    let n = model.dof();
    let frames: Vec<_> = ["palm", "index_tip", "middle_tip", "ring_tip", "thumb_tip"]
        .iter()
        .map(|f| model.frame_id(f).unwrap())
        .collect();
    let mut rng = common::Rng(1);
    let states: Vec<(Vec<f64>, Vec<f64>)> = (0..50)
        .map(|_| (rng.vec(n, -1.0, 1.0), rng.vec(n, -2.0, 2.0)))
        .collect();
    let mut j6 = DMatrix::zeros(6, n);
    let mut j3 = DMatrix::zeros(3, n);
    let mut tau = vec![0.0; n];
    let zeros = vec![0.0; n];

    let before = allocations();
    let mut sink = 0.0;
    for (q, qd) in &states {
        forward_kinematics(&model, &mut data, q).unwrap();
        forward_velocities(&model, &mut data, q, qd).unwrap();
        for &f in &frames {
            frame_jacobian(&model, &data, f, &mut j6).unwrap();
            point_jacobian(&model, &data, f, &mut j3).unwrap();
            sink += point_jdot_qdot(&model, &data, f).unwrap().x + j6[(0, 0)] + j3[(1, 1)];
        }
        gravity_torques(&model, &mut data, q, &mut tau).unwrap();
        rnea(&model, &mut data, q, qd, &zeros, &mut tau).unwrap();
        sink += tau[0];
        // Error paths must not allocate either.
        assert!(forward_kinematics(&model, &mut data, &q[1..]).is_err());
        assert!(frame_jacobian(&model, &data, frames[0], &mut j3).is_err());
    }
    let after = allocations();
    assert!(sink.is_finite());
    assert_eq!(
        after - before,
        0,
        "{} heap allocations during evaluation",
        after - before
    );
}

#[test]
fn policy_steps_do_not_allocate() {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(2);
    for kind in ["ngf", "rmp", "nn", "ngf_energy"] {
        for precision in [fabric_core::Precision::F64, fabric_core::Precision::F32] {
            let bytes = common::random_policy(&model, kind, &[128, 64], 4, 1.0);
            let policy = fabric_core::Policy::from_bytes(&bytes, &model, None)
                .unwrap()
                .with_precision(precision);
            let mut d = policy.data();
            let (q, qd, p) = (
                rng.vec(23, -1.0, 1.0),
                rng.vec(23, -1.0, 1.0),
                rng.vec(14, -1.0, 1.0),
            );
            let p2 = rng.vec(14, -1.0, 1.0);
            let steps = 50;
            let (mut qs, mut qds) = (vec![0.0; (steps + 1) * 23], vec![0.0; (steps + 1) * 23]);
            policy.acceleration(&mut d, &q, &qd, &p).unwrap(); // warm
            let before = allocations();
            for i in 0..20 {
                // the features' cache, reused and refilled
                let pp = if i % 3 == 0 { &p2 } else { &p };
                policy.acceleration(&mut d, &q, &qd, pp).unwrap();
            }
            for part in [
                fabric_core::Part::Kinematics,
                fabric_core::Part::Network(0),
                fabric_core::Part::Potential,
                fabric_core::Part::Metrics,
                fabric_core::Part::Pullback,
                fabric_core::Part::Factorise,
                fabric_core::Part::Solve,
                fabric_core::Part::Energise,
            ] {
                policy.run_part(&mut d, part, &q, &qd, &p).unwrap();
            }
            fabric_core::rollout(&policy, &mut d, &q, &qd, &p, steps, 0.01, &mut qs, &mut qds)
                .unwrap();
            let after = allocations();
            assert_eq!(
                after - before,
                0,
                "{kind} {precision:?}: {} allocations",
                after - before
            );
        }
    }
}

/// The training engine allocates at batch construction only: with one worker, a whole
/// evaluation (rollouts with tapes, loss, reverse sweeps, batched weight gradients,
/// reduction) allocates nothing. (With more workers only the scoped threads' spawning does.)
#[test]
fn training_evaluations_do_not_allocate() {
    let model = common::kuka_allegro();
    let mut rng = common::Rng(6);
    for kind in ["ngf", "rmp", "nn", "ngf_energy"] {
        let bytes = common::random_policy(&model, kind, &[32, 16], 4, 1.0);
        let policy = fabric_core::Policy::from_bytes(&bytes, &model, None).unwrap();
        let demos: Vec<Vec<f64>> = [9usize, 5, 7]
            .iter()
            .map(|&t| {
                let start = rng.vec(23, -0.5, 0.5);
                (0..=t)
                    .flat_map(|s| start.iter().map(move |v| v + 0.01 * s as f64))
                    .collect()
            })
            .collect();
        let feats: Vec<Vec<f64>> = (0..3).map(|_| rng.vec(14, -1.0, 1.0)).collect();
        let qr: Vec<&[f64]> = demos.iter().map(|v| v.as_slice()).collect();
        let pr: Vec<&[f64]> = feats.iter().map(|v| v.as_slice()).collect();
        let frames = ["palm", "index_tip", "middle_tip", "ring_tip", "thumb_tip"];
        let mut batch = fabric_core::TrainingBatch::new(
            policy,
            &qr,
            &pr,
            0.1,
            fabric_core::InitialVelocity::Difference,
            &frames,
            1,
        )
        .unwrap();
        let mut params = vec![0.0; batch.parameter_count()];
        batch.parameters(&mut params);
        let mut grad = vec![0.0; params.len()];
        batch.evaluate(&params, &mut grad).unwrap(); // warm (the GEMM kernels' first call)
        let before = allocations();
        for _ in 0..3 {
            batch.evaluate(&params, &mut grad).unwrap();
        }
        let after = allocations();
        assert!(grad.iter().all(|g| g.is_finite()));
        assert_eq!(after - before, 0, "{kind}: {} allocations", after - before);
    }
}

#[test]
fn the_counter_sees_allocations() {
    let before = allocations();
    let v = std::hint::black_box(vec![1u8; 16]);
    assert!(allocations() > before && v.len() == 16);
}

#[test]
fn controller_ticks_do_not_allocate() {
    use fabric_core::controller::{ControllerConfig, Integration};
    let model = common::kuka_allegro();
    let mut rng = common::Rng(3);
    for integration in [Integration::ControlPeriod, Integration::PolicyDt] {
        let policy = fabric_core::Policy::from_bytes(
            &common::random_policy(&model, "ngf", &[64, 32], 5, 1.0),
            &model,
            None,
        )
        .unwrap();
        let mut cfg = ControllerConfig::defaults(&model);
        cfg.integration = integration;
        let mut c = fabric_core::Controller::new(policy, cfg).unwrap();
        let (q, qd, p) = (
            common::inside_limits(&model, rng.vec(23, -0.5, 0.5)),
            rng.vec(23, -0.5, 0.5),
            rng.vec(14, -1.0, 1.0),
        );
        let p2 = rng.vec(14, -1.0, 1.0);
        c.reset(&q, &qd, &p).unwrap();
        assert_eq!(
            c.step(&q, &qd, None).fault,
            0,
            "the policy path must be exercised"
        );
        let bad = vec![f64::NAN; 23];
        let before = allocations();
        for t in 0..200 {
            let newp = if t % 50 == 0 { Some(&p2[..]) } else { None };
            let cmd = c.step(&q, &qd, newp);
            std::hint::black_box(cmd.tau[0]);
        }
        std::hint::black_box(c.step(&bad, &qd, None).tau[0]); // the fault path too
        assert_eq!(allocations() - before, 0, "{integration:?}");
    }
}

#[test]
fn tracking_ticks_do_not_allocate() {
    use fabric_core::controller::ControllerConfig;
    let model = common::kuka_allegro();
    let mut rng = common::Rng(4);
    let mut c =
        fabric_core::Controller::tracking(&model, ControllerConfig::defaults(&model)).unwrap();
    let q = common::inside_limits(&model, rng.vec(23, -0.5, 0.5));
    let qd = rng.vec(23, -0.2, 0.2);
    let q_ref = common::inside_limits(&model, rng.vec(23, -0.5, 0.5));
    c.reset(&q, &qd, &[]).unwrap();
    let bad = vec![f64::NAN; 23];
    let before = allocations();
    for _ in 0..200 {
        std::hint::black_box(c.track(&q, &qd, &q_ref, &qd).tau[0]);
    }
    std::hint::black_box(c.track(&q, &qd, &bad, &qd).tau[0]); // the fault path too
    assert_eq!(allocations() - before, 0);
}

/// "No locks in the tick": the runtime's source has no synchronisation primitive at all.
#[test]
fn runtime_source_has_no_locks() {
    let mut dirs = vec![std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/src"
    ))];
    let mut files = Vec::new();
    while let Some(dir) = dirs.pop() {
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                dirs.push(path);
            } else {
                files.push(path);
            }
        }
    }
    assert!(files.len() > 10);
    for path in files {
        // The offline training engine is no tick: its workers take demonstrations from a
        // shared counter and each locks its own result slot once per demonstration (EEF-GF's
        // engine, eef_training.rs, likewise). Batched evaluation (batch.rs) is no tick either:
        // its calls wake a pool of worker threads and count them back with an atomic.
        if path
            .file_name()
            .is_some_and(|f| f == "training.rs" || f == "eef_training.rs" || f == "batch.rs")
        {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        for word in [
            "Mutex",
            "RwLock",
            "Condvar",
            "std::sync::",
            "parking_lot",
            "Par::rayon",
        ] {
            assert!(!text.contains(word), "{} uses {word}", path.display());
        }
    }
}

#[test]
fn fabric_steps_do_not_allocate() {
    use fabric_core::fabric::{Fabric, FabricConfig};
    use std::f64::consts::FRAC_1_SQRT_2;
    let model = common::kuka_allegro();
    let cfg = FabricConfig::kuka_allegro();
    let fabric = Fabric::new(&model, cfg.clone()).unwrap();
    let mut d = fabric.data();
    let n = model.dof();
    let mut rng = common::Rng(8);
    let target = [0.45, 0.15, 0.3, 0.0, FRAC_1_SQRT_2, FRAC_1_SQRT_2, 0.0];
    let hand: Vec<f64> = cfg.default_config[7..].iter().map(|v| v + 0.2).collect();
    let p = fabric.features(&target, Some(&hand));
    // states that engage every term: near the limits, fast, near the table
    let mut states: Vec<(Vec<f64>, Vec<f64>)> = (0..20)
        .map(|_| {
            let q: Vec<f64> = cfg
                .default_config
                .iter()
                .map(|v| v + rng.uniform(-0.3, 0.3))
                .collect();
            (common::inside_limits(&model, q), rng.vec(n, -1.0, 1.0))
        })
        .collect();
    let mut edge = cfg.default_config.clone();
    edge[0] = model.lower[0] + 0.01;
    let fast: Vec<f64> = model.velocity.iter().map(|v| 0.9 * v).collect();
    states.push((edge, fast));
    let steps = 40;
    let (mut qs, mut qds) = (vec![0.0; (steps + 1) * n], vec![0.0; (steps + 1) * n]);
    fabric
        .acceleration(&mut d, &states[0].0, &states[0].1, &target, None)
        .unwrap(); // warm
    let bad = vec![f64::NAN; n];
    let before = allocations();
    let mut rows = 0;
    for (q, qd) in &states {
        fabric.acceleration(&mut d, q, qd, &target, None).unwrap();
        rows = rows.max(d.info.rows);
        fabric.acceleration_features(&mut d, q, qd, &p).unwrap();
        assert!(fabric
            .acceleration(&mut d, &bad, qd, &target, None)
            .is_err());
    }
    fabric
        .rollout(
            &mut d,
            &states[0].0,
            &states[0].1,
            &target,
            Some(&hand),
            steps,
            0.01,
            &mut qs,
            &mut qds,
        )
        .unwrap();
    let after = allocations();
    assert!(
        rows > 40,
        "the engaged barriers must be exercised ({rows} rows)"
    );
    assert_eq!(after - before, 0, "fabric: {} allocations", after - before);
    // and a controller stepping it
    let cfgc = fabric_core::controller::ControllerConfig::defaults(&model);
    let mut c = fabric_core::Controller::with_fabric(fabric, cfgc).unwrap();
    let (q, qd) = (cfg.default_config.clone(), vec![0.0; n]);
    c.reset(&q, &qd, &p).unwrap();
    assert_eq!(c.step(&q, &qd, None).fault, 0);
    let before = allocations();
    for _ in 0..100 {
        std::hint::black_box(c.step(&q, &qd, None).tau[0]);
    }
    let after = allocations();
    assert_eq!(
        after - before,
        0,
        "fabric controller: {} allocations",
        after - before
    );
}
