//! The training engine of EEF-GF ([`crate::eef_gf`]): the multi-step imitation loss of a
//! batch of demonstrations and its exact gradient with respect to the network's parameters,
//! by back-propagation through time through the rollout: Algorithm 2, the fabric (its reverse
//! mode, [`crate::fabric::grad`]), the summed targets and the network. The same loss as every
//! policy ([`crate::training`], eqs. 4 and 9), the same layout of the work (one demonstration
//! at a time per worker, longest first, per-demonstration gradient slots summed in the batch's
//! order: the same bits for any number of threads).
//!
//! Forward, per demonstration: `q_0`, `qd_0` by the initial-velocity rule, `q_{-1} = q_0 - qd_0
//! dt`, `c_{-1}` at `q_0`; for `t < T - 1` the network at `u_t` (its activations kept), the
//! targets `c_t` (kept), the fabric's `qdd_t`; Euler steps. Reverse, `t = T .. 1`: the loss's
//! adjoint at `q_t`; then through step `k = t - 1`: the fabric is evaluated again at
//! `(q_k, qd_k, c_k)` (recomputed, not stored) and reversed to its links, giving the adjoints
//! of `q_k`, `qd_k` and `c_k`; the summed targets' adjoint `lam_c` (the same for every `c_j`,
//! `j >= k`, through the sums) times `out_scale` is the network's output adjoint at step `k`;
//! the network's input adjoint goes to `pose(q_k)` (into the fabric's link adjoints, before its
//! kinematic sweep is reversed once), to the hand joints of `q_k`, and to `pose(q_{k-1})` and
//! the hand of `q_{k-1}` (held until step `k - 1` is reversed; `q_{-1}` is data).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

use nalgebra::DMatrix;

use crate::data::Data;
use crate::eef_gf::{EefGf, POSE};
use crate::error::EvalError;
use crate::fabric::{FabricData, FabricGrad};
use crate::jacobian::point_jacobian;
use crate::kinematics::forward_kinematics;
use crate::mlp::MlpRecord;
use crate::mlp_grad::{gradient_to_torch_layout, MlpGradScratch};
use crate::model::FrameId;
use crate::training::{acceleration_weight, InitialVelocity, LossValue, TrainError};

struct Demo {
    steps: usize,
    q: Vec<f64>,
    qd0: Vec<f64>,
    p: Vec<f64>,
    fk: Vec<f64>,
}

struct DemoResult {
    grad: Vec<f64>,
    sq_q: f64,
    sq_fk: f64,
    /// `sum_t |qdd_t|^2` (only where the acceleration penalty is on)
    sq_qdd: f64,
    error: Option<(usize, EvalError)>,
}

/// One worker's buffers.
struct Worker {
    fd: FabricData,
    fg: FabricGrad,
    kin: Data,
    jf: DMatrix<f64>,
    /// Per evaluated step: the network's activations, and the summed targets `c_t`.
    recs: Vec<MlpRecord>,
    carry: Vec<f64>,
    active: Vec<usize>,
    u: Vec<f64>,
    prev: Vec<f64>,
    q: Vec<f64>,
    qd: Vec<f64>,
    /// every evaluated step's acceleration, row-major (for the acceleration penalty)
    qdd_taped: Vec<f64>,
    lam_q: Vec<f64>,
    lam_qd: Vec<f64>,
    lam_c: Vec<f64>,
    out_bar: Vec<f64>,
    u_bar: Vec<f64>,
    pend_pose: [f64; POSE],
    pend_hand: Vec<f64>,
    a_bar: Vec<f64>,
    q_bar: Vec<f64>,
    qd_bar: Vec<f64>,
    palm_bar: Vec<f64>,
    hand_bar: Vec<f64>,
    ns: MlpGradScratch,
}

