//! The 1 kHz controller: the policy's desired state (Algorithm 2), tracked by PD with gravity
//! compensation, behind an always-on safety layer.
//!
//! Each [`Controller::step`]:
//! 1. advances the desired state (policy step every tick, or at the policy's training dt with
//!    linear interpolation between policy states);
//! 2. checks it: a policy error (non-finite value, metric not positive definite) or an
//!    acceleration beyond `max_acceleration` latches a fault: the desired position is held at
//!    the last valid one with zero velocity until [`Controller::reset`];
//! 3. clamps the desired position into the position limits (less a margin) and the desired
//!    velocity into the velocity limits;
//! 4. bounds the motion by the *measured* state (the braking envelope): towards a limit the
//!    desired velocity may not exceed `sqrt(2 a d)`, `d` the measured distance to the limit
//!    (less the margin) and `a` the joint's `deceleration`; a joint measured faster than that
//!    brakes (`tau = g(q) + brake_gain (v_env - qd)`, its desired state reset to the measured
//!    position at the envelope speed), and a measured position past a URDF limit faults;
//! 5. commands `tau = Kp (q_d - q) + Kd (qd_d - qd) + g(q)`, clamped to the effort limits.
//!
//! The envelope's guarantee (docs/controller.md): a joint that stays inside it stops at the
//! margined limit; it holds when the joint can decelerate at `deceleration` under the brake
//! (effort available beyond gravity, `brake_gain * period / inertia < 2` for a stable sampled
//! loop) and the measurement is current to one period.
//!
//! No step allocates, locks or panics, and no step emits a NaN or an infinity: a non-finite
//! measurement is a fault too (and the torque falls back to gravity at the held position).
//! Outputs depend only on the inputs (no clocks inside), so runs are bitwise reproducible.

use crate::data::Data;
use crate::eef_gf::{EefGf, EefGfData};
use crate::error::{ConfigError, EvalError};
use crate::fabric::{Fabric, FabricData};
use crate::model::Model;
use crate::policy::{Policy, PolicyData};
use crate::rnea::gravity_torques;
use crate::rollout::{advance, Integrator};

/// How the desired state advances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Integration {
    /// One policy step (explicit Euler, step = the control period) per tick.
    ControlPeriod,
    /// Policy steps at its training dt; ticks interpolate linearly between policy states.
    PolicyDt,
}

/// Why the controller is holding (bit flags of [`Command::fault`]).
pub mod fault {
    /// The policy returned an error (non-finite acceleration, metric not positive definite).
    pub const POLICY: u8 = 1;
    /// An acceleration component exceeded `max_acceleration`.
    pub const ACCELERATION: u8 = 2;
    /// A measurement or feature was non-finite or had the wrong length.
    pub const INPUT: u8 = 4;
    /// A measured position was past a URDF position limit.
    pub const LIMIT: u8 = 8;
}

/// What was clamped this tick (bit flags of [`Command::limited`]); informative, not a fault.
pub mod limited {
    /// A desired position was at a position limit (less the margin).
    pub const POSITION: u8 = 1;
    /// A desired velocity was at a velocity limit.
    pub const VELOCITY: u8 = 2;
    /// A torque was at an effort limit.
    pub const EFFORT: u8 = 4;
    /// A joint was measured outside its braking envelope and braked.
    pub const BRAKING: u8 = 8;
}

/// Controller settings. [`ControllerConfig::defaults`] documents every default.
#[derive(Debug, Clone)]
pub struct ControllerConfig {
    /// Control period, s.
    pub period: f64,
    /// Proportional gains per joint (N m / rad).
    pub kp: Vec<f64>,
    /// Derivative gains per joint (N m s / rad).
    pub kd: Vec<f64>,
    /// Lower position limits used by the safety layer (URDF limits plus the margin).
    pub lower: Vec<f64>,
    /// Upper position limits used by the safety layer (URDF limits less the margin).
    pub upper: Vec<f64>,
    /// Velocity limits (URDF).
    pub velocity: Vec<f64>,
    /// Effort limits (URDF).
    pub effort: Vec<f64>,
    /// URDF position limits (a measured position past one faults).
    pub hard_lower: Vec<f64>,
    /// See `hard_lower`.
    pub hard_upper: Vec<f64>,
    /// Deceleration each joint can rely on near a limit, rad/s^2 (the braking envelope).
    pub deceleration: Vec<f64>,
    /// Velocity feedback of a braking joint, N m s / rad.
    pub brake_gain: Vec<f64>,
    /// Largest |qdd_d| component accepted from the policy, rad/s^2.
    pub max_acceleration: f64,
    /// Integration mode.
    pub integration: Integration,
}

