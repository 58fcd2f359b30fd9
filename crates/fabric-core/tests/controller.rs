//! The controller: tracking on the simulated plant, gravity compensation, the safety layer,
//! reactivity to new features, determinism, a 600 000-tick soak, and the two integration modes.

mod common;

use fabric_core::controller::{fault, ControllerConfig, Integration};
use fabric_core::{Controller, Plant, Policy, SimulatedPlant};

/// A posture well inside the limits: elbow bent, hand half open.
fn home(n: usize) -> Vec<f64> {
    let mut q = vec![0.0; n];
    q[..7].copy_from_slice(&[0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]);
    for f in 0..4 {
        q[7 + 4 * f + 1] = 0.3;
        q[7 + 4 * f + 2] = 0.3;
    }
    q[19] = 0.6; // thumb base lower limit is 0.263
    q
}

fn controller(kind: &str, hidden: &[usize], scale: f64, integration: Integration) -> Controller {
    let model = common::kuka_allegro();
    let policy = Policy::from_bytes(
        &common::random_policy(&model, kind, hidden, 21, scale),
        &model,
        None,
    )
    .unwrap();
    let mut cfg = ControllerConfig::defaults(&model);
    cfg.integration = integration;
    Controller::new(policy, cfg).unwrap()
}

/// A "policy" whose acceleration is a constant `bias` (nn kind, zero weights).
fn constant_policy(bias: f64) -> Vec<u8> {
    let model = common::kuka_allegro();
    let mut bytes = common::random_policy(&model, "nn", &[4], 1, 0.0);
    // scale 0 gives zero weights and zero biases; patch the last bias tensor's values.
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let t = st.tensor("accel.layers.1.bias").unwrap();
    let offset = t.data().as_ptr() as usize - bytes.as_ptr() as usize;
    let len = t.data().len();
    for chunk in bytes[offset..offset + len].chunks_exact_mut(8) {
        chunk.copy_from_slice(&bias.to_le_bytes());
    }
    bytes
}

fn constant_controller(bias: f64) -> Controller {
    let model = common::kuka_allegro();
    let policy = Policy::from_bytes(&constant_policy(bias), &model, None).unwrap();
    Controller::new(policy, ControllerConfig::defaults(&model)).unwrap()
}

fn assert_within_limits(c: &Controller, cmd: &fabric_core::Command) {
    let cfg = c.config();
    for i in 0..cmd.q.len() {
        assert!(
            cmd.q[i].is_finite()
                && cmd.qd[i].is_finite()
                && cmd.qdd[i].is_finite()
                && cmd.tau[i].is_finite()
        );
        assert!(
            cmd.q[i] >= cfg.lower[i] && cmd.q[i] <= cfg.upper[i],
            "q[{i}] = {}",
            cmd.q[i]
        );
        assert!(
            cmd.qd[i].abs() <= cfg.velocity[i],
            "qd[{i}] = {}",
            cmd.qd[i]
        );
        assert!(
            cmd.tau[i].abs() <= cfg.effort[i],
            "tau[{i}] = {}",
            cmd.tau[i]
        );
    }
}

#[test]
fn gravity_compensation_holds_a_static_posture() {
    let mut c = constant_controller(0.0);
    let model = common::kuka_allegro();
    let q0 = home(23);
    let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
    let p = vec![0.0; 14];
    c.reset(&q0, &[0.0; 23], &p).unwrap();
    let (mut q, mut qd) = (vec![0.0; 23], vec![0.0; 23]);
    for _ in 0..2000 {
        plant.measure(&mut q, &mut qd);
        let tau = c.step(&q, &qd, None).tau.clone();
        plant.apply(&tau);
    }
    let drift = q
        .iter()
        .zip(&q0)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    // The plant has the controller's own gravity model: only rounding can move it.
    assert!(drift < 1e-9, "drift {drift}");
    // And without gravity compensation it falls: the test can fail.
    let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
    for _ in 0..200 {
        plant.apply(&[0.0; 23]);
    }
    assert!((plant.q[1] - q0[1]).abs() > 1e-2);
}

