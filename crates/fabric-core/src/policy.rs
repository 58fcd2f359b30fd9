//! The policy runtime: Algorithm 1 (the NGF acceleration, complete form) and the baselines
//! that share the file format, over an immutable [`Policy`] and a preallocated [`PolicyData`].
//!
//! Spaces (spec "Spaces"): the task space `x1 = [x_palm(q); E^T (q_h - mu_h)]` (d1 = 3 + k) and
//! the configuration space `x2 = q`. Every step below writes into buffers sized at
//! construction; the combined metric is factorised once (faer Cholesky) and solved for the
//! geometric and the potential right-hand sides together.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, Par};
use nalgebra::DMatrix;

use crate::data::Data;
use crate::error::{EvalError, PolicyError};
use crate::jacobian::point_jacobian;
use crate::kinematics::{check_len, forward_velocities_to};
use crate::metric::{metric_from_raw, softplus};
use crate::mlp::{Mlp, MlpScratch};
use crate::model::{FrameId, Model};
use crate::policy_file::{read_policy, PolicyFile, PolicyKind};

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
}

/// Every buffer one evaluation needs.
pub struct PolicyData {
    pub(crate) kin: Data,
    pub(crate) jpalm: DMatrix<f64>,
    pub(crate) x1: Vec<f64>,
    pub(crate) xd1: Vec<f64>,
    pub(crate) jd1: Vec<f64>,
    pub(crate) j1: Vec<f64>,
    pub(crate) u_task: Vec<f64>,
    pub(crate) u_task_vel: Vec<f64>,
    pub(crate) u_config: Vec<f64>,
    pub(crate) u_config_vel: Vec<f64>,
    pub(crate) scratch: Vec<MlpScratch>,
    pub(crate) grad: Vec<f64>,
    pub(crate) l1: Vec<f64>,
    pub(crate) m1: Vec<f64>,
    pub(crate) l2: Vec<f64>,
    pub(crate) m2: Vec<f64>,
    pub(crate) m1j1: Vec<f64>,
    pub(crate) w: Vec<f64>,
    pub(crate) wf: Vec<f64>,
    /// Mt, row-major n x n (symmetric, so also column-major for faer).
    pub(crate) mt: Vec<f64>,
    /// The two right-hand sides [ft | ft_f], column-major n x 2.
    pub(crate) rhs: Vec<f64>,
    pub(crate) stack: MemBuffer,
    /// The last acceleration (also what [`crate::rollout`] integrates).
    pub qdd: Vec<f64>,
    /// Damping `b` of the last NGF evaluation (0 for other kinds).
    pub damping: f64,
}

