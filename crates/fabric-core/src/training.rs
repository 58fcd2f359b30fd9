//! The training engine: the multi-step imitation loss of a batch of demonstrations and its
//! exact gradient with respect to every network parameter, by back-propagation through time
//! through Algorithm 2 (explicit Euler) and Algorithm 1 ([`crate::policy_grad`]).
//!
//! The loss is the trainer's (Appendix D, eqs. 4 and 9): each demonstration `i` is rolled out
//! from `q_0 = q^_0` with `qd_0` by the initial-velocity rule, and
//!
//! `L = 1 / (2 S) sum_i sum_{t=1}^{T_i} lambda |q_t - q^_t|^2 + |fk(q_t) - fk(q^_t)|^2`,
//! `S = sum_i T_i`, with `fk` the positions of the given frames, plus, where
//! [`TrainingBatch::with_acceleration_penalty`] set a weight `mu > 0`, the acceleration
//! penalty `mu / (2 S) sum_i sum_t |qdd_t|^2` over every evaluated step (a training option,
//! not the paper's loss: it keeps gradient descent away from stiff regions of the fabric,
//! where a fixed-step rollout breaks; 0, the default, leaves the loss and its bits as they
//! were). The training imitation error
//! `Delta = sqrt(sum |fk(q_t) - fk(q^_t)|^2 / S)` (eq. 12) comes with it. The policy is not
//! evaluated at a demonstration's last two states (nothing depends on their acceleration).
//!
//! Layout of the work: one demonstration at a time per worker, the forward rollout (the
//! runtime's own [`Policy::evaluate`]) keeping every step's [`PolicyTape`], then the reverse
//! sweep. Workers take demonstrations longest first from a shared counter; each
//! demonstration's gradient lands in its own slot and the slots are summed in the batch's
//! order, so the result is bitwise the same for any number of threads. Everything is allocated
//! by [`TrainingBatch::new`]; with one thread, [`TrainingBatch::evaluate`] allocates nothing
//! (with more, only the spawning of the scoped threads does).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use nalgebra::DMatrix;
use thiserror::Error;

use crate::data::Data;
use crate::error::EvalError;
use crate::jacobian::point_jacobian;
use crate::kinematics::forward_kinematics;
use crate::mlp_grad::gradient_to_torch_layout;
use crate::model::FrameId;
use crate::policy::{Policy, PolicyTape, PolicyWork};
use crate::policy_grad::{ParameterLayout, PolicyGradScratch};
use crate::rollout::Integrator;

/// How a rollout's initial velocity is chosen (the trainer's `initial_velocity`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitialVelocity {
    /// `(q^_1 - q^_0) / dt`: the first Euler step lands on `q^_1`.
    Difference,
    /// At rest.
    Zero,
}

impl InitialVelocity {
    /// From the trainer's name, `"difference"` or `"zero"`.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "difference" => Some(Self::Difference),
            "zero" => Some(Self::Zero),
            _ => None,
        }
    }
}

/// Why a batch could not be built or evaluated.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum TrainError {
    /// Bad input to [`TrainingBatch::new`] or [`TrainingBatch::evaluate`]; the message says
    /// which and why.
    #[error("{0}")]
    Input(String),
    /// A rollout produced a non-finite acceleration or lost positive definiteness.
    #[error("demonstration {demo}, step {step}: {source} (the rollout diverged)")]
    Diverged {
        /// Index of the demonstration in the batch (input order).
        demo: usize,
        /// Time step of the failed evaluation.
        step: usize,
        /// What the policy reported.
        source: EvalError,
    },
}

/// The acceleration penalty's weight, checked (finite, >= 0): both engines' rule.
pub(crate) fn acceleration_weight(mu: f64) -> Result<f64, TrainError> {
    if mu.is_finite() && mu >= 0.0 {
        Ok(mu)
    } else {
        Err(TrainError::Input(format!(
            "the acceleration penalty's weight must be a finite number >= 0, got {mu}"
        )))
    }
}

/// One demonstration, as the engine keeps it.
struct Demo {
    steps: usize,
    /// Positions, row-major (steps + 1) x n.
    q: Vec<f64>,
    qd0: Vec<f64>,
    p: Vec<f64>,
    /// fk of every demonstrated state, row-major (steps + 1) x 3F.
    fk: Vec<f64>,
}