#[test]
fn measured_state_tracks_the_desired_one() {
    let mut c = controller("ngf", &[64, 32], 0.5, Integration::ControlPeriod);
    let model = common::kuka_allegro();
    let q0 = home(23);
    let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
    let mut rng = common::Rng(4);
    let p = rng.vec(14, -1.0, 1.0);
    let qd0 = rng.vec(23, -0.3, 0.3);
    plant.qd.copy_from_slice(&qd0);
    c.reset(&q0, &qd0, &p).unwrap();
    let (mut q, mut qd) = (vec![0.0; 23], vec![0.0; 23]);
    let (mut worst_arm, mut worst_hand, mut travel) = (0.0f64, 0.0f64, 0.0f64);
    for t in 0..3000 {
        plant.measure(&mut q, &mut qd);
        let cmd = c.step(&q, &qd, None).clone();
        assert_eq!(cmd.fault, 0);
        plant.apply(&cmd.tau);
        if t > 200 {
            for i in 0..23 {
                let e = (cmd.q[i] - q[i]).abs();
                if i < 7 {
                    worst_arm = worst_arm.max(e);
                } else {
                    worst_hand = worst_hand.max(e);
                }
                travel = travel.max((cmd.q[i] - q0[i]).abs());
            }
        }
    }
    println!("tracking: worst arm error {worst_arm:.4} rad, worst hand error {worst_hand:.4} rad, travel {travel:.3} rad");
    assert!(
        travel > 0.1,
        "the policy must actually move the robot ({travel})"
    );
    // PD tracking error ~ (M qdd_d + friction qd_d) / Kp: with M ~ 1-3 kg m^2 (plus armature),
    // qdd_d of a few rad/s^2 and Kp 150-600 N m/rad that is a few 1e-3 rad for the arm; the
    // hand's soft gains (3 N m/rad) meet ~1e-3 kg m^2 and small accelerations. 0.01 rad
    // (0.6 deg) is the bound, measured ~0.002.
    assert!(worst_arm < 0.01, "arm tracking error {worst_arm}");
    assert!(worst_hand < 0.01, "hand tracking error {worst_hand}");
}

#[test]
fn huge_and_nan_accelerations_fault_and_stay_inside_the_limits() {
    // Huge: 1e6 rad/s^2 (finite) trips the bound; NaN/inf: 1e308 * 2 overflows to inf.
    for (bias, flag) in [(1e6, fault::ACCELERATION), (1e308, fault::ACCELERATION)] {
        let mut c = constant_controller(bias);
        let q0 = home(23);
        c.reset(&q0, &[0.0; 23], &[0.0; 14]).unwrap();
        for _ in 0..50 {
            let cmd = c.step(&q0, &[0.0; 23], None).clone();
            assert_ne!(cmd.fault & flag, 0, "bias {bias}: fault {}", cmd.fault);
            assert_within_limits(&c, &cmd);
            assert_eq!(cmd.q, q0, "holds the last valid position");
            assert!(cmd.qd.iter().all(|v| *v == 0.0));
        }
    }
    // A policy whose output overflows to infinity/NaN inside the network.
    let model = common::kuka_allegro();
    let policy = Policy::from_bytes(
        &common::random_policy(&model, "nn", &[64], 2, 1e300),
        &model,
        None,
    )
    .unwrap();
    let mut c = Controller::new(policy, ControllerConfig::defaults(&model)).unwrap();
    let q0 = home(23);
    c.reset(&q0, &[0.5; 23], &[1.0; 14]).unwrap();
    let cmd = c.step(&q0, &[0.5; 23], None).clone();
    assert_ne!(cmd.fault & (fault::POLICY | fault::ACCELERATION), 0);
    assert_within_limits(&c, &cmd);
    // Non-finite measurements fault too, and still give finite torques.
    let mut c = constant_controller(0.0);
    c.reset(&q0, &[0.0; 23], &[0.0; 14]).unwrap();
    let mut bad = q0.clone();
    bad[3] = f64::NAN;
    let cmd = c.step(&bad, &[0.0; 23], None).clone();
    assert_ne!(cmd.fault & fault::INPUT, 0);
    assert_within_limits(&c, &cmd);
    // The fault latches until reset.
    assert_ne!(c.step(&q0, &[0.0; 23], None).fault, 0);
    c.reset(&q0, &[0.0; 23], &[0.0; 14]).unwrap();
    assert_eq!(c.step(&q0, &[0.0; 23], None).fault, 0);
}

