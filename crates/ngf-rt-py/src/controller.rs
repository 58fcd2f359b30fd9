//! `ngf_rt.Controller` and `ngf_rt.run_loop`: the 1 kHz controller from Python.

use std::sync::Mutex;

use fabric_core::controller::{
    fault, limited, ControllerConfig, Integration, DEFAULT_MAX_ACCELERATION,
    DEFAULT_POSITION_MARGIN,
};
use fabric_core::{self as fc, SimulatedPlant};
use numpy::PyArray1;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{eval_err, vector};
use crate::eef_gf::EefGfPolicy;
use crate::fabric::Fabric;
use crate::policy::Policy;
use crate::robot::Robot;

fn opt_vec(obj: Option<&Bound<'_, PyAny>>, what: &str, n: usize) -> PyResult<Option<Vec<f64>>> {
    obj.map(|o| Ok(vector(o, what, n)?.as_slice()?.to_vec()))
        .transpose()
}

/// One tick's command. Every value is finite.
#[pyclass(module = "ngf_rt", frozen, get_all)]
pub struct Command {
    /// Desired position (n,).
    q: Py<PyArray1<f64>>,
    /// Desired velocity (n,).
    qd: Py<PyArray1<f64>>,
    /// Desired acceleration (n,).
    qdd: Py<PyArray1<f64>>,
    /// Joint torques Kp (q_d - q) + Kd (qd_d - qd) + g(q), clamped to the effort limits (n,).
    tau: Py<PyArray1<f64>>,
    /// True while the controller holds after a fault (latched until `reset`).
    fault: bool,
    /// Why: any of "policy", "acceleration", "input", "limit" (a measured position past a
    /// URDF limit).
    fault_reasons: Vec<&'static str>,
    /// What the safety layer clamped this tick: any of "position", "velocity", "effort",
    /// "braking" (a joint measured outside its braking envelope).
    limited: Vec<&'static str>,
}

#[pymethods]
impl Command {
    fn __repr__(&self) -> String {
        format!(
            "Command(fault={}, fault_reasons={:?}, limited={:?})",
            self.fault, self.fault_reasons, self.limited
        )
    }
}

fn names(bits: u8, table: &[(u8, &'static str)]) -> Vec<&'static str> {
    table
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect()
}

/// The 1 kHz controller: the policy's desired state (Algorithm 2) tracked by PD with gravity
/// compensation, behind an always-on safety layer (see `docs/controller.md`).
///
/// `Controller(policy, robot=None, period=1e-3, kp=None, kd=None, position_margin=0.02,
/// max_acceleration=1000.0, integration=None, brake_gain=None)`; `robot` may be a robot
/// profile (`ngf_rt.profile.RobotProfile`: its robot, and its kp / kd / brake gain where
/// those are not given); `brake_gain` defaults to the Kd rule (`docs/controller.md`);
/// `integration="policy_dt"` steps the
/// policy at its training dt and interpolates, "control_period" every tick (the default, but
/// for an `ngf_rt.EefGfPolicy`, which steps at its dt only). Defaults are documented in
/// `docs/controller.md`.
/// `Controller(None, robot)` is a tracking-only controller: `track` replays a given desired
/// state through the same safety layer and PD; `step` on it faults ("policy").
/// `Controller(fabric)` steps an `ngf_rt.Fabric` instead: its features `p` are
/// `fabric.features(palm_target, hand_target)`, its policy dt `fabric.dt`.
#[pyclass(module = "ngf_rt", frozen)]
pub struct Controller {
    inner: Mutex<fc::Controller>,
    n: usize,
    np: usize,
    last_tick_ns: std::sync::atomic::AtomicU64,
}

/// The robot (and the profile's kp, kd and brake gains, None where it gives none) of a
/// `robot` argument.
type RobotArg<'py> = (
    Option<Bound<'py, Robot>>,
    Option<Bound<'py, PyAny>>,
    Option<Bound<'py, PyAny>>,
    Option<Bound<'py, PyAny>>,
);

fn robot_or_profile<'py>(robot: Option<&Bound<'py, PyAny>>) -> PyResult<RobotArg<'py>> {
    let Some(r) = robot else {
        return Ok((None, None, None, None));
    };
    if let Ok(r) = r.cast::<Robot>() {
        return Ok((Some(r.clone()), None, None, None));
    }
    let not_a_robot = || {
        pyo3::exceptions::PyTypeError::new_err(
            "robot must be an ngf_rt.Robot, a robot profile (ngf_rt.profile.RobotProfile) or None",
        )
    };
    let inner = r.getattr("robot").map_err(|_| not_a_robot())?;
    let inner = inner.cast::<Robot>().map_err(|_| not_a_robot())?.clone();
    let gain = |name: &str| -> PyResult<Option<Bound<'py, PyAny>>> {
        let v = r.getattr(name)?;
        Ok(if v.is_none() { None } else { Some(v) })
    };
    Ok((Some(inner), gain("kp")?, gain("kd")?, gain("brake_gain")?))
}

