//! The hand-designed geometric fabric (after Van Wyk et al., "Geometric Fabrics", RA-L 2022):
//! reactive motion of the whole robot towards a palm pose and a hand posture, that avoids the
//! joint limits, the joint speed limits, the table and self-collision, resolves the arm's
//! redundancy, and runs at a stated execution speed. The baseline EEF-GF drives it
//! (Appendix E.4 of the NGF paper); it is also usable on its own.
//!
//! **Structure** (the NGF's: task maps, metrics, pullback, one solve). Every term is a set of
//! scalar *rows*: a task coordinate `x(q)` with its Jacobian row `J` (`xd = J qd`), its
//! curvature `Jd qd`, a metric `g >= 0`, a geometry acceleration `a_geo` (HD2: scaling `qd`
//! by `s` scales it by `s^2`) and a forcing acceleration `a_force`. Vector terms with an
//! isotropic metric (the attractors) are one row per coordinate. Rows are pulled back and
//! summed like the NGF's terms (Appendix A):
//!
//! ```text
//! M       = base_metric I + sum_rows g J^T J
//! r_geo   = sum_rows g J^T (a_geo - Jd qd)        y_geo   = M^-1 r_geo
//! r_force = sum_rows g J^T a_force                y_force = M^-1 r_force
//! ```
//!
//! (one Cholesky factorisation and two solves, the NGF's dense kernels in `crate::dense`), then
//! energised, damped and speed-controlled
//! ([`energy`]). The terms, one module each: [`attractor`] (palm position), [`orientation`]
//! (palm orientation), [`limits`] (joint limits, both bounds), [`speed`] (joint speed limits),
//! [`posture`] (redundancy resolution), [`fingers`] (finger joint targets), [`collision`]
//! (table plane and self-collision); [`barrier`] is the barrier the limits and collisions
//! share. The parameters: [`config`] (one JSON file).
//!
//! **Runtime.** [`Fabric`] is immutable (model, config, collision pairs); a [`FabricData`]
//! holds every buffer, so [`Fabric::acceleration`] allocates nothing, and the same inputs give
//! the same bits.
//!
//! **Features** (what a controller passes as `p`): `[x, y, z, qw, qx, qy, qz]` of the palm
//! target in the root frame, then the hand target (one value per hand joint).

pub mod attractor;
pub mod barrier;
pub mod collision;
pub mod config;
pub mod energy;
pub mod fingers;
pub mod grad;
pub mod limits;
pub mod orientation;
pub mod posture;
pub mod speed;

use nalgebra::{DMatrix, Matrix3, Quaternion, UnitQuaternion, Vector3};

pub use attractor::AttractorParams;
pub use barrier::{BarrierParams, BarrierValue};
pub use collision::{CollisionParams, Primitive};
pub use config::{FabricConfig, FabricConfigError, KUKA_ALLEGRO_JSON};
pub use energy::{DampingParams, EnergyParams};
pub use grad::FabricGrad;
pub use orientation::OrientationParams;
pub use posture::PostureParams;
pub use speed::SpeedLimitParams;

use crate::data::Data;
use crate::dense;
use crate::error::EvalError;
use crate::jacobian::frame_jacobian;
use crate::kernels::padded;
use crate::kinematics::{check_len, forward_kinematics, forward_velocities};
use crate::model::{FrameId, Model};

/// The terms of the fabric.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Term {
    /// Palm position attractor ([`attractor`]).
    Position,
    /// Palm orientation attractor ([`orientation`]).
    Orientation,
    /// Joint-limit barriers ([`limits`]).
    Limits,
    /// Joint speed limits ([`speed`]).
    SpeedLimits,
    /// Posture / redundancy resolution ([`posture`]).
    Posture,
    /// Finger joint targets ([`fingers`]).
    Fingers,
    /// Table plane ([`collision`]).
    Table,
    /// Self-collision ([`collision`]).
    SelfCollision,
}

impl Term {
    /// Every term, in evaluation order.
    pub const ALL: [Term; 8] = [
        Term::Position,
        Term::Orientation,
        Term::Limits,
        Term::SpeedLimits,
        Term::Posture,
        Term::Fingers,
        Term::Table,
        Term::SelfCollision,
    ];

