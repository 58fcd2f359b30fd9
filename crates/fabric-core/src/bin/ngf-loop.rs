//! `ngf-loop POLICY [--urdf FILE] [--seconds 60] [--integration control_period|policy_dt]
//! [--unthrottled | --plain] [--cpu N]`: runs the controller at 1 kHz against the simulated
//! plant and prints the compute-time and period-error percentiles and the missed deadlines.
//!
//! By default the loop thread is pinned to the CPU it starts on (`--cpu N`: to N), runs under
//! SCHED_FIFO with memory locked and its stack pre-faulted, each where the system permits it
//! (the report says which were refused). `--plain`: the same deadlines without those measures
//! (the comparison); `--unthrottled`: no sleeping at all.

use fabric_core::controller::{ControllerConfig, Integration};
use fabric_core::rt::{Pacing, RealtimeSetup};
use fabric_core::{Controller, Model, Policy, SimulatedPlant};

const USAGE: &str = "usage: ngf-loop POLICY [--urdf FILE] [--seconds S] [--integration control_period|policy_dt] [--unthrottled | --plain] [--cpu N]";

fn main() {
    if let Err(e) = run() {
        eprintln!("ngf-loop: {e}\n{USAGE}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let (mut policy, mut urdf, mut seconds, mut integration) = (
        None,
        concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/kuka_allegro.urdf").to_string(),
        60.0,
        Integration::ControlPeriod,
    );
    let (mut mode, mut cpu) = ("realtime", None);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--urdf" => urdf = args.next().ok_or("--urdf needs a file")?,
            "--seconds" => {
                seconds = args
                    .next()
                    .and_then(|s| s.parse().ok())
                    .filter(|s: &f64| *s > 0.0)
                    .ok_or("--seconds needs a positive number")?
            }
            "--integration" => {
                integration = match args.next().as_deref() {
                    Some("control_period") => Integration::ControlPeriod,
                    Some("policy_dt") => Integration::PolicyDt,
                    _ => return Err("--integration is control_period or policy_dt".into()),
                }
            }
            "--unthrottled" => mode = "unthrottled",
            "--plain" => mode = "plain",
            "--cpu" => {
                cpu = Some(
                    args.next()
                        .and_then(|s| s.parse::<usize>().ok())
                        .ok_or("--cpu needs a CPU number")?,
                )
            }
            "-h" | "--help" => {
                println!("{USAGE}");
                return Ok(());
            }
            other if policy.is_none() && !other.starts_with("--") => {
                policy = Some(other.to_string())
            }
            other => return Err(format!("unknown argument {other:?}")),
        }
    }
    let policy_path = policy.ok_or("a policy file is required")?;
    let pacing = match (mode, cpu) {
        ("unthrottled", None) => Pacing::Unthrottled,
        ("plain", None) => Pacing::Deadlines(RealtimeSetup::none()),
        ("realtime", cpu) => Pacing::Deadlines(RealtimeSetup {
            cpu: cpu.or(RealtimeSetup::full().cpu),
            ..RealtimeSetup::full()
        }),
        _ => {
            return Err("--cpu goes with the real-time setup, not --plain or --unthrottled".into())
        }
    };
    let model = Model::from_urdf_file(&urdf).map_err(|e| e.to_string())?;
    let policy = Policy::from_file(&policy_path, &model, Some(&model.urdf_sha256))
        .map_err(|e| e.to_string())?;
    let mut cfg = ControllerConfig::defaults(&model);
    cfg.integration = integration;
    let q0: Vec<f64> = (0..model.dof())
        .map(|i| 0.5 * (cfg.lower[i] + cfg.upper[i]))
        .map(|v| if v.is_finite() { v } else { 0.0 })
        .collect();
    let p = vec![0.0; policy.n_features()];
    let ticks = (seconds / cfg.period).round() as u64;
    let mut ctl = Controller::new(policy, cfg).map_err(|e| e.to_string())?;
    let mut plant = SimulatedPlant::new(&model, &q0, 1e-3);
    println!("{policy_path}: {seconds} s at 1 kHz ({integration:?}), simulated plant");
    let stats = fabric_core::rt::run_loop_paced(&mut ctl, &mut plant, &p, ticks, pacing);
    print!("{}", stats.report());
    Ok(())
}