#[pymethods]
impl Controller {
    #[new]
    #[pyo3(signature = (policy, robot=None, *, period=None, kp=None, kd=None, position_margin=None, max_acceleration=None, integration=None, brake_gain=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        policy: Option<&Bound<'_, PyAny>>,
        robot: Option<&Bound<'_, PyAny>>,
        period: Option<f64>,
        kp: Option<&Bound<'_, PyAny>>,
        kd: Option<&Bound<'_, PyAny>>,
        position_margin: Option<f64>,
        max_acceleration: Option<f64>,
        integration: Option<&str>,
        brake_gain: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        // `robot`: an ngf_rt.Robot, or a robot profile (ngf_rt.profile.RobotProfile: its
        // robot, and its gains where kp / kd are not given)
        let (robot, profile_kp, profile_kd, profile_brake) = robot_or_profile(robot)?;
        let kp = kp.or(profile_kp.as_ref());
        let kd = kd.or(profile_kd.as_ref());
        let brake_gain = brake_gain.or(profile_brake.as_ref());
        let robot = robot.as_ref();
        // a Policy, or the hand-designed Fabric (its features: the palm and hand targets)
        let fabric = match policy.map(|p| p.cast::<Fabric>()) {
            Some(Ok(f)) => Some(f.get().fabric.clone()),
            _ => None,
        };
        // an EEF-GF policy (format version 2): stepped at its training dt
        let eef = match policy.map(|p| p.cast::<EefGfPolicy>()) {
            Some(Ok(e)) => Some(e.get().policy.clone()),
            _ => None,
        };
        let integration = integration.unwrap_or(if eef.is_some() {
            "policy_dt"
        } else {
            "control_period"
        });
        if let (Some(e), Some(r)) = (&eef, robot) {
            if r.get().model.urdf_sha256 != e.model().urdf_sha256 {
                return Err(PyValueError::new_err(
                    "robot is not the robot the policy was loaded for (different URDF); load the policy with urdf=robot",
                ));
            }
        }
        let policy = match policy {
            Some(p) if fabric.is_none() && eef.is_none() => Some(
                p.cast::<Policy>()
                    .map_err(|_| {
                        pyo3::exceptions::PyTypeError::new_err(
                            "policy must be an ngf_rt.Policy, an ngf_rt.EefGfPolicy, an ngf_rt.Fabric or None",
                        )
                    })?
                    .get()
                    .policy
                    .clone(),
            ),
            _ => None,
        };
        if let (Some(f), Some(r)) = (&fabric, robot) {
            if r.get().model.urdf_sha256 != f.model().urdf_sha256 {
                return Err(PyValueError::new_err(
                    "robot is not the robot the fabric was built for (different URDF); build it with Fabric(robot)",
                ));
            }
        }
        let model = match (&policy, robot) {
            _ if fabric.is_some() => fabric.as_ref().expect("checked").model().clone(),
            _ if eef.is_some() => eef.as_ref().expect("checked").model().clone(),
            (Some(p), Some(r)) if r.get().model.urdf_sha256 != p.model().urdf_sha256 => {
                return Err(PyValueError::new_err(
                    "robot is not the robot the policy was loaded for (different URDF); load the policy with urdf=robot",
                ));
            }
            (Some(p), _) => p.model().clone(),
            (None, Some(r)) => r.get().model.clone(),
            (None, None) => {
                return Err(PyValueError::new_err(
                    "a controller needs a policy, or a robot for a tracking-only controller (Controller(None, robot))",
                ))
            }
        };
        let model = &model;
        let n = model.dof();
        let mut cfg = ControllerConfig::defaults(model);
        // unset settings keep the core's defaults (ControllerConfig::defaults), stated there once
        if let Some(p) = period {
            cfg.period = p;
        }
        let position_margin = position_margin.unwrap_or(DEFAULT_POSITION_MARGIN);
        if !(position_margin.is_finite() && position_margin >= 0.0) {
            return Err(PyValueError::new_err(format!(
                "position_margin must be >= 0, got {position_margin}"
            )));
        }
        cfg.set_position_margin(model, position_margin);
        cfg.max_acceleration = max_acceleration.unwrap_or(DEFAULT_MAX_ACCELERATION);
        set_gains_and_integration(&mut cfg, model, kp, kd, brake_gain, integration)?;
        let inner = match (policy, fabric) {
            _ if eef.is_some() => fc::Controller::with_eef_gf(eef.expect("checked"), cfg),
            (_, Some(f)) => fc::Controller::with_fabric(f, cfg),
            (Some(p), None) => fc::Controller::new(p, cfg),
            (None, None) => fc::Controller::tracking(model, cfg),
        }
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let np = inner.n_features();
        Ok(Controller {
            inner: Mutex::new(inner),
            n,
            np,
            last_tick_ns: 0.into(),
        })
    }

    /// Starts from the measured state with features p; clears any fault.
    /// `p` may be left out only by a tracking-only controller (it has no features).
    #[pyo3(signature = (q, qd, p=None))]
    fn reset(
        &self,
        py: Python<'_>,
        q: &Bound<'_, PyAny>,
        qd: &Bound<'_, PyAny>,
        p: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<()> {
        let p = match p {
            Some(p) => vector(p, "p", self.np)?.as_slice()?.to_vec(),
            None if self.np == 0 => Vec::new(),
            None => {
                return Err(PyValueError::new_err(format!(
                    "reset needs the policy's {} features p",
                    self.np
                )))
            }
        };
        let (q, qd) = (vector(q, "q", self.n)?, vector(qd, "qd", self.n)?);
        let (q, qd, p) = (q.as_slice()?, qd.as_slice()?, p.as_slice());
        py.detach(|| {
            self.inner
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .reset(q, qd, p)
        })
        .map_err(eval_err)
    }

    /// One tick from the measured state; `p` (if given) takes effect from this tick on.
    ///
    /// Measurements are not validated with exceptions here, on purpose: a non-finite or
    /// wrong-length measurement is a fault (`fault_reasons == ["input"]`) and the command
    /// holds the robot, as it must on a real robot.
    #[pyo3(signature = (q, qd, p=None))]
    fn step<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        p: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Command> {
        let (q, qd) = (array_arg(q, "q")?, array_arg(qd, "qd")?);
        let p = p.map(|p| array_arg(p, "p")).transpose()?;
        Ok(self.tick(py, |c| c.step(&q, &qd, p.as_deref())))
    }

    /// One tick that tracks the given desired state `(q_ref, qd_ref)` instead of the policy's
    /// (replaying a recorded trajectory, e.g. a demonstration): the same safety layer and
    /// PD + gravity as `step`, the policy not evaluated. A bad reference is an input fault.
    fn track<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        q_ref: &Bound<'py, PyAny>,
        qd_ref: &Bound<'py, PyAny>,
    ) -> PyResult<Command> {
        let (q, qd) = (array_arg(q, "q")?, array_arg(qd, "qd")?);
        let (qr, qdr) = (array_arg(q_ref, "q_ref")?, array_arg(qd_ref, "qd_ref")?);
        Ok(self.tick(py, |c| c.track(&q, &qd, &qr, &qdr)))
    }

    /// Nanoseconds the Rust tick itself took in the last `step` (the rest of a Python call is
    /// binding overhead: argument conversion, the GIL, the result arrays).
    #[getter]
    fn last_tick_ns(&self) -> u64 {
        self.last_tick_ns.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Control period, s.
    #[getter]
    fn period(&self) -> f64 {
        self.inner
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .config()
            .period
    }

    /// The settings in force, as a dict (gains, limits, bounds, integration).
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let cfg = c.config();
        let d = PyDict::new(py);
        d.set_item("period", cfg.period)?;
        d.set_item("kp", PyArray1::from_slice(py, &cfg.kp))?;
        d.set_item("kd", PyArray1::from_slice(py, &cfg.kd))?;
        d.set_item("lower", PyArray1::from_slice(py, &cfg.lower))?;
        d.set_item("upper", PyArray1::from_slice(py, &cfg.upper))?;
        d.set_item("velocity", PyArray1::from_slice(py, &cfg.velocity))?;
        d.set_item("effort", PyArray1::from_slice(py, &cfg.effort))?;
        d.set_item("max_acceleration", cfg.max_acceleration)?;
        d.set_item("brake_gain", PyArray1::from_slice(py, &cfg.brake_gain))?;
        d.set_item("deceleration", PyArray1::from_slice(py, &cfg.deceleration))?;
        d.set_item(
            "integration",
            match cfg.integration {
                Integration::ControlPeriod => "control_period",
                Integration::PolicyDt => "policy_dt",
            },
        )?;
        Ok(d)
    }
}

