//! `ngf_rt.Robot`: URDF kinematics and gravity from Python.

use std::sync::Mutex;

use fabric_core::{self as fc, Data, FrameId, Model};
use nalgebra::DMatrixViewMut;
use numpy::{PyArray1, PyArray2, PyArray3, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::convert::{eval_err, model_err, vector};

/// A robot loaded from a URDF: kinematics (poses, Jacobians, Jd*qd) and gravity torques.
///
/// Joint order is the URDF document order of the actuated joints; all results are in the axes
/// of the URDF root link. Arrays are numpy float64; the GIL is released while computing.
#[pyclass(module = "ngf_rt", frozen)]
pub struct Robot {
    pub(crate) model: Model,
    data: Mutex<Data>,
    source: String,
    urdf: String,
}

impl Robot {
    fn from_model(model: Model, source: String, urdf: String) -> Self {
        let data = Mutex::new(Data::new(&model));
        Robot {
            model,
            data,
            source,
            urdf,
        }
    }

    fn frame(&self, name: &str) -> PyResult<FrameId> {
        self.model.frame_id(name).ok_or_else(|| {
            let names: Vec<&str> = self.model.links.iter().map(|l| l.name.as_str()).collect();
            PyValueError::new_err(format!(
                "unknown frame {name:?}; the robot's frames are {names:?}"
            ))
        })
    }

    /// Runs `f` on the workspace with the GIL released.
    fn with_data<T: Send>(
        &self,
        py: Python<'_>,
        f: impl FnOnce(&Model, &mut Data) -> T + Send,
    ) -> T {
        py.detach(|| {
            let mut data = self.data.lock().unwrap_or_else(|p| p.into_inner());
            f(&self.model, &mut data)
        })
    }
}

/// Issues the model's URDF warnings as Python `UserWarning`s.
fn warn_about(py: Python<'_>, model: &Model) -> PyResult<()> {
    for w in &model.warnings {
        let msg = std::ffi::CString::new(format!("URDF {:?}: {w}", model.name))
            .unwrap_or_else(|_| c"URDF warning".to_owned());
        PyErr::warn(
            py,
            &py.get_type::<pyo3::exceptions::PyUserWarning>(),
            &msg,
            1,
        )?;
    }
    Ok(())
}

/// A row-major `rows x cols` buffer seen as an nalgebra matrix.
fn row_major(
    buf: &mut [f64],
    rows: usize,
    cols: usize,
) -> DMatrixViewMut<'_, f64, nalgebra::Dyn, nalgebra::Dyn> {
    DMatrixViewMut::from_slice_with_strides_mut(buf, rows, cols, cols, 1)
}

fn write_pose(data: &Data, f: usize, out: &mut [f64]) {
    let (r, p) = (&data.rot[f], &data.pos[f]);
    for i in 0..3 {
        for j in 0..3 {
            out[4 * i + j] = r[(i, j)];
        }
        out[4 * i + 3] = p[i];
    }
    out[12..16].copy_from_slice(&[0.0, 0.0, 0.0, 1.0]);
}

#[pymethods]
impl Robot {
    /// Loads a URDF file. Raises FileNotFoundError / OSError if it cannot be read, and
    /// `ngf_rt.UrdfError` (a ValueError) naming the problem if it is not a usable tree.
    #[new]
    fn new(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let model = Model::from_urdf_file(&path).map_err(model_err)?;
        warn_about(py, &model)?;
        // the text the model was built from (read again: the loader streams it)
        let text = std::fs::read(&path)?;
        let text = String::from_utf8_lossy(&text).into_owned();
        Ok(Self::from_model(model, path.display().to_string(), text))
    }

    /// Builds a robot from URDF text.
    #[staticmethod]
    fn from_string(py: Python<'_>, urdf: &str) -> PyResult<Self> {
        let model = Model::from_urdf_str(urdf).map_err(model_err)?;
        warn_about(py, &model)?;
        Ok(Self::from_model(model, "<string>".into(), urdf.to_owned()))
    }