/// Demonstrations, an EEF-GF policy and every buffer its loss and gradient need.
pub struct EefGfBatch {
    policy: EefGf,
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

impl EefGfBatch {
    /// A batch for `policy` (the arguments as [`crate::TrainingBatch::new`]'s).
    pub fn new(
        policy: EefGf,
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
        let (nc, nh) = (policy.n_targets(), policy.n_targets() - 7);
        let net = &policy.file.net;
        let evals = t_max.saturating_sub(1);
        let workers = (0..threads.min(demos.len()))
            .map(|_| {
                Mutex::new(Worker {
                    fd: policy.fabric.data(),
                    fg: policy.fabric.grad_scratch(),
                    kin: Data::new(&model),
                    jf: DMatrix::zeros(3, n),
                    recs: (0..evals).map(|_| net.record(false)).collect(),
                    carry: vec![0.0; (evals + 1) * nc],
                    active: vec![0; net.widest()],
                    u: vec![0.0; net.inputs()],
                    prev: vec![0.0; n],
                    q: vec![0.0; (t_max + 1) * n],
                    qd: vec![0.0; (t_max + 1) * n],
                    qdd_taped: vec![0.0; t_max * n],
                    lam_q: vec![0.0; n],
                    lam_qd: vec![0.0; n],
                    lam_c: vec![0.0; nc],
                    out_bar: vec![0.0; nc],
                    u_bar: vec![0.0; 2 * POSE + 2 * nh],
                    pend_pose: [0.0; POSE],
                    pend_hand: vec![0.0; nh],
                    a_bar: vec![0.0; n],
                    q_bar: vec![0.0; n],
                    qd_bar: vec![0.0; n],
                    palm_bar: vec![0.0; 7],
                    hand_bar: vec![0.0; nh],
                    ns: net.grad_scratch_batched(evals),
                })
            })
            .collect();
        let len = policy.parameter_count();
        let results = demos
            .iter()
            .map(|_| {
                Mutex::new(DemoResult {
                    grad: vec![0.0; len],
                    sq_q: 0.0,
                    sq_fk: 0.0,
                    sq_qdd: 0.0,
                    error: None,
                })
            })
            .collect();
        let total_steps = demos.iter().map(|d| d.steps).sum();
        Ok(EefGfBatch {
            total: vec![0.0; len],
            policy,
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

    /// The same batch with the acceleration penalty's weight `mu` (>= 0, finite; 0: off), as
    /// [`crate::TrainingBatch::with_acceleration_penalty`]: the loss gains
    /// `mu / (2 S) sum |qdd_t|^2` over every step the fabric is evaluated at.
    pub fn with_acceleration_penalty(mut self, mu: f64) -> Result<Self, TrainError> {
        self.accel_weight = acceleration_weight(mu)?;
        Ok(self)
    }

    /// The policy (its parameters are those of the last evaluation).
    pub fn policy(&self) -> &EefGf {
        &self.policy
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        self.policy.parameter_count()
    }

    /// `(name, shape)` of every parameter tensor, in flat-vector order.
    pub fn parameter_names(&self) -> Vec<(String, Vec<usize>)> {
        self.policy.parameter_names()
    }

    /// The policy's current parameters (flat, torch layout).
    pub fn parameters(&self, out: &mut [f64]) {
        self.policy.parameters(out)
    }

    /// `S = sum_i T_i`.
    pub fn total_steps(&self) -> usize {
        self.total_steps
    }

    /// Number of demonstrations.
    pub fn len(&self) -> usize {
        self.demos.len()
    }

    /// Whether the batch is empty (never).
    pub fn is_empty(&self) -> bool {
        self.demos.is_empty()
    }

    fn check_params(&self, params: &[f64]) -> Result<(), TrainError> {
        let len = self.parameter_count();
        if params.len() != len {
            return Err(TrainError::Input(format!(
                "parameters must have {len} values, got {}",
                params.len()
            )));
        }
        if let Some(i) = params.iter().position(|v| !v.is_finite()) {
            return Err(TrainError::Input(format!(
                "parameter {i} is {} (not finite)",
                params[i]
            )));
        }
        Ok(())
    }

    /// Loss, Delta and the gradient (torch layout) at `params`. Deterministic for any thread
    /// count.
    pub fn evaluate(&mut self, params: &[f64], grad: &mut [f64]) -> Result<LossValue, TrainError> {
        self.check_params(params)?;
        if grad.len() != params.len() {
            return Err(TrainError::Input(format!(
                "the gradient must have {} values, got {}",
                params.len(),
                grad.len()
            )));
        }
        self.policy.set_parameters(params);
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
        gradient_to_torch_layout(&self.policy.file.net, &self.total, grad);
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

    /// The rollouts of the engine's forward pass at `params` (each `(T_i + 1) x n`, row-major,
    /// in input order): what the loss is computed on.
    pub fn rollouts(&mut self, params: &[f64]) -> Result<Vec<Vec<f64>>, TrainError> {
        self.check_params(params)?;
        self.policy.set_parameters(params);
        let n = self.policy.dof();
        let mut w = self.workers[0].lock().unwrap_or_else(|e| e.into_inner());
        let mut out = Vec::with_capacity(self.demos.len());
        for i in 0..self.demos.len() {
            if let Err((step, source)) = self.forward(&mut w, i) {
                return Err(TrainError::Diverged {
                    demo: i,
                    step,
                    source,
                });
            }
            out.push(w.q[..(self.demos[i].steps + 1) * n].to_vec());
        }
        Ok(out)
    }

    /// The forward rollout of demonstration `demo` into the worker's buffers.
    fn forward(&self, w: &mut Worker, demo: usize) -> Result<(), (usize, EvalError)> {
        let d = &self.demos[demo];
        let pol = &self.policy;
        let (n, nc, dt) = (pol.dof(), pol.n_targets(), pol.file.dt);
        let net = &pol.file.net;
        w.q[..n].copy_from_slice(&d.q[..n]);
        w.qd[..n].copy_from_slice(&d.qd0);
        for j in 0..n {
            w.prev[j] = d.q[j] - d.qd0[j] * dt;
        }
        let Worker {
            fd,
            kin,
            recs,
            carry,
            active,
            u,
            prev,
            q: wq,
            qd: wqd,
            qdd_taped,
            ..
        } = w;
        pol.initial_targets(kin, &d.q[..n], &mut carry[..nc]);
        for t in 0..d.steps {
            let (done, next) = wq.split_at_mut((t + 1) * n);
            for j in 0..n {
                next[j] = done[t * n + j] + wqd[t * n + j] * dt;
            }
            if t + 1 < d.steps {
                let (q, qd) = (&wq[t * n..(t + 1) * n], &wqd[t * n..(t + 1) * n]);
                pol.inputs(kin, prev, q, &d.p, u);
                net.forward_record(u, &mut recs[t], active);
                // c_t = c_{t-1} + scale * offsets (c_{-1} in slot 0, c_t in slot t + 1)
                let (before, after) = carry.split_at_mut((t + 1) * nc);
                let (c_prev, c) = (&before[t * nc..], &mut after[..nc]);
                for k in 0..nc {
                    c[k] = c_prev[k] + pol.file.out_scale[k] * recs[t].output()[k];
                }
                let (palm, hand) = c.split_at(7);
                pol.fabric
                    .acceleration(fd, q, qd, palm, Some(hand))
                    .map_err(|e| (t, e))?;
                prev.copy_from_slice(q);
                let (done, next) = wqd.split_at_mut((t + 1) * n);
                for j in 0..n {
                    next[j] = done[t * n + j] + fd.qdd[j] * dt;
                }
                qdd_taped[t * n..(t + 1) * n].copy_from_slice(&fd.qdd);
            }
        }
        Ok(())
    }

    /// One demonstration: rollout with tape, loss, reverse sweep.
    fn run_demo(&self, w: &mut Worker, demo: usize, r: &mut DemoResult) {
        r.grad.fill(0.0);
        r.sq_q = 0.0;
        r.sq_fk = 0.0;
        r.sq_qdd = 0.0;
        r.error = None;
        if let Err(e) = self.forward(w, demo) {
            r.error = Some(e);
            return;
        }
        let d = &self.demos[demo];
        let pol = &self.policy;
        let model = pol.model();
        let (n, nc, steps, dt) = (pol.dof(), pol.n_targets(), d.steps, pol.file.dt);
        let penalised = self.accel_weight > 0.0;
        if penalised {
            // the accelerations of steps 0 .. T - 2 (the last state's is never evaluated)
            let evaluated = steps.saturating_sub(1) * n;
            r.sq_qdd = w.qdd_taped[..evaluated].iter().map(|a| a * a).sum();
        }
        let nh = nc - 7;
        let net = &pol.file.net;
        let palm = pol.palm.0;
        let s = self.total_steps as f64;
        let nf = self.frames.len();
        w.lam_q.fill(0.0);
        w.lam_qd.fill(0.0);
        w.lam_c.fill(0.0);
        w.pend_pose = [0.0; POSE];
        w.pend_hand.fill(0.0);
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
            if t == steps {
                // q_T = q_{T-1} + qd_{T-1} dt (no acceleration evaluated at T - 1)
                for j in 0..n {
                    w.lam_qd[j] += dt * w.lam_q[j];
                }
                continue;
            }
            let k = t - 1;
            for j in 0..n {
                w.a_bar[j] = dt * w.lam_qd[j];
            }
            if penalised {
                let taped = &w.qdd_taped[k * n..(k + 1) * n];
                for j in 0..n {
                    w.a_bar[j] += self.accel_weight * taped[j] / s;
                }
            }
            let Worker {
                fd,
                fg,
                recs,
                carry,
                q: wq,
                qd: wqd,
                lam_q,
                lam_qd,
                lam_c,
                out_bar,
                u_bar,
                pend_pose,
                pend_hand,
                a_bar,
                q_bar,
                qd_bar,
                palm_bar,
                hand_bar,
                ns,
                ..
            } = w;
            let (qk, qdk) = (&wq[k * n..(k + 1) * n], &wqd[k * n..(k + 1) * n]);
            let c = &carry[(k + 1) * nc..(k + 2) * nc];
            let (cp, ch) = c.split_at(7);
            // the fabric at step k, recomputed, reversed to its links
            pol.fabric
                .acceleration(fd, qk, qdk, cp, Some(ch))
                .expect("the forward pass evaluated this state");
            pol.fabric
                .backward_links(
                    fd, fg, qk, qdk, cp, a_bar, q_bar, qd_bar, palm_bar, hand_bar,
                )
                .expect("sizes checked");
            // c_k = c_{k-1} + scale * offsets_k: the targets' adjoint, the network's output's
            for j in 0..7 {
                lam_c[j] += palm_bar[j];
            }
            for j in 0..nh {
                lam_c[7 + j] += hand_bar[j];
            }
            for j in 0..nc {
                out_bar[j] = lam_c[j] * pol.file.out_scale[j];
            }
            net.backward(&recs[k], out_bar, &mut r.grad, u_bar, ns);
            // pose(q_k) and the pending pose(q_k) of step k + 1 into the fabric's links
            let kb = &mut fg.kb;
            for a in 0..3 {
                kb.pos[palm][a] += u_bar[POSE + a] + pend_pose[a];
                kb.rot[palm][(a, 0)] += u_bar[POSE + 3 + a] + pend_pose[3 + a];
                kb.rot[palm][(a, 2)] += u_bar[POSE + 6 + a] + pend_pose[6 + a];
            }
            pol.fabric.backward_sweep(fd, fg, qk, qdk, q_bar, qd_bar);
            let h = 2 * POSE;
            for (j, &i) in pol.hand_idx.iter().enumerate() {
                q_bar[i] += u_bar[h + nh + j] + pend_hand[j];
            }
            // pose(q_{k-1}) and the hand of q_{k-1}: held for step k - 1 (q_{-1} is data)
            if k > 0 {
                pend_pose.copy_from_slice(&u_bar[..POSE]);
                pend_hand.copy_from_slice(&u_bar[h..h + nh]);
            }
            for j in 0..n {
                let lq = lam_q[j];
                lam_qd[j] += dt * lq + qd_bar[j];
                lam_q[j] = lq + q_bar[j];
            }
        }
        net.flush_gradient(&mut r.grad, &mut w.ns);
    }
}