/// Runs a controller against the built-in simulated plant for `seconds` of robot time, with
/// absolute deadlines (`realtime=True`: SCHED_FIFO and mlockall tried) or unthrottled.
/// Returns the statistics (HDR-histogram percentiles, microseconds) and the printed report.
#[pyfunction]
/// `kp`, `kd` override the controller's gains and `drive` (a dict of `armature`, `damping`,
/// `friction` arrays) the plant's drive model (a robot profile's; default: the robot's).
#[pyo3(signature = (policy, seconds=60.0, *, realtime=true, integration="control_period", q0=None, p=None, kp=None, kd=None, drive=None, brake_gain=None))]
#[allow(clippy::too_many_arguments)]
pub fn run_loop<'py>(
    py: Python<'py>,
    policy: &Bound<'py, Policy>,
    seconds: f64,
    realtime: bool,
    integration: &str,
    q0: Option<&Bound<'py, PyAny>>,
    p: Option<&Bound<'py, PyAny>>,
    kp: Option<&Bound<'py, PyAny>>,
    kd: Option<&Bound<'py, PyAny>>,
    drive: Option<&Bound<'py, PyDict>>,
    brake_gain: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let pol = policy.get().policy.clone();
    let model = pol.model().clone();
    let n = model.dof();
    if !(seconds.is_finite() && seconds > 0.0) {
        return Err(PyValueError::new_err(format!(
            "seconds must be positive, got {seconds}"
        )));
    }
    let mut cfg = ControllerConfig::defaults(&model);
    set_gains_and_integration(&mut cfg, &model, kp, kd, brake_gain, integration)?;
    let mut plant_drive = fc::DriveModel::default_for(&model);
    if let Some(d) = drive {
        for (key, value) in d.iter() {
            let key: String = key.extract()?;
            let v = opt_vec(Some(&value), &format!("drive {key:?}"), n)?.unwrap_or_default();
            match key.as_str() {
                "armature" => plant_drive.armature = v,
                "damping" => plant_drive.damping = v,
                "friction" => plant_drive.friction = v,
                other => {
                    return Err(PyValueError::new_err(format!(
                        "unknown drive key {other:?}; expected armature, damping, friction"
                    )))
                }
            }
        }
        plant_drive.validate(n).map_err(PyValueError::new_err)?;
    }
    let q0 = match opt_vec(q0, "q0", n)? {
        Some(v) => v,
        None => (0..n)
            .map(|i| 0.5 * (cfg.lower[i] + cfg.upper[i]))
            .map(|v: f64| if v.is_finite() { v } else { 0.0 })
            .collect(),
    };
    let p = opt_vec(p, "p", pol.n_features())?.unwrap_or_else(|| vec![0.0; pol.n_features()]);
    let ticks = (seconds / cfg.period).round() as u64;
    let mut ctl =
        fc::Controller::new(pol, cfg).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let stats = py.detach(|| {
        let mut plant = SimulatedPlant::with_drive(&model, &q0, 1e-3, plant_drive)
            .expect("the drive model was validated");
        fc::rt::run_loop(&mut ctl, &mut plant, &p, ticks, realtime)
    });
    let d = PyDict::new(py);
    let pct = |h: &hdrhistogram::Histogram<u64>| -> Vec<f64> {
        [0.5, 0.99, 0.999]
            .iter()
            .map(|q| h.value_at_quantile(*q) as f64 / 1e3)
            .chain([h.max() as f64 / 1e3])
            .collect()
    };
    d.set_item("ticks", stats.ticks)?;
    d.set_item("missed_deadlines", stats.missed_deadlines)?;
    d.set_item("fault_ticks", stats.fault_ticks)?;
    d.set_item("compute_us_p50_p99_p999_max", pct(&stats.compute_ns))?;
    d.set_item(
        "period_error_us_p50_p99_p999_max",
        pct(&stats.period_error_ns),
    )?;
    d.set_item("setup", stats.setup.clone())?;
    d.set_item("report", stats.report())?;
    Ok(d)
}

