//! The policy runtime: Algorithm 1 (the NGF acceleration, complete form) and the baselines
//! that share the file format, over an immutable [`Policy`] and a preallocated [`PolicyData`].
//!
//! Spaces (spec "Spaces"): the task space `x1 = [x_palm(q); E^T (q_h - mu_h)]` (d1 = 3 + k) and
//! the configuration space `x2 = q`. Every step below writes into buffers sized at
//! construction; the combined metric is factorised once ([`crate::dense::cholesky`], rows
//! padded to whole vectors) and solved for the geometric and the potential right-hand sides
//! together. `J1` is sparse: its palm rows touch the palm's joints, its eigenspace rows the
//! hand's, and the pullback only visits its non-zero entries and chunks.
//!
//! An evaluation's buffers come in two parts: a [`PolicyWork`] (scratch nobody reads later)
//! and a [`PolicyTape`] (the intermediates the training engine's reverse mode reads, see
//! [`crate::policy_grad`]). The runtime keeps one of each in a [`PolicyData`]; the engine
//! keeps one work and a tape per rollout step, so a step writes only what it must keep.

use nalgebra::DMatrix;

use crate::data::Data;
use crate::dense;
use crate::error::{EvalError, PolicyError};
use crate::jacobian::point_jacobian;
use crate::kernels::padded;
use crate::kinematics::{check_len, forward_velocities_to};
use crate::kinematics_grad::PointChain;
use crate::lanes::Real;
use crate::metric::{metric_from_raw, softplus};
use crate::mlp::{Mlp, MlpRecord};
use crate::model::{FrameId, Model};
use crate::policy_file::{read_policy, Input, Network, PolicyFile, PolicyKind};

/// A loaded, validated policy bound to a robot model.
#[derive(Debug, Clone)]
pub struct Policy {
    /// The validated file (kind, names, dt, networks, metadata).
    pub file: PolicyFile,
    pub(crate) model: Model,
    pub(crate) palm: FrameId,
    pub(crate) hand_idx: Vec<usize>,
    pub(crate) n: usize,
    pub(crate) np: usize,
    pub(crate) k: usize,
    pub(crate) d1: usize,
    /// The joints that move the palm (task-space kinds; empty for nn).
    pub(crate) palm_chain: PointChain,
    /// Per row of J1, the columns `[c0, c1)` (whole 8-wide chunks) that hold its non-zero
    /// entries: the palm rows' joints, the hand's for the eigenspace rows.
    pub(crate) j1_chunks: Vec<(usize, usize)>,
    /// The networks the runtime evaluates, in [`PolicyKind::networks`] order (network `x` at
    /// `x.slot()`; copies of the file's, with the features as each one's cached tail, and
    /// float32 copies where asked for).
    pub(crate) nets: Vec<Mlp>,
    pub(crate) precision: Precision,
    /// Changes with the networks' parameters: a workspace's feature cache is valid only for
    /// the generation (and the policy) it was filled for.
    pub(crate) generation: u64,
}

/// The element type of the networks' arithmetic. The file stays float64, and so do the
/// kinematics, the metrics, the factorisation and the solves; `F32` runs the networks on
/// float32 copies of their weights (half the memory traffic).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    /// The spec's float64 everywhere (the default).
    F64,
    /// Networks in float32.
    F32,
}

impl Precision {
    /// `"float64"` or `"float32"`.
    pub fn as_str(self) -> &'static str {
        match self {
            Precision::F64 => "float64",
            Precision::F32 => "float32",
        }
    }
}

/// Scratch of one evaluation that nothing reads afterwards. Matrices marked "padded" are
/// row-major with rows of [`padded`]`(columns)` (zero padding).
pub struct PolicyWork {
    pub(crate) kin: Data,
    pub(crate) jpalm: DMatrix<f64>,
    pub(crate) x1: Vec<f64>,
    pub(crate) u_task: Vec<f64>,
    pub(crate) u_task_vel: Vec<f64>,
    pub(crate) u_config: Vec<f64>,
    pub(crate) u_config_vel: Vec<f64>,
    /// J1, padded d1 x n.
    pub(crate) j1: Vec<f64>,
    /// M2, padded n x n.
    pub(crate) m2: Vec<f64>,
    /// M1 J1, padded d1 x n.
    pub(crate) m1j1: Vec<f64>,
    /// The configuration-space acceleration (padded to a whole vector).
    pub(crate) a2: Vec<f64>,
    /// NGF: the geometry's task acceleration `pi1 + Jd1 qd`.
    pub(crate) v: Vec<f64>,
    /// Mt, padded n x n (its upper triangle and the chunks that hold it).
    pub(crate) mt: Vec<f64>,
    /// `ft`, `ft_f` (padded), then, solved in place, the solutions.
    pub(crate) f: [Vec<f64>; 2],
    pub(crate) x: [Vec<f64>; 2],
    pub(crate) nn: NetScratch,
}

