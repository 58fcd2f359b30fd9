//! Plants a controller can drive: the [`Plant`] trait (the hook for a real robot driver) and a
//! simulated plant, the robot's rigid-body joint-space dynamics from the URDF inertias.
//!
//! Simulated dynamics: `(M(q) + diag(armature)) qdd = tau - C(q, qd) qd - g(q) - b qd - f(qd)`,
//! with `M` from RNEA columns, integrated by semi-implicit Euler in `substeps` per period.
//! Armature, viscous friction `b` and dry friction `f` are the [`DriveModel`] (its module says
//! why they are needed); dry friction is smoothed here as `friction * tanh(qd / DRY_FRICTION_SPEED)`
//! (MuJoCo treats it as a constraint: the two agree away from rest).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, Par};

use crate::data::Data;
use crate::drive::DriveModel;
use crate::model::Model;
use crate::rnea::rnea;

/// Speed (rad/s) below which the smoothed dry friction fades out linearly.
pub const DRY_FRICTION_SPEED: f64 = 0.01;

/// What a control loop talks to: a simulation or a real robot's driver.
pub trait Plant {
    /// Writes the current measured state.
    fn measure(&mut self, q: &mut [f64], qd: &mut [f64]);
    /// Applies joint torques for one control period.
    fn apply(&mut self, tau: &[f64]);
}

/// Rigid-body simulation of a URDF robot (see the module docs).
pub struct SimulatedPlant {
    model: Model,
    data: Data,
    /// Joint positions.
    pub q: Vec<f64>,
    /// Joint velocities.
    pub qd: Vec<f64>,
    /// Armature, damping and dry friction per joint.
    pub drive: DriveModel,
    period: f64,
    substeps: usize,
    mass: Vec<f64>,
    rhs: Vec<f64>,
    zero: Vec<f64>,
    unit: Vec<f64>,
    col: Vec<f64>,
    gravity: Vec<f64>,
    stack: MemBuffer,
}

impl SimulatedPlant {
    /// A plant at rest at `q0` with the robot's default drive model
    /// ([`DriveModel::default_for`]) and 4 substeps per `period`.
    pub fn new(model: &Model, q0: &[f64], period: f64) -> Self {
        Self::with_drive(model, q0, period, DriveModel::default_for(model))
            .expect("the default drive model fits its model")
    }

    /// A plant at rest at `q0` with the given drive model; refused (with the reason) where
    /// the drive's lengths or `q0`'s are not the model's DOF or a value is negative.
    pub fn with_drive(
        model: &Model,
        q0: &[f64],
        period: f64,
        drive: DriveModel,
    ) -> Result<Self, String> {
        let n = model.dof();
        drive.validate(n)?;
        if q0.len() != n {
            return Err(format!("q0 has {} values for {n} joints", q0.len()));
        }
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(n, 1, Par::Seq));
        Ok(SimulatedPlant {
            model: model.clone(),
            data: Data::new(model),
            q: q0.to_vec(),
            qd: vec![0.0; n],
            drive,
            period,
            substeps: 4,
            mass: vec![0.0; n * n],
            rhs: vec![0.0; n],
            zero: vec![0.0; n],
            unit: vec![0.0; n],
            col: vec![0.0; n],
            gravity: vec![0.0; n],
            stack: MemBuffer::new(req),
        })
    }

    /// Joint accelerations for torques `tau` at the current state, into `self.rhs`.
    fn forward_dynamics(&mut self, tau: &[f64]) {
        let n = self.q.len();
        let (model, data) = (&self.model, &mut self.data);
        // Bias: C(q, qd) qd + g(q).
        rnea(model, data, &self.q, &self.qd, &self.zero, &mut self.rhs).expect("sizes");
        for i in 0..n {
            let qd = self.qd[i];
            let dry = self.drive.friction[i] * (qd / DRY_FRICTION_SPEED).tanh();
            self.rhs[i] = tau[i] - self.rhs[i] - self.drive.damping[i] * qd - dry;
        }
        // Column j of M(q) = RNEA(q, 0, e_j) - g(q).
        rnea(
            model,
            data,
            &self.q,
            &self.zero,
            &self.zero,
            &mut self.gravity,
        )
        .expect("sizes");
        for j in 0..n {
            self.unit[j] = 1.0;
            rnea(model, data, &self.q, &self.zero, &self.unit, &mut self.col).expect("sizes");
            self.unit[j] = 0.0;
            for i in 0..n {
                self.mass[i * n + j] = self.col[i] - self.gravity[i];
            }
            self.mass[j * n + j] += self.drive.armature[j];
        }
        // Symmetrise away rounding so the Cholesky sees an exactly symmetric matrix.
        for i in 0..n {
            for j in 0..i {
                let v = 0.5 * (self.mass[i * n + j] + self.mass[j * n + i]);
                self.mass[i * n + j] = v;
                self.mass[j * n + i] = v;
            }
        }
        let stack = MemStack::new(&mut self.stack);
        let mut m = MatMut::from_column_major_slice_mut(&mut self.mass, n, n);
        llt::factor::cholesky_in_place(
            m.as_mut(),
            Default::default(),
            Par::Seq,
            stack,
            Default::default(),
        )
        .expect("the mass matrix is positive definite");
        let rhs = MatMut::from_column_major_slice_mut(&mut self.rhs, n, 1);
        llt::solve::solve_in_place(m.as_ref(), rhs, Par::Seq, stack);
    }

    /// Advances one control period under constant torques `tau`.
    pub fn advance(&mut self, tau: &[f64]) {
        let h = self.period / self.substeps as f64;
        for _ in 0..self.substeps {
            self.forward_dynamics(tau);
            for i in 0..self.q.len() {
                self.qd[i] += self.rhs[i] * h;
                self.q[i] += self.qd[i] * h;
            }
        }
    }
}

impl Plant for SimulatedPlant {
    fn measure(&mut self, q: &mut [f64], qd: &mut [f64]) {
        q.copy_from_slice(&self.q);
        qd.copy_from_slice(&self.qd);
    }

    fn apply(&mut self, tau: &[f64]) {
        self.advance(tau);
    }
}