#[test]
fn desired_state_is_clamped_into_position_and_velocity_limits() {
    // A constant acceleration of 500 rad/s^2 (below the fault bound) runs into every limit.
    let mut c = constant_controller(500.0);
    let q0 = home(23);
    c.reset(&q0, &[0.0; 23], &[0.0; 14]).unwrap();
    let mut hit = 0u8;
    for _ in 0..5000 {
        let cmd = c.step(&q0, &[0.0; 23], None).clone();
        assert_eq!(cmd.fault, 0);
        assert_within_limits(&c, &cmd);
        hit |= cmd.limited;
    }
    assert_eq!(
        hit & 0b11,
        0b11,
        "position and velocity clamps were exercised ({hit:#b})"
    );
}

#[test]
fn new_features_change_the_motion_from_the_next_tick() {
    let mut a = controller("ngf", &[32, 16], 1.0, Integration::ControlPeriod);
    let mut b = controller("ngf", &[32, 16], 1.0, Integration::ControlPeriod);
    let q0 = home(23);
    let qd0 = vec![0.1; 23];
    let p = vec![0.2; 14];
    a.reset(&q0, &qd0, &p).unwrap();
    b.reset(&q0, &qd0, &p).unwrap();
    for t in 0..100 {
        let (ca, cb) = (a.step(&q0, &qd0, None).clone(), {
            let np = if t >= 50 { vec![-0.7; 14] } else { p.clone() };
            b.step(&q0, &qd0, Some(&np)).clone()
        });
        if t < 50 {
            assert_eq!(ca.qd, cb.qd, "tick {t}");
        } else if t == 50 {
            assert_eq!(ca.q, cb.q, "position only moves one tick later");
            assert_ne!(ca.qd, cb.qd, "the velocity reacts at once");
            assert_ne!(ca.qdd, cb.qdd);
        } else {
            assert_ne!(ca.q, cb.q, "tick {t}");
        }
    }
}

#[test]
fn same_measurements_same_bits() {
    for integration in [Integration::ControlPeriod, Integration::PolicyDt] {
        let run = || {
            let mut c = controller("ngf", &[32, 16], 1.0, integration);
            let mut rng = common::Rng(6);
            let q0 = home(23);
            c.reset(&q0, &[0.0; 23], &rng.vec(14, -1.0, 1.0)).unwrap();
            let mut out = Vec::new();
            for _ in 0..300 {
                let (q, qd) = (rng.vec(23, -0.5, 0.5), rng.vec(23, -0.5, 0.5));
                let cmd = c.step(&q, &qd, None);
                out.extend(
                    cmd.q
                        .iter()
                        .chain(&cmd.qd)
                        .chain(&cmd.tau)
                        .map(|v| v.to_bits()),
                );
            }
            out
        };
        assert_eq!(run(), run());
    }
}

#[test]
fn soak_600k_ticks_stays_finite() {
    let mut c = controller("ngf", &[64, 32], 1.0, Integration::ControlPeriod);
    let mut rng = common::Rng(12);
    let q0 = home(23);
    let p = rng.vec(14, -1.0, 1.0);
    c.reset(&q0, &[0.0; 23], &p).unwrap();
    let (mut q, mut qd) = (q0.clone(), vec![0.0; 23]);
    let mut faults = 0;
    for t in 0..600_000u32 {
        // Perfect tracking: the measurement is the last command; features change now and then.
        let newp = (t % 60_000 == 0).then(|| rng.vec(14, -1.0, 1.0));
        let cmd = c.step(&q, &qd, newp.as_deref());
        assert!(
            cmd.q
                .iter()
                .chain(&cmd.qd)
                .chain(&cmd.qdd)
                .chain(&cmd.tau)
                .all(|v| v.is_finite()),
            "tick {t}"
        );
        faults += (cmd.fault != 0) as u32;
        q.copy_from_slice(&cmd.q);
        qd.copy_from_slice(&cmd.qd);
    }
    assert_eq!(faults, 0, "a random NGF is stable by construction");
}

