//! EEF-GF (Appendix E.4 of the NGF paper): a network that moves the targets of the
//! hand-designed geometric fabric ([`crate::fabric`]), the file that carries both (policy-file
//! format version 2, `docs/policy-file.md`) and its runtime.
//!
//! **The policy.** At policy step `t` (state `q_t, qd_t`, the previous step's `q_{t-1}`,
//! features `p`: the initial object pose and the target palm pose of the data set) the network
//! `offsets` reads
//!
//! ```text
//! u_t = [pose(q_{t-1}), pose(q_t), h(q_{t-1}), h(q_t), p]      pose(q) = [x_palm; R e_x; R e_z]
//! ```
//!
//! (`pose`: the palm's position and its x and z axes, 9 values, continuous unlike a
//! quaternion; `h`: the hand joints, the fabric's `hand_joints`) and outputs offsets of the
//! fabric's targets, a palm pose `(dx, dy, dz, dqw, dqx, dqy, dqz)` and one per hand joint,
//! scaled per output by `out_scale` and summed from the initial palm pose and hand joints:
//!
//! ```text
//! c_{-1} = [x_palm(q_0), quat(q_0), h(q_0)]       c_t = c_{t-1} + out_scale * offsets(u_t)
//! qdd_t  = fabric(q_t, qd_t, palm_target = c_t[..7], hand_target = c_t[7..])
//! ```
//!
//! with `q_{-1} = q_0 - qd_0 dt` (the state before the first, at the initial velocity),
//! `quat(q_0)` the palm's unit quaternion with `qw >= 0` (the fabric normalises the summed
//! quaternion), and explicit Euler (Algorithm 2) at the file's `dt`. The policy has a state:
//! the previous `q` and the summed targets ([`EefGfData`]); [`EefGf::reset`] starts an
//! episode.

use std::collections::BTreeSet;

use nalgebra::{Rotation3, UnitQuaternion};
use safetensors::{Dtype, SafeTensors};
use serde_json::Value;

use crate::data::Data;
use crate::error::{EvalError, PolicyError};
use crate::fabric::{Fabric, FabricConfig, FabricData};
use crate::kinematics::{check_len, forward_kinematics};
use crate::mlp::{Layer, Mlp, MlpScratch};
use crate::model::{FrameId, Model};

/// The format version that carries EEF-GF.
pub const VERSION: u64 = 2;
/// The kind's `policy` string.
pub const KIND: &str = "eef_gf";
/// The network's name (its tensors' prefix).
pub const NETWORK: &str = "offsets";
/// Values of one palm pose input: position and the x and z axes.
pub const POSE: usize = 9;

/// A validated EEF-GF file.
#[derive(Debug, Clone)]
pub struct EefGfFile {
    /// Joint names, equal to the robot's joint order.
    pub joint_names: Vec<String>,
    /// Feature names (n_p).
    pub feature_names: Vec<String>,
    /// Training step (s): the policy step.
    pub dt: f64,
    /// The fabric the network was trained with.
    pub fabric: FabricConfig,
    /// The network `offsets` (inputs `u_t`, outputs the target offsets before scaling).
    pub net: Mlp,
    /// Per output, the scale of the offsets (> 0).
    pub out_scale: Vec<f64>,
    /// Hidden widths of the network.
    pub hidden: Vec<usize>,
    /// The whole metadata JSON object, as text.
    pub metadata_json: String,
}

fn bad(msg: impl Into<String>) -> PolicyError {
    PolicyError::Invalid(msg.into())
}

fn robot(msg: impl Into<String>) -> PolicyError {
    PolicyError::Robot(msg.into())
}

fn str_list(meta: &Value, key: &str) -> Result<Vec<String>, PolicyError> {
    meta.get(key)
        .ok_or_else(|| bad(format!("metadata has no {key:?}")))?
        .as_array()
        .ok_or_else(|| bad(format!("metadata {key:?} is not a list")))?
        .iter()
        .map(|v| {
            v.as_str()
                .map(str::to_owned)
                .ok_or_else(|| bad(format!("metadata {key:?} has a non-string entry {v}")))
        })
        .collect()
}

