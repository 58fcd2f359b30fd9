//! `ngf_rt.Policy`: a policy file run by the Rust runtime (Algorithms 1 and 2).

use std::sync::Mutex;

use fabric_core::{self as fc, BatchData, PolicyData};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::convert::{batch_err, eval_err, matrix, model_arg, policy_err, vector};

/// `(q, qd)`, each (steps + 1, n).
type Trajectory<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);
type Trajectory3<'py> = (
    Bound<'py, numpy::PyArray3<f64>>,
    Bound<'py, numpy::PyArray3<f64>>,
);

/// The rows of a batch's arguments agree (`p` may be one row for all).
fn same_rows(rows: usize, rows_qd: usize, rows_p: usize) -> PyResult<()> {
    if rows_qd != rows {
        return Err(PyValueError::new_err(format!(
            "q has {rows} rows but qd has {rows_qd}"
        )));
    }
    if rows_p != rows && rows_p != 1 {
        return Err(PyValueError::new_err(format!(
            "p has {rows_p} rows; expected {rows} (one per state) or one for all"
        )));
    }
    Ok(())
}

/// A trained policy loaded from its file, evaluated without torch.
///
/// `acceleration` is Algorithm 1 (for `ngf`; `ngf_energy` and the baselines `rmp` and `nn` share the format),
/// `rollout` is Algorithm 2. Deterministic: the same inputs give the same bits. The GIL is
/// released while computing.
#[pyclass(module = "ngf_rt", frozen)]
pub struct Policy {
    pub(crate) policy: fc::Policy,
    data: Mutex<PolicyData>,
    /// The batch calls' workspaces and worker threads, kept between calls (keyed by the
    /// `threads` they were made for), so that a call does not start threads.
    batch: Mutex<Option<(usize, BatchData)>>,
}

impl Policy {
    /// Runs `f` on batch workspaces for `threads`: the kept ones, or new ones kept for the
    /// next call; a temporary set while another thread holds the kept ones.
    fn with_batch<T>(&self, threads: usize, f: impl FnOnce(&mut BatchData) -> T) -> T {
        match self.batch.try_lock() {
            Ok(mut kept) => {
                if !matches!(&*kept, Some((t, _)) if *t == threads) {
                    *kept = Some((threads, self.policy.batch_data(threads)));
                }
                let (_, d) = kept.as_mut().expect("just set");
                f(d)
            }
            Err(_) => f(&mut self.policy.batch_data(threads)),
        }
    }
}

#[pymethods]
impl Policy {
    /// Loads and validates a policy file for a robot.
    ///
    /// `urdf`: a `Robot`, a URDF path, or None for the bundled kuka_allegro. The file's
    /// `urdf_sha256` (when present) must match the robot's URDF unless `check_urdf=False`.
    /// `precision`: "float64" (the spec's) or "float32": the networks run on float32 copies
    /// of their weights (the file stays float64, and so do the kinematics and the solves).
    /// Raises FileNotFoundError / OSError, or `ngf_rt.PolicyFileError` (a ValueError) naming
    /// what is wrong with the file. An `eef_gf` file (format version 2) gives an
    /// `ngf_rt.EefGfPolicy`.
    #[staticmethod]
    #[pyo3(signature = (path, urdf=None, check_urdf=true, precision="float64"))]
    fn load(
        py: Python<'_>,
        path: std::path::PathBuf,
        urdf: Option<&Bound<'_, PyAny>>,
        check_urdf: bool,
        precision: &str,
    ) -> PyResult<Py<PyAny>> {
        let precision = match precision {
            "float64" => fc::Precision::F64,
            "float32" => fc::Precision::F32,
            other => {
                return Err(PyValueError::new_err(format!(
                    "precision must be \"float64\" or \"float32\", got {other:?}"
                )))
            }
        };
        let model = model_arg(py, urdf)?;
        let sha = check_urdf.then(|| model.urdf_sha256.clone());
        let bytes = fc::eef_gf::read_file(&path).map_err(policy_err)?;
        if fc::eef_gf::is_eef_gf(&bytes) {
            // format version 2: the EEF-GF policy (a network over the hand-designed fabric)
            if precision != fc::Precision::F64 {
                return Err(PyValueError::new_err(
                    "an eef_gf policy runs in float64 only",
                ));
            }
            let policy = fc::eef_gf::EefGf::from_bytes(&bytes, &model, sha.as_deref())
                .map_err(policy_err)?;
            return Ok(Py::new(py, crate::eef_gf::EefGfPolicy::new(policy))?.into_any());
        }
        let policy = fc::Policy::from_bytes(&bytes, &model, sha.as_deref())
            .map_err(policy_err)?
            .with_precision(precision);
        let data = Mutex::new(policy.data());
        let batch = Mutex::new(None);
        Ok(Py::new(
            py,
            Policy {
                policy,
                data,
                batch,
            },
        )?
        .into_any())
    }

