//! Error types.
//!
//! Two kinds, on purpose: [`ModelError`] is returned while a model is being built (allocating a
//! message is fine there), [`EvalError`] is returned from evaluation functions that run inside a
//! real-time tick, so it is `Copy` and never allocates.

use thiserror::Error;

/// Why a URDF could not be turned into a kinematic [`crate::Model`].
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ModelError {
    /// The file could not be read (missing, permissions, ...).
    #[error("cannot read URDF file {path:?}: {message}")]
    Io {
        /// The path that was asked for.
        path: String,
        /// The operating system's reason.
        message: String,
        /// Whether the file does not exist, so bindings can pick the right exception.
        not_found: bool,
    },
    /// The text is not a well-formed URDF document.
    #[error("invalid URDF: the text is not a well-formed URDF XML document ({0})")]
    Parse(String),
    /// The document is well formed but does not describe a kinematic tree we can use.
    #[error("invalid URDF: {0}")]
    Structure(String),
    /// A joint type this library does not model.
    #[error("invalid URDF: joint {joint:?} has unsupported type {kind:?} (supported: fixed, revolute, continuous, prismatic)")]
    UnsupportedJoint {
        /// Joint name.
        joint: String,
        /// Its type as written in the URDF.
        kind: String,
    },
}

/// Why an evaluation was refused. `Copy`, allocation-free: safe to return from a tick.
#[derive(Debug, Error, Clone, Copy, PartialEq, Eq)]
pub enum EvalError {
    /// A vector argument has the wrong length.
    #[error("{what} has length {got}, expected {expected}")]
    Length {
        /// Argument name.
        what: &'static str,
        /// Required length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// An output matrix has the wrong shape.
    #[error("{what} has shape {got:?}, expected {expected:?}")]
    Shape {
        /// Argument name.
        what: &'static str,
        /// Required (rows, columns).
        expected: (usize, usize),
        /// Given (rows, columns).
        got: (usize, usize),
    },
    /// A computed value is NaN or infinite (the result must not be used).
    #[error("{what} is not finite")]
    NonFinite {
        /// What was computed.
        what: &'static str,
    },
    /// The combined metric could not be factorised (not positive definite numerically).
    #[error("the combined metric is not positive definite (Cholesky pivot {0})")]
    NotPositiveDefinite(usize),
    /// A frame index that the model does not have.
    #[error("frame index {0} is out of range")]
    Frame(usize),
    /// An input outside its domain (the message says which and why).
    #[error("{0}")]
    Invalid(&'static str),
}

/// Why a policy file was refused.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum PolicyError {
    /// The file could not be read.
    #[error("cannot read policy file {path:?}: {message}")]
    Io {
        /// The path that was asked for.
        path: String,
        /// The operating system's reason.
        message: String,
        /// Whether the file does not exist.
        not_found: bool,
    },
    /// The file breaks the spec (format, version, kind, tensors, values).
    #[error("invalid policy file: {0}")]
    Invalid(String),
    /// The file is valid but does not fit the robot it is loaded with.
    #[error("policy does not fit the robot: {0}")]
    Robot(String),
}

/// Why a controller configuration was refused: which setting (and joint), and a message that
/// says what was wrong. Built once, before the loop starts, so it may allocate.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("{message}")]
pub struct ConfigError {
    /// The setting: "period", "max_acceleration", "kp", "limits", "braking", "integration", ...
    pub setting: &'static str,
    /// The joint the problem is on, when it is on one.
    pub joint: Option<usize>,
    /// What is wrong, for people.
    pub message: String,
}

impl ConfigError {
    /// A refusal of `setting` (at `joint`).
    pub fn new(setting: &'static str, joint: Option<usize>, message: String) -> Self {
        ConfigError {
            setting,
            joint,
            message,
        }
    }
}