/// A float64 tensor of exactly `shape` with finite values.
fn tensor(
    st: &SafeTensors<'_>,
    name: &str,
    shape: &[usize],
    used: &mut BTreeSet<String>,
) -> Result<Vec<f64>, PolicyError> {
    let t = st
        .tensor(name)
        .map_err(|_| bad(format!("tensor {name:?} is missing")))?;
    if t.dtype() != Dtype::F64 {
        return Err(bad(format!(
            "tensor {name:?} has dtype {:?}, expected F64 (float64)",
            t.dtype()
        )));
    }
    if t.shape() != shape {
        return Err(bad(format!(
            "tensor {name:?} has shape {:?}, expected {shape:?}",
            t.shape()
        )));
    }
    let values: Vec<f64> = t
        .data()
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")))
        .collect();
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        return Err(bad(format!(
            "tensor {name:?} has a non-finite value ({}) at flat index {i}",
            values[i]
        )));
    }
    used.insert(name.to_owned());
    Ok(values)
}

/// The `ngf_rt` metadata object of a safetensors file, if it has one.
fn metadata(bytes: &[u8]) -> Result<Value, PolicyError> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| {
        bad(format!(
            "not a safetensors file, or a truncated one ({e:?})"
        ))
    })?;
    let text = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("ngf_rt"))
        .ok_or_else(|| {
            bad("the safetensors metadata has no \"ngf_rt\" entry: not an ngf_rt policy file")
        })?;
    let meta: Value = serde_json::from_str(text)
        .map_err(|e| bad(format!("the \"ngf_rt\" metadata is not JSON ({e})")))?;
    if !meta.is_object() {
        return Err(bad("the \"ngf_rt\" metadata is not a JSON object"));
    }
    Ok(meta)
}

/// Whether `bytes` are a policy file whose kind is `eef_gf` (of any version: the reader
/// of this module then says what is wrong with it). Anything else, unreadable files included,
/// is left to the version-1 reader.
pub fn is_eef_gf(bytes: &[u8]) -> bool {
    metadata(bytes).is_ok_and(|m| m.get("policy").and_then(Value::as_str) == Some(KIND))
}