#[test]
fn integration_modes_end_close() {
    let steps = 2000; // 2 s
    let mut ends = Vec::new();
    for integration in [Integration::ControlPeriod, Integration::PolicyDt] {
        let mut c = controller("ngf", &[64, 32], 0.5, integration);
        let q0 = home(23);
        let mut rng = common::Rng(4);
        c.reset(&q0, &rng.vec(23, -0.3, 0.3), &rng.vec(14, -1.0, 1.0))
            .unwrap();
        let (mut q, mut qd) = (q0.clone(), vec![0.0; 23]);
        for _ in 0..steps {
            let cmd = c.step(&q, &qd, None);
            q.copy_from_slice(&cmd.q);
            qd.copy_from_slice(&cmd.qd);
        }
        ends.push(q);
    }
    let gap = ends[0]
        .iter()
        .zip(&ends[1])
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!("integration modes after 2 s: max |q_period - q_dt| = {gap:.5} rad");
    // Euler at 1 ms vs at 1/60 s: first-order methods, so the gap is O(dt) times the motion.
    assert!(gap > 0.0 && gap < 0.1, "{gap}");
}

/// `track` runs the same safety layer and PD on a given desired state: it equals `step`'s
/// formula on a reachable reference, clamps an out-of-limit one, faults on a bad one; a
/// tracking-only controller's `step` faults ("policy").
#[test]
fn tracking_a_reference() {
    let model = common::kuka_allegro();
    let cfg = ControllerConfig::defaults(&model);
    let mut c = Controller::tracking(&model, cfg.clone()).unwrap();
    let n = model.dof();
    let q = home(n);
    let qd = vec![0.0; n];
    c.reset(&q, &qd, &[]).unwrap();
    let mut q_ref = q.clone();
    q_ref[1] += 0.01;
    let mut g = vec![0.0; n];
    let mut kin = fabric_core::Data::new(&model);
    fabric_core::gravity_torques(&model, &mut kin, &q, &mut g).unwrap();
    let cmd = c.track(&q, &qd, &q_ref, &qd).clone();
    assert_eq!(cmd.fault, 0);
    for i in 0..n {
        let want = cfg.kp[i] * (q_ref[i] - q[i]) + g[i];
        assert!(
            (cmd.tau[i] - want).abs() <= 1e-12 * want.abs().max(1.0),
            "joint {i}"
        );
    }
    // a reference past a limit is clamped into the margined limits
    q_ref[3] = 10.0;
    let cmd = c.track(&q, &qd, &q_ref, &qd).clone();
    assert!(cmd.q[3] <= cfg.upper[3] && cmd.fault == 0);
    // a non-finite reference latches an input fault and holds
    q_ref[3] = f64::NAN;
    let cmd = c.track(&q, &qd, &q_ref, &qd).clone();
    assert_eq!(cmd.fault & fault::INPUT, fault::INPUT);
    assert!(cmd.tau.iter().all(|t| t.is_finite()));
    // no policy to step
    c.reset(&q, &qd, &[]).unwrap();
    assert_eq!(c.step(&q, &qd, None).fault & fault::POLICY, fault::POLICY);
    assert!(c.policy().is_none() && c.n_features() == 0);
}

/// A joint resting at its margined limit (a hair past it, a velocity of numerical noise
/// outwards: where the PD holds it while the reference lies past the limit) follows a
/// reference that leaves the limit at once; one arriving at speed still brakes.
#[test]
fn a_joint_resting_at_its_margined_limit_follows_a_reference_leaving_it() {
    use fabric_core::controller::limited;
    let model = common::kuka_allegro();
    let cfg = ControllerConfig::defaults(&model);
    let mut c = Controller::tracking(&model, cfg.clone()).unwrap();
    let n = model.dof();
    let i = 8; // an Allegro joint
    let mut q = home(n);
    q[i] = cfg.upper[i] + 5e-9;
    let mut qd = vec![0.0; n];
    qd[i] = 3e-10;
    c.reset(&q, &qd, &[]).unwrap();
    let mut q_ref = q.clone();
    q_ref[i] = cfg.upper[i] - 0.01;
    let mut qd_ref = vec![0.0; n];
    qd_ref[i] = -0.1;
    let cmd = c.track(&q, &qd, &q_ref, &qd_ref).clone();
    assert_eq!(cmd.limited & limited::BRAKING, 0, "braked at rest");
    assert_eq!((cmd.q[i], cmd.qd[i]), (q_ref[i], qd_ref[i]));
    // the PD (not the brake) pulls it off the limit
    let mut g = vec![0.0; n];
    let mut kin = fabric_core::Data::new(&model);
    fabric_core::gravity_torques(&model, &mut kin, &q, &mut g).unwrap();
    let want = g[i] + cfg.kp[i] * (q_ref[i] - q[i]) + cfg.kd[i] * (qd_ref[i] - qd[i]);
    assert!(
        (cmd.tau[i] - want).abs() <= 1e-12,
        "{} vs {want}",
        cmd.tau[i]
    );
    assert!(want < g[i]);
    // at speed towards the limit it brakes: the desired state restarts from the measurement
    qd[i] = 0.5;
    let cmd = c.track(&q, &qd, &q_ref, &qd_ref).clone();
    assert_eq!(cmd.limited & limited::BRAKING, limited::BRAKING);
    assert_eq!((cmd.q[i], cmd.qd[i]), (cfg.upper[i], 0.0));
}