    /// The term's name (its config section).
    pub fn name(self) -> &'static str {
        match self {
            Term::Position => "position",
            Term::Orientation => "orientation",
            Term::Limits => "limits",
            Term::SpeedLimits => "speed_limits",
            Term::Posture => "posture",
            Term::Fingers => "fingers",
            Term::Table => "table",
            Term::SelfCollision => "self_collision",
        }
    }
}

/// One scalar task coordinate of a term (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Task coordinate (an error, a distance, ...).
    pub x: f64,
    /// Its rate `J qd`.
    pub xd: f64,
    /// Metric.
    pub g: f64,
    /// Geometry acceleration (HD2).
    pub a_geo: f64,
    /// Forcing acceleration.
    pub a_force: f64,
    /// `Jd qd`.
    pub curvature: f64,
}

/// Receives the rows of an evaluation.
pub(crate) trait Sink {
    /// A row whose Jacobian `jac` (length n) is non-zero only at `cols` (sorted, distinct);
    /// `id` tells the term's rows apart (see [`Fabric::rows`]).
    fn row(&mut self, term: Term, id: usize, row: &Row, jac: &[f64], cols: &[usize]);
    /// A row on joint coordinate `i`: `J = sign e_i`, no curvature.
    fn coord(&mut self, term: Term, id: usize, i: usize, sign: f64, row: &Row);
}

/// The pullback: sums rows into `M` (its upper triangle, row-major with stride `s`, the
/// layout of [`crate::dense::cholesky`]), `r_geo`, `r_force`.
struct Accumulator<'a> {
    s: usize,
    m: &'a mut [f64],
    rg: &'a mut [f64],
    rf: &'a mut [f64],
    rows: usize,
}

impl Sink for Accumulator<'_> {
    #[inline]
    fn row(&mut self, _: Term, _: usize, r: &Row, jac: &[f64], cols: &[usize]) {
        let w = r.a_geo - r.curvature;
        for (k, &a) in cols.iter().enumerate() {
            let ga = r.g * jac[a];
            self.rg[a] += ga * w;
            self.rf[a] += ga * r.a_force;
            let m = &mut self.m[a * self.s..(a + 1) * self.s];
            for &b in &cols[k..] {
                m[b] += ga * jac[b];
            }
        }
        self.rows += 1;
    }

    #[inline]
    fn coord(&mut self, _: Term, _: usize, i: usize, sign: f64, r: &Row) {
        self.m[i * self.s + i] += r.g;
        self.rg[i] += sign * r.g * r.a_geo;
        self.rf[i] += sign * r.g * r.a_force;
        self.rows += 1;
    }
}

/// What the last evaluation saw (for logs and tests).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct FabricInfo {
    /// |palm position - target|, m.
    pub position_error: f64,
    /// Rotation angle between the palm and its target, rad.
    pub orientation_error: f64,
    /// Total damping `beta`, 1/s.
    pub damping: f64,
    /// Execution energy `K = sum (qd_i / v_i)^2 / 2`.
    pub execution_energy: f64,
    /// Smallest primitive-to-table distance, m (inf without the table term).
    pub min_table_distance: f64,
    /// Smallest distance among the pairs the bounding-sphere test let through, m (inf when
    /// none came near).
    pub min_pair_distance: f64,
    /// Rows summed (engaged barriers included).
    pub rows: usize,
}

/// Per-evaluation scratch.
pub(crate) struct Work {
    pub(crate) kin: Data,
    pub(crate) jac6: DMatrix<f64>,
    /// One Jacobian row (only the columns a row names are meaningful).
    pub(crate) row: Vec<f64>,
    pub(crate) e: Vec<f64>,
    pub(crate) ed: Vec<f64>,
    pub(crate) a: Vec<f64>,
    pub(crate) prims: Vec<collision::WorldPrim>,
    pub(crate) palm_target: Vector3<f64>,
    pub(crate) target_rot: Matrix3<f64>,
    pub(crate) hand_target: Vec<f64>,
}

/// Every buffer an evaluation needs. Allocate it once ([`Fabric::data`]) before the loop.
pub struct FabricData {
    pub(crate) work: Work,
    /// The combined metric's upper triangle, n rows of stride `padded(n)`.
    m: Vec<f64>,
    /// Its Cholesky factor ([`crate::dense::cholesky`]): `L` and `L^T` below / above the
    /// diagonal, and the diagonal's reciprocals.
    l: Vec<f64>,
    lt: Vec<f64>,
    inv: Vec<f64>,
    /// `r_geo` and `r_force` (padded), then the solutions.
    rg: Vec<f64>,
    rf: Vec<f64>,
    /// The last acceleration.
    pub qdd: Vec<f64>,
    /// What the last evaluation saw.
    pub info: FabricInfo,
}