/// What one demonstration contributed in the last evaluation.
struct DemoResult {
    grad: Vec<f64>,
    sq_q: f64,
    sq_fk: f64,
    /// `sum_t |qdd_t|^2` (only where the acceleration penalty is on)
    sq_qdd: f64,
    error: Option<(usize, EvalError)>,
}

/// A worker's buffers: the tape of one rollout and the reverse step's scratch.
struct Worker {
    work: PolicyWork,
    tapes: Vec<PolicyTape>,
    qdd: Vec<f64>,
    /// every evaluated step's acceleration, row-major (for the acceleration penalty)
    qdd_taped: Vec<f64>,
    q: Vec<f64>,
    qd: Vec<f64>,
    lam_q: Vec<f64>,
    lam_qd: Vec<f64>,
    q_bar: Vec<f64>,
    qd_bar: Vec<f64>,
    a_bar: Vec<f64>,
    grad_scratch: PolicyGradScratch,
    kin: Data,
    jf: DMatrix<f64>,
}

/// Sum of the loss terms of a whole evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossValue {
    /// The loss (eq. 4 with eq. 9).
    pub loss: f64,
    /// The training imitation error Delta (eq. 12), metres.
    pub delta: f64,
}

/// Demonstrations, a policy and every buffer the loss and its gradient need.
pub struct TrainingBatch {
    policy: Policy,
    layout: ParameterLayout,
    demos: Vec<Demo>,
    order: Vec<usize>,
    frames: Vec<FrameId>,
    lam: f64,
    accel_weight: f64,
    total_steps: usize,
    workers: Vec<Mutex<Worker>>,
    results: Vec<Mutex<DemoResult>>,
    total: Vec<f64>,
}