/// The drive model: stated defaults, validated lengths and signs, used by the plant.
#[test]
fn drive_model_defaults_and_validation() {
    use fabric_core::DriveModel;
    let model = common::kuka_allegro();
    let d = DriveModel::default_for(&model);
    assert_eq!(d.armature[0], 0.5);
    assert_eq!(d.armature[7], 1e-3);
    assert_eq!(d.damping[6], 1.0);
    assert_eq!(d.damping[22], 0.01);
    assert!(d.friction.iter().all(|f| *f == 0.0));
    let q0 = home(model.dof());
    let mut bad = d.clone();
    bad.damping.pop();
    let e = SimulatedPlant::with_drive(&model, &q0, 1e-3, bad)
        .err()
        .unwrap();
    assert!(e.contains("damping has 22 values for 23 joints"), "{e}");
    let mut bad = d.clone();
    bad.armature[4] = -1.0;
    let e = SimulatedPlant::with_drive(&model, &q0, 1e-3, bad)
        .err()
        .unwrap();
    assert!(e.contains("armature[4]"), "{e}");
    assert!(SimulatedPlant::with_drive(&model, &q0[..5], 1e-3, d.clone()).is_err());
    // friction opposes motion: a joint coasting with dry friction slows faster
    let mut free = SimulatedPlant::with_drive(&model, &q0, 1e-3, d.clone()).unwrap();
    let mut dry = d.clone();
    dry.friction[6] = 0.5;
    let mut rough = SimulatedPlant::with_drive(&model, &q0, 1e-3, dry).unwrap();
    for p in [&mut free, &mut rough] {
        p.qd[6] = 1.0;
    }
    let mut g = vec![0.0; model.dof()];
    let mut kin = fabric_core::Data::new(&model);
    for _ in 0..20 {
        for p in [&mut free, &mut rough] {
            fabric_core::gravity_torques(&model, &mut kin, &p.q.clone(), &mut g).unwrap();
            p.apply(&g);
        }
    }
    assert!(
        rough.qd[6] < free.qd[6] - 1e-3,
        "{} vs {}",
        rough.qd[6],
        free.qd[6]
    );
}

/// A refused configuration says which setting and joint, typed (not a bare string).
#[test]
fn configuration_errors_name_the_setting() {
    let model = common::kuka_allegro();
    let mut cfg = ControllerConfig::defaults(&model);
    cfg.kp[3] = -1.0;
    let e = cfg.validate(model.dof()).unwrap_err();
    assert_eq!((e.setting, e.joint), ("gains", Some(3)));
    assert!(e.to_string().contains("gains of joint 3"), "{e}");
    let mut cfg = ControllerConfig::defaults(&model);
    cfg.kd.pop();
    let e = Controller::tracking(&model, cfg).err().unwrap();
    assert_eq!((e.setting, e.joint), ("kd", None));
    let mut cfg = ControllerConfig::defaults(&model);
    cfg.period = 0.0;
    assert_eq!(cfg.validate(model.dof()).unwrap_err().setting, "period");
}

