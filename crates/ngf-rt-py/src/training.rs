//! `ngf_rt.TrainingBatch`: the training engine (loss and exact gradient by BPTT) from Python.

use std::sync::Mutex;

use fabric_core::eef_gf::{is_eef_gf, read_file, EefGf};
use fabric_core::eef_training::EefGfBatch;
use fabric_core::{self as fc, InitialVelocity, LossValue, TrainError};
use numpy::{PyArray1, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::{model_arg, policy_err, train_err};

/// Demonstrations bound to a policy file's structure: the multi-step imitation loss and its
/// exact gradient with respect to every network parameter, for any parameter vector.
///
/// Parameters travel as one flat float64 vector: the tensors named by `parameter_names`
/// (the policy file's names, torch layouts), flattened and concatenated in that order.
/// Deterministic for any `threads`; the GIL is released while computing.
#[pyclass(module = "ngf_rt", frozen)]
pub struct TrainingBatch {
    batch: Mutex<Engine>,
    names: Vec<(String, Vec<usize>)>,
    threads: usize,
}

#[pymethods]
impl TrainingBatch {
    /// `policy_path`: a policy file (its networks' structure, normalisation and hand PCA;
    /// its weights are the starting parameters). `demos_q`: (T_i + 1, n) float64 arrays,
    /// `features`: (N, n_p). `frames`: the fk frames of the loss. `threads`: workers
    /// (None: every core). `accel_weight`: the acceleration penalty's weight `mu` (the loss
    /// gains `mu / (2 S) sum |qdd_t|^2`; 0, the default, is the paper's loss).
    /// Raises ValueError naming bad input, PolicyFileError for a bad or mismatched file.
    #[new]
    #[pyo3(signature = (policy_path, demos_q, features, *, lam=0.1, initial_velocity="difference", frames=None, urdf=None, check_urdf=true, threads=None, accel_weight=0.0))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        policy_path: std::path::PathBuf,
        demos_q: Vec<PyReadonlyArray2<'_, f64>>,
        features: PyReadonlyArray2<'_, f64>,
        lam: f64,
        initial_velocity: &str,
        frames: Option<Vec<String>>,
        urdf: Option<&Bound<'_, PyAny>>,
        check_urdf: bool,
        threads: Option<usize>,
        accel_weight: f64,
    ) -> PyResult<Self> {
        let model = model_arg(py, urdf)?;
        let sha = check_urdf.then(|| model.urdf_sha256.clone());
        let bytes = read_file(&policy_path).map_err(policy_err)?;
        let policy = if is_eef_gf(&bytes) {
            Loaded::Eef(EefGf::from_bytes(&bytes, &model, sha.as_deref()).map_err(policy_err)?)
        } else {
            Loaded::Policy(
                fc::Policy::from_bytes(&bytes, &model, sha.as_deref()).map_err(policy_err)?,
            )
        };
        let init = InitialVelocity::from_name(initial_velocity).ok_or_else(|| {
            PyValueError::new_err(format!(
                "initial_velocity must be 'difference' or 'zero', got {initial_velocity:?}"
            ))
        })?;
        let (n, np) = match &policy {
            Loaded::Policy(p) => (p.dof(), p.n_features()),
            Loaded::Eef(p) => (p.dof(), p.n_features()),
        };
        for (i, d) in demos_q.iter().enumerate() {
            if d.shape()[1] != n {
                return Err(PyValueError::new_err(format!(
                    "demonstration {i}: q has shape ({}, {}), expected (T + 1, {n})",
                    d.shape()[0],
                    d.shape()[1]
                )));
            }
        }
        let qs: Vec<&[f64]> = demos_q
            .iter()
            .map(|d| d.as_slice())
            .collect::<Result<_, _>>()
            .map_err(|_| PyValueError::new_err("demos_q arrays must be C-contiguous"))?;
        if features.shape() != [qs.len(), np] {
            return Err(PyValueError::new_err(format!(
                "features has shape ({}, {}), expected ({}, {np}): one row of the policy's \
                 {np} features per demonstration",
                features.shape()[0],
                features.shape()[1],
                qs.len()
            )));
        }
        let fs = features
            .as_slice()
            .map_err(|_| PyValueError::new_err("features must be C-contiguous"))?;
        let ps: Vec<&[f64]> = if np == 0 {
            vec![&[][..]; qs.len()]
        } else {
            fs.chunks(np).collect()
        };
        let frames = frames.unwrap_or_else(|| {
            ["palm", "index_tip", "middle_tip", "ring_tip", "thumb_tip"]
                .map(String::from)
                .to_vec()
        });
        let frame_refs: Vec<&str> = frames.iter().map(String::as_str).collect();
        let threads = match threads {
            Some(0) => return Err(PyValueError::new_err("threads must be >= 1")),
            Some(t) => t,
            None => std::thread::available_parallelism().map_or(1, |v| v.get()),
        };
        let batch = py
            .detach(|| match policy {
                Loaded::Policy(p) => {
                    fc::TrainingBatch::new(p, &qs, &ps, lam, init, &frame_refs, threads)
                        .and_then(|b| b.with_acceleration_penalty(accel_weight))
                        .map(Engine::Policy)
                }
                Loaded::Eef(p) => EefGfBatch::new(p, &qs, &ps, lam, init, &frame_refs, threads)
                    .and_then(|b| b.with_acceleration_penalty(accel_weight))
                    .map(Engine::Eef),
            })
            .map_err(train_err)?;
        let names = batch.parameter_names();
        Ok(TrainingBatch {
            batch: Mutex::new(batch),
            names,
            threads,
        })
    }

    /// The parameter tensors' names, in flat-vector order.
    #[getter]
    fn parameter_names(&self) -> Vec<String> {
        self.names.iter().map(|(n, _)| n.clone()).collect()
    }

    /// The parameter tensors' shapes (torch layout), in flat-vector order.
    #[getter]
    fn parameter_shapes(&self) -> Vec<Vec<usize>> {
        self.names.iter().map(|(_, s)| s.clone()).collect()
    }

    /// Length of the flat parameter vector.
    #[getter]
    fn parameter_count(&self) -> usize {
        self.lock().parameter_count()
    }

    /// `sum_i T_i`, the loss's normaliser.
    #[getter]
    fn total_steps(&self) -> usize {
        self.lock().total_steps()
    }

    /// Worker threads.
    #[getter]
    fn threads(&self) -> usize {
        self.threads
    }

    fn __len__(&self) -> usize {
        self.lock().len()
    }

    /// The current parameters (the file's, or the last evaluated) as a flat vector.
    fn parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let b = self.lock();
        let out = PyArray1::<f64>::zeros(py, b.parameter_count(), false);
        b.parameters(out.readwrite().as_slice_mut()?);
        Ok(out)
    }

    /// `(loss, delta, gradient)` at the flat parameter vector `params`: the loss of eqs. (4)
    /// and (9), the training Delta of eq. (12) and the loss's gradient (same layout).
    /// Raises ValueError for a wrong length or non-finite parameters, FloatingPointError
    /// when a rollout diverges (the message names the demonstration and step).
    fn evaluate<'py>(
        &self,
        py: Python<'py>,
        params: &Bound<'py, PyAny>,
    ) -> PyResult<(f64, f64, Bound<'py, PyArray1<f64>>)> {
        let len = self.lock().parameter_count();
        let params = crate::convert::vector(params, "params", len)?;
        let params = params.as_slice()?;
        let grad = PyArray1::<f64>::zeros(py, len, false);
        let value = {
            let mut w = grad.readwrite();
            let g = w.as_slice_mut()?;
            py.detach(|| {
                let mut b = self.lock();
                b.evaluate(params, g)
            })
            .map_err(train_err)?
        };
        Ok((value.loss, value.delta, grad))
    }

    /// eef_gf only: the engine's forward rollouts at `params`, one (T_i + 1, n) array per
    /// demonstration in input order (what the loss is computed on).
    fn rollouts<'py>(
        &self,
        py: Python<'py>,
        params: &Bound<'py, PyAny>,
    ) -> PyResult<Vec<Bound<'py, numpy::PyArray2<f64>>>> {
        let len = self.lock().parameter_count();
        let params = crate::convert::vector(params, "params", len)?;
        let params = params.as_slice()?;
        let out = py
            .detach(|| match &mut *self.lock() {
                Engine::Eef(b) => b.rollouts(params).map(|r| (r, b.policy().dof())),
                Engine::Policy(_) => Err(TrainError::Input(
                    "rollouts: only the eef_gf engine keeps them (use Policy.rollout)".into(),
                )),
            })
            .map_err(train_err)?;
        let (rolls, n) = out;
        rolls
            .into_iter()
            .map(|r| {
                let rows = r.len() / n;
                numpy::PyArray1::from_vec(py, r).reshape([rows, n])
            })
            .collect()
    }

    fn __repr__(&self) -> String {
        let b = self.lock();
        format!(
            "TrainingBatch(kind={:?}, demos={}, total_steps={}, parameters={}, threads={})",
            b.kind(),
            b.len(),
            b.total_steps(),
            b.parameter_count(),
            self.threads
        )
    }
}