/// The fabric bound to a robot: immutable after construction.
#[derive(Debug, Clone)]
pub struct Fabric {
    pub(crate) model: Model,
    pub(crate) cfg: FabricConfig,
    pub(crate) palm: FrameId,
    pub(crate) hand_idx: Vec<usize>,
    pub(crate) posture_idx: Vec<usize>,
    /// The palm's support columns (sorted).
    pub(crate) palm_cols: Vec<usize>,
    pub(crate) collision: collision::CollisionSet,
    inv_v2: Vec<f64>,
    warnings: Vec<String>,
}

/// Rotation matrix of the unit quaternion `(w, x, y, z)` (normalised here).
fn rotation(quat: &[f64]) -> Result<Matrix3<f64>, EvalError> {
    let q = Quaternion::new(quat[0], quat[1], quat[2], quat[3]);
    if q.norm() <= 1e-9 {
        return Err(EvalError::Invalid(
            "the palm target's quaternion (qw, qx, qy, qz) has zero length",
        ));
    }
    Ok(*UnitQuaternion::from_quaternion(q)
        .to_rotation_matrix()
        .matrix())
}

impl Fabric {
    /// Binds `cfg` to `model`; `Err` names what does not fit (an unknown frame or joint, a
    /// default configuration of the wrong length or outside the limits, a joint without a
    /// velocity limit).
    pub fn new(model: &Model, cfg: FabricConfig) -> Result<Self, FabricConfigError> {
        let n = model.dof();
        let bad = |m: String| Err(FabricConfigError(m));
        let Some(palm) = model.frame_id(&cfg.palm_frame) else {
            return bad(format!(
                "\"palm_frame\": the robot has no frame {:?}",
                cfg.palm_frame
            ));
        };
        let mut hand_idx = Vec::with_capacity(cfg.hand_joints.len());
        for h in &cfg.hand_joints {
            match model.joint_index(h) {
                Some(i) if !hand_idx.contains(&i) => hand_idx.push(i),
                Some(_) => return bad(format!("\"hand_joints\": {h:?} is named twice")),
                None => return bad(format!("\"hand_joints\": the robot has no joint {h:?}")),
            }
        }
        if cfg.default_config.len() != n {
            return bad(format!(
                "\"default_config\" has {} values, the robot {n} joints",
                cfg.default_config.len()
            ));
        }
        for i in 0..n {
            let v = cfg.default_config[i];
            if v < model.lower[i] || v > model.upper[i] {
                return bad(format!(
                    "\"default_config\": joint {:?} at {v} is outside its limits [{}, {}]",
                    model.joint_names[i], model.lower[i], model.upper[i]
                ));
            }
            let vl = model.velocity[i];
            if !(vl > 0.0 && vl.is_finite()) {
                return bad(format!(
                    "joint {:?} has no usable velocity limit ({vl}); the fabric's speed control needs one",
                    model.joint_names[i]
                ));
            }
        }
        let posture_idx = (0..n).filter(|i| !hand_idx.contains(i)).collect();
        let mut palm_cols: Vec<usize> = model.support_of(palm.0).map(|s| s.coord).collect();
        palm_cols.sort_unstable();
        palm_cols.dedup();
        let (collision, meshes) =
            collision::CollisionSet::new(model, &cfg.collision, &cfg.default_config);
        let mut warnings = Vec::new();
        if meshes > 0 {
            warnings.push(format!(
                "{meshes} mesh collision element(s) are not modelled by the fabric's collision terms"
            ));
        }
        Ok(Fabric {
            inv_v2: model.velocity.iter().map(|v| 1.0 / (v * v)).collect(),
            model: model.clone(),
            palm,
            hand_idx,
            posture_idx,
            palm_cols,
            collision,
            cfg,
            warnings,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FabricConfig {
        &self.cfg
    }

    /// The robot model.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.model.dof()
    }

    /// Length of the feature vector: 7 (palm pose) + the hand joints.
    pub fn n_features(&self) -> usize {
        7 + self.hand_idx.len()
    }

    /// Indices of the hand joints (config order).
    pub fn hand_indices(&self) -> &[usize] {
        &self.hand_idx
    }

    /// The collision primitives.
    pub fn primitives(&self) -> &[Primitive] {
        &self.collision.prims
    }

    /// The self-collision pairs checked (indices into [`Fabric::primitives`]).
    pub fn pairs(&self) -> &[(usize, usize)] {
        &self.collision.pairs
    }

    /// What construction noticed (e.g. mesh collisions it cannot model).
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// A workspace (the only allocation; do it before the control loop).
    pub fn data(&self) -> FabricData {
        let n = self.dof();
        let s = padded(n);
        let wide = n.max(6);
        FabricData {
            work: Work {
                kin: Data::new(&self.model),
                jac6: DMatrix::zeros(6, n),
                row: vec![0.0; n],
                e: vec![0.0; wide],
                ed: vec![0.0; wide],
                a: vec![0.0; wide],
                prims: vec![Default::default(); self.collision.prims.len()],
                palm_target: Vector3::zeros(),
                target_rot: Matrix3::identity(),
                hand_target: vec![0.0; self.hand_idx.len()],
            },
            m: vec![0.0; n * s],
            l: vec![0.0; n * s],
            lt: vec![0.0; n * s],
            inv: vec![0.0; n],
            rg: vec![0.0; s],
            rf: vec![0.0; s],
            qdd: vec![0.0; n],
            info: FabricInfo::default(),
        }
    }

    /// The features for a palm target `(x, y, z, qw, qx, qy, qz)` and a hand target (`None`:
    /// the default configuration's hand).
    pub fn features(&self, palm_target: &[f64], hand_target: Option<&[f64]>) -> Vec<f64> {
        let mut p = palm_target.to_vec();
        match hand_target {
            Some(h) => p.extend_from_slice(h),
            None => p.extend(self.hand_idx.iter().map(|&i| self.cfg.default_config[i])),
        }
        p
    }

    fn set_targets(
        &self,
        w: &mut Work,
        palm_target: &[f64],
        hand_target: Option<&[f64]>,
    ) -> Result<(), EvalError> {
        check_len("palm_target", palm_target, 7)?;
        if !palm_target.iter().all(|v| v.is_finite()) {
            return Err(EvalError::NonFinite {
                what: "the palm target",
            });
        }
        w.palm_target = Vector3::new(palm_target[0], palm_target[1], palm_target[2]);
        w.target_rot = rotation(&palm_target[3..7])?;
        match hand_target {
            Some(h) => {
                check_len("hand_target", h, self.hand_idx.len())?;
                if !h.iter().all(|v| v.is_finite()) {
                    return Err(EvalError::NonFinite {
                        what: "the hand target",
                    });
                }
                w.hand_target.copy_from_slice(h);
            }
            None => {
                for (t, &i) in w.hand_target.iter_mut().zip(&self.hand_idx) {
                    *t = self.cfg.default_config[i];
                }
            }
        }
        Ok(())
    }

    fn check_state(&self, q: &[f64], qd: &[f64]) -> Result<(), EvalError> {
        let n = self.dof();
        check_len("q", q, n)?;
        check_len("qd", qd, n)?;
        if !q.iter().chain(qd).all(|v| v.is_finite()) {
            return Err(EvalError::NonFinite {
                what: "the state (q, qd)",
            });
        }
        Ok(())
    }

    /// Kinematics of the state and every term's rows into `sink`.
    fn emit<S: Sink>(
        &self,
        w: &mut Work,
        q: &[f64],
        qd: &[f64],
        sink: &mut S,
        info: &mut FabricInfo,
    ) -> Result<(), EvalError> {
        forward_velocities(&self.model, &mut w.kin, q, qd)?;
        frame_jacobian(&self.model, &w.kin, self.palm, &mut w.jac6)?;
        attractor::emit_position(self, w, sink, info);
        orientation::emit(self, w, sink, info);
        limits::emit(self, q, qd, sink);
        speed::emit(self, qd, sink);
        posture::emit(self, q, qd, sink);
        fingers::emit(self, w, q, qd, sink);
        collision::emit(self, w, sink, info);
        Ok(())
    }

    /// The acceleration for state `(q, qd)`, palm target `(x, y, z, qw, qx, qy, qz)` (root
    /// frame; the quaternion need not be unit) and hand target (`None`: the default
    /// configuration's hand), into `d.qdd`; `d.info` tells what it saw. Allocation-free.
    pub fn acceleration(
        &self,
        d: &mut FabricData,
        q: &[f64],
        qd: &[f64],
        palm_target: &[f64],
        hand_target: Option<&[f64]>,
    ) -> Result<(), EvalError> {
        self.check_state(q, qd)?;
        self.set_targets(&mut d.work, palm_target, hand_target)?;
        self.evaluate(d, q, qd)
    }

    /// [`Fabric::acceleration`] with the targets as one feature vector `p` (palm pose, then
    /// the hand target; [`Fabric::n_features`] values). Allocation-free.
    pub fn acceleration_features(
        &self,
        d: &mut FabricData,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        check_len("p", p, self.n_features())?;
        self.acceleration(d, q, qd, &p[..7], Some(&p[7..]))
    }

    fn evaluate(&self, d: &mut FabricData, q: &[f64], qd: &[f64]) -> Result<(), EvalError> {
        let n = self.dof();
        let s = padded(n);
        d.m.fill(0.0);
        for i in 0..n {
            d.m[i * s + i] = self.cfg.base_metric;
        }
        d.rg.fill(0.0);
        d.rf.fill(0.0);
        let mut info = FabricInfo::default();
        let rows = {
            let mut acc = Accumulator {
                s,
                m: &mut d.m,
                rg: &mut d.rg,
                rf: &mut d.rf,
                rows: 0,
            };
            self.emit(&mut d.work, q, qd, &mut acc, &mut info)?;
            acc.rows
        };
        info.rows = rows;
        // one factorisation, two solves: the NGF's dense kernels
        dense::cholesky(&d.m, n, &mut d.l, &mut d.lt, &mut d.inv)
            .map_err(EvalError::NotPositiveDefinite)?;
        dense::solve2(&d.l, &d.lt, &d.inv, n, &mut d.rg, &mut d.rf);
        let (yg, yf) = (&d.rg[..n], &d.rf[..n]);
        let palm_error = if self.cfg.position.enabled {
            info.position_error
        } else {
            0.0
        };
        let (beta, k) = energy::finish(
            &self.cfg.damping,
            &self.cfg.energy,
            qd,
            yg,
            yf,
            &self.inv_v2,
            palm_error,
            &mut d.qdd,
        );
        info.damping = beta;
        info.execution_energy = k;
        d.info = info;
        if d.qdd.iter().all(|v| v.is_finite()) {
            Ok(())
        } else {
            Err(EvalError::NonFinite {
                what: "the fabric's acceleration",
            })
        }
    }

    /// A `steps`-step explicit-Euler rollout (Algorithm 2: `q += qd dt`, then
    /// `qd += qdd(q_old, qd_old) dt`) from `(q0, qd0)` towards fixed targets: rows of `q_out` /
    /// `qd_out` (row-major, `(steps + 1) x n`) are the states, the first the initial one.
    /// Allocation-free.
    #[allow(clippy::too_many_arguments)]
    pub fn rollout(
        &self,
        d: &mut FabricData,
        q0: &[f64],
        qd0: &[f64],
        palm_target: &[f64],
        hand_target: Option<&[f64]>,
        steps: usize,
        dt: f64,
        q_out: &mut [f64],
        qd_out: &mut [f64],
    ) -> Result<(), EvalError> {
        let n = self.dof();
        check_len("q0", q0, n)?;
        check_len("qd0", qd0, n)?;
        check_len("q_out", q_out, (steps + 1) * n)?;
        check_len("qd_out", qd_out, (steps + 1) * n)?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(EvalError::Invalid("dt must be a positive finite number"));
        }
        self.check_state(q0, qd0)?;
        self.set_targets(&mut d.work, palm_target, hand_target)?;
        q_out[..n].copy_from_slice(q0);
        qd_out[..n].copy_from_slice(qd0);
        for s in 0..steps {
            let (done_q, next_q) = q_out.split_at_mut((s + 1) * n);
            let (done_qd, next_qd) = qd_out.split_at_mut((s + 1) * n);
            let (q, qd) = (&done_q[s * n..], &done_qd[s * n..]);
            self.evaluate(d, q, qd)?;
            for i in 0..n {
                next_q[i] = q[i] + qd[i] * dt;
                next_qd[i] = qd[i] + d.qdd[i] * dt;
            }
        }
        Ok(())
    }

    /// Every row of every term at `(q, qd)` with the given targets, as `(term, id, row, J)`
    /// with `J` the full Jacobian row (n values) and `id` the row's name within its term: the
    /// coordinate (position 0-2, orientation 0-5: x axis then z axis), the joint (posture,
    /// fingers, speed limits), `2 joint` / `2 joint + 1` (lower / upper limit), the primitive
    /// (table) or the pair (self-collision, index into [`Fabric::pairs`]). For tests and
    /// inspection: it allocates.
    pub fn rows(
        &self,
        q: &[f64],
        qd: &[f64],
        palm_target: &[f64],
        hand_target: Option<&[f64]>,
    ) -> Result<Vec<RowRecord>, EvalError> {
        struct Recorder {
            n: usize,
            rows: Vec<RowRecord>,
        }
        impl Sink for Recorder {
            fn row(&mut self, term: Term, id: usize, r: &Row, jac: &[f64], cols: &[usize]) {
                let mut j = vec![0.0; self.n];
                for &c in cols {
                    j[c] = jac[c];
                }
                self.rows.push(RowRecord {
                    term,
                    id,
                    row: *r,
                    jacobian: j,
                });
            }
            fn coord(&mut self, term: Term, id: usize, i: usize, sign: f64, r: &Row) {
                let mut j = vec![0.0; self.n];
                j[i] = sign;
                self.rows.push(RowRecord {
                    term,
                    id,
                    row: *r,
                    jacobian: j,
                });
            }
        }
        self.check_state(q, qd)?;
        let mut d = self.data();
        self.set_targets(&mut d.work, palm_target, hand_target)?;
        let mut rec = Recorder {
            n: self.dof(),
            rows: Vec::new(),
        };
        let mut info = FabricInfo::default();
        self.emit(&mut d.work, q, qd, &mut rec, &mut info)?;
        Ok(rec.rows)
    }

    /// The smallest distance of any moving primitive to the table plane and of any checked
    /// pair (every pair, no bounding-sphere shortcut), with the pair's link names, at `q`.
    /// For tests and monitoring: it allocates.
    pub fn clearances(&self, q: &[f64]) -> Result<Clearances, EvalError> {
        check_len("q", q, self.dof())?;
        let set = &self.collision;
        let mut data = Data::new(&self.model);
        forward_kinematics(&self.model, &mut data, q)?;
        let mut world = vec![collision::WorldPrim::default(); set.prims.len()];
        set.world(&data, &mut world);
        let mut c = Clearances {
            table: f64::INFINITY,
            table_link: String::new(),
            pair: f64::INFINITY,
            pair_links: (String::new(), String::new()),
        };
        for i in 0..set.prims.len() {
            if set.prims[i].table {
                let (p, r) = set.lowest(&data, &world, i);
                let x = p.z - r - self.cfg.collision.table_height;
                if x < c.table {
                    c.table = x;
                    c.table_link = set.prims[i].link_name.clone();
                }
            }
        }
        for &(i, j) in &set.pairs {
            let x = set.distance(&world, i, j).0;
            if x < c.pair {
                c.pair = x;
                c.pair_links = (
                    set.prims[i].link_name.clone(),
                    set.prims[j].link_name.clone(),
                );
            }
        }
        Ok(c)
    }
}

/// One row of [`Fabric::rows`].
#[derive(Debug, Clone, PartialEq)]
pub struct RowRecord {
    /// Its term.
    pub term: Term,
    /// Its name within the term (see [`Fabric::rows`]).
    pub id: usize,
    /// The row.
    pub row: Row,
    /// Its Jacobian row (n values).
    pub jacobian: Vec<f64>,
}

/// See [`Fabric::clearances`].
#[derive(Debug, Clone, PartialEq)]
pub struct Clearances {
    /// Smallest primitive-to-table distance, m.
    pub table: f64,
    /// Its link.
    pub table_link: String,
    /// Smallest checked-pair distance, m.
    pub pair: f64,
    /// Its links.
    pub pair_links: (String, String),
}