/// Default position margin inside the URDF limits, rad (about 1.1 degrees).
pub const DEFAULT_POSITION_MARGIN: f64 = 0.02;
/// The most of a joint's range the margin takes on each side: a margin stated in rad must
/// not swallow a short joint (the Panda's 4 cm finger travel would shrink to its midpoint
/// under a 0.02 margin read as metres; with this cap it keeps 0.002 ... 0.038 m). Every
/// joint of the bundled robot spans >= 0.94 rad, so its margins stay 0.02 rad.
pub const MAX_MARGIN_SHARE: f64 = 0.05;
/// Default acceleration bound, rad/s^2.
pub const DEFAULT_MAX_ACCELERATION: f64 = 1000.0;

impl ControllerConfig {
    /// The default brake gain for damping gains `kd`: 10 Kd on the reference robot's seven
    /// iiwa joints, 20 Kd on every other joint (see [`ControllerConfig::defaults`]). Setting
    /// new Kd without a brake gain of one's own keeps this rule.
    pub fn brake_gain_for(model: &Model, kd: &[f64]) -> Vec<f64> {
        let reference = model.dof() == 23 && model.joint_names[0] == "iiwa_joint_1";
        kd.iter()
            .enumerate()
            .map(|(i, k)| {
                if reference && i < 7 {
                    10.0 * k
                } else {
                    20.0 * k
                }
            })
            .collect()
    }

    /// Defaults for `model`: period 1 ms; Kp 600, 600, 500, 400, 250, 150, 50 N m/rad on the
    /// seven iiwa joints and 3 N m/rad on hand joints (Kd 80, 80, 60, 50, 30, 20, 10 and 0.05:
    /// about critically damped with the drive model's armature; half of that, the earlier
    /// default, left the arm ringing with ~2 cm overshoot at the end of a reach in MuJoCo);
    /// for a robot that is not the 23-DOF reference, Kp 100 / Kd 10 on every joint. Position
    /// limits shrunk by [`DEFAULT_POSITION_MARGIN`] (at most [`MAX_MARGIN_SHARE`] of the range),
    /// velocity and effort limits from the URDF, `max_acceleration`
    /// [`DEFAULT_MAX_ACCELERATION`], policy stepped every tick. Braking envelope: deceleration
    /// 5 rad/s^2 on the arm and 200 rad/s^2 on the hand (the iiwa brakes at >= 25 rad/s^2 on
    /// its effort limits with its rotor inertia; the Allegro's geared joints far faster), brake
    /// gain 800, 800, 600, 500, 300, 200, 100 on the arm (10 Kd) and 20 Kd on the hand (so
    /// `gain * period / inertia` stays below 2 with the drive model's armature); other robots
    /// 5 rad/s^2 and 20 Kd everywhere.
    pub fn defaults(model: &Model) -> Self {
        let n = model.dof();
        let reference = n == 23 && model.joint_names[0] == "iiwa_joint_1";
        let (kp, kd) = if reference {
            let mut kp = vec![600.0, 600.0, 500.0, 400.0, 250.0, 150.0, 50.0];
            let mut kd = vec![80.0, 80.0, 60.0, 50.0, 30.0, 20.0, 10.0];
            kp.resize(n, 3.0);
            kd.resize(n, 0.05);
            (kp, kd)
        } else {
            (vec![100.0; n], vec![10.0; n])
        };
        let deceleration = (0..n)
            .map(|i| if reference && i >= 7 { 200.0 } else { 5.0 })
            .collect();
        let brake_gain = Self::brake_gain_for(model, &kd);
        let mut cfg = ControllerConfig {
            period: 1e-3,
            kp,
            kd,
            lower: model.lower.clone(),
            upper: model.upper.clone(),
            velocity: model.velocity.clone(),
            effort: model.effort.clone(),
            hard_lower: model.lower.clone(),
            hard_upper: model.upper.clone(),
            deceleration,
            brake_gain,
            max_acceleration: DEFAULT_MAX_ACCELERATION,
            integration: Integration::ControlPeriod,
        };
        cfg.set_position_margin(model, DEFAULT_POSITION_MARGIN);
        cfg
    }