impl TrainingBatch {
    fn lock(&self) -> std::sync::MutexGuard<'_, Engine> {
        self.batch.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// A policy file of either reader.
#[allow(clippy::large_enum_variant)] // made once per batch
enum Loaded {
    Policy(fc::Policy),
    Eef(EefGf),
}

/// The engine of the file's kind: ngf / rmp / nn / ngf_energy ([`fc::TrainingBatch`]) or eef_gf
/// ([`EefGfBatch`]); the same interface.
#[allow(clippy::large_enum_variant)] // made once per batch
enum Engine {
    Policy(fc::TrainingBatch),
    Eef(EefGfBatch),
}

impl Engine {
    fn kind(&self) -> &'static str {
        match self {
            Engine::Policy(b) => b.policy().kind().as_str(),
            Engine::Eef(_) => fabric_core::eef_gf::KIND,
        }
    }

    fn parameter_names(&self) -> Vec<(String, Vec<usize>)> {
        match self {
            Engine::Policy(b) => b.parameter_names(),
            Engine::Eef(b) => b.parameter_names(),
        }
    }

    fn parameter_count(&self) -> usize {
        match self {
            Engine::Policy(b) => b.parameter_count(),
            Engine::Eef(b) => b.parameter_count(),
        }
    }

    fn total_steps(&self) -> usize {
        match self {
            Engine::Policy(b) => b.total_steps(),
            Engine::Eef(b) => b.total_steps(),
        }
    }

    fn len(&self) -> usize {
        match self {
            Engine::Policy(b) => b.len(),
            Engine::Eef(b) => b.len(),
        }
    }

    fn parameters(&self, out: &mut [f64]) {
        match self {
            Engine::Policy(b) => b.parameters(out),
            Engine::Eef(b) => b.parameters(out),
        }
    }

    fn evaluate(&mut self, params: &[f64], grad: &mut [f64]) -> Result<LossValue, TrainError> {
        match self {
            Engine::Policy(b) => b.evaluate(params, grad),
            Engine::Eef(b) => b.evaluate(params, grad),
        }
    }
}
