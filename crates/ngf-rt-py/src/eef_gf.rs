//! `ngf_rt.EefGfPolicy`: an EEF-GF policy file (format version 2) run by the Rust runtime,
//! what `ngf_rt.Policy.load` returns for one.

use std::sync::Mutex;

use fabric_core::eef_gf::{EefGf, EefGfData};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::{eval_err, vector};

type Trajectory<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// An EEF-GF policy (Appendix E.4): a network summing palm-pose and hand-joint offsets into
/// the targets of the hand-designed fabric, which gives the joint acceleration. It has a
/// state (the previous configuration and the summed targets): `rollout` starts from a fresh
/// one; `reset` / `step` drive it one policy step at a time; `Controller(policy)` steps it at
/// its training dt. Loaded by `ngf_rt.Policy.load`. The GIL is released while computing.
#[pyclass(module = "ngf_rt", frozen)]
pub struct EefGfPolicy {
    pub(crate) policy: EefGf,
    data: Mutex<EefGfData>,
}

impl EefGfPolicy {
    pub(crate) fn new(policy: EefGf) -> Self {
        let data = Mutex::new(policy.data());
        EefGfPolicy { policy, data }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, EefGfData> {
        self.data.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl EefGfPolicy {
    /// "eef_gf".
    #[getter]
    fn kind(&self) -> &'static str {
        fabric_core::eef_gf::KIND
    }

    /// "float64" (the only precision of this kind).
    #[getter]
    fn precision(&self) -> &'static str {
        "float64"
    }

    /// Number of joints.
    #[getter]
    fn dof(&self) -> usize {
        self.policy.dof()
    }

    /// Joint names, in joint order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.policy.file.joint_names.clone()
    }

    /// Names of the features p.
    #[getter]
    fn feature_names(&self) -> Vec<String> {
        self.policy.file.feature_names.clone()
    }

    /// The fabric's hand joints (the network's hand inputs and targets).
    #[getter]
    fn hand_joints(&self) -> Vec<String> {
        self.policy.file.fabric.hand_joints.clone()
    }

    /// The fabric's palm frame.
    #[getter]
    fn palm_frame(&self) -> Option<String> {
        Some(self.policy.file.fabric.palm_frame.clone())
    }

    /// The training step, seconds: the policy step (the default rollout step).
    #[getter]
    fn dt(&self) -> f64 {
        self.policy.file.dt
    }

    /// The file's whole metadata object, as a dict (the fabric's parameters under "fabric").
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?
            .call_method1("loads", (self.policy.file.metadata_json.as_str(),))
    }

    /// The summed targets of the last step: palm pose (x, y, z, qw, qx, qy, qz), then one per
    /// hand joint.
    #[getter]
    fn targets<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.policy.targets(&self.lock()))
    }

    /// Not defined for this kind: the acceleration depends on the policy's state. Raises
    /// ValueError pointing at `reset` / `step` and `rollout`.
    fn acceleration(
        &self,
        _q: &Bound<'_, PyAny>,
        _qd: &Bound<'_, PyAny>,
        _p: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        Err(PyValueError::new_err(
            "an eef_gf policy has a state (the previous configuration and the summed targets): \
             use reset(q0, qd0) then step(q, qd, p), or rollout",
        ))
    }

    /// Starts an episode at (q0, qd0): the targets at q0's palm pose and hand.
    fn reset(&self, py: Python<'_>, q0: &Bound<'_, PyAny>, qd0: &Bound<'_, PyAny>) -> PyResult<()> {
        let n = self.policy.dof();
        let (q0, qd0) = (vector(q0, "q0", n)?, vector(qd0, "qd0", n)?);
        let (q0, qd0) = (q0.as_slice()?, qd0.as_slice()?);
        py.detach(|| self.policy.reset(&mut self.lock(), q0, qd0))
            .map_err(eval_err)
    }

    /// One policy step at (q, qd) with features p (after `reset`): returns qdd (n,).
    fn step<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        p: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (n, np) = (self.policy.dof(), self.policy.n_features());
        let (q, qd, p) = (
            vector(q, "q", n)?,
            vector(qd, "qd", n)?,
            vector(p, "p", np)?,
        );
        let (q, qd, p) = (q.as_slice()?, qd.as_slice()?, p.as_slice()?);
        let out = PyArray1::<f64>::zeros(py, n, false);
        {
            let mut w = out.readwrite();
            let buf = w.as_slice_mut()?;
            py.detach(|| {
                let mut d = self.lock();
                self.policy.step(&mut d, q, qd, p)?;
                buf.copy_from_slice(&d.qdd);
                Ok::<_, fabric_core::EvalError>(())
            })
            .map_err(eval_err)?;
        }
        Ok(out)
    }

    /// Algorithm 2 from (q0, qd0) with a fresh state: returns (q, qd), each (steps + 1, n).
    /// `dt` defaults to the training step (the network's offsets are per policy step: another
    /// dt changes what it was trained for).
    #[pyo3(signature = (q0, qd0, p, steps, dt=None))]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        q0: &Bound<'py, PyAny>,
        qd0: &Bound<'py, PyAny>,
        p: &Bound<'py, PyAny>,
        steps: i64,
        dt: Option<f64>,
    ) -> PyResult<Trajectory<'py>> {
        let (n, np) = (self.policy.dof(), self.policy.n_features());
        if steps < 0 {
            return Err(PyValueError::new_err(format!(
                "steps must be >= 0, got {steps}"
            )));
        }
        let dt = dt.unwrap_or(self.policy.file.dt);
        if !(dt.is_finite() && dt > 0.0) {
            return Err(PyValueError::new_err(format!(
                "dt must be a positive finite number, got {dt}"
            )));
        }
        let (q0, qd0, p) = (
            vector(q0, "q0", n)?,
            vector(qd0, "qd0", n)?,
            vector(p, "p", np)?,
        );
        let (q0, qd0, p) = (q0.as_slice()?, qd0.as_slice()?, p.as_slice()?);
        let rows = steps as usize + 1;
        let qs = PyArray2::<f64>::zeros(py, [rows, n], false);
        let qds = PyArray2::<f64>::zeros(py, [rows, n], false);
        {
            let (mut wq, mut wqd) = (qs.readwrite(), qds.readwrite());
            let (bq, bqd) = (wq.as_slice_mut()?, wqd.as_slice_mut()?);
            py.detach(|| {
                self.policy
                    .rollout(&mut self.lock(), q0, qd0, p, rows - 1, dt, bq, bqd)
            })
            .map_err(eval_err)?;
        }
        Ok((qs, qds))
    }

    fn __repr__(&self) -> String {
        format!(
            "EefGfPolicy(kind=\"eef_gf\", dof={}, features={}, dt={}, hidden={:?})",
            self.policy.dof(),
            self.policy.n_features(),
            self.policy.file.dt,
            self.policy.file.hidden
        )
    }
}