    /// "ngf", "rmp", "nn" or "ngf_energy".
    #[getter]
    fn kind(&self) -> &'static str {
        self.policy.kind().as_str()
    }

    /// The networks' precision: "float64" or "float32".
    #[getter]
    fn precision(&self) -> &'static str {
        self.policy.precision().as_str()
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

    /// Hand joints of the eigenspace (empty for nn).
    #[getter]
    fn hand_joints(&self) -> Vec<String> {
        self.policy.file.hand_joints.clone()
    }

    /// The palm frame (None for nn).
    #[getter]
    fn palm_frame(&self) -> Option<String> {
        self.policy.file.palm_frame.clone()
    }

    /// The training step, seconds (the default rollout step).
    #[getter]
    fn dt(&self) -> f64 {
        self.policy.file.dt
    }

    /// Algorithm 2's update: "explicit_euler" (the spec's) or "semi_implicit_euler" (the
    /// file's `integrator` key).
    #[getter]
    fn integrator(&self) -> &'static str {
        self.policy.file.integrator.as_str()
    }

    /// The file's whole metadata object (training information included), as a dict.
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?
            .call_method1("loads", (self.policy.file.metadata_json.as_str(),))
    }

    /// (n,) acceleration qdd for state (q, qd) and features p.
    fn acceleration<'py>(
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
        let mut w = out.readwrite();
        let buf = w.as_slice_mut()?;
        py.detach(|| {
            let mut d = self.data.lock().unwrap_or_else(|e| e.into_inner());
            self.policy.acceleration(&mut d, q, qd, p)?;
            buf.copy_from_slice(&d.qdd);
            Ok::<_, fc::EvalError>(())
        })
        .map_err(eval_err)?;
        drop(w);
        Ok(out)
    }

    /// Algorithm 2 from (q0, qd0): returns (q, qd), each (steps + 1, n), the first row the
    /// initial state. `dt` defaults to the policy's training step; the update is explicit
    /// Euler, or semi-implicit Euler where the file's `integrator` says so (`integrator`).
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
                let mut d = self.data.lock().unwrap_or_else(|e| e.into_inner());
                fc::rollout(&self.policy, &mut d, q0, qd0, p, rows - 1, dt, bq, bqd)
            })
            .map_err(eval_err)?;
        }
        Ok((qs, qds))
    }

    /// (B, n) accelerations for B states at once: `q`, `qd` (B, n); `p` (m,) for all or
    /// (B, m). Equal to `acceleration` row by row (bit for bit); runs on `threads` worker
    /// threads (0: one per core) with the GIL released. Errors name the first failing row.
    #[pyo3(signature = (q, qd, p, threads=0))]
    fn acceleration_batch<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        p: &Bound<'py, PyAny>,
        threads: usize,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (n, m) = (self.policy.dof(), self.policy.n_features());
        let (q, rows) = matrix(q, "q", n, false)?;
        let (qd, rows_qd) = matrix(qd, "qd", n, false)?;
        let (p, rows_p) = matrix(p, "p", m, true)?;
        same_rows(rows, rows_qd, rows_p)?;
        let (q, qd, p) = (q.as_slice()?, qd.as_slice()?, p.as_slice()?);
        let out = PyArray2::<f64>::zeros(py, [rows, n], false);
        {
            let mut w = out.readwrite();
            let buf = w.as_slice_mut()?;
            py.detach(|| {
                self.with_batch(threads, |d| {
                    self.policy.acceleration_batch(d, q, qd, p, buf)
                })
            })
            .map_err(batch_err)?;
        }
        Ok(out)
    }

    /// Algorithm 2 from B initial states at once: `q0`, `qd0` (B, n); `p` (m,) for all or
    /// (B, m). Returns (q, qd), each (B, steps + 1, n). Equal to `rollout` row by row (bit
    /// for bit); `threads` and errors as `acceleration_batch`.
    #[pyo3(signature = (q0, qd0, p, steps, dt=None, threads=0))]
    #[allow(clippy::too_many_arguments)]
    fn rollout_batch<'py>(
        &self,
        py: Python<'py>,
        q0: &Bound<'py, PyAny>,
        qd0: &Bound<'py, PyAny>,
        p: &Bound<'py, PyAny>,
        steps: i64,
        dt: Option<f64>,
        threads: usize,
    ) -> PyResult<Trajectory3<'py>> {
        let (n, m) = (self.policy.dof(), self.policy.n_features());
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
        let (q0, rows) = matrix(q0, "q0", n, false)?;
        let (qd0, rows_qd) = matrix(qd0, "qd0", n, false)?;
        let (p, rows_p) = matrix(p, "p", m, true)?;
        same_rows(rows, rows_qd, rows_p)?;
        let (q0, qd0, p) = (q0.as_slice()?, qd0.as_slice()?, p.as_slice()?);
        let steps = steps as usize;
        let qs = numpy::PyArray3::<f64>::zeros(py, [rows, steps + 1, n], false);
        let qds = numpy::PyArray3::<f64>::zeros(py, [rows, steps + 1, n], false);
        {
            let (mut wq, mut wqd) = (qs.readwrite(), qds.readwrite());
            let (bq, bqd) = (wq.as_slice_mut()?, wqd.as_slice_mut()?);
            py.detach(|| {
                self.with_batch(threads, |d| {
                    self.policy.rollout_batch(d, q0, qd0, p, steps, dt, bq, bqd)
                })
            })
            .map_err(batch_err)?;
        }
        Ok((qs, qds))
    }

    fn __repr__(&self) -> String {
        format!(
            "Policy(kind={:?}, dof={}, features={}, dt={}, precision={:?})",
            self.policy.kind().as_str(),
            self.policy.dof(),
            self.policy.n_features(),
            self.policy.file.dt,
            self.policy.precision().as_str()
        )
    }
}

