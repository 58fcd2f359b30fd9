//! `ngf_rt.Fabric`: the hand-designed geometric fabric (fabric-core `fabric`) from Python.

use std::sync::Mutex;

use fabric_core::fabric::{self as ff, FabricConfig, FabricData};
use fabric_core::{self as fc};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};

use crate::convert::{eval_err, model_arg, vector};

/// `(q, qd)`, each (steps + 1, n).
type Trajectory<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// A float vector argument of exactly `n` finite values (lists and other dtypes converted),
/// or a `ValueError` naming it and what it should be.
fn values(obj: &Bound<'_, PyAny>, what: &str, n: usize, meaning: &str) -> PyResult<Vec<f64>> {
    let arr = numpy::PyArrayLike1::<f64, numpy::AllowTypeChange>::extract(obj.as_borrowed())
        .map_err(|e| {
            PyValueError::new_err(format!(
                "{what} must be a 1-D array of {n} floats, {meaning} ({e})"
            ))
        })?;
    let v = arr.as_array().to_vec();
    if v.len() != n {
        return Err(PyValueError::new_err(format!(
            "{what} has {} values, expected {n}: {meaning}",
            v.len()
        )));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(PyValueError::new_err(format!(
            "{what}[{i}] is not finite ({})",
            v[i]
        )));
    }
    Ok(v)
}

/// The hand-designed geometric fabric for a robot (docs/fabric.md): smooth joint motion that
/// brings the palm to a pose target and the hand joints to a target, avoiding the joint
/// limits, the joint speed limits, the table and self-collision, at a stated execution speed.
///
/// `Fabric(robot=None, config=None)`: `robot` a `Robot`, a URDF path, or None for the
/// bundled kuka_allegro; `config` None (the bundled robot's parameters,
/// `ngf_rt/data/fabric_kuka_allegro.json`), a dict laid over them (e.g.
/// `{"position": {"gain": 5.0}}`), or the path of a complete JSON file. Raises `ValueError`
/// naming the key that does not parse or does not fit the robot. Deterministic; the GIL is
/// released while computing.
#[pyclass(module = "ngf_rt", frozen)]
pub struct Fabric {
    pub(crate) fabric: ff::Fabric,
    data: Mutex<FabricData>,
}

impl Fabric {
    fn palm(&self, t: &Bound<'_, PyAny>) -> PyResult<Vec<f64>> {
        let v = values(
            t,
            "palm_target",
            7,
            "(x, y, z, qw, qx, qy, qz) in the root frame",
        )?;
        if v[3..].iter().map(|x| x * x).sum::<f64>().sqrt() <= 1e-9 {
            return Err(PyValueError::new_err(
                "palm_target's quaternion (qw, qx, qy, qz) has zero length",
            ));
        }
        Ok(v)
    }

    fn hand(&self, h: Option<&Bound<'_, PyAny>>) -> PyResult<Option<Vec<f64>>> {
        let nh = self.fabric.hand_indices().len();
        h.map(|h| {
            values(
                h,
                "hand_target",
                nh,
                "one value per hand joint (Fabric.hand_joints)",
            )
        })
        .transpose()
    }

    fn state(
        &self,
        q: &Bound<'_, PyAny>,
        qd: &Bound<'_, PyAny>,
        names: [&str; 2],
    ) -> PyResult<(Vec<f64>, Vec<f64>)> {
        let n = self.fabric.dof();
        Ok((
            vector(q, names[0], n)?.as_slice()?.to_vec(),
            vector(qd, names[1], n)?.as_slice()?.to_vec(),
        ))
    }
}

#[pymethods]
impl Fabric {
    #[new]
    #[pyo3(signature = (robot=None, config=None))]
    fn new(
        py: Python<'_>,
        robot: Option<&Bound<'_, PyAny>>,
        config: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<Self> {
        let model = model_arg(py, robot)?;
        let cfg = match config {
            None => Ok(FabricConfig::kuka_allegro()),
            Some(c) if c.is_instance_of::<PyDict>() => {
                let text: String = py.import("json")?.call_method1("dumps", (c,))?.extract()?;
                FabricConfig::from_json_with(ff::KUKA_ALLEGRO_JSON, &text)
            }
            Some(c) => {
                let path: std::path::PathBuf = c.extract().map_err(|_| {
                    PyValueError::new_err("config must be None, a dict, or the path of a JSON file")
                })?;
                FabricConfig::from_file(path)
            }
        }
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
        let fabric = ff::Fabric::new(&model, cfg).map_err(|e| {
            PyValueError::new_err(format!(
                "{e} (the default config is for the bundled kuka_allegro; give config= for another robot)"
            ))
        })?;
        let warnings = py.import("warnings")?;
        for w in fabric.warnings() {
            warnings.call_method1("warn", (w.as_str(),))?;
        }
        let data = Mutex::new(fabric.data());
        Ok(Fabric { fabric, data })
    }

    /// Number of joints.
    #[getter]
    fn dof(&self) -> usize {
        self.fabric.dof()
    }

    /// Joint names, in joint order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.fabric.model().joint_names.clone()
    }

    /// The hand joints (the order of `hand_target`).
    #[getter]
    fn hand_joints(&self) -> Vec<String> {
        self.fabric.config().hand_joints.clone()
    }

    /// The frame the palm targets are for.
    #[getter]
    fn palm_frame(&self) -> String {
        self.fabric.config().palm_frame.clone()
    }

    /// Length of the features a `Controller` stepping this fabric takes: 7 + hand joints.
    #[getter]
    fn n_features(&self) -> usize {
        self.fabric.n_features()
    }

    /// The default rollout step and the controller's policy step, s.
    #[getter]
    fn dt(&self) -> f64 {
        self.fabric.config().dt
    }