/// The networks' part of a [`PolicyWork`].
pub(crate) struct NetScratch {
    /// The kernels' index buffer.
    pub(crate) active: Vec<usize>,
    /// Float32 records of the networks (float32 policies only).
    pub(crate) nets32: Vec<MlpRecord<f32>>,
    /// Per network, its first layer's partial sum over the bias and the features (f64 or
    /// f32, as the policy's precision), valid where `cache_ok`.
    pub(crate) cache: Vec<Vec<f64>>,
    pub(crate) cache32: Vec<Vec<f32>>,
    pub(crate) cache_ok: Vec<bool>,
    /// The features, policy and generation the caches are for.
    pub(crate) p_key: Vec<f64>,
    pub(crate) p_owner: Option<(usize, u64)>,
}

/// The intermediates of one evaluation that its reverse mode reads.
pub struct PolicyTape {
    /// Per network (kind order): activations (and, for `h_task`, the norm gradient's vectors).
    pub(crate) nets: Vec<MlpRecord>,
    /// [`PointChain::record`] of the palm's path: filled by the training engine after an
    /// evaluation (from the work's kinematics), not by the runtime tick, which never reads it.
    pub(crate) chain: Vec<nalgebra::Vector3<f64>>,
    pub(crate) xd1: Vec<f64>,
    pub(crate) jd1: Vec<f64>,
    /// J1, row-major d1 x n.
    pub(crate) j1: Vec<f64>,
    /// NGF: `g + Jd1 qd` (the potential's task acceleration); RMP: `a1 + Jd1 qd`.
    pub(crate) grad: Vec<f64>,
    /// L1^T and M1, padded d1 x d1 ([`crate::metric::metric_from_raw`]).
    pub(crate) l1: Vec<f64>,
    pub(crate) m1: Vec<f64>,
    /// L2^T, padded n x n.
    pub(crate) l2: Vec<f64>,
    pub(crate) w: Vec<f64>,
    pub(crate) wf: Vec<f64>,
    /// The Cholesky factor of Mt ([`crate::dense::cholesky`]): its strictly lower part
    /// row-major (padded n x n), ...
    pub(crate) mt: Vec<f64>,
    /// ... the same as `L^T` row-major (padded n x n), ...
    pub(crate) mt_t: Vec<f64>,
    /// ... and the reciprocals of its diagonal.
    pub(crate) mt_inv: Vec<f64>,
    /// The two right-hand sides [ft | ft_f], column-major n x 2; after, the solutions.
    pub(crate) rhs: Vec<f64>,
    /// `ngf_energy`'s forcing `J1^T g` (n; zero for the other kinds).
    pub(crate) forcing: Vec<f64>,
    /// Damping `b` (NGF; 0 otherwise).
    pub(crate) damping: f64,
}

impl PolicyTape {
    /// The record of network `which`.
    #[inline]
    pub(crate) fn net(&self, which: Network) -> &MlpRecord {
        &self.nets[which.slot()]
    }
}

/// Every buffer one evaluation needs (the runtime's workspace).
pub struct PolicyData {
    pub(crate) work: PolicyWork,
    pub(crate) tape: PolicyTape,
    /// The last acceleration (also what [`crate::rollout`] integrates).
    pub qdd: Vec<f64>,
    /// Damping `b` of the last NGF evaluation (0 for other kinds).
    pub damping: f64,
}

/// One part of an evaluation, in the order they run (see [`Policy::run_part`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    /// The task map: the palm's kinematics and point Jacobian; x1, J1, Jd1 qd, xd1.
    Kinematics,
    /// Network `slot` ([`Policy::networks`] order): its input and forward pass.
    Network(usize),
    /// NGF: the potential `g = d |h_task|_e / d x1` (a backward pass through h_task).
    Potential,
    /// The metrics M1, M2 from their raw outputs; the task forces M1 v, M1 vf; a2.
    Metrics,
    /// `Mt` and the two right-hand sides `ft`, `ft_f`.
    Pullback,
    /// The Cholesky factorisation of `Mt`.
    Factorise,
    /// The two solves `Mt^-1 [ft | ft_f]`.
    Solve,
    /// The acceleration from the solutions (NGF: energisation, potential, damping).
    Energise,
}

