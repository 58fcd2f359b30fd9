//! Argument conversion and validation shared by every binding.

use fabric_core::{EvalError, Model, ModelError, PolicyError, TrainError};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyFloatingPointError, PyOSError, PyValueError};
use pyo3::prelude::*;

create_exception!(
    ngf_rt,
    UrdfError,
    PyValueError,
    "A URDF that cannot be turned into a kinematic tree (the message names the problem)."
);

create_exception!(
    ngf_rt,
    PolicyFileError,
    PyValueError,
    "A policy file that breaks the spec or does not fit the robot (the message names the problem)."
);

/// Maps a policy-file error to a Python exception.
pub fn policy_err(e: PolicyError) -> PyErr {
    match &e {
        PolicyError::Io {
            not_found: true, ..
        } => PyFileNotFoundError::new_err(e.to_string()),
        PolicyError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => PolicyFileError::new_err(e.to_string()),
    }
}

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
    match e {
        EvalError::NonFinite { .. } | EvalError::NotPositiveDefinite(_) => {
            PyFloatingPointError::new_err(e.to_string())
        }
        _ => PyValueError::new_err(e.to_string()),
    }
}

/// Errors of a batched call: the single-state error's exception, its message prefixed with
/// the row.
pub fn batch_err(e: fabric_core::BatchError) -> PyErr {
    let msg = e.to_string();
    match e.error {
        EvalError::NonFinite { .. } | EvalError::NotPositiveDefinite(_) => {
            PyFloatingPointError::new_err(msg)
        }
        _ => PyValueError::new_err(msg),
    }
}

/// A contiguous float64 (rows, `cols`) matrix with finite entries, from any 2-D array-like
/// of numbers (a contiguous float64 array is used without a copy); with `one_row_ok`, a 1-D
/// array of `cols` is taken as one row for all. Returns the array and whether it was one row.
pub fn matrix<'py>(
    obj: &Bound<'py, PyAny>,
    what: &str,
    cols: usize,
    one_row_ok: bool,
) -> PyResult<(PyReadonlyArray1<'py, f64>, usize)> {
    let np = obj.py().import("numpy")?;
    let shape_err = |detail: String| {
        let one = if one_row_ok {
            format!(" (or a 1-D array of {cols}: one row for all)")
        } else {
            String::new()
        };
        PyValueError::new_err(format!(
            "{what} must be a (rows, {cols}) array of floats{one} ({detail})"
        ))
    };
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| shape_err(e.to_string()))?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "i" | "u" | "f") {
        let dtype = arr.getattr("dtype")?.str()?.to_string();
        return Err(shape_err(format!("got an array of dtype {dtype}")));
    }
    let shape: Vec<usize> = arr.getattr("shape")?.extract()?;
    let rows = match shape.as_slice() {
        [c] if one_row_ok && *c == cols => 1,
        [r, c] if *c == cols => *r,
        _ => return Err(shape_err(format!("got shape {shape:?}"))),
    };
    let flat = np
        .call_method1("ascontiguousarray", (arr, "float64"))?
        .call_method1("reshape", (-1,))?
        .cast_into::<PyArray1<f64>>()?;
    let ro = flat.readonly();
    let s = ro.as_slice()?;
    if let Some(i) = s.iter().position(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}[{}, {}] is not finite ({})",
            i / cols.max(1),
            i % cols.max(1),
            s[i]
        )));
    }
    Ok((ro, rows))
}

/// A contiguous float64 vector of length `n` with finite entries, from any array-like of
/// numbers. A float64 numpy array that is already contiguous is used without a copy; anything
/// else (lists, int arrays, strided views) is converted once. Strings, booleans, complex
/// numbers and objects are refused rather than silently coerced.
pub fn vector<'py>(
    obj: &Bound<'py, PyAny>,
    what: &str,
    n: usize,
) -> PyResult<PyReadonlyArray1<'py, f64>> {
    let arr: Bound<'py, PyArray1<f64>> = match obj.cast::<PyArray1<f64>>() {
        Ok(a) if a.is_contiguous() => a.clone(),
        _ => convert(obj, what, n)?,
    };
    let ro = arr.readonly();
    let s = ro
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
    Ok(ro)
}

fn convert<'py>(
    obj: &Bound<'py, PyAny>,
    what: &str,
    n: usize,
) -> PyResult<Bound<'py, PyArray1<f64>>> {
    let np = obj.py().import("numpy")?;
    let shape_err = |detail: String| {
        PyValueError::new_err(format!(
            "{what} must be a 1-D array of {n} floats ({detail})"
        ))
    };
    let arr = np
        .call_method1("asarray", (obj,))
        .map_err(|e| shape_err(e.to_string()))?;
    let kind: String = arr.getattr("dtype")?.getattr("kind")?.extract()?;
    if !matches!(kind.as_str(), "i" | "u" | "f") {
        let dtype = arr.getattr("dtype")?.str()?.to_string();
        return Err(shape_err(format!("got an array of dtype {dtype}")));
    }
    let ndim: usize = arr.getattr("ndim")?.extract()?;
    if ndim != 1 {
        return Err(shape_err(format!("got {ndim} dimensions")));
    }
    let arr = np.call_method1("ascontiguousarray", (arr, "float64"))?;
    Ok(arr.cast_into::<PyArray1<f64>>()?)
}

/// The robot a binding is asked to work with: a `Robot`, a URDF path, or None for the bundled
/// kuka_allegro.
pub fn model_arg(py: Python<'_>, urdf: Option<&Bound<'_, PyAny>>) -> PyResult<Model> {
    match urdf {
        Some(obj) => match obj.cast::<crate::robot::Robot>() {
            Ok(r) => Ok(r.get().model.clone()),
            Err(_) => {
                Model::from_urdf_file(obj.extract::<std::path::PathBuf>()?).map_err(model_err)
            }
        },
        None => {
            let default = py.import("ngf_rt")?.call_method0("default_urdf")?;
            Model::from_urdf_file(default.extract::<std::path::PathBuf>()?).map_err(model_err)
        }
    }
}

/// Training-engine errors: bad input is a ValueError, a diverged rollout a FloatingPointError.
pub fn train_err(e: TrainError) -> PyErr {
    match e {
        TrainError::Input(_) => PyValueError::new_err(e.to_string()),
        TrainError::Diverged { .. } => PyFloatingPointError::new_err(e.to_string()),
    }
}