/// Network slots in [`PolicyData::scratch`], in this order per kind.
const NGF_NETS: [&str; 5] = [
    "h_task",
    "h_config",
    "metric_task",
    "metric_config",
    "damping",
];
const RMP_NETS: [&str; 4] = ["a_task", "a_config", "metric_task", "metric_config"];
const NN_NETS: [&str; 1] = ["accel"];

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
        let hand_idx = file
            .hand_joints
            .iter()
            .map(|h| model.joint_index(h).expect("validated"))
            .collect();
        let (n, np, k) = (model.dof(), file.feature_names.len(), file.k);
        Ok(Policy {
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

    pub(crate) fn net_names(&self) -> &'static [&'static str] {
        match self.file.kind {
            PolicyKind::Ngf => &NGF_NETS,
            PolicyKind::Rmp => &RMP_NETS,
            PolicyKind::Nn => &NN_NETS,
        }
    }

    pub(crate) fn net(&self, slot: usize) -> &Mlp {
        &self.file.networks[self.net_names()[slot]]
    }

    /// A workspace for this policy (the only allocation; do it before the control loop).
    pub fn data(&self) -> PolicyData {
        let (n, np, d1) = (self.n, self.np, self.d1);
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(n, 2, Par::Seq));
        PolicyData {
            kin: Data::new(&self.model),
            jpalm: DMatrix::zeros(3, n),
            x1: vec![0.0; d1],
            xd1: vec![0.0; d1],
            jd1: vec![0.0; d1],
            j1: vec![0.0; d1 * n],
            u_task: vec![0.0; d1 + np],
            u_task_vel: vec![0.0; 2 * d1 + np],
            u_config: vec![0.0; n + np],
            u_config_vel: vec![0.0; 2 * n + np],
            scratch: (0..self.net_names().len())
                .map(|s| self.net(s).scratch())
                .collect(),
            grad: vec![0.0; d1],
            l1: vec![0.0; d1 * d1],
            m1: vec![0.0; d1 * d1],
            l2: vec![0.0; n * n],
            m2: vec![0.0; n * n],
            m1j1: vec![0.0; d1 * n],
            w: vec![0.0; d1],
            wf: vec![0.0; d1],
            mt: vec![0.0; n * n],
            rhs: vec![0.0; 2 * n],
            stack: MemBuffer::new(req),
            qdd: vec![0.0; n],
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
        check_len("q", q, self.n)?;
        check_len("qd", qd, self.n)?;
        check_len("p", p, self.np)?;
        match self.file.kind {
            PolicyKind::Nn => self.nn(d, q, qd, p),
            PolicyKind::Ngf | PolicyKind::Rmp => self.fabric(d, q, qd, p)?,
        }
        d.damping = if self.file.kind == PolicyKind::Ngf {
            d.damping
        } else {
            0.0
        };
        if d.qdd.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(EvalError::NonFinite {
                what: "the policy's acceleration",
            })
        }
    }

    fn nn(&self, d: &mut PolicyData, q: &[f64], qd: &[f64], p: &[f64]) {
        concat3(&mut d.u_config_vel, q, qd, p);
        self.net(0).forward(&d.u_config_vel, &mut d.scratch[0]);
        d.qdd.copy_from_slice(d.scratch[0].output());
    }

    /// The task map: x1, J1 (row-major d1 x n), Jd1 qd, xd1.
    fn task_space(&self, d: &mut PolicyData, q: &[f64], qd: &[f64]) -> Result<(), EvalError> {
        let (n, k) = (self.n, self.k);
        // only the palm's path: the hand's links come after it in topological order
        forward_velocities_to(&self.model, &mut d.kin, self.palm, q, qd)?;
        point_jacobian(&self.model, &d.kin, self.palm, &mut d.jpalm)?;
        let (basis, mean) = (&self.file.pca_basis, &self.file.pca_mean);
        let palm = d.kin.pos[self.palm.0];
        let acc = d.kin.acc[self.palm.0];
        d.j1.fill(0.0);
        for r in 0..3 {
            d.x1[r] = palm[r];
            d.jd1[r] = acc[r];
            for c in 0..n {
                d.j1[r * n + c] = d.jpalm[(r, c)];
            }
        }
        for r in 0..k {
            let mut x = 0.0;
            for (i, &h) in self.hand_idx.iter().enumerate() {
                let e = basis[i * k + r];
                x += e * (q[h] - mean[i]);
                d.j1[(3 + r) * n + h] = e;
            }
            d.x1[3 + r] = x;
            d.jd1[3 + r] = 0.0;
        }
        for r in 0..self.d1 {
            d.xd1[r] = dot(&d.j1[r * n..(r + 1) * n], qd);
        }
        Ok(())
    }

    fn fabric(
        &self,
        d: &mut PolicyData,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        let (n, d1) = (self.n, self.d1);
        let ngf = self.file.kind == PolicyKind::Ngf;
        self.task_space(d, q, qd)?;
        concat3(&mut d.u_task_vel, &d.x1, &d.xd1, p);
        concat3(&mut d.u_config_vel, q, qd, p);

        // Task-space term (w = M1 (pi1 + Jd1 qd)) and, for NGF, the potential (wf).
        self.net(2).forward(&d.u_task_vel, &mut d.scratch[2]);
        metric_from_raw(d.scratch[2].output(), d1, &mut d.l1, &mut d.m1);
        if ngf {
            concat2(&mut d.u_task, &d.x1, p);
            self.net(0).forward(&d.u_task, &mut d.scratch[0]);
            self.net(0).norm_gradient(&mut d.scratch[0], 0, &mut d.grad);
            let speed2 = dot(&d.xd1, &d.xd1);
            for r in 0..d1 {
                d.wf[r] = d.grad[r] + d.jd1[r];
                d.grad[r] = d.scratch[0].output()[r] * speed2 + d.jd1[r];
            }
        } else {
            self.net(0).forward(&d.u_task_vel, &mut d.scratch[0]);
            for r in 0..d1 {
                d.grad[r] = d.scratch[0].output()[r] + d.jd1[r];
            }
        }
        matvec(&d.m1, d1, &d.grad, &mut d.w);
        if ngf {
            d.grad.copy_from_slice(&d.wf);
            matvec(&d.m1, d1, &d.grad, &mut d.wf);
        }

        // Configuration-space term: ft2 = M2 pi2 (or M2 a2 for RMP); J2 = I, Jd2 qd = 0.
        self.net(3).forward(&d.u_config_vel, &mut d.scratch[3]);
        metric_from_raw(d.scratch[3].output(), n, &mut d.l2, &mut d.m2);
        let accel2 = if ngf {
            concat2(&mut d.u_config, q, p);
            self.net(1).forward(&d.u_config, &mut d.scratch[1]);
            let speed2 = dot(qd, qd);
            d.qdd
                .iter_mut()
                .zip(d.scratch[1].output())
                .for_each(|(a, h)| *a = h * speed2);
            &d.qdd
        } else {
            self.net(1).forward(&d.u_config_vel, &mut d.scratch[1]);
            d.qdd.copy_from_slice(d.scratch[1].output());
            &d.qdd
        };

        // Pullback: Mt = c * J1^T M1 J1 + M2 (c = 2 for NGF: Mt_f = Mt_1), ft = J1^T w + M2 a2.
        // J1 is sparse (palm rows touch the arm, eigenspace rows the hand), so Mt is built
        // from rows of A = M1 J1 weighted by the non-zero entries of J1.
        for r in 0..d1 {
            let a = &mut d.m1j1[r * n..(r + 1) * n];
            a.fill(0.0);
            for s in 0..d1 {
                let m = d.m1[r * d1 + s];
                for (ac, &j) in a.iter_mut().zip(&d.j1[s * n..(s + 1) * n]) {
                    *ac += m * j;
                }
            }
        }
        let scale = if ngf { 2.0 } else { 1.0 };
        d.mt.copy_from_slice(&d.m2);
        for r in 0..d1 {
            let a = &d.m1j1[r * n..(r + 1) * n];
            for i in 0..n {
                let jri = d.j1[r * n + i];
                if jri != 0.0 {
                    let c = scale * jri;
                    for (mt, &av) in d.mt[i * n..(i + 1) * n].iter_mut().zip(a) {
                        *mt += c * av;
                    }
                }
            }
        }
        for i in 0..n {
            let mut ft = dot(&d.m2[i * n..(i + 1) * n], accel2);
            let mut ftf = 0.0;
            for r in 0..d1 {
                ft += d.j1[r * n + i] * d.w[r];
                ftf += d.j1[r * n + i] * d.wf[r];
            }
            d.rhs[i] = ft;
            d.rhs[n + i] = if ngf { ftf } else { 0.0 };
        }

        // One factorisation, two solves.
        // Mt is symmetric, so its row-major buffer is also its column-major one.
        let stack = MemStack::new(&mut d.stack);
        let mut mt = MatMut::from_column_major_slice_mut(&mut d.mt, n, n);
        llt::factor::cholesky_in_place(
            mt.as_mut(),
            Default::default(),
            Par::Seq,
            stack,
            Default::default(),
        )
        .map_err(|llt::factor::LltError::NonPositivePivot { index }| {
            EvalError::NotPositiveDefinite(index)
        })?;
        let rhs = MatMut::from_column_major_slice_mut(&mut d.rhs, n, 2);
        llt::solve::solve_in_place(mt.as_ref(), rhs, Par::Seq, stack);

        if !ngf {
            for i in 0..n {
                d.qdd[i] = -d.rhs[i];
            }
            return Ok(());
        }
        // Energize (Euclidean energy qd^T qd / 2), then potential and damping.
        self.net(4).forward(&d.u_config_vel, &mut d.scratch[4]);
        let b = softplus(d.scratch[4].output()[0]);
        d.damping = b;
        let qq = dot(qd, qd);
        let proj = if qq > 1e-12 {
            dot(qd, &d.rhs[..n]) / qq
        } else {
            0.0
        };
        for i in 0..n {
            let a_geo = d.rhs[i] - qd[i] * proj;
            d.qdd[i] = -a_geo - d.rhs[n + i] - b * qd[i];
        }
        Ok(())
    }
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `y = A x` for row-major square `A` (d x d).
#[inline]
fn matvec(a: &[f64], d: usize, x: &[f64], y: &mut [f64]) {
    for r in 0..d {
        y[r] = dot(&a[r * d..(r + 1) * d], x);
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
