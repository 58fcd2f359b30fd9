//! `ngf-loop POLICY [--urdf FILE] [--seconds 60] [--integration control_period|policy_dt]
//! [--unthrottled]`: runs the controller at 1 kHz against the simulated plant and prints the
//! compute-time and period-error percentiles and the missed deadlines.

use fabric_core::controller::{ControllerConfig, Integration};
use fabric_core::{Controller, Model, Policy, SimulatedPlant};

const USAGE: &str = "usage: ngf-loop POLICY [--urdf FILE] [--seconds S] [--integration control_period|policy_dt] [--unthrottled]";

fn main() {
    if let Err(e) = run() {
        eprintln!("ngf-loop: {e}\n{USAGE}");
        std::process::exit(2);
    }
}

fn run() -> Result<(), String> {
    let mut args = std::env::args().skip(1);
    let (mut policy, mut urdf, mut seconds, mut integration, mut realtime) = (
        None,
        concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/kuka_allegro.urdf").to_string(),
        60.0,
        Integration::ControlPeriod,
        true,
    );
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
            "--unthrottled" => realtime = false,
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
    let stats = fabric_core::rt::run_loop(&mut ctl, &mut plant, &p, ticks, realtime);
    print!("{}", stats.report());
    Ok(())
}