    /// Position limits = URDF limits shrunk by `margin` on each side, at most
    /// [`MAX_MARGIN_SHARE`] of the joint's range.
    pub fn set_position_margin(&mut self, model: &Model, margin: f64) {
        for i in 0..model.dof() {
            let (lo, hi) = (model.lower[i], model.upper[i]);
            let m = margin.min(MAX_MARGIN_SHARE * (hi - lo)).max(0.0);
            self.lower[i] = lo + m;
            self.upper[i] = hi - m;
        }
    }

    /// Checks sizes and signs; `Err` names the offending setting.
    pub fn validate(&self, n: usize) -> Result<(), ConfigError> {
        if !(self.period.is_finite() && self.period > 0.0) {
            return Err(ConfigError::new(
                "period",
                None,
                format!(
                    "period must be a positive finite number of seconds, got {}",
                    self.period
                ),
            ));
        }
        if !(self.max_acceleration.is_finite() && self.max_acceleration > 0.0) {
            return Err(ConfigError::new(
                "max_acceleration",
                None,
                format!(
                    "max_acceleration must be positive and finite, got {}",
                    self.max_acceleration
                ),
            ));
        }
        for (name, v) in [
            ("kp", &self.kp),
            ("kd", &self.kd),
            ("lower", &self.lower),
            ("upper", &self.upper),
            ("velocity", &self.velocity),
            ("effort", &self.effort),
            ("hard_lower", &self.hard_lower),
            ("hard_upper", &self.hard_upper),
            ("deceleration", &self.deceleration),
            ("brake_gain", &self.brake_gain),
        ] {
            if v.len() != n {
                return Err(ConfigError::new(
                    name,
                    None,
                    format!("{name} has length {}, expected {n}", v.len()),
                ));
            }
        }
        for i in 0..n {
            if !(self.kp[i].is_finite()
                && self.kp[i] >= 0.0
                && self.kd[i].is_finite()
                && self.kd[i] >= 0.0)
            {
                return Err(ConfigError::new(
                    "gains",
                    Some(i),
                    format!(
                        "gains of joint {i} must be finite and >= 0 (kp {}, kd {})",
                        self.kp[i], self.kd[i]
                    ),
                ));
            }
            if self.lower[i].is_nan() || self.upper[i].is_nan() || self.lower[i] > self.upper[i] {
                return Err(ConfigError::new(
                    "limits",
                    Some(i),
                    format!(
                        "joint {i}: lower limit {} above upper limit {}",
                        self.lower[i], self.upper[i]
                    ),
                ));
            }
            let decel_ok = self.deceleration[i] > 0.0 && self.deceleration[i].is_finite();
            let gain_ok = self.brake_gain[i] >= 0.0 && self.brake_gain[i].is_finite();
            if !(decel_ok && gain_ok) {
                return Err(ConfigError::new(
                    "braking",
                    Some(i),
                    format!(
                    "joint {i}: deceleration must be > 0 and brake_gain >= 0, finite (got {}, {})",
                    self.deceleration[i], self.brake_gain[i]
                ),
                ));
            }
            if self.hard_lower[i].is_nan()
                || self.hard_upper[i].is_nan()
                || self.hard_lower[i] > self.lower[i]
                || self.hard_upper[i] < self.upper[i]
            {
                return Err(ConfigError::new(
                    "limits",
                    Some(i),
                    format!(
                    "joint {i}: the URDF limits [{}, {}] must contain the margined ones [{}, {}]",
                    self.hard_lower[i], self.hard_upper[i], self.lower[i], self.upper[i]
                ),
                ));
            }
            if !(self.velocity[i] > 0.0 && self.effort[i] > 0.0)
                || self.velocity[i].is_nan()
                || self.effort[i].is_nan()
            {
                return Err(ConfigError::new(
                    "limits",
                    Some(i),
                    format!(
                        "joint {i}: velocity and effort limits must be > 0 (got {}, {})",
                        self.velocity[i], self.effort[i]
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Where the policy is evaluated: at the desired state (`Integration::ControlPeriod`, every
/// tick), or at the start of the current segment (`Integration::PolicyDt`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EvalPoint {
    Desired,
    SegmentStart,
}

/// The output of one tick. Every value is finite.
#[derive(Debug, Clone)]
pub struct Command {
    /// Desired position.
    pub q: Vec<f64>,
    /// Desired velocity.
    pub qd: Vec<f64>,
    /// Desired acceleration (the policy's, or 0 while holding).
    pub qdd: Vec<f64>,
    /// Joint torques.
    pub tau: Vec<f64>,
    /// Fault bits ([`fault`]); non-zero means the controller is holding.
    pub fault: u8,
    /// Clamp bits ([`limited`]) of this tick.
    pub limited: u8,
}

/// A controller: immutable configuration and policy, plus the desired state and buffers.
pub struct Controller {
    /// `None` for a tracking-only controller ([`Controller::tracking`]).
    policy: Option<Policy>,
    pdata: Option<PolicyData>,
    /// The hand-designed fabric, when it is what the controller steps ([`Controller::with_fabric`]).
    fabric: Option<(Fabric, FabricData)>,
    /// EEF-GF, when it is what the controller steps ([`Controller::with_eef_gf`]), and its
    /// state at the start of the current segment (a re-plan steps from there again).
    eef: Option<Box<EefRun>>,
    model: Model,
    /// The policy's dt (s); 0 without a policy.
    policy_dt: f64,
    /// The policy file's Algorithm 2 update (explicit Euler for the other kinds).
    integrator: Integrator,
    /// The last accepted policy acceleration.
    qdd: Vec<f64>,
    kin: Data,
    cfg: ControllerConfig,
    p: Vec<f64>,
    /// Desired state (the integrator's own, before clamping for output).
    q_d: Vec<f64>,
    qd_d: Vec<f64>,
    /// PolicyDt mode: policy states at the start and end of the current segment.
    seg_q: [Vec<f64>; 2],
    seg_qd: [Vec<f64>; 2],
    seg_qdd: Vec<f64>,
    seg_time: f64,
    hold_q: Vec<f64>,
    /// Joints braking this tick (the braking envelope).
    braking: Vec<bool>,
    fault: u8,
    cmd: Command,
}

/// An EEF-GF policy in a controller: the policy, its data, and its state (previous `q`,
/// summed targets) before the current segment's step.
struct EefRun {
    policy: EefGf,
    data: EefGfData,
    saved_prev: Vec<f64>,
    saved_carry: Vec<f64>,
}

impl Controller {
    /// Builds a controller; `cfg` must fit the policy's robot ([`ControllerConfig::validate`]).
    pub fn new(policy: Policy, cfg: ControllerConfig) -> Result<Self, ConfigError> {
        if cfg.integration == Integration::PolicyDt && policy.file.dt < cfg.period {
            return Err(ConfigError::new(
                "integration",
                None,
                format!(
                    "integration at the policy's dt ({} s) needs dt >= the control period ({} s)",
                    policy.file.dt, cfg.period
                ),
            ));
        }
        let model = policy.model().clone();
        Self::build(Some(policy), model, cfg)
    }

    /// A controller that steps the hand-designed fabric instead of a policy file: its
    /// features `p` are the palm target and the hand target ([`Fabric::features`]), its
    /// policy dt the fabric's `dt`.
    pub fn with_fabric(fabric: Fabric, cfg: ControllerConfig) -> Result<Self, ConfigError> {
        let dt = fabric.config().dt;
        if cfg.integration == Integration::PolicyDt && dt < cfg.period {
            return Err(ConfigError::new(
                "integration",
                None,
                format!(
                    "integration at the fabric's dt ({dt} s) needs dt >= the control period ({} s)",
                    cfg.period
                ),
            ));
        }
        let mut c = Self::build(None, fabric.model().clone(), cfg)?;
        c.p = vec![0.0; fabric.n_features()];
        c.policy_dt = dt;
        let data = fabric.data();
        c.fabric = Some((fabric, data));
        Ok(c)
    }

    /// A controller that steps an EEF-GF policy ([`crate::eef_gf`]) at its training dt:
    /// `cfg.integration` must be [`Integration::PolicyDt`] (the network's offsets are per
    /// policy step; stepping it every control period would sum them that much faster). New
    /// features re-plan the current segment from the policy's state at its start.
    pub fn with_eef_gf(policy: EefGf, cfg: ControllerConfig) -> Result<Self, ConfigError> {
        let dt = policy.file.dt;
        if cfg.integration != Integration::PolicyDt {
            return Err(ConfigError::new(
                "integration",
                None,
                "an eef_gf policy steps at its training dt: use integration at the policy's dt \
                 (Python: integration=\"policy_dt\")"
                    .into(),
            ));
        }
        if dt < cfg.period {
            return Err(ConfigError::new(
                "integration",
                None,
                format!(
                    "integration at the policy's dt ({dt} s) needs dt >= the control period ({} s)",
                    cfg.period
                ),
            ));
        }
        let mut c = Self::build(None, policy.model().clone(), cfg)?;
        c.p = vec![0.0; policy.n_features()];
        c.policy_dt = dt;
        let data = policy.data();
        let n = policy.dof();
        let nc = policy.n_targets();
        c.eef = Some(Box::new(EefRun {
            policy,
            data,
            saved_prev: vec![0.0; n],
            saved_carry: vec![0.0; nc],
        }));
        Ok(c)
    }

    /// The EEF-GF policy (`Some` for a [`Controller::with_eef_gf`] controller).
    pub fn eef_gf(&self) -> Option<&EefGf> {
        self.eef.as_ref().map(|e| &e.policy)
    }

    /// A controller without a policy, for [`Controller::track`] only (replaying recorded
    /// trajectories through the same safety layer and PD); [`Controller::step`] on it latches
    /// a policy fault. Its feature vector is empty.
    pub fn tracking(model: &Model, cfg: ControllerConfig) -> Result<Self, ConfigError> {
        Self::build(None, model.clone(), cfg)
    }

    fn build(
        policy: Option<Policy>,
        model: Model,
        cfg: ControllerConfig,
    ) -> Result<Self, ConfigError> {
        let n = model.dof();
        cfg.validate(n)?;
        let z = || vec![0.0; n];
        Ok(Controller {
            pdata: policy.as_ref().map(Policy::data),
            fabric: None,
            eef: None,
            kin: Data::new(&model),
            p: vec![0.0; policy.as_ref().map_or(0, Policy::n_features)],
            policy_dt: policy.as_ref().map_or(0.0, |p| p.file.dt),
            integrator: policy
                .as_ref()
                .map_or(Integrator::ExplicitEuler, |p| p.file.integrator),
            qdd: z(),
            model,
            q_d: z(),
            qd_d: z(),
            seg_q: [z(), z()],
            seg_qd: [z(), z()],
            seg_qdd: z(),
            seg_time: 0.0,
            hold_q: z(),
            braking: vec![false; n],
            fault: 0,
            cmd: Command {
                q: z(),
                qd: z(),
                qdd: z(),
                tau: z(),
                fault: 0,
                limited: 0,
            },
            policy,
            cfg,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// The policy (`None` for a tracking-only controller).
    pub fn policy(&self) -> Option<&Policy> {
        self.policy.as_ref()
    }

    /// The fabric (`Some` for a [`Controller::with_fabric`] controller).
    pub fn fabric(&self) -> Option<&Fabric> {
        self.fabric.as_ref().map(|(f, _)| f)
    }

    /// Degrees of freedom of the robot.
    pub fn dof(&self) -> usize {
        self.model.dof()
    }

    /// Length of the feature vector `p`.
    pub fn n_features(&self) -> usize {
        self.p.len()
    }

    /// Current fault bits (latched until [`Controller::reset`]).
    pub fn fault(&self) -> u8 {
        self.fault
    }

    /// Starts from measured `(q, qd)` with features `p`; clears any fault. The desired state
    /// starts at the measurement, clamped into the limits.
    pub fn reset(&mut self, q: &[f64], qd: &[f64], p: &[f64]) -> Result<(), EvalError> {
        let n = self.model.dof();
        crate::kinematics::check_len("q", q, n)?;
        crate::kinematics::check_len("qd", qd, n)?;
        crate::kinematics::check_len("p", p, self.p.len())?;
        if !(q.iter().chain(qd).chain(p).all(|v| v.is_finite())) {
            return Err(EvalError::NonFinite {
                what: "the reset state",
            });
        }
        self.p.copy_from_slice(p);
        for i in 0..n {
            self.q_d[i] = q[i].clamp(self.cfg.lower[i], self.cfg.upper[i]);
            self.qd_d[i] = qd[i].clamp(-self.cfg.velocity[i], self.cfg.velocity[i]);
        }
        self.hold_q.copy_from_slice(&self.q_d);
        self.fault = 0;
        self.seg_time = 0.0;
        if let Some(e) = &mut self.eef {
            e.policy.reset(&mut e.data, &self.q_d, &self.qd_d)?;
        }
        if self.cfg.integration == Integration::PolicyDt {
            self.seg_q[0].copy_from_slice(&self.q_d);
            self.seg_qd[0].copy_from_slice(&self.qd_d);
            self.policy_segment(false);
        }
        Ok(())
    }

    /// One policy step of `dt` from `(q, qd)`; on success the acceleration is in `pdata.qdd`.
    /// `replan`: the step of the current segment again (EEF-GF restores its state first).
    fn policy_accel(&mut self, at: EvalPoint, replan: bool) -> Result<(), u8> {
        let (q, qd) = match at {
            EvalPoint::Desired => (&self.q_d, &self.qd_d),
            EvalPoint::SegmentStart => (&self.seg_q[0], &self.seg_qd[0]),
        };
        let qdd = if let Some(e) = &mut self.eef {
            let d = &mut e.data;
            if replan {
                d.prev_q.copy_from_slice(&e.saved_prev);
                d.carry.copy_from_slice(&e.saved_carry);
            } else {
                e.saved_prev.copy_from_slice(&d.prev_q);
                e.saved_carry.copy_from_slice(&d.carry);
            }
            e.policy
                .step(d, q, qd, &self.p)
                .map_err(|_| fault::POLICY)?;
            &d.qdd
        } else if let Some((fabric, fdata)) = &mut self.fabric {
            fabric
                .acceleration_features(fdata, q, qd, &self.p)
                .map_err(|_| fault::POLICY)?;
            &fdata.qdd
        } else {
            let (Some(policy), Some(pdata)) = (&self.policy, &mut self.pdata) else {
                return Err(fault::POLICY); // a tracking-only controller has no policy to step
            };
            if policy.acceleration(pdata, q, qd, &self.p).is_err() {
                return Err(fault::POLICY);
            }
            &pdata.qdd
        };
        if qdd.iter().any(|a| a.abs() > self.cfg.max_acceleration) {
            return Err(fault::ACCELERATION);
        }
        self.qdd.copy_from_slice(qdd);
        Ok(())
    }

    /// PolicyDt mode: computes the end of the current segment from its start (`replan`: again,
    /// for new features).
    fn policy_segment(&mut self, replan: bool) {
        match self.policy_accel(EvalPoint::SegmentStart, replan) {
            Ok(()) => {
                let dt = self.policy_dt;
                let [q0, q1] = &mut self.seg_q;
                let [qd0, qd1] = &mut self.seg_qd;
                advance(self.integrator, q0, qd0, &self.qdd, dt, q1, qd1);
                self.seg_qdd.copy_from_slice(&self.qdd);
            }
            Err(f) => self.fault |= f,
        }
    }

    fn advance(&mut self, p_changed: bool) {
        let n = self.q_d.len();
        match self.cfg.integration {
            Integration::ControlPeriod => match self.policy_accel(EvalPoint::Desired, false) {
                Ok(()) => {
                    let t = self.cfg.period;
                    // Algorithm 2's update at the control period, in place
                    let semi = self.integrator == Integrator::SemiImplicitEuler;
                    for i in 0..n {
                        if semi {
                            self.qd_d[i] += self.qdd[i] * t;
                            self.q_d[i] += self.qd_d[i] * t;
                        } else {
                            self.q_d[i] += self.qd_d[i] * t;
                            self.qd_d[i] += self.qdd[i] * t;
                        }
                        self.cmd.qdd[i] = self.qdd[i];
                    }
                }
                Err(f) => self.fault |= f,
            },
            Integration::PolicyDt => {
                if p_changed {
                    self.policy_segment(true); // new features: re-plan the current segment now
                }
                let dt = self.policy_dt;
                self.seg_time += self.cfg.period;
                while self.fault == 0 && self.seg_time >= dt {
                    self.seg_time -= dt;
                    let [a, b] = &mut self.seg_q;
                    a.copy_from_slice(b);
                    let [a, b] = &mut self.seg_qd;
                    a.copy_from_slice(b);
                    self.policy_segment(false);
                }
                if self.fault == 0 {
                    let s = self.seg_time / dt;
                    for i in 0..n {
                        self.q_d[i] = self.seg_q[0][i] + (self.seg_q[1][i] - self.seg_q[0][i]) * s;
                        self.qd_d[i] =
                            self.seg_qd[0][i] + (self.seg_qd[1][i] - self.seg_qd[0][i]) * s;
                        self.cmd.qdd[i] = self.seg_qdd[i];
                    }
                }
            }
        }
    }

    /// One control tick from the measured state; `p` (if given) replaces the features from
    /// this tick on. Allocation-free; every output is finite.
    pub fn step(&mut self, q: &[f64], qd: &[f64], p: Option<&[f64]>) -> &Command {
        let n = self.q_d.len();
        let mut input_ok =
            q.len() == n && qd.len() == n && q.iter().chain(qd).all(|v| v.is_finite());
        let mut p_changed = false;
        if let Some(p) = p {
            if p.len() == self.p.len() && p.iter().all(|v| v.is_finite()) {
                p_changed = p != self.p.as_slice();
                self.p.copy_from_slice(p);
            } else {
                input_ok = false;
            }
        }
        if !input_ok {
            self.fault |= fault::INPUT;
        } else if (0..n).any(|i| q[i] < self.cfg.hard_lower[i] || q[i] > self.cfg.hard_upper[i]) {
            self.fault |= fault::LIMIT;
        }
        if self.fault == 0 {
            self.advance(p_changed);
        }
        self.finish(q, qd, input_ok)
    }

    /// One tick that tracks a given desired state `(q_ref, qd_ref)` instead of the policy's
    /// (replaying a recorded trajectory, e.g. a demonstration): the same safety layer (limits,
    /// braking envelope, faults, effort clamp) and PD + gravity as [`Controller::step`]; the
    /// policy is not evaluated and its desired state is replaced by the reference. A
    /// non-finite or wrong-length reference latches an input fault. Allocation-free.
    pub fn track(&mut self, q: &[f64], qd: &[f64], q_ref: &[f64], qd_ref: &[f64]) -> &Command {
        let n = self.q_d.len();
        let input_ok = q.len() == n && qd.len() == n && q.iter().chain(qd).all(|v| v.is_finite());
        let ref_ok = q_ref.len() == n
            && qd_ref.len() == n
            && q_ref.iter().chain(qd_ref).all(|v| v.is_finite());
        if !(input_ok && ref_ok) {
            self.fault |= fault::INPUT;
        } else if (0..n).any(|i| q[i] < self.cfg.hard_lower[i] || q[i] > self.cfg.hard_upper[i]) {
            self.fault |= fault::LIMIT;
        }
        if self.fault == 0 {
            self.q_d.copy_from_slice(q_ref);
            self.qd_d.copy_from_slice(qd_ref);
            self.cmd.qdd.fill(0.0);
        }
        self.finish(q, qd, input_ok)
    }

    /// The part of a tick after the desired state is known: hold on a fault, clamp into the
    /// limits, the braking envelope, PD + gravity, the effort clamp.
    fn finish(&mut self, q: &[f64], qd: &[f64], input_ok: bool) -> &Command {
        let n = self.q_d.len();
        let mut lim = 0u8;
        if self.fault != 0 {
            // Hold the last valid desired position, at rest.
            self.q_d.copy_from_slice(&self.hold_q);
            self.qd_d.fill(0.0);
            self.cmd.qdd.fill(0.0);
        }
        for i in 0..n {
            let (lo, hi, v) = (self.cfg.lower[i], self.cfg.upper[i], self.cfg.velocity[i]);
            let qc = self.q_d[i].clamp(lo, hi);
            let mut vc = self.qd_d[i].clamp(-v, v);
            if qc != self.q_d[i] {
                lim |= limited::POSITION;
                // At a limit, do not keep pushing outwards.
                if (qc >= hi && vc > 0.0) || (qc <= lo && vc < 0.0) {
                    vc = 0.0;
                }
            }
            if vc != self.qd_d[i] {
                lim |= limited::VELOCITY;
            }
            self.q_d[i] = qc;
            self.qd_d[i] = vc;
            self.cmd.q[i] = qc;
            self.cmd.qd[i] = vc;
        }
        // Braking envelope on the measured state: towards a limit, at most sqrt(2 a d).
        self.braking.fill(false);
        if input_ok {
            for i in 0..n {
                let a = self.cfg.deceleration[i];
                let up = (2.0 * a * (self.cfg.upper[i] - q[i]).max(0.0)).sqrt();
                let down = -(2.0 * a * (q[i] - self.cfg.lower[i]).max(0.0)).sqrt();
                let vc = self.qd_d[i].clamp(down, up);
                if vc != self.qd_d[i] {
                    lim |= limited::VELOCITY;
                    self.qd_d[i] = vc;
                    self.cmd.qd[i] = vc;
                }
                // slack: the speed the envelope sheds in one period. A joint resting at its
                // margined limit (the PD holds it there when the reference is past it) sits
                // a hair outside it with a velocity of numerical noise; braking on that held
                // it at its measured position, deaf to a reference leaving the limit, until
                // the noise changed sign (the Panda's open gripper did not close for 0.5 s).
                // Within the slack it overshoots by at most a period^2 / 2 (2.5e-6 rad).
                let slack = a * self.cfg.period;
                if qd[i] > up + slack || qd[i] < down - slack {
                    // outside the envelope: brake towards its speed, restart the desired
                    // state of this joint from the measurement (no wind-up)
                    lim |= limited::BRAKING;
                    self.braking[i] = true;
                    let v_env = qd[i].clamp(down, up);
                    self.q_d[i] = q[i].clamp(self.cfg.lower[i], self.cfg.upper[i]);
                    self.qd_d[i] = v_env;
                    self.cmd.q[i] = self.q_d[i];
                    self.cmd.qd[i] = v_env;
                }
            }
        }
        if self.fault == 0 {
            self.hold_q.copy_from_slice(&self.q_d);
        }
        // Gravity at the measurement, or at the held position when the measurement is unusable.
        let model = &self.model;
        let gq: &[f64] = if input_ok { q } else { &self.q_d };
        let g_ok = gravity_torques(model, &mut self.kin, gq, &mut self.cmd.tau).is_ok();
        for i in 0..n {
            let mut t = if g_ok { self.cmd.tau[i] } else { 0.0 };
            if input_ok && self.braking[i] {
                t += self.cfg.brake_gain[i] * (self.cmd.qd[i] - qd[i]);
            } else if input_ok {
                t += self.cfg.kp[i] * (self.cmd.q[i] - q[i])
                    + self.cfg.kd[i] * (self.cmd.qd[i] - qd[i]);
            }
            if !t.is_finite() {
                t = 0.0;
                self.fault |= fault::INPUT;
            }
            let e = self.cfg.effort[i];
            let tc = t.clamp(-e, e);
            if tc != t {
                lim |= limited::EFFORT;
            }
            self.cmd.tau[i] = tc;
        }
        self.cmd.fault = self.fault;
        self.cmd.limited = lim;
        &self.cmd
    }
}
