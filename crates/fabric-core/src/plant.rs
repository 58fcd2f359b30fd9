//! Plants a controller can drive: the [`Plant`] trait (the hook for a real robot driver) and a
//! simulated plant, the robot's rigid-body joint-space dynamics from the URDF inertias.
//!
//! Simulated dynamics: `(M(q) + diag(armature)) qdd = tau - C(q, qd) qd - g(q) - b qd`, with
//! `M` from RNEA columns, integrated by semi-implicit Euler in `substeps` per period. Armature
//! (reflected rotor inertia) and viscous friction `b` are documented defaults: without them the
//! Allegro links (grams, ~1e-6 kg m^2) would be far stiffer than any 1 kHz loop can hold, which
//! is not how the geared real hand behaves.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt;
use faer::{MatMut, Par};

use crate::data::Data;
use crate::model::Model;
use crate::rnea::rnea;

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
    /// Reflected rotor inertia added to the mass matrix diagonal, kg m^2.
    pub armature: Vec<f64>,
    /// Viscous joint friction, N m s / rad.
    pub friction: Vec<f64>,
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
    /// A plant at rest at `q0`. Defaults: armature 0.5 kg m^2 on arm joints (about a harmonic
    /// drive's reflected rotor inertia) and 1e-3 on the hand; friction 1 and 0.01 N m s/rad (for
    /// a robot other than the 23-DOF reference: 0.01 and 0.1 everywhere); 4 substeps.
    pub fn new(model: &Model, q0: &[f64], period: f64) -> Self {
        let n = model.dof();
        let reference = n == 23 && model.joint_names[0] == "iiwa_joint_1";
        let armature = (0..n)
            .map(|i| {
                if !reference {
                    0.01
                } else if i < 7 {
                    0.5
                } else {
                    1e-3
                }
            })
            .collect();
        let friction = (0..n)
            .map(|i| {
                if !reference {
                    0.1
                } else if i < 7 {
                    1.0
                } else {
                    0.01
                }
            })
            .collect();
        let req = llt::factor::cholesky_in_place_scratch::<f64>(n, Par::Seq, Default::default())
            .or(llt::solve::solve_in_place_scratch::<f64>(n, 1, Par::Seq));
        SimulatedPlant {
            model: model.clone(),
            data: Data::new(model),
            q: q0.to_vec(),
            qd: vec![0.0; n],
            armature,
            friction,
            period,
            substeps: 4,
            mass: vec![0.0; n * n],
            rhs: vec![0.0; n],
            zero: vec![0.0; n],
            unit: vec![0.0; n],
            col: vec![0.0; n],
            gravity: vec![0.0; n],
            stack: MemBuffer::new(req),
        }
    }

    /// Joint accelerations for torques `tau` at the current state, into `self.rhs`.
    fn forward_dynamics(&mut self, tau: &[f64]) {
        let n = self.q.len();
        let (model, data) = (&self.model, &mut self.data);
        // Bias: C(q, qd) qd + g(q).
        rnea(model, data, &self.q, &self.qd, &self.zero, &mut self.rhs).expect("sizes");
        for i in 0..n {
            self.rhs[i] = tau[i] - self.rhs[i] - self.friction[i] * self.qd[i];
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
            self.mass[j * n + j] += self.armature[j];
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