/// Parses and validates an EEF-GF file (format version 2) against `model`; `urdf_sha256` as
/// for [`crate::policy_file::read_policy`].
pub fn read_eef_gf(
    bytes: &[u8],
    model: &Model,
    urdf_sha256: Option<&str>,
) -> Result<EefGfFile, PolicyError> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| {
        bad(format!(
            "not a safetensors file, or a truncated one ({e:?})"
        ))
    })?;
    let meta = metadata(bytes)?;
    match meta.get("format").and_then(Value::as_str) {
        Some("ngf_rt.policy") => {}
        other => {
            return Err(bad(format!(
                "format is {other:?}, expected \"ngf_rt.policy\""
            )))
        }
    }
    match meta.get("version").and_then(Value::as_u64) {
        Some(VERSION) => {}
        _ => {
            return Err(bad(format!(
                "version is {}: an eef_gf policy is a version 2 file",
                meta.get("version").unwrap_or(&Value::Null)
            )))
        }
    }
    if meta.get("policy").and_then(Value::as_str) != Some(KIND) {
        return Err(bad(format!(
            "policy is {}, this reader reads \"eef_gf\" (version 2 adds only that kind)",
            meta.get("policy").unwrap_or(&Value::Null)
        )));
    }
    let n = model.dof();
    let dof = meta
        .get("dof")
        .and_then(Value::as_u64)
        .ok_or_else(|| bad("metadata \"dof\" is missing or not an integer"))?;
    if dof as usize != n {
        return Err(robot(format!(
            "dof mismatch: the policy has {dof} joints, the robot has {n}"
        )));
    }
    let joint_names = str_list(&meta, "joint_names")?;
    if joint_names != model.joint_names {
        return Err(robot(format!(
            "the policy's joints {joint_names:?} are not the robot's {:?} (in that order)",
            model.joint_names
        )));
    }
    let feature_names = str_list(&meta, "feature_names")?;
    let np = feature_names.len();
    let dt = meta
        .get("dt")
        .and_then(Value::as_f64)
        .ok_or_else(|| bad("metadata \"dt\" is missing or not a number"))?;
    if !(dt.is_finite() && dt > 0.0) {
        return Err(bad(format!(
            "dt must be a positive finite number of seconds, got {dt}"
        )));
    }
    // the fabric: a complete config, bound to the robot
    let fabric_value = meta
        .get("fabric")
        .filter(|v| v.is_object())
        .ok_or_else(|| {
            bad("metadata \"fabric\" (the fabric's parameters) is missing or not an object")
        })?;
    let fabric = FabricConfig::from_json(&fabric_value.to_string())
        .map_err(|e| bad(format!("metadata \"fabric\": {}", e.0)))?;
    Fabric::new(model, fabric.clone()).map_err(|e| robot(format!("the fabric: {}", e.0)))?;
    let palm = meta
        .get("palm_frame")
        .and_then(Value::as_str)
        .ok_or_else(|| bad("metadata \"palm_frame\" is missing or not a string"))?;
    if palm != fabric.palm_frame {
        return Err(bad(format!(
            "palm_frame {palm:?} is not the fabric's {:?}",
            fabric.palm_frame
        )));
    }
    let hand = str_list(&meta, "hand_joints")?;
    if hand != fabric.hand_joints {
        return Err(bad(format!(
            "hand_joints {hand:?} are not the fabric's {:?}",
            fabric.hand_joints
        )));
    }
    let nh = hand.len();
    // the network
    let nets = meta
        .get("networks")
        .and_then(Value::as_object)
        .ok_or_else(|| bad("metadata \"networks\" is missing or not an object"))?;
    if nets.len() != 1 || !nets.contains_key(NETWORK) {
        return Err(bad(format!(
            "an eef_gf policy has one network, {NETWORK:?}; the file names {:?}",
            nets.keys().collect::<Vec<_>>()
        )));
    }
    let spec = &nets[NETWORK];
    let hidden: Vec<usize> = spec
        .get("hidden")
        .and_then(Value::as_array)
        .ok_or_else(|| bad("network \"offsets\": \"hidden\" is missing or not a list"))?
        .iter()
        .map(|v| {
            v.as_u64()
                .filter(|&w| w >= 1)
                .map(|w| w as usize)
                .ok_or_else(|| {
                    bad(format!(
                        "network \"offsets\": hidden width {v} is not a positive integer"
                    ))
                })
        })
        .collect::<Result<_, _>>()?;
    if spec.get("activation").and_then(Value::as_str) != Some("relu") {
        return Err(bad("network \"offsets\": activation must be \"relu\""));
    }
    let inputs = 2 * POSE + 2 * nh + np;
    let outputs = 7 + nh;
    for (key, want) in [("inputs", inputs), ("outputs", outputs)] {
        let got = spec.get(key).and_then(Value::as_u64);
        if got != Some(want as u64) {
            return Err(bad(format!(
                "network \"offsets\": {key} is {}, expected {want} (2 x {POSE} pose + 2 x {nh} \
                 hand joints + {np} features in, 7 palm pose + {nh} hand offsets out)",
                spec.get(key).unwrap_or(&Value::Null)
            )));
        }
    }
    let mut used = BTreeSet::new();
    let in_mean = tensor(&st, "offsets.in_mean", &[inputs], &mut used)?;
    let in_std = tensor(&st, "offsets.in_std", &[inputs], &mut used)?;
    if let Some(i) = in_std.iter().position(|&v| v <= 0.0) {
        return Err(bad(format!(
            "offsets.in_std[{i}] = {} is not > 0",
            in_std[i]
        )));
    }
    let out_scale = tensor(&st, "offsets.out_scale", &[outputs], &mut used)?;
    if let Some(i) = out_scale.iter().position(|&v| v <= 0.0) {
        return Err(bad(format!(
            "offsets.out_scale[{i}] = {} is not > 0",
            out_scale[i]
        )));
    }
    let mut widths = vec![inputs];
    widths.extend(&hidden);
    widths.push(outputs);
    let mut layers = Vec::new();
    for l in 0..widths.len() - 1 {
        let (i, o) = (widths[l], widths[l + 1]);
        let w = tensor(
            &st,
            &format!("offsets.layers.{l}.weight"),
            &[o, i],
            &mut used,
        )?;
        let b = tensor(&st, &format!("offsets.layers.{l}.bias"), &[o], &mut used)?;
        layers.push(Layer::from_torch(&w, &b, o, i));
    }
    if let Some(extra) = st.names().into_iter().find(|t| !used.contains(*t)) {
        return Err(bad(format!(
            "tensor {extra:?} is not part of an eef_gf policy"
        )));
    }
    if let (Some(want), Some(file)) = (urdf_sha256, meta.get("urdf_sha256").and_then(Value::as_str))
    {
        if want != file {
            return Err(robot(format!(
                "the policy was trained on another URDF (urdf_sha256 {file} vs the robot's \
                 {want}); pass check_urdf=False to load it anyway"
            )));
        }
    }
    Ok(EefGfFile {
        joint_names,
        feature_names,
        dt,
        fabric,
        net: Mlp::new(in_mean, in_std, layers),
        out_scale,
        hidden,
        metadata_json: meta.to_string(),
    })
}