/// One row of [`policy_networks`]: name, input parts, inputs, outputs.
type NetworkRow = (&'static str, Vec<&'static str>, usize, usize);

/// The networks of policy kind `kind` in the file's order (format version 1, the reader's
/// one table, `docs/policy-file.md` "Networks per kind"): per network `(name, input parts,
/// inputs, outputs)`, the widths for `dof` joints, eigenspace dimension `k` and `n_features`
/// features (d1 = 3 + k; leave the sizes at 0 for the names and parts alone). Raises
/// ValueError for a kind the format does not have.
#[pyfunction]
#[pyo3(signature = (kind, dof=0, k=0, n_features=0))]
pub fn policy_networks(
    kind: &str,
    dof: usize,
    k: usize,
    n_features: usize,
) -> PyResult<Vec<NetworkRow>> {
    let kind = fc::PolicyKind::from_name(kind).ok_or_else(|| {
        let known: Vec<&str> = fc::PolicyKind::ALL.iter().map(|k| k.as_str()).collect();
        PyValueError::new_err(format!("unknown policy kind {kind:?}; known: {known:?}"))
    })?;
    let d1 = 3 + k;
    Ok(kind
        .networks()
        .iter()
        .map(|net| {
            (
                net.name(),
                net.input().parts().to_vec(),
                net.input().width(dof, d1, n_features),
                net.outputs(dof, d1),
            )
        })
        .collect())
}

/// The policy kinds of format version 1 ("ngf", "rmp", "nn").
#[pyfunction]
pub fn policy_kinds() -> Vec<&'static str> {
    fc::PolicyKind::ALL.iter().map(|k| k.as_str()).collect()
}