impl Policy {
    /// Validates a policy file's bytes against `model`. `urdf_sha256`: the digest to compare
    /// with the file's `urdf_sha256` (None skips the check).
    pub fn from_bytes(
        bytes: &[u8],
        model: &Model,
        urdf_sha256: Option<&str>,
    ) -> Result<Self, PolicyError> {
        let file = read_policy(bytes, model, urdf_sha256)?;
        let palm = match &file.palm_frame {
            Some(f) => model.frame_id(f).expect("validated"),
            None => FrameId(0),
        };
        let hand_idx: Vec<usize> = file
            .hand_joints
            .iter()
            .map(|h| model.joint_index(h).expect("validated"))
            .collect();
        let (n, np, k) = (model.dof(), file.feature_names.len(), file.k);
        let palm_chain = PointChain::new(model, palm);
        let chunks = |cols: &mut dyn Iterator<Item = usize>| {
            let (lo, hi) = cols.fold((usize::MAX, 0), |(lo, hi), c| (lo.min(c), hi.max(c)));
            if lo > hi {
                (0, 0)
            } else {
                (lo & !7, (hi & !7) + 8)
            }
        };
        let palm_cols = chunks(&mut model.support_of(palm.0).map(|s| s.coord));
        let hand_cols = chunks(&mut hand_idx.iter().copied());
        let j1_chunks = if file.kind == PolicyKind::Nn {
            Vec::new()
        } else {
            [vec![palm_cols; 3], vec![hand_cols; k]].concat()
        };
        let nets = file
            .networks
            .iter()
            .map(|net| {
                let mut m = net.clone();
                m.set_cached_tail(np);
                m
            })
            .collect();
        Ok(Policy {
            palm_chain,
            j1_chunks,
            nets,
            precision: Precision::F64,
            generation: 0,
            model: model.clone(),
            palm,
            hand_idx,
            n,
            np,
            k,
            d1: 3 + k,
            file,
        })
    }