    /// The configuration in force, as a dict (the JSON file's layout, without comments).
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        py.import("json")?
            .call_method1("loads", (self.fabric.config().to_json(),))
    }

    /// The self-collision pairs checked, as (link, link) names (one entry per primitive pair).
    #[getter]
    fn collision_pairs(&self) -> Vec<(String, String)> {
        let p = self.fabric.primitives();
        self.fabric
            .pairs()
            .iter()
            .map(|&(i, j)| (p[i].link_name.clone(), p[j].link_name.clone()))
            .collect()
    }

    /// The features for `Controller(fabric).step(..., p)`: the palm target then the hand
    /// target (None: the default configuration's hand).
    #[pyo3(signature = (palm_target, hand_target=None))]
    fn features<'py>(
        &self,
        py: Python<'py>,
        palm_target: &Bound<'py, PyAny>,
        hand_target: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (t, h) = (self.palm(palm_target)?, self.hand(hand_target)?);
        Ok(PyArray1::from_vec(
            py,
            self.fabric.features(&t, h.as_deref()),
        ))
    }

    /// (n,) acceleration qdd at state (q, qd) towards `palm_target` = (x, y, z, qw, qx, qy,
    /// qz) in the root frame (the quaternion is normalised) and `hand_target` (one value per
    /// hand joint; None: the default configuration's hand).
    #[pyo3(signature = (q, qd, palm_target, hand_target=None))]
    fn acceleration<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        palm_target: &Bound<'py, PyAny>,
        hand_target: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let (q, qd) = self.state(q, qd, ["q", "qd"])?;
        let (t, h) = (self.palm(palm_target)?, self.hand(hand_target)?);
        let out = py
            .detach(|| {
                let mut d = self.data.lock().unwrap_or_else(|e| e.into_inner());
                self.fabric
                    .acceleration(&mut d, &q, &qd, &t, h.as_deref())?;
                Ok::<_, fc::EvalError>(d.qdd.clone())
            })
            .map_err(eval_err)?;
        Ok(PyArray1::from_vec(py, out))
    }

    /// Explicit-Euler rollout from (q0, qd0) towards fixed targets: returns (q, qd), each
    /// (steps + 1, n), the first row the initial state. `dt` defaults to the config's.
    #[pyo3(signature = (q0, qd0, palm_target, steps, dt=None, hand_target=None))]
    #[allow(clippy::too_many_arguments)]
    fn rollout<'py>(
        &self,
        py: Python<'py>,
        q0: &Bound<'py, PyAny>,
        qd0: &Bound<'py, PyAny>,
        palm_target: &Bound<'py, PyAny>,
        steps: i64,
        dt: Option<f64>,
        hand_target: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Trajectory<'py>> {
        if steps < 0 {
            return Err(PyValueError::new_err(format!(
                "steps must be >= 0, got {steps}"
            )));
        }
        let dt = dt.unwrap_or(self.fabric.config().dt);
        if !(dt.is_finite() && dt > 0.0) {
            return Err(PyValueError::new_err(format!(
                "dt must be a positive finite number, got {dt}"
            )));
        }
        let (q0, qd0) = self.state(q0, qd0, ["q0", "qd0"])?;
        let (t, h) = (self.palm(palm_target)?, self.hand(hand_target)?);
        let n = self.fabric.dof();
        let rows = steps as usize + 1;
        let qs = PyArray2::<f64>::zeros(py, [rows, n], false);
        let qds = PyArray2::<f64>::zeros(py, [rows, n], false);
        {
            let (mut wq, mut wqd) = (qs.readwrite(), qds.readwrite());
            let (bq, bqd) = (wq.as_slice_mut()?, wqd.as_slice_mut()?);
            py.detach(|| {
                let mut d = self.data.lock().unwrap_or_else(|e| e.into_inner());
                self.fabric
                    .rollout(&mut d, &q0, &qd0, &t, h.as_deref(), rows - 1, dt, bq, bqd)
            })
            .map_err(eval_err)?;
        }
        Ok((qs, qds))
    }

    /// What the last `acceleration` (or the last step of `rollout`) saw: position_error (m),
    /// orientation_error (rad), damping (1/s), execution_energy, min_table_distance and
    /// min_pair_distance (m; inf when nothing came near), rows.
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let i = self.data.lock().unwrap_or_else(|e| e.into_inner()).info;
        let d = PyDict::new(py);
        d.set_item("position_error", i.position_error)?;
        d.set_item("orientation_error", i.orientation_error)?;
        d.set_item("damping", i.damping)?;
        d.set_item("execution_energy", i.execution_energy)?;
        d.set_item("min_table_distance", i.min_table_distance)?;
        d.set_item("min_pair_distance", i.min_pair_distance)?;
        d.set_item("rows", i.rows)?;
        Ok(d)
    }

    /// Clearances at q: the smallest primitive-to-table distance and checked-pair distance
    /// (m), with their links: {"table", "table_link", "pair", "pair_links"}.
    fn clearances<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let q = vector(q, "q", self.fabric.dof())?.as_slice()?.to_vec();
        let c = self.fabric.clearances(&q).map_err(eval_err)?;
        let d = PyDict::new(py);
        d.set_item("table", c.table)?;
        d.set_item("table_link", c.table_link)?;
        d.set_item("pair", c.pair)?;
        d.set_item(
            "pair_links",
            PyList::new(py, [c.pair_links.0, c.pair_links.1])?,
        )?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        format!(
            "Fabric(dof={}, palm_frame={:?}, hand_joints={}, collision_pairs={})",
            self.fabric.dof(),
            self.fabric.config().palm_frame,
            self.fabric.hand_indices().len(),
            self.fabric.pairs().len()
        )
    }
}