/// The Python-side settings both `Controller(...)` and `run_loop(...)` take: gains (n values
/// each, when given) and the integration mode by name (an unknown name is refused).
fn set_gains_and_integration(
    cfg: &mut ControllerConfig,
    model: &fc::Model,
    kp: Option<&Bound<'_, PyAny>>,
    kd: Option<&Bound<'_, PyAny>>,
    brake_gain: Option<&Bound<'_, PyAny>>,
    integration: &str,
) -> PyResult<()> {
    let n = model.dof();
    if let Some(v) = opt_vec(kp, "kp", n)? {
        cfg.kp = v;
    }
    if let Some(v) = opt_vec(kd, "kd", n)? {
        // the brake follows Kd by the default rule unless it is given too
        cfg.brake_gain = ControllerConfig::brake_gain_for(model, &v);
        cfg.kd = v;
    }
    if let Some(v) = opt_vec(brake_gain, "brake_gain", n)? {
        cfg.brake_gain = v;
    }
    cfg.integration = match integration {
        "control_period" => Integration::ControlPeriod,
        "policy_dt" => Integration::PolicyDt,
        other => {
            return Err(PyValueError::new_err(format!(
                "integration must be \"control_period\" or \"policy_dt\", got {other:?}"
            )))
        }
    };
    Ok(())
}