    /// Reads and validates a policy file.
    pub fn from_file(
        path: impl AsRef<std::path::Path>,
        model: &Model,
        urdf_sha256: Option<&str>,
    ) -> Result<Self, PolicyError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| PolicyError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
            not_found: e.kind() == std::io::ErrorKind::NotFound,
        })?;
        Self::from_bytes(&bytes, model, urdf_sha256)
    }

    /// Policy kind.
    pub fn kind(&self) -> PolicyKind {
        self.file.kind
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.n
    }

    /// Number of features.
    pub fn n_features(&self) -> usize {
        self.np
    }

    /// The robot model the policy is bound to.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// The kind's networks, in slot order (the tape's and [`Part::Network`]'s).
    pub fn networks(&self) -> &'static [Network] {
        self.file.kind.networks()
    }

    /// Their names.
    pub fn network_names(&self) -> Vec<&'static str> {
        self.networks().iter().map(|n| n.name()).collect()
    }

    /// The floor of a step's memory traffic, for benchmarks: one pass that reads every
    /// weight and bias of the policy's networks once, summed with the kernels' SIMD width.
    /// In float32, the float32 copies.
    pub fn weights_sum(&self) -> f64 {
        let mut s = 0.0;
        for net in &self.nets {
            match &net.single {
                Some(single) if self.precision == Precision::F32 => {
                    for l in single {
                        s += f64::from(crate::kernels::sum_f32(&l.w_t))
                            + f64::from(crate::kernels::sum_f32(&l.bias));
                    }
                }
                _ => {
                    for l in &net.layers {
                        s += crate::kernels::sum(&l.w_t) + crate::kernels::sum(&l.bias);
                    }
                }
            }
        }
        s
    }

    /// Runs one part of an evaluation on the buffers that a [`Policy::acceleration`] with
    /// the same inputs filled (each part reads what the parts before it wrote, and running
    /// it again gives the same result): what benchmarks of a step's parts time. Parts a
    /// kind does not have do nothing. Allocation-free.
    pub fn run_part(
        &self,
        d: &mut PolicyData,
        part: Part,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        check_len("q", q, self.n)?;
        check_len("qd", qd, self.n)?;
        check_len("p", p, self.np)?;
        let (w, t) = (&mut d.work, &mut d.tape);
        self.check_work(w)?;
        if matches!(part, Part::Network(_)) {
            self.check_features(&mut w.nn, p);
        }
        if self.file.kind == PolicyKind::Nn {
            match part {
                Part::Network(0) => self.nn(w, t, &mut d.qdd, q, qd, p),
                Part::Energise => d.qdd.copy_from_slice(t.net(Network::Accel).output()),
                _ => {}
            }
            return Ok(());
        }
        match part {
            Part::Kinematics => self.task_space(w, t, q, qd)?,
            Part::Network(slot) if slot < self.networks().len() => {
                self.network(self.networks()[slot], w, t, q, qd, p)
            }
            Part::Network(_) => {}
            Part::Potential => self.potential(w, t),
            Part::Metrics => self.metrics(w, t, qd),
            Part::Pullback => self.pullback(w, t),
            Part::Factorise => self.factorise(w, t)?,
            Part::Solve => self.solve(w, t),
            Part::Energise => self.energise(t, &mut d.qdd, qd),
        }
        Ok(())
    }

    /// Network `which` (of this policy's kind).
    #[inline]
    pub(crate) fn net(&self, which: Network) -> &Mlp {
        &self.nets[which.slot()]
    }

    /// This policy evaluating its networks in `precision` (float32: float32 copies of the
    /// weights are made here; the file and everything else stay float64). Make workspaces
    /// after choosing.
    pub fn with_precision(mut self, precision: Precision) -> Self {
        if precision == Precision::F32 {
            for m in &mut self.nets {
                m.make_single();
            }
        } else {
            for m in &mut self.nets {
                m.single = None;
            }
        }
        self.precision = precision;
        self.generation += 1;
        self
    }

    /// The networks' precision.
    pub fn precision(&self) -> Precision {
        self.precision
    }

    /// Replaces every network's parameters from one flat vector (the training engine's
    /// layout: per network in [`Policy::networks`] order, per layer the torch-layout weight
    /// then the bias).
    pub(crate) fn set_parameters(&mut self, params: &[f64]) {
        let mut off = 0;
        for net in &mut self.nets {
            for l in &mut net.layers {
                let (wl, bl) = (l.inputs * l.outputs, l.outputs);
                l.set_parameters(&params[off..off + wl], &params[off + wl..off + wl + bl]);
                off += wl + bl;
            }
            net.refold();
        }
        self.generation += 1;
    }

    /// A workspace made for this policy's precision.
    fn check_work(&self, w: &PolicyWork) -> Result<(), EvalError> {
        let want = if self.precision == Precision::F32 {
            self.nets.len()
        } else {
            0
        };
        if w.nn.nets32.len() == want && w.nn.cache.len() == self.nets.len() {
            Ok(())
        } else {
            Err(EvalError::Shape {
                what: "workspace (made for another policy or precision)",
                expected: (self.nets.len(), want),
                got: (w.nn.cache.len(), w.nn.nets32.len()),
            })
        }
    }

    /// Marks which network caches are still valid for `p`: all of them where `p` (bit for
    /// bit), the policy and its parameters are those they were filled for, none otherwise.
    fn check_features(&self, w: &mut NetScratch, p: &[f64]) {
        let owner = (self.nets[0].first.w_t.as_ptr() as usize, self.generation);
        let same = w.p_owner == Some(owner)
            && w.p_key
                .iter()
                .zip(p)
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if !same {
            w.p_key.copy_from_slice(p);
            w.p_owner = Some(owner);
            w.cache_ok.fill(false);
        }
    }

    /// Evaluates network `which` on `u` into the tape's record (its output in float64 either
    /// way), with its feature cache.
    fn run_net(&self, which: Network, u: &[f64], w: &mut NetScratch, t: &mut PolicyTape) {
        let slot = which.slot();
        let net = &self.nets[slot];
        let ok = std::mem::replace(&mut w.cache_ok[slot], true);
        match self.precision {
            Precision::F64 => net.forward_t::<f64>(
                u,
                &mut t.nets[slot],
                &mut w.active,
                Some((&mut w.cache[slot], ok)),
            ),
            Precision::F32 => {
                let rec = &mut w.nets32[slot];
                net.forward_t::<f32>(u, rec, &mut w.active, Some((&mut w.cache32[slot], ok)));
                let out = t.nets[slot].acts.last_mut().expect("a layer");
                for (o, &v) in out.iter_mut().zip(rec.output()) {
                    *o = v.to_f64();
                }
            }
        }
    }

    /// A workspace for this policy (the only allocation; do it before the control loop).
    pub fn data(&self) -> PolicyData {
        PolicyData {
            work: self.work(),
            tape: self.tape(),
            qdd: vec![0.0; self.n],
            damping: 0.0,
        }
    }

    /// The scratch part of a workspace.
    pub fn work(&self) -> PolicyWork {
        let (n, np, d1) = (self.n, self.np, self.d1);
        let s = padded(n);
        let widest = self.nets.iter().map(Mlp::widest).max().unwrap_or(0);
        PolicyWork {
            kin: Data::new(&self.model),
            jpalm: DMatrix::zeros(3, n),
            x1: vec![0.0; d1],
            u_task: vec![0.0; d1 + np],
            u_task_vel: vec![0.0; 2 * d1 + np],
            u_config: vec![0.0; n + np],
            u_config_vel: vec![0.0; 2 * n + np],
            j1: vec![0.0; d1 * s],
            m2: vec![0.0; n * s],
            m1j1: vec![0.0; d1 * s],
            a2: vec![0.0; s],
            v: vec![0.0; d1],
            mt: vec![0.0; n * s],
            f: [vec![0.0; s], vec![0.0; s]],
            x: [vec![0.0; s], vec![0.0; s]],
            nn: NetScratch {
                active: vec![0; widest],
                nets32: if self.precision == Precision::F32 {
                    self.networks()
                        .iter()
                        .map(|&x| self.net(x).record_t(x == Network::HTask))
                        .collect()
                } else {
                    Vec::new()
                },
                cache: self
                    .nets
                    .iter()
                    .map(|m| vec![0.0; m.first_width()])
                    .collect(),
                cache32: if self.precision == Precision::F32 {
                    self.nets
                        .iter()
                        .map(|m| vec![0.0; m.first_width()])
                        .collect()
                } else {
                    Vec::new()
                },
                cache_ok: vec![false; self.nets.len()],
                p_key: vec![0.0; np],
                p_owner: None,
            },
        }
    }

    /// The kept part of a workspace (one per rollout step in the training engine).
    pub fn tape(&self) -> PolicyTape {
        let (n, d1) = (self.n, self.d1);
        let fabric = self.file.kind != PolicyKind::Nn;
        PolicyTape {
            // h_task's record holds the potential's (norm gradient's) vectors too
            nets: self
                .networks()
                .iter()
                .map(|&x| self.net(x).record(x == Network::HTask))
                .collect(),
            chain: vec![
                nalgebra::Vector3::zeros();
                if fabric {
                    self.palm_chain.state_len()
                } else {
                    0
                }
            ],
            xd1: vec![0.0; d1],
            jd1: vec![0.0; d1],
            j1: vec![0.0; d1 * n],
            grad: vec![0.0; d1],
            l1: vec![0.0; d1 * padded(d1)],
            m1: vec![0.0; d1 * padded(d1)],
            l2: vec![0.0; if fabric { n * padded(n) } else { 0 }],
            w: vec![0.0; d1],
            wf: vec![0.0; d1],
            mt: vec![0.0; if fabric { n * padded(n) } else { 0 }],
            mt_t: vec![0.0; if fabric { n * padded(n) } else { 0 }],
            mt_inv: vec![0.0; if fabric { n } else { 0 }],
            rhs: vec![0.0; 2 * n],
            forcing: vec![0.0; n],
            damping: 0.0,
        }
    }

    /// `qdd` for state `(q, qd)` and features `p`, into `data.qdd`. Allocation-free.
    pub fn acceleration(
        &self,
        d: &mut PolicyData,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        self.evaluate(&mut d.work, &mut d.tape, &mut d.qdd, q, qd, p)?;
        d.damping = d.tape.damping;
        Ok(())
    }

    /// [`Policy::acceleration`] with the workspace in its two parts: `qdd` receives the
    /// acceleration, `tape` what the reverse mode needs. Allocation-free.
    pub fn evaluate(
        &self,
        w: &mut PolicyWork,
        t: &mut PolicyTape,
        qdd: &mut [f64],
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        self.begin(w, t, qdd, q, qd, p)?;
        match self.file.kind {
            PolicyKind::Nn => self.nn(w, t, qdd, q, qd, p),
            PolicyKind::Ngf | PolicyKind::NgfEnergy | PolicyKind::Rmp => {
                self.fabric(w, t, qdd, q, qd, p)?
            }
        }
        finite(qdd)
    }

    /// An evaluation's checks and set-up: lengths, the workspace, the features' cache.
    pub(crate) fn begin(
        &self,
        w: &mut PolicyWork,
        t: &mut PolicyTape,
        qdd: &[f64],
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        check_len("q", q, self.n)?;
        check_len("qd", qd, self.n)?;
        check_len("p", p, self.np)?;
        check_len("qdd", qdd, self.n)?;
        self.check_work(w)?;
        self.check_features(&mut w.nn, p);
        t.damping = 0.0;
        Ok(())
    }

    fn nn(
        &self,
        w: &mut PolicyWork,
        t: &mut PolicyTape,
        qdd: &mut [f64],
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) {
        self.network(Network::Accel, w, t, q, qd, p);
        qdd.copy_from_slice(t.net(Network::Accel).output());
    }

    /// The task map: x1, J1 (row-major d1 x n), Jd1 qd, xd1, and the palm chain's record.
    pub(crate) fn task_space(
        &self,
        w: &mut PolicyWork,
        t: &mut PolicyTape,
        q: &[f64],
        qd: &[f64],
    ) -> Result<(), EvalError> {
        let (n, k) = (self.n, self.k);
        // only the palm's path: the hand's links come after it in topological order
        forward_velocities_to(&self.model, &mut w.kin, self.palm, q, qd)?;
        point_jacobian(&self.model, &w.kin, self.palm, &mut w.jpalm)?;
        let (basis, mean) = (&self.file.pca_basis, &self.file.pca_mean);
        let palm = w.kin.pos[self.palm.0];
        let acc = w.kin.acc[self.palm.0];
        t.j1.fill(0.0);
        for r in 0..3 {
            w.x1[r] = palm[r];
            t.jd1[r] = acc[r];
            for c in 0..n {
                t.j1[r * n + c] = w.jpalm[(r, c)];
            }
        }
        for r in 0..k {
            let mut x = 0.0;
            for (i, &h) in self.hand_idx.iter().enumerate() {
                let e = basis[i * k + r];
                x += e * (q[h] - mean[i]);
                t.j1[(3 + r) * n + h] = e;
            }
            w.x1[3 + r] = x;
            t.jd1[3 + r] = 0.0;
        }
        let s = padded(n);
        for r in 0..self.d1 {
            let row = &t.j1[r * n..(r + 1) * n];
            t.xd1[r] = dot(row, qd);
            w.j1[r * s..r * s + n].copy_from_slice(row);
        }
        Ok(())
    }

    fn fabric(
        &self,
        w: &mut PolicyWork,
        t: &mut PolicyTape,
        qdd: &mut [f64],
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        self.task_space(w, t, q, qd)?;
        for &which in self.networks() {
            self.network(which, w, t, q, qd, p);
        }
        self.after_networks(w, t, qdd, qd)
    }

    /// The fabric's parts after its networks: potential, metrics, pullback, factorisation,
    /// solves, energisation.
    pub(crate) fn after_networks(
        &self,
        w: &mut PolicyWork,
        t: &mut PolicyTape,
        qdd: &mut [f64],
        qd: &[f64],
    ) -> Result<(), EvalError> {
        self.potential(w, t);
        self.metrics(w, t, qd);
        self.pullback(w, t);
        self.factorise(w, t)?;
        self.solve(w, t);
        self.energise(t, qdd, qd);
        Ok(())
    }

    /// Part: network `which`'s input and forward pass.
    fn network(
        &self,
        which: Network,
        w: &mut PolicyWork,
        t: &mut PolicyTape,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) {
        let input = self.fill_input(which, w, t, q, qd, p);
        let (u, nn) = w.input_and_nets(input);
        self.run_net(which, u, nn, t);
    }

    /// Writes network `which`'s input into the work and says which buffer holds it.
    pub(crate) fn fill_input(
        &self,
        which: Network,
        w: &mut PolicyWork,
        t: &PolicyTape,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Input {
        let input = which.input();
        match input {
            Input::Task => concat2(&mut w.u_task, &w.x1, p),
            Input::Config => concat2(&mut w.u_config, q, p),
            Input::TaskState => concat3(&mut w.u_task_vel, &w.x1, &t.xd1, p),
            Input::ConfigState => concat3(&mut w.u_config_vel, q, qd, p),
        }
        input
    }

    /// Part (NGF): the potential's task acceleration `g + Jd1 qd`, `g = d |h_task|_e / d x1`,
    /// into `t.grad` (`ngf_energy`: `g` alone, its forcing has no curvature term).
    pub(crate) fn potential(&self, w: &mut PolicyWork, t: &mut PolicyTape) {
        if !self.file.kind.is_ngf() {
            return;
        }
        let slot = Network::HTask.slot();
        let net = &self.nets[slot];
        match self.precision {
            Precision::F64 => {
                net.norm_gradient_t(&mut t.nets[slot], &mut w.nn.active, 0, &mut t.grad)
            }
            Precision::F32 => {
                net.norm_gradient_t(&mut w.nn.nets32[slot], &mut w.nn.active, 0, &mut t.grad)
            }
        };
        if self.file.kind == PolicyKind::Ngf {
            for r in 0..self.d1 {
                t.grad[r] += t.jd1[r];
            }
        }
    }

    /// Part: M1, M2 from the metric networks, the task-space forces `w = M1 v`, `wf = M1 vf`
    /// and the configuration-space acceleration `a2`.
    fn metrics(&self, w: &mut PolicyWork, t: &mut PolicyTape, qd: &[f64]) {
        let config = Network::MetricConfig.slot();
        metric_from_raw(t.nets[config].output(), self.n, &mut t.l2, &mut w.m2);
        self.task_forces(w, t, qd);
    }

    /// The O(n) half of [`Part::Metrics`] (all of it but M2): M1, `w = M1 v`, `wf = M1 vf`
    /// (RMP: `w = M1 (a1 + Jd1 qd)`) and `a2`. Apart so that a batch can build M2 for a
    /// group of states at once ([`crate::group_fixed`]).
    pub(crate) fn task_forces(&self, w: &mut PolicyWork, t: &mut PolicyTape, qd: &[f64]) {
        let (n, d1) = (self.n, self.d1);
        let ngf = self.file.kind.is_ngf();
        let s1 = padded(d1);
        let task = Network::MetricTask.slot();
        metric_from_raw(t.nets[task].output(), d1, &mut t.l1, &mut t.m1);
        if ngf {
            let speed2 = dot(&t.xd1, &t.xd1);
            for r in 0..d1 {
                w.v[r] = t.net(Network::HTask).output()[r] * speed2 + t.jd1[r];
            }
            let qq = dot(qd, qd);
            w.a2.iter_mut()
                .zip(t.net(Network::HConfig).output())
                .for_each(|(a, h)| *a = h * qq);
            matvec(&t.m1, s1, &w.v, &mut t.w);
            if self.file.kind == PolicyKind::Ngf {
                matvec(&t.m1, s1, &t.grad, &mut t.wf);
            }
        } else {
            for r in 0..d1 {
                t.grad[r] = t.net(Network::ATask).output()[r] + t.jd1[r];
            }
            w.a2[..n].copy_from_slice(t.net(Network::AConfig).output());
            matvec(&t.m1, s1, &t.grad, &mut t.w);
        }
    }

    /// Part: the pullback `Mt = c J1^T M1 J1 + M2` (c = 2 for NGF: Mt_f = Mt_1) and the
    /// right-hand sides `ft = M2 a2 + J1^T w`, `ft_f = J1^T wf` ([`dense::pullback`]: only
    /// J1's non-zero entries and chunks are visited).
    fn pullback(&self, w: &mut PolicyWork, t: &mut PolicyTape) {
        let (scale, weighted) = self.pullback_terms();
        let [f0, f1] = &mut w.f;
        dense::pullback(
            &w.m2,
            &t.m1,
            &w.j1,
            &self.j1_chunks,
            &w.a2,
            &t.w,
            weighted.then_some(&t.wf[..]),
            scale,
            self.n,
            &mut w.m1j1,
            &mut w.mt,
            f0,
            f1,
        );
    }

    /// The pullback's `c` (2 for NGF: `Mt_f = Mt_1`, else 1) and whether the potential's
    /// forcing `ft_f = J1^T wf` is solved for (ngf only; ngf_energy's forcing is not).
    pub(crate) fn pullback_terms(&self) -> (f64, bool) {
        let scale = if self.file.kind.is_ngf() { 2.0 } else { 1.0 };
        (scale, self.file.kind == PolicyKind::Ngf)
    }

    /// Part: the Cholesky factor of `Mt` into the tape. Of `Mt` itself, not through M2's
    /// factor L2 and the Woodbury identity (a d1 x d1 factorisation, cheaper): that route's
    /// error follows the conditioning of L2, which a priority metric may well lose where the
    /// task metric covers it, while this one's follows Mt's alone (`docs/policy.md`).
    fn factorise(&self, w: &mut PolicyWork, t: &mut PolicyTape) -> Result<(), EvalError> {
        dense::cholesky(&w.mt, self.n, &mut t.mt, &mut t.mt_t, &mut t.mt_inv)
            .map_err(EvalError::NotPositiveDefinite)
    }

    /// Part: the two solutions `[Mt^-1 ft | Mt^-1 ft_f]` into `t.rhs`.
    fn solve(&self, w: &mut PolicyWork, t: &mut PolicyTape) {
        let n = self.n;
        let [x0, x1] = &mut w.x;
        x0.copy_from_slice(&w.f[0]);
        x1.copy_from_slice(&w.f[1]);
        dense::solve2(&t.mt, &t.mt_t, &t.mt_inv, n, x0, x1);
        t.rhs[..n].copy_from_slice(&x0[..n]);
        t.rhs[n..].copy_from_slice(&x1[..n]);
    }

    /// Part: the acceleration from the solutions (NGF: energised, plus potential and damping).
    pub(crate) fn energise(&self, t: &mut PolicyTape, qdd: &mut [f64], qd: &[f64]) {
        let n = self.n;
        if !self.file.kind.is_ngf() {
            for i in 0..n {
                qdd[i] = -t.rhs[i];
            }
            return;
        }
        // the potential's forcing: Mt^-1 ft_f (ngf) or J1^T g (ngf_energy)
        let forcing = if self.file.kind == PolicyKind::NgfEnergy {
            for i in 0..n {
                let mut f = 0.0;
                for r in 0..self.d1 {
                    f += t.j1[r * n + i] * t.grad[r];
                }
                t.forcing[i] = f;
            }
            &t.forcing[..]
        } else {
            &t.rhs[n..]
        };
        // Energize (Euclidean energy qd^T qd / 2), then potential and damping.
        let b = softplus(t.net(Network::Damping).output()[0]);
        let qq = dot(qd, qd);
        let proj = if qq > 1e-12 {
            dot(qd, &t.rhs[..n]) / qq
        } else {
            0.0
        };
        for i in 0..n {
            let a_geo = t.rhs[i] - qd[i] * proj;
            qdd[i] = -a_geo - forcing[i] - b * qd[i];
        }
        t.damping = b;
    }
}