/// The bytes of a policy file (the error as [`crate::Policy::from_file`]'s).
pub fn read_file(path: impl AsRef<std::path::Path>) -> Result<Vec<u8>, PolicyError> {
    let path = path.as_ref();
    std::fs::read(path).map_err(|e| PolicyError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
        not_found: e.kind() == std::io::ErrorKind::NotFound,
    })
}

/// A loaded EEF-GF policy bound to a robot: the network and the fabric.
#[derive(Debug, Clone)]
pub struct EefGf {
    /// The validated file.
    pub file: EefGfFile,
    pub(crate) fabric: Fabric,
    pub(crate) palm: FrameId,
    pub(crate) hand_idx: Vec<usize>,
}

/// The policy's state and every buffer a step needs.
pub struct EefGfData {
    pub(crate) fabric: FabricData,
    pub(crate) kin: Data,
    pub(crate) net: MlpScratch,
    pub(crate) u: Vec<f64>,
    pub(crate) prev_q: Vec<f64>,
    /// The summed targets `c_t`: palm pose (7), then the hand (n_h).
    pub(crate) carry: Vec<f64>,
    pub(crate) started: bool,
    /// The last acceleration.
    pub qdd: Vec<f64>,
}

impl EefGf {
    /// Validates the file's bytes against `model` (see [`read_eef_gf`]).
    pub fn from_bytes(
        bytes: &[u8],
        model: &Model,
        urdf_sha256: Option<&str>,
    ) -> Result<Self, PolicyError> {
        let file = read_eef_gf(bytes, model, urdf_sha256)?;
        let fabric = Fabric::new(model, file.fabric.clone())
            .map_err(|e| robot(format!("the fabric: {}", e.0)))?;
        Ok(Self::bind(file, fabric))
    }

    /// Reads and validates a file.
    pub fn from_file(
        path: impl AsRef<std::path::Path>,
        model: &Model,
        urdf_sha256: Option<&str>,
    ) -> Result<Self, PolicyError> {
        Self::from_bytes(&read_file(path)?, model, urdf_sha256)
    }

    fn bind(file: EefGfFile, fabric: Fabric) -> Self {
        let palm = fabric.palm;
        let hand_idx = fabric.hand_indices().to_vec();
        EefGf {
            file,
            fabric,
            palm,
            hand_idx,
        }
    }

    /// The fabric under the network.
    pub fn fabric(&self) -> &Fabric {
        &self.fabric
    }

    /// The robot model.
    pub fn model(&self) -> &Model {
        self.fabric.model()
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.fabric.dof()
    }

    /// Number of features.
    pub fn n_features(&self) -> usize {
        self.file.feature_names.len()
    }