/// A 1-D float array argument (lists and other dtypes converted), or a `ValueError` naming it.
fn array_arg(o: &Bound<'_, PyAny>, what: &str) -> PyResult<Vec<f64>> {
    let arr = numpy::PyArrayLike1::<f64, numpy::AllowTypeChange>::extract(o.as_borrowed())
        .map_err(|e| {
            PyValueError::new_err(format!("{what} must be a 1-D array of floats ({e})"))
        })?;
    Ok(arr.as_array().to_vec())
}

impl Controller {
    /// Runs one Rust tick without the GIL, times it, and converts its command.
    fn tick(
        &self,
        py: Python<'_>,
        run: impl FnOnce(&mut fc::Controller) -> &fc::Command + Send,
    ) -> Command {
        let (cq, cqd, cqdd, ctau, f, l) = py.detach(|| {
            let mut c = self.inner.lock().unwrap_or_else(|e| e.into_inner());
            let t0 = std::time::Instant::now();
            let cmd = run(&mut c);
            let dt = t0.elapsed().as_nanos() as u64;
            self.last_tick_ns
                .store(dt, std::sync::atomic::Ordering::Relaxed);
            (
                cmd.q.clone(),
                cmd.qd.clone(),
                cmd.qdd.clone(),
                cmd.tau.clone(),
                cmd.fault,
                cmd.limited,
            )
        });
        Command {
            q: PyArray1::from_vec(py, cq).unbind(),
            qd: PyArray1::from_vec(py, cqd).unbind(),
            qdd: PyArray1::from_vec(py, cqdd).unbind(),
            tau: PyArray1::from_vec(py, ctau).unbind(),
            fault: f != 0,
            fault_reasons: names(
                f,
                &[
                    (fault::POLICY, "policy"),
                    (fault::ACCELERATION, "acceleration"),
                    (fault::INPUT, "input"),
                    (fault::LIMIT, "limit"),
                ],
            ),
            limited: names(
                l,
                &[
                    (limited::POSITION, "position"),
                    (limited::VELOCITY, "velocity"),
                    (limited::EFFORT, "effort"),
                    (limited::BRAKING, "braking"),
                ],
            ),
        }
    }
}