    /// The URDF text the robot was built from (for tools that rebuild it elsewhere: the MuJoCo
    /// scene of `ngf_rt.sim` does).
    #[getter]
    fn urdf(&self) -> &str {
        &self.urdf
    }

    /// What was odd but readable in the URDF (each also issued as a `UserWarning` on load).
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.model.warnings.clone()
    }

    /// Robot name from the URDF.
    #[getter]
    fn name(&self) -> &str {
        &self.model.name
    }

    /// SHA-256 (hex) of the URDF text; policy files record the one they were trained with.
    #[getter]
    fn urdf_sha256(&self) -> &str {
        &self.model.urdf_sha256
    }

    /// Number of actuated joints.
    #[getter]
    fn dof(&self) -> usize {
        self.model.dof()
    }

    /// Actuated joint names, in joint order.
    #[getter]
    fn joint_names(&self) -> Vec<String> {
        self.model.joint_names.clone()
    }

    /// Every frame (= link) name, parents before children.
    #[getter]
    fn frame_names(&self) -> Vec<String> {
        self.model.links.iter().map(|l| l.name.clone()).collect()
    }

    /// (n, 2) lower and upper position limits; -inf/+inf for continuous joints.
    #[getter]
    fn position_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        // (n, 2) also for n = 0 (from_vec2 of no rows would give (0, 0))
        let flat: Vec<f64> = self
            .model
            .lower
            .iter()
            .zip(&self.model.upper)
            .flat_map(|(l, u)| [*l, *u])
            .collect();
        numpy::PyArray1::from_vec(py, flat)
            .reshape([self.model.dof(), 2])
            .expect("2 n values")
    }

    /// (n,) velocity limits from the URDF.
    #[getter]
    fn velocity_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.model.velocity)
    }

    /// (n,) effort limits from the URDF.
    #[getter]
    fn effort_limits<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.model.effort)
    }

    /// (4, 4) homogeneous pose of `frame` in world.
    fn frame_pose<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        frame: &str,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let f = self.frame(frame)?;
        let q = vector(q, "q", self.model.dof())?;
        let q = q.as_slice()?;
        let out = PyArray2::<f64>::zeros(py, [4, 4], false);
        let mut w = out.readwrite();
        let buf = w.as_slice_mut()?;
        self.with_data(py, |m, d| {
            fc::forward_kinematics(m, d, q)?;
            write_pose(d, f.0, buf);
            Ok::<_, fc::EvalError>(())
        })
        .map_err(eval_err)?;
        drop(w);
        Ok(out)
    }

    /// (6, n) Jacobian of `frame`: linear velocity of its origin (rows 0-2), then angular.
    fn frame_jacobian<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        frame: &str,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.jacobian(py, q, frame, 6)
    }

    /// (3, n) Jacobian of the origin of `frame`.
    fn point_jacobian<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        frame: &str,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.jacobian(py, q, frame, 3)
    }

    /// (3,) Jd*qd of the origin of `frame`: its linear acceleration when qdd = 0.
    fn point_jdot_qdot<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        frame: &str,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let f = self.frame(frame)?;
        let n = self.model.dof();
        let (q, qd) = (vector(q, "q", n)?, vector(qd, "qd", n)?);
        let (q, qd) = (q.as_slice()?, qd.as_slice()?);
        let a = self
            .with_data(py, |m, d| {
                fc::forward_velocities(m, d, q, qd)?;
                fc::point_jdot_qdot(m, d, f)
            })
            .map_err(eval_err)?;
        Ok(PyArray1::from_slice(py, a.as_slice()))
    }

    /// (n,) gravity torques g(q), gravity (0, 0, -9.81) in world.
    fn gravity_torques<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let n = self.model.dof();
        let q = vector(q, "q", n)?;
        let q = q.as_slice()?;
        let out = PyArray1::<f64>::zeros(py, n, false);
        let mut w = out.readwrite();
        let tau = w.as_slice_mut()?;
        self.with_data(py, |m, d| fc::gravity_torques(m, d, q, tau))
            .map_err(eval_err)?;
        drop(w);
        Ok(out)
    }

    /// (n,) inverse dynamics M(q) qdd + C(q, qd) qd + g(q) (recursive Newton-Euler).
    fn inverse_dynamics<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        qd: &Bound<'py, PyAny>,
        qdd: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let n = self.model.dof();
        let (q, qd, qdd) = (
            vector(q, "q", n)?,
            vector(qd, "qd", n)?,
            vector(qdd, "qdd", n)?,
        );
        let (q, qd, qdd) = (q.as_slice()?, qd.as_slice()?, qdd.as_slice()?);
        let out = PyArray1::<f64>::zeros(py, n, false);
        let mut w = out.readwrite();
        let tau = w.as_slice_mut()?;
        self.with_data(py, |m, d| fc::rnea(m, d, q, qd, qdd, tau))
            .map_err(eval_err)?;
        drop(w);
        Ok(out)
    }

    /// Several frames for one state in one call. Returns a dict of stacked arrays, frames in
    /// the order given: `pose` (m, 4, 4), `jacobian` (m, 6, n), and, when `qd` is given,
    /// `jdot_qdot` (m, 3).
    #[pyo3(signature = (q, frames, qd=None))]
    fn frames<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        frames: Vec<String>,
        qd: Option<&Bound<'py, PyAny>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let n = self.model.dof();
        let ids = frames
            .iter()
            .map(|f| self.frame(f))
            .collect::<PyResult<Vec<_>>>()?;
        let q = vector(q, "q", n)?;
        let q = q.as_slice()?;
        let qd = qd.map(|v| vector(v, "qd", n)).transpose()?;
        let qd = qd.as_ref().map(|v| v.as_slice()).transpose()?;
        let m = ids.len();
        let poses = PyArray3::<f64>::zeros(py, [m, 4, 4], false);
        let jacs = PyArray3::<f64>::zeros(py, [m, 6, n], false);
        let accs = PyArray2::<f64>::zeros(py, [m, 3], false);
        {
            let (mut pw, mut jw, mut aw) = (poses.readwrite(), jacs.readwrite(), accs.readwrite());
            let (pbuf, jbuf, abuf) = (pw.as_slice_mut()?, jw.as_slice_mut()?, aw.as_slice_mut()?);
            self.with_data(py, |model, d| {
                match qd {
                    Some(qd) => fc::forward_velocities(model, d, q, qd)?,
                    None => fc::forward_kinematics(model, d, q)?,
                }
                for (k, f) in ids.iter().enumerate() {
                    write_pose(d, f.0, &mut pbuf[16 * k..16 * (k + 1)]);
                    fc::frame_jacobian(
                        model,
                        d,
                        *f,
                        &mut row_major(&mut jbuf[6 * n * k..6 * n * (k + 1)], 6, n),
                    )?;
                    abuf[3 * k..3 * k + 3].copy_from_slice(d.acc[f.0].as_slice());
                }
                Ok::<_, fc::EvalError>(())
            })
            .map_err(eval_err)?;
        }
        let out = PyDict::new(py);
        out.set_item("pose", poses)?;
        out.set_item("jacobian", jacs)?;
        if qd.is_some() {
            out.set_item("jdot_qdot", accs)?;
        }
        Ok(out)
    }

    /// Frame origins for a batch of configurations `q` (B, n): `position` (B, m, 3) and, with
    /// `jacobians=True`, the point Jacobians `jacobian` (B, m, 3, n), frames in the order
    /// given. What the trainer's loss and the imitation error use (one call per batch).
    #[pyo3(signature = (q, frames, jacobians=false))]
    fn points<'py>(
        &self,
        py: Python<'py>,
        q: numpy::PyReadonlyArray2<'py, f64>,
        frames: Vec<String>,
        jacobians: bool,
    ) -> PyResult<Bound<'py, PyDict>> {
        use numpy::{PyArray4, PyUntypedArrayMethods};
        let n = self.model.dof();
        let ids = frames
            .iter()
            .map(|f| self.frame(f))
            .collect::<PyResult<Vec<_>>>()?;
        if q.shape()[1] != n {
            return Err(PyValueError::new_err(format!(
                "q must have shape (B, {n}), got ({}, {})",
                q.shape()[0],
                q.shape()[1]
            )));
        }
        let qs = q
            .as_slice()
            .map_err(|_| PyValueError::new_err("q must be C-contiguous"))?;
        if let Some(i) = qs.iter().position(|v| !v.is_finite()) {
            return Err(PyValueError::new_err(format!(
                "q[{}, {}] is not finite ({})",
                i / n,
                i % n,
                qs[i]
            )));
        }
        let (b, m) = (q.shape()[0], ids.len());
        let pos = PyArray3::<f64>::zeros(py, [b, m, 3], false);
        let jac = PyArray4::<f64>::zeros(py, [if jacobians { b } else { 0 }, m, 3, n], false);
        {
            let (mut pw, mut jw) = (pos.readwrite(), jac.readwrite());
            let (pbuf, jbuf) = (pw.as_slice_mut()?, jw.as_slice_mut()?);
            self.with_data(py, |model, d| {
                for r in 0..b {
                    fc::forward_kinematics(model, d, &qs[r * n..(r + 1) * n])?;
                    for (k, f) in ids.iter().enumerate() {
                        let at = (r * m + k) * 3;
                        pbuf[at..at + 3].copy_from_slice(d.pos[f.0].as_slice());
                        if jacobians {
                            let j = &mut jbuf[at * n..(at + 3) * n];
                            fc::point_jacobian(model, d, *f, &mut row_major(j, 3, n))?;
                        }
                    }
                }
                Ok::<_, fc::EvalError>(())
            })
            .map_err(eval_err)?;
        }
        let out = PyDict::new(py);
        out.set_item("position", pos)?;
        if jacobians {
            out.set_item("jacobian", jac)?;
        }
        Ok(out)
    }

    /// The flat kinematic tree, for tools that rebuild the same kinematics elsewhere (the torch
    /// trainer does). Links are in topological order (parents first). Keys: `link_names`,
    /// `joint_names` (the joint from each link's parent, "" for the root), `parent` (L,) int,
    /// -1 for the root; `kind` (L,) list of "fixed" | "revolute" | "prismatic"; `origin_rot`
    /// (L, 3, 3) and `origin_pos` (L, 3), the joint frame in the parent link frame; `axis`
    /// (L, 3), unit, in the joint frame; `coord` (L,) int, the q index driving the joint or -1;
    /// `multiplier`, `offset` (L,): joint value = multiplier * q[coord] + offset; `mass` (L,),
    /// `com` (L, 3), `inertia` (L, 3, 3) about the centre of mass in link axes.
    fn kinematic_tree<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let links = &self.model.links;
        let l = links.len();
        let flat3 =
            |f: &dyn Fn(&fc::Link) -> [f64; 3]| -> Vec<f64> { links.iter().flat_map(f).collect() };
        let flat9 = |f: &dyn Fn(&fc::Link) -> nalgebra::Matrix3<f64>| -> Vec<f64> {
            links
                .iter()
                .flat_map(|k| f(k).transpose().as_slice().to_vec())
                .collect()
        };
        let out = PyDict::new(py);
        out.set_item(
            "link_names",
            links.iter().map(|k| k.name.clone()).collect::<Vec<_>>(),
        )?;
        out.set_item(
            "joint_names",
            links
                .iter()
                .map(|k| k.joint_name.clone())
                .collect::<Vec<_>>(),
        )?;
        let parent: Vec<i64> = links
            .iter()
            .map(|k| k.parent.map_or(-1, |p| p as i64))
            .collect();
        out.set_item("parent", PyArray1::from_slice(py, &parent))?;
        let kind: Vec<&str> = links
            .iter()
            .map(|k| match k.kind {
                fc::JointKind::Fixed => "fixed",
                fc::JointKind::Revolute => "revolute",
                fc::JointKind::Prismatic => "prismatic",
            })
            .collect();
        out.set_item("kind", kind)?;
        let rot = flat9(&|k| k.origin_rot);
        out.set_item(
            "origin_rot",
            PyArray1::from_slice(py, &rot).reshape([l, 3, 3])?,
        )?;
        let pos = flat3(&|k| k.origin_pos.into());
        out.set_item(
            "origin_pos",
            PyArray1::from_slice(py, &pos).reshape([l, 3])?,
        )?;
        let axis = flat3(&|k| k.axis.into());
        out.set_item("axis", PyArray1::from_slice(py, &axis).reshape([l, 3])?)?;
        let coord: Vec<i64> = links
            .iter()
            .map(|k| k.coord.map_or(-1, |c| c as i64))
            .collect();
        out.set_item("coord", PyArray1::from_slice(py, &coord))?;
        let mult: Vec<f64> = links.iter().map(|k| k.multiplier).collect();
        out.set_item("multiplier", PyArray1::from_slice(py, &mult))?;
        let off: Vec<f64> = links.iter().map(|k| k.offset).collect();
        out.set_item("offset", PyArray1::from_slice(py, &off))?;
        let mass: Vec<f64> = links.iter().map(|k| k.mass).collect();
        out.set_item("mass", PyArray1::from_slice(py, &mass))?;
        let com = flat3(&|k| k.com.into());
        out.set_item("com", PyArray1::from_slice(py, &com).reshape([l, 3])?)?;
        let inertia = flat9(&|k| k.inertia);
        out.set_item(
            "inertia",
            PyArray1::from_slice(py, &inertia).reshape([l, 3, 3])?,
        )?;
        Ok(out)
    }

    /// The robot's default drive model (what the motors and gears add to the URDF's rigid
    /// bodies; fabric-core `drive.rs` states it once): a dict of (n,) float64 arrays
    /// `armature` (kg m^2), `damping` (N m s/rad) and `friction` (dry, N m), used by the
    /// simulated plant of `run_loop` and by the MuJoCo scene of `ngf_rt.sim`.
    fn default_drive<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let drive = fc::DriveModel::default_for(&self.model);
        let out = PyDict::new(py);
        out.set_item("armature", PyArray1::from_slice(py, &drive.armature))?;
        out.set_item("damping", PyArray1::from_slice(py, &drive.damping))?;
        out.set_item("friction", PyArray1::from_slice(py, &drive.friction))?;
        Ok(out)
    }

    fn __repr__(&self) -> String {
        format!(
            "Robot(name={:?}, dof={}, frames={}, source={:?})",
            self.model.name,
            self.model.dof(),
            self.model.nframes(),
            self.source
        )
    }
}

impl Robot {
    fn jacobian<'py>(
        &self,
        py: Python<'py>,
        q: &Bound<'py, PyAny>,
        frame: &str,
        rows: usize,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let f = self.frame(frame)?;
        let n = self.model.dof();
        let q = vector(q, "q", n)?;
        let q = q.as_slice()?;
        let out = PyArray2::<f64>::zeros(py, [rows, n], false);
        let mut w = out.readwrite();
        let buf = w.as_slice_mut()?;
        self.with_data(py, |m, d| {
            fc::forward_kinematics(m, d, q)?;
            let mut view = row_major(buf, rows, n);
            if rows == 6 {
                fc::frame_jacobian(m, d, f, &mut view)
            } else {
                fc::point_jacobian(m, d, f, &mut view)
            }
        })
        .map_err(eval_err)?;
        drop(w);
        Ok(out)
    }
}
