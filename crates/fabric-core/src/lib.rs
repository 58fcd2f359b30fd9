//! `fabric-core`: the pure-Rust half of ngf_rt.
//!
//! Data flows one way: a URDF becomes an immutable [`Model`]; every evaluation is a free function
//! over `&Model` and a preallocated [`Data`] workspace (the pinocchio pattern), so nothing is
//! allocated after construction and a control tick has a fixed, known cost.
//!
//! Conventions (binding, see `shared/spec/ngf-policy.md`): joint order is the URDF document order
//! of the actuated joints (revolute, continuous, prismatic; not fixed, not mimic); every position,
//! Jacobian and acceleration is expressed in the axes of the root link ("world").

// Index loops mirror the formulas (q[i], M[i][j]); iterator rewrites would obscure them.
#![allow(clippy::needless_range_loop)]

pub mod batch;
pub mod controller;
pub mod data;
pub(crate) mod dense;
pub mod drive;
pub mod eef_gf;
pub mod eef_training;
pub mod error;
pub mod fabric;
pub(crate) mod group_fixed;
pub mod jacobian;
pub(crate) mod kernels;
pub mod kinematics;
pub mod kinematics_grad;
pub(crate) mod lanes;
pub mod metric;
pub mod mlp;
pub mod mlp_grad;
pub mod model;
pub mod plant;
pub mod policy;
pub mod policy_file;
pub mod policy_grad;
pub mod rnea;
pub mod rollout;
#[cfg(target_os = "linux")]
pub mod rt;
pub mod training;
mod urdf;

pub use batch::{BatchData, BatchError};
pub use controller::{Command, Controller, ControllerConfig, Integration};
pub use data::Data;
pub use drive::DriveModel;
pub use error::{EvalError, ModelError, PolicyError};
pub use fabric::{Fabric, FabricConfig, FabricData};
pub use jacobian::{frame_jacobian, point_jacobian};
pub use kernels::simd_name;
pub use kinematics::{
    forward_kinematics, forward_velocities, forward_velocities_to, point_jdot_qdot,
};
pub use model::{AxisKind, Collision, FrameId, JointKind, Link, Model, Shape, GRAVITY};
pub use plant::{Plant, SimulatedPlant};
pub use policy::{Part, Policy, PolicyData, Precision};
pub use policy_file::{Input, Network, PolicyFile, PolicyKind};
pub use rnea::{gravity_torques, rnea};
pub use rollout::{rollout, Integrator};
pub use training::{InitialVelocity, LossValue, TrainError, TrainingBatch};
