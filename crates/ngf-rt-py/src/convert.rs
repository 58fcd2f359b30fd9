//! Argument conversion and validation shared by every binding.

use fabric_core::{EvalError, ModelError};
use numpy::{AllowTypeChange, PyArrayLike1};
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    ngf_rt,
    UrdfError,
    PyValueError,
    "A URDF that cannot be turned into a kinematic tree (the message names the problem)."
);

/// Maps a model-construction error to the Python exception users expect.
pub fn model_err(e: ModelError) -> PyErr {
    match &e {
        ModelError::Io {
            not_found: true, ..
        } => PyFileNotFoundError::new_err(e.to_string()),
        ModelError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => UrdfError::new_err(e.to_string()),
    }
}

/// Evaluation errors are argument errors by the time they reach Python.
pub fn eval_err(e: EvalError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A float64 vector of length `n` with finite entries, from any array-like.
pub fn vector<'py>(
    obj: &Bound<'py, PyAny>,
    what: &str,
    n: usize,
) -> PyResult<PyArrayLike1<'py, f64, AllowTypeChange>> {
    let arr: PyArrayLike1<'py, f64, AllowTypeChange> = obj.extract().map_err(|e| {
        PyValueError::new_err(format!("{what} must be a 1-D array of {n} floats ({e})"))
    })?;
    let s = arr
        .as_slice()
        .map_err(|_| PyValueError::new_err(format!("{what} must be a contiguous 1-D array")))?;
    if s.len() != n {
        return Err(PyValueError::new_err(format!(
            "{what} has length {}, expected {n} (the robot's dof)",
            s.len()
        )));
    }
    if let Some(i) = s.iter().position(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}[{i}] is not finite ({})",
            s[i]
        )));
    }
    Ok(arr)
}