/// The loop's real-time measures apply to its own thread and end with it: after
/// `run_loop_paced` the caller's scheduler, priority and affinity are what they were, and
/// memory is unlocked again; every measure is reported (on, or refused with the reason).
#[test]
fn real_time_setup_stays_inside_the_loop() {
    use fabric_core::rt::{run_loop_paced, Pacing, RealtimeSetup};
    let sched = || unsafe { libc::sched_getscheduler(0) };
    let affinity = || unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set);
        (0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect::<Vec<_>>()
    };
    let locked_kb = || {
        std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("VmLck:"))
                    .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
            })
            .unwrap_or(0)
    };
    let (before, cpus, locked) = (sched(), affinity(), locked_kb());
    let model = common::kuka_allegro();
    let mut ctl = constant_controller(0.0);
    let q0 = home(model.dof());
    let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
    let setup = RealtimeSetup::full();
    let stats = run_loop_paced(
        &mut ctl,
        &mut plant,
        &[0.0; 14],
        30,
        Pacing::Deadlines(setup),
    );
    assert_eq!((stats.ticks, stats.fault_ticks), (30, 0));
    for what in [
        "pinned to CPU",
        "SCHED_FIFO",
        "mlockall",
        "stack pre-faulted",
    ] {
        assert!(
            stats.setup.iter().any(|l| l.contains(what)),
            "{what} not reported: {:?}",
            stats.setup
        );
    }
    assert_eq!(sched(), before, "the caller's scheduler changed");
    assert_eq!(affinity(), cpus, "the caller's affinity changed");
    assert!(locked_kb() <= locked, "memory left locked");
    // the comparison setup takes no measure and says so
    let plain = run_loop_paced(
        &mut ctl,
        &mut plant,
        &[0.0; 14],
        5,
        Pacing::Deadlines(RealtimeSetup::none()),
    );
    assert_eq!(
        plain.setup,
        vec!["deadlines without real-time measures".to_string()]
    );
}

#[test]
fn the_brake_gain_follows_kd_by_one_rule() {
    // 10 Kd on the reference robot's iiwa joints, 20 Kd on its hand and on every other robot
    let model = common::kuka_allegro();
    let cfg = ControllerConfig::defaults(&model);
    assert_eq!(
        cfg.brake_gain,
        ControllerConfig::brake_gain_for(&model, &cfg.kd)
    );
    assert_eq!(cfg.brake_gain[0], 10.0 * cfg.kd[0]);
    assert_eq!(cfg.brake_gain[7], 20.0 * cfg.kd[7]);
    let arm = common::arm_alone();
    let kd = vec![3.0; arm.dof()];
    assert!(ControllerConfig::brake_gain_for(&arm, &kd)
        .iter()
        .all(|&g| g == 60.0));
}

/// A policy file whose `integrator` is "semi_implicit_euler" is integrated that way by the
/// controller. From rest under a constant acceleration `a`: at the control period `t`, one
/// tick gives `q0 + a t^2` (explicit Euler: `q0`); at the policy's dt, semi-implicit Euler's
/// segments run `a dt^2 (1 + s)` ahead of explicit Euler's a fraction `s` into the second.
#[test]
fn the_controller_integrates_as_the_file_says() {
    let model = common::kuka_allegro();
    let bias = 0.5;
    let q0 = home(23);
    let run = |name: &str, integration: Integration, ticks: usize| -> (f64, f64, f64) {
        let bytes = common::with_metadata(&constant_policy(bias), "integrator", name.into());
        let policy = Policy::from_bytes(&bytes, &model, None).unwrap();
        let dt = policy.file.dt;
        let mut cfg = ControllerConfig::defaults(&model);
        cfg.integration = integration;
        let period = cfg.period;
        let mut c = Controller::new(policy, cfg).unwrap();
        c.reset(&q0, &[0.0; 23], &[0.0; 14]).unwrap();
        let mut q = 0.0;
        for _ in 0..ticks {
            let cmd = c.step(&q0, &[0.0; 23], None);
            assert_eq!(cmd.fault, 0, "{name} {integration:?}");
            q = cmd.q[0];
        }
        (q - q0[0], period, dt)
    };
    let (explicit, _, _) = run("explicit_euler", Integration::ControlPeriod, 1);
    let (semi, t, _) = run("semi_implicit_euler", Integration::ControlPeriod, 1);
    assert_eq!(explicit, 0.0);
    assert!((semi - bias * t * t).abs() < 1e-15, "{semi}");
    let ticks = 17; // the policy's dt is 1/60 s: the second segment, s = 0.02 in
    let (explicit, t, dt) = run("explicit_euler", Integration::PolicyDt, ticks);
    let (semi, _, _) = run("semi_implicit_euler", Integration::PolicyDt, ticks);
    let s = (ticks as f64 * t - dt) / dt;
    let want = bias * dt * dt * (1.0 + s);
    assert!(
        (semi - explicit - want).abs() < 1e-12,
        "{} vs {want}",
        semi - explicit
    );
}