impl PolicyWork {
    /// The buffer that holds input `input` and the networks' scratch, borrowed together.
    pub(crate) fn input_and_nets(&mut self, input: Input) -> (&[f64], &mut NetScratch) {
        let u = match input {
            Input::Task => &self.u_task,
            Input::Config => &self.u_config,
            Input::TaskState => &self.u_task_vel,
            Input::ConfigState => &self.u_config_vel,
        };
        (u, &mut self.nn)
    }
}

/// `Ok` where every entry of the acceleration is finite.
pub(crate) fn finite(qdd: &[f64]) -> Result<(), EvalError> {
    if qdd.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(EvalError::NonFinite {
            what: "the policy's acceleration",
        })
    }
}

#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `y = A x` for square `A` (d x d, `d = x.len()`), row-major with row stride `stride`.
#[inline]
pub(crate) fn matvec(a: &[f64], stride: usize, x: &[f64], y: &mut [f64]) {
    let d = x.len();
    for r in 0..d {
        y[r] = dot(&a[r * stride..r * stride + d], x);
    }
}

#[inline]
fn concat2(out: &mut [f64], a: &[f64], b: &[f64]) {
    out[..a.len()].copy_from_slice(a);
    out[a.len()..].copy_from_slice(b);
}

#[inline]
fn concat3(out: &mut [f64], a: &[f64], b: &[f64], c: &[f64]) {
    let (x, rest) = out.split_at_mut(a.len());
    x.copy_from_slice(a);
    let (y, z) = rest.split_at_mut(b.len());
    y.copy_from_slice(b);
    z.copy_from_slice(c);
}