impl TrainingBatch {
    /// A batch for `policy` (its structure, normalisation and hand PCA; the parameters come
    /// with each [`TrainingBatch::evaluate`]). `demos_q[i]` holds demonstration i's positions
    /// row-major, (T_i + 1) x n with T_i >= 1; `features[i]` its n_p features; `frames` the fk
    /// frames of the loss; `threads` >= 1 workers.
    pub fn new(
        policy: Policy,
        demos_q: &[&[f64]],
        features: &[&[f64]],
        lam: f64,
        initial_velocity: InitialVelocity,
        frames: &[&str],
        threads: usize,
    ) -> Result<Self, TrainError> {
        let bad = |m: String| Err(TrainError::Input(m));
        let (n, np) = (policy.dof(), policy.n_features());
        let dt = policy.file.dt;
        if policy.precision() != crate::policy::Precision::F64 {
            return bad("the training engine is float64: load the policy in float64".into());
        }
        if demos_q.is_empty() {
            return bad("the batch has no demonstrations".into());
        }
        if features.len() != demos_q.len() {
            return bad(format!(
                "{} demonstrations but {} feature vectors",
                demos_q.len(),
                features.len()
            ));
        }
        if !(lam.is_finite() && lam >= 0.0) {
            return bad(format!("lam must be a finite number >= 0, got {lam}"));
        }
        if threads == 0 {
            return bad("threads must be >= 1".into());
        }
        if frames.is_empty() {
            return bad("the loss needs at least one fk frame".into());
        }
        let model = policy.model().clone();
        let frame_ids = frames
            .iter()
            .map(|f| {
                model.frame_id(f).ok_or_else(|| {
                    TrainError::Input(format!("fk frame {f:?} is not a link of the robot"))
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let mut kin = Data::new(&model);
        let mut demos = Vec::with_capacity(demos_q.len());
        for (i, (&q, &p)) in demos_q.iter().zip(features).enumerate() {
            if q.len() % n != 0 || q.len() / n < 2 {
                return bad(format!(
                    "demonstration {i}: q has {} values, expected (T + 1) x {n} with T >= 1",
                    q.len()
                ));
            }
            if let Some(j) = q.iter().position(|v| !v.is_finite()) {
                return bad(format!(
                    "demonstration {i}: q[{}, {}] is {} (not finite)",
                    j / n,
                    model.joint_names[j % n],
                    q[j]
                ));
            }
            if p.len() != np {
                return bad(format!(
                    "demonstration {i}: {} features, the policy takes {np}",
                    p.len()
                ));
            }
            if let Some(j) = p.iter().position(|v| !v.is_finite()) {
                return bad(format!(
                    "demonstration {i}: feature {:?} is {} (not finite)",
                    policy.file.feature_names[j], p[j]
                ));
            }
            let steps = q.len() / n - 1;
            let qd0 = match initial_velocity {
                InitialVelocity::Difference => (0..n).map(|j| (q[n + j] - q[j]) / dt).collect(),
                InitialVelocity::Zero => vec![0.0; n],
            };
            let mut fk = Vec::with_capacity((steps + 1) * 3 * frame_ids.len());
            for t in 0..=steps {
                forward_kinematics(&model, &mut kin, &q[t * n..(t + 1) * n])
                    .map_err(|e| TrainError::Input(e.to_string()))?;
                for f in &frame_ids {
                    fk.extend(kin.pos[f.0].iter());
                }
            }
            demos.push(Demo {
                steps,
                q: q.to_vec(),
                qd0,
                p: p.to_vec(),
                fk,
            });
        }
        let mut order: Vec<usize> = (0..demos.len()).collect();
        order.sort_by_key(|&i| (std::cmp::Reverse(demos[i].steps), i));
        let t_max = demos[order[0]].steps;
        let layout = ParameterLayout::of(&policy);
        let workers = (0..threads.min(demos.len()))
            .map(|_| {
                Ok(Mutex::new(Worker {
                    work: policy.work(),
                    // one per evaluated step: T - 1 for explicit Euler (qd_T is never used),
                    // T for semi-implicit Euler (q_T needs qd_T)
                    tapes: (0..t_max).map(|_| policy.tape()).collect(),
                    qdd: vec![0.0; n],
                    qdd_taped: vec![0.0; t_max * n],
                    q: vec![0.0; (t_max + 1) * n],
                    qd: vec![0.0; (t_max + 1) * n],
                    lam_q: vec![0.0; n],
                    lam_qd: vec![0.0; n],
                    q_bar: vec![0.0; n],
                    qd_bar: vec![0.0; n],
                    a_bar: vec![0.0; n],
                    grad_scratch: policy.grad_scratch_for(t_max).map_err(TrainError::Input)?,
                    kin: Data::new(&model),
                    jf: DMatrix::zeros(3, n),
                }))
            })
            .collect::<Result<Vec<_>, TrainError>>()?;
        let results = demos
            .iter()
            .map(|_| {
                Mutex::new(DemoResult {
                    grad: vec![0.0; layout.len],
                    sq_q: 0.0,
                    sq_fk: 0.0,
                    sq_qdd: 0.0,
                    error: None,
                })
            })
            .collect();
        let total_steps = demos.iter().map(|d| d.steps).sum();
        Ok(TrainingBatch {
            total: vec![0.0; layout.len],
            policy,
            layout,
            demos,
            order,
            frames: frame_ids,
            lam,
            accel_weight: 0.0,
            total_steps,
            workers,
            results,
        })
    }

    /// The same batch with the acceleration penalty's weight `mu` (>= 0, finite; 0: off):
    /// the loss gains `mu / (2 S) sum |qdd_t|^2` over every step the policy is evaluated at.
    pub fn with_acceleration_penalty(mut self, mu: f64) -> Result<Self, TrainError> {
        self.accel_weight = acceleration_weight(mu)?;
        Ok(self)
    }

    /// The acceleration penalty's weight (0: off).
    pub fn acceleration_penalty(&self) -> f64 {
        self.accel_weight
    }

    /// The policy (its parameters are those of the last evaluation).
    pub fn policy(&self) -> &Policy {
        &self.policy
    }

    /// The parameter layout (network slices of the flat vectors).
    pub fn layout(&self) -> &ParameterLayout {
        &self.layout
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        self.layout.len
    }

    /// `(name, shape)` of every parameter tensor, in flat-vector order: the file's tensor
    /// names (`h_task.layers.0.weight`, ...), torch shapes.
    pub fn parameter_names(&self) -> Vec<(String, Vec<usize>)> {
        let mut out = Vec::new();
        for &which in self.policy.networks() {
            let name = which.name();
            for (i, l) in self.policy.net(which).layers.iter().enumerate() {
                out.push((
                    format!("{name}.layers.{i}.weight"),
                    vec![l.outputs, l.inputs],
                ));
                out.push((format!("{name}.layers.{i}.bias"), vec![l.outputs]));
            }
        }
        out
    }

    /// The policy's current parameters as one flat vector (torch layout, flat-vector order).
    pub fn parameters(&self, out: &mut [f64]) {
        let mut off = 0;
        for &which in self.policy.networks() {
            for l in &self.policy.net(which).layers {
                let wl = l.inputs * l.outputs;
                l.weight_torch(&mut out[off..off + wl]);
                off += wl;
                out[off..off + l.bias.len()].copy_from_slice(&l.bias);
                off += l.bias.len();
            }
        }
    }

    /// Total number of rollout steps `S = sum_i T_i`.
    pub fn total_steps(&self) -> usize {
        self.total_steps
    }

    /// Number of demonstrations.
    pub fn len(&self) -> usize {
        self.demos.len()
    }

    /// Whether the batch is empty (never: construction refuses that).
    pub fn is_empty(&self) -> bool {
        self.demos.is_empty()
    }

    fn set_parameters(&mut self, params: &[f64]) {
        self.policy.set_parameters(params);
    }

    /// Loss, Delta and the gradient (into `grad`, torch layout, flat-vector order) at the
    /// parameters `params` (the same layout). Deterministic for any thread count.
    pub fn evaluate(&mut self, params: &[f64], grad: &mut [f64]) -> Result<LossValue, TrainError> {
        let len = self.layout.len;
        if params.len() != len || grad.len() != len {
            return Err(TrainError::Input(format!(
                "parameters and gradient must have {len} values, got {} and {}",
                params.len(),
                grad.len()
            )));
        }
        if let Some(i) = params.iter().position(|v| !v.is_finite()) {
            return Err(TrainError::Input(format!(
                "parameter {i} is {} (not finite)",
                params[i]
            )));
        }
        self.set_parameters(params);
        let next = AtomicUsize::new(0);
        let this = &*self;
        let work = |worker: &Mutex<Worker>| {
            let mut w = worker.lock().unwrap_or_else(|e| e.into_inner());
            loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= this.order.len() {
                    break;
                }
                let demo = this.order[i];
                let mut r = this.results[demo].lock().unwrap_or_else(|e| e.into_inner());
                this.run_demo(&mut w, demo, &mut r);
            }
        };
        if self.workers.len() == 1 {
            work(&self.workers[0]);
        } else {
            std::thread::scope(|s| {
                for worker in &this.workers {
                    s.spawn(|| work(worker));
                }
            });
        }
        let (mut sq_q, mut sq_fk, mut sq_qdd) = (0.0, 0.0, 0.0);
        self.total.fill(0.0);
        for (i, r) in self.results.iter().enumerate() {
            let r = r.lock().unwrap_or_else(|e| e.into_inner());
            if let Some((step, source)) = r.error {
                return Err(TrainError::Diverged {
                    demo: i,
                    step,
                    source,
                });
            }
            sq_q += r.sq_q;
            sq_fk += r.sq_fk;
            sq_qdd += r.sq_qdd;
            for (t, g) in self.total.iter_mut().zip(&r.grad) {
                *t += g;
            }
        }
        for &which in self.policy.networks() {
            let range = self.layout.range(which);
            gradient_to_torch_layout(
                self.policy.net(which),
                &self.total[range.clone()],
                &mut grad[range],
            );
        }
        let s = self.total_steps as f64;
        let penalty = if self.accel_weight > 0.0 {
            self.accel_weight * sq_qdd
        } else {
            0.0
        };
        Ok(LossValue {
            loss: (self.lam * sq_q + sq_fk + penalty) / (2.0 * s),
            delta: (sq_fk / s).sqrt(),
        })
    }

    /// One demonstration: rollout with tape, loss, reverse sweep.
    fn run_demo(&self, w: &mut Worker, demo: usize, r: &mut DemoResult) {
        let d = &self.demos[demo];
        let policy = &self.policy;
        let model = policy.model();
        let (n, steps) = (policy.dof(), d.steps);
        let dt = policy.file.dt;
        r.grad.fill(0.0);
        r.sq_q = 0.0;
        r.sq_fk = 0.0;
        r.sq_qdd = 0.0;
        r.error = None;
        let penalised = self.accel_weight > 0.0;
        w.q[..n].copy_from_slice(&d.q[..n]);
        w.qd[..n].copy_from_slice(&d.qd0);
        // Forward, explicit Euler (the spec's): q_{t+1} = q_t + qd_t dt; qd_{t+1} = qd_t + qdd_t dt,
        // needed up to t + 1 = T - 1. Semi-implicit Euler: qd_{t+1} = qd_t + qdd_t dt, then
        // q_{t+1} = q_t + qd_{t+1} dt, for every t < T.
        let semi = policy.file.integrator == Integrator::SemiImplicitEuler;
        for t in 0..steps {
            if !semi {
                let (done, next) = w.q.split_at_mut((t + 1) * n);
                for j in 0..n {
                    next[j] = done[t * n + j] + w.qd[t * n + j] * dt;
                }
            }
            if semi || t + 1 < steps {
                let tape = &mut w.tapes[t];
                let (q, qd) = (&w.q[t * n..(t + 1) * n], &w.qd[t * n..(t + 1) * n]);
                if let Err(e) = policy.evaluate(&mut w.work, tape, &mut w.qdd, q, qd, &d.p) {
                    r.error = Some((t, e));
                    return;
                }
                if !tape.chain.is_empty() {
                    // the palm chain's state for the reverse step (task-space kinds only)
                    policy.palm_chain.record(&w.work.kin, &mut tape.chain);
                }
                let (done, next) = w.qd.split_at_mut((t + 1) * n);
                for j in 0..n {
                    next[j] = done[t * n + j] + w.qdd[j] * dt;
                }
                if penalised {
                    w.qdd_taped[t * n..(t + 1) * n].copy_from_slice(&w.qdd);
                    r.sq_qdd += w.qdd.iter().map(|a| a * a).sum::<f64>();
                }
            }
            if semi {
                let (done, next) = w.q.split_at_mut((t + 1) * n);
                for j in 0..n {
                    next[j] = done[t * n + j] + w.qd[(t + 1) * n + j] * dt;
                }
            }
        }
        // Reverse: the loss at q_t, then back through step t - 1.
        let s = self.total_steps as f64;
        let nf = self.frames.len();
        w.lam_q.fill(0.0);
        w.lam_qd.fill(0.0);
        for t in (1..=steps).rev() {
            let q = &w.q[t * n..(t + 1) * n];
            let target = &d.q[t * n..(t + 1) * n];
            for j in 0..n {
                let e = q[j] - target[j];
                r.sq_q += e * e;
                w.lam_q[j] += self.lam * e / s;
            }
            forward_kinematics(model, &mut w.kin, q).expect("sizes checked");
            for (fi, f) in self.frames.iter().enumerate() {
                let pos = w.kin.pos[f.0];
                let tgt = &d.fk[(t * nf + fi) * 3..(t * nf + fi) * 3 + 3];
                let res = [pos[0] - tgt[0], pos[1] - tgt[1], pos[2] - tgt[2]];
                r.sq_fk += res[0] * res[0] + res[1] * res[1] + res[2] * res[2];
                point_jacobian(model, &w.kin, *f, &mut w.jf).expect("sizes checked");
                for j in 0..n {
                    let jt = w.jf[(0, j)] * res[0] + w.jf[(1, j)] * res[1] + w.jf[(2, j)] * res[2];
                    w.lam_q[j] += jt / s;
                }
            }
            // semi-implicit: q_t = q_{t-1} + qd_t dt, so qd_t's adjoint takes dt lam_q first, and
            // qd_t = qd_{t-1} + f_{t-1} dt then goes back as below (lam_qd untouched by dt lam_q)
            if semi {
                for j in 0..n {
                    w.lam_qd[j] += dt * w.lam_q[j];
                }
            }
            // explicit: q_t = q_{t-1} + qd_{t-1} dt, qd_t = qd_{t-1} + f_{t-1} dt (f evaluated
            // iff t < T)
            if semi || t < steps {
                for j in 0..n {
                    w.a_bar[j] = dt * w.lam_qd[j];
                }
                if penalised {
                    let taped = &w.qdd_taped[(t - 1) * n..t * n];
                    for j in 0..n {
                        w.a_bar[j] += self.accel_weight * taped[j] / s;
                    }
                }
                let (q0, qd0) = (&w.q[(t - 1) * n..t * n], &w.qd[(t - 1) * n..t * n]);
                policy.acceleration_backward(
                    &w.tapes[t - 1],
                    q0,
                    qd0,
                    &w.a_bar,
                    &self.layout,
                    &mut r.grad,
                    &mut w.q_bar,
                    &mut w.qd_bar,
                    &mut w.grad_scratch,
                );
                for j in 0..n {
                    let lq = w.lam_q[j];
                    w.lam_qd[j] += if semi { 0.0 } else { dt * lq } + w.qd_bar[j];
                    w.lam_q[j] = lq + w.q_bar[j];
                }
            } else {
                for j in 0..n {
                    w.lam_qd[j] += dt * w.lam_q[j];
                }
            }
        }
        policy.flush_gradient(&self.layout, &mut r.grad, &mut w.grad_scratch);
    }
}