    /// Number of summed targets: 7 (palm pose) + the hand joints.
    pub fn n_targets(&self) -> usize {
        7 + self.hand_idx.len()
    }

    /// Number of parameters (weights and biases).
    pub fn parameter_count(&self) -> usize {
        self.file.net.parameter_count()
    }

    /// Sets the parameters from one flat vector (torch layout, layer by layer: weight, bias).
    pub fn set_parameters(&mut self, params: &[f64]) {
        let mut off = 0;
        for l in &mut self.file.net.layers {
            let (wl, bl) = (l.inputs * l.outputs, l.outputs);
            l.set_parameters(&params[off..off + wl], &params[off + wl..off + wl + bl]);
            off += wl + bl;
        }
        self.file.net.refold();
    }

    /// The parameters as one flat vector (the layout of [`EefGf::set_parameters`]).
    pub fn parameters(&self, out: &mut [f64]) {
        let mut off = 0;
        for l in &self.file.net.layers {
            let wl = l.inputs * l.outputs;
            l.weight_torch(&mut out[off..off + wl]);
            off += wl;
            out[off..off + l.bias.len()].copy_from_slice(&l.bias);
            off += l.bias.len();
        }
    }

    /// `(name, shape)` of every parameter tensor in flat-vector order (the file's names).
    pub fn parameter_names(&self) -> Vec<(String, Vec<usize>)> {
        let mut out = Vec::new();
        for (i, l) in self.file.net.layers.iter().enumerate() {
            out.push((
                format!("{NETWORK}.layers.{i}.weight"),
                vec![l.outputs, l.inputs],
            ));
            out.push((format!("{NETWORK}.layers.{i}.bias"), vec![l.outputs]));
        }
        out
    }

    /// A workspace (the only allocation).
    pub fn data(&self) -> EefGfData {
        let n = self.dof();
        EefGfData {
            fabric: self.fabric.data(),
            kin: Data::new(self.model()),
            net: self.file.net.scratch(),
            u: vec![0.0; self.file.net.inputs()],
            prev_q: vec![0.0; n],
            carry: vec![0.0; self.n_targets()],
            started: false,
            qdd: vec![0.0; n],
        }
    }

    /// `pose(q)` into `out` (9 values) from a forward sweep of `kin` at `q`.
    pub(crate) fn pose_of(&self, kin: &Data, out: &mut [f64]) {
        let f = self.palm.0;
        let (x, r) = (kin.pos[f], kin.rot[f]);
        for k in 0..3 {
            out[k] = x[k];
            out[3 + k] = r[(k, 0)];
            out[6 + k] = r[(k, 2)];
        }
    }

    /// The network input `u_t` for `(q_{t-1}, q_t, p)` (kinematics in `kin`).
    pub(crate) fn inputs(&self, kin: &mut Data, prev: &[f64], q: &[f64], p: &[f64], u: &mut [f64]) {
        let model = self.model();
        let nh = self.hand_idx.len();
        forward_kinematics(model, kin, prev).expect("sizes checked");
        self.pose_of(kin, &mut u[..POSE]);
        forward_kinematics(model, kin, q).expect("sizes checked");
        self.pose_of(kin, &mut u[POSE..2 * POSE]);
        let h = 2 * POSE;
        for (j, &i) in self.hand_idx.iter().enumerate() {
            u[h + j] = prev[i];
            u[h + nh + j] = q[i];
        }
        u[h + 2 * nh..].copy_from_slice(p);
    }

    /// `c_{-1}`: the palm pose (quaternion with `qw >= 0`) and the hand joints at `q0`.
    pub(crate) fn initial_targets(&self, kin: &mut Data, q0: &[f64], carry: &mut [f64]) {
        forward_kinematics(self.model(), kin, q0).expect("sizes checked");
        let f = self.palm.0;
        let x = kin.pos[f];
        let uq =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(kin.rot[f]));
        let s = if uq.w < 0.0 { -1.0 } else { 1.0 };
        carry[..3].copy_from_slice(&[x.x, x.y, x.z]);
        carry[3..7].copy_from_slice(&[s * uq.w, s * uq.i, s * uq.j, s * uq.k]);
        for (j, &i) in self.hand_idx.iter().enumerate() {
            carry[7 + j] = q0[i];
        }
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

    /// Starts an episode at `(q0, qd0)`: `q_{-1} = q0 - qd0 dt` and the targets at `q0`'s palm
    /// pose and hand. Allocation-free.
    pub fn reset(&self, d: &mut EefGfData, q0: &[f64], qd0: &[f64]) -> Result<(), EvalError> {
        self.check_state(q0, qd0)?;
        let dt = self.file.dt;
        for i in 0..q0.len() {
            d.prev_q[i] = q0[i] - qd0[i] * dt;
        }
        self.initial_targets(&mut d.kin, q0, &mut d.carry);
        d.started = true;
        Ok(())
    }

    /// One policy step at `(q, qd)` with features `p`: the network's offsets summed into the
    /// targets, the fabric's acceleration into `d.qdd`, and `q` kept as the next step's
    /// previous state. Needs [`EefGf::reset`] first. Allocation-free.
    pub fn step(
        &self,
        d: &mut EefGfData,
        q: &[f64],
        qd: &[f64],
        p: &[f64],
    ) -> Result<(), EvalError> {
        self.check_state(q, qd)?;
        check_len("p", p, self.n_features())?;
        if !p.iter().all(|v| v.is_finite()) {
            return Err(EvalError::NonFinite {
                what: "the features p",
            });
        }
        if !d.started {
            return Err(EvalError::Invalid(
                "an eef_gf policy has a state: reset it (an episode's first state) before stepping",
            ));
        }
        self.inputs(&mut d.kin, &d.prev_q, q, p, &mut d.u);
        self.file.net.forward(&d.u, &mut d.net);
        for ((c, o), s) in d
            .carry
            .iter_mut()
            .zip(d.net.output())
            .zip(&self.file.out_scale)
        {
            *c += s * o;
        }
        let (palm, hand) = d.carry.split_at(7);
        self.fabric
            .acceleration(&mut d.fabric, q, qd, palm, Some(hand))?;
        d.qdd.copy_from_slice(&d.fabric.qdd);
        d.prev_q.copy_from_slice(q);
        Ok(())
    }

    /// The summed targets of the last step (palm pose, then the hand).
    pub fn targets<'a>(&self, d: &'a EefGfData) -> &'a [f64] {
        &d.carry
    }

    /// A `steps`-step rollout from `(q0, qd0)` (reset, then Algorithm 2 with step `dt`):
    /// rows of `q_out` / `qd_out` (row-major, `(steps + 1) x n`). Allocation-free.
    #[allow(clippy::too_many_arguments)]
    pub fn rollout(
        &self,
        d: &mut EefGfData,
        q0: &[f64],
        qd0: &[f64],
        p: &[f64],
        steps: usize,
        dt: f64,
        q_out: &mut [f64],
        qd_out: &mut [f64],
    ) -> Result<(), EvalError> {
        let n = self.dof();
        check_len("q_out", q_out, (steps + 1) * n)?;
        check_len("qd_out", qd_out, (steps + 1) * n)?;
        if !(dt.is_finite() && dt > 0.0) {
            return Err(EvalError::Invalid("dt must be a positive finite number"));
        }
        self.reset(d, q0, qd0)?;
        q_out[..n].copy_from_slice(q0);
        qd_out[..n].copy_from_slice(qd0);
        for s in 0..steps {
            let (done_q, next_q) = q_out.split_at_mut((s + 1) * n);
            let (done_qd, next_qd) = qd_out.split_at_mut((s + 1) * n);
            let (q, qd) = (&done_q[s * n..], &done_qd[s * n..]);
            self.step(d, q, qd, p)?;
            for i in 0..n {
                next_q[i] = q[i] + qd[i] * dt;
                next_qd[i] = qd[i] + d.qdd[i] * dt;
            }
        }
        Ok(())
    }
}
