//! The policy file, format version 1 (`docs/policy-file.md`): safetensors tensors plus one JSON
//! metadata entry. Reading is three steps, so that evaluation can trust every size:
//!
//! 1. [`parse`]: bytes -> the typed [`Metadata`] (serde) and the tensors; refuses what is not
//!    a policy file of a version and kind this reader knows, or metadata of the wrong shape
//!    (naming the field);
//! 2. [`validate`]: every rule of the format and of the robot (names, sizes, tensors, values);
//! 3. [`Validated::load`]: the checked tensors -> the networks, the hand PCA.
//!
//! [`read_policy`] runs the three. The networks each kind has are one table,
//! [`PolicyKind::networks`] (each [`Network`]'s name, input and output): the validator, the
//! runtime ([`crate::policy`]), the training engine and the Python trainer read it.

use std::collections::{BTreeMap, BTreeSet};

use safetensors::{Dtype, SafeTensors};
use serde::Deserialize;
use serde_json::Value;

use crate::error::PolicyError;
use crate::metric::tril_len;
use crate::mlp::{Layer, Mlp};
use crate::model::Model;

/// The format's `format` string.
pub const FORMAT: &str = "ngf_rt.policy";
/// The format version this reader knows.
pub const VERSION: u64 = 1;
/// `E^T E = I` within this, per entry: the hand PCA basis's columns are orthonormal.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-8;

/// The policy kinds of format version 1 (the spec's three, and `ngf_energy`, an extension by
/// the spec's rule for new kinds: see [`PolicyKind::NgfEnergy`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyKind {
    /// Neural geometric fabric (Algorithm 1, complete form).
    Ngf,
    /// Neural geometric fabric whose potential forcing is the plain gradient pulled back,
    /// `qdd = -P_e Mt^-1 ft - J1^T g - b qd` (the same networks, metrics, geometries and
    /// energisation as `ngf`; no metric weighting of the potential, no curvature term in
    /// it). Then `E = qd.qd / 2 + |h_task(x1, p)|_e` obeys `dE/dt = -b qd.qd` exactly in
    /// continuous time, which the complete form does not (`docs/policy.md`, "Energy").
    #[serde(rename = "ngf_energy")]
    NgfEnergy,
    /// Riemannian motion policy baseline.
    Rmp,
    /// Plain network acceleration baseline.
    Nn,
}

impl PolicyKind {
    /// Every kind, in the format's order.
    pub const ALL: [PolicyKind; 4] = [
        PolicyKind::Ngf,
        PolicyKind::Rmp,
        PolicyKind::Nn,
        PolicyKind::NgfEnergy,
    ];

    /// The `policy` string of the file.
    pub fn as_str(self) -> &'static str {
        match self {
            PolicyKind::Ngf => "ngf",
            PolicyKind::NgfEnergy => "ngf_energy",
            PolicyKind::Rmp => "rmp",
            PolicyKind::Nn => "nn",
        }
    }

    /// The kind whose `policy` string is `name`.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.as_str() == name)
    }

    /// Whether the kind works in the task space (a palm frame, hand joints and a hand PCA).
    pub fn has_task_space(self) -> bool {
        self != PolicyKind::Nn
    }

    /// Whether the kind is a neural geometric fabric (geometries, potential, damping,
    /// energised): `ngf` or `ngf_energy`.
    pub fn is_ngf(self) -> bool {
        matches!(self, PolicyKind::Ngf | PolicyKind::NgfEnergy)
    }

    /// The kind's networks in the format's order: the order of the file's table, of the
    /// runtime's network slots ([`Network::slot`]), of the tape and of the training engine's
    /// flat parameter vector.
    pub fn networks(self) -> &'static [Network] {
        use Network::*;
        match self {
            PolicyKind::Ngf | PolicyKind::NgfEnergy => {
                &[HTask, HConfig, MetricTask, MetricConfig, Damping]
            }
            PolicyKind::Rmp => &[ATask, AConfig, MetricTask, MetricConfig],
            PolicyKind::Nn => &[Accel],
        }
    }
}

/// One network of the format, by what it computes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Network {
    /// ngf: the task-space geometry `h1(x1, p)`; its norm's gradient is the potential.
    HTask,
    /// ngf: the configuration-space geometry `h2(q, p)`.
    HConfig,
    /// ngf, rmp: the task-space metric's raw (Cholesky) entries.
    MetricTask,
    /// ngf, rmp: the configuration-space metric's raw entries.
    MetricConfig,
    /// ngf: the damping `b` before its softplus.
    Damping,
    /// rmp: the task-space acceleration.
    ATask,
    /// rmp: the configuration-space acceleration.
    AConfig,
    /// nn: the joint acceleration.
    Accel,
}

/// What a network reads, in this order (`x1` the task-space position, `xd1 = J1 qd`, `p` the
/// features).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// `[x1, p]`: d1 + n_p.
    Task,
    /// `[q, p]`: n + n_p.
    Config,
    /// `[x1, xd1, p]`: 2 d1 + n_p.
    TaskState,
    /// `[q, qd, p]`: 2 n + n_p.
    ConfigState,
}

impl Input {
    /// The parts, by the names of `docs/policy-file.md` (`x1`, `xd1`, `q`, `qd`, `p`).
    pub fn parts(self) -> &'static [&'static str] {
        match self {
            Input::Task => &["x1", "p"],
            Input::Config => &["q", "p"],
            Input::TaskState => &["x1", "xd1", "p"],
            Input::ConfigState => &["q", "qd", "p"],
        }
    }

    /// The width for `n` joints, task dimension `d1` and `np` features.
    pub fn width(self, n: usize, d1: usize, np: usize) -> usize {
        match self {
            Input::Task => d1 + np,
            Input::Config => n + np,
            Input::TaskState => 2 * d1 + np,
            Input::ConfigState => 2 * n + np,
        }
    }
}

impl Network {
    /// The network's name in the file (its tensors' prefix).
    pub fn name(self) -> &'static str {
        match self {
            Network::HTask => "h_task",
            Network::HConfig => "h_config",
            Network::MetricTask => "metric_task",
            Network::MetricConfig => "metric_config",
            Network::Damping => "damping",
            Network::ATask => "a_task",
            Network::AConfig => "a_config",
            Network::Accel => "accel",
        }
    }

    /// Its position in [`PolicyKind::networks`] of every kind that has it (the same in each:
    /// checked by a test), so that the runtime addresses a network by name at no cost.
    #[inline]
    pub const fn slot(self) -> usize {
        match self {
            Network::HTask | Network::ATask | Network::Accel => 0,
            Network::HConfig | Network::AConfig => 1,
            Network::MetricTask => 2,
            Network::MetricConfig => 3,
            Network::Damping => 4,
        }
    }

    /// What it reads.
    pub fn input(self) -> Input {
        match self {
            Network::HTask => Input::Task,
            Network::HConfig => Input::Config,
            Network::MetricTask | Network::ATask => Input::TaskState,
            Network::MetricConfig | Network::Damping | Network::AConfig | Network::Accel => {
                Input::ConfigState
            }
        }
    }

    /// Its output width for `n` joints and task dimension `d1`.
    pub fn outputs(self, n: usize, d1: usize) -> usize {
        match self {
            Network::HTask | Network::ATask => d1,
            Network::HConfig | Network::AConfig | Network::Accel => n,
            Network::MetricTask => tril_len(d1),
            Network::MetricConfig => tril_len(n),
            Network::Damping => 1,
        }
    }
}

/// The `"ngf_rt"` metadata object of a version 1 file, as written. Keys it does not name
/// (the free-form `task`, `created_by`, `training`) are ignored, and kept in
/// [`PolicyFile::metadata_json`].
#[derive(Debug, Clone, Deserialize)]
pub struct Metadata {
    /// [`FORMAT`].
    pub format: String,
    /// [`VERSION`].
    pub version: u64,
    /// The kind.
    pub policy: PolicyKind,
    /// Actuated joints.
    pub dof: usize,
    /// The joints in joint order.
    pub joint_names: Vec<String>,
    /// ngf, rmp: the palm frame (ignored for nn).
    #[serde(default)]
    pub palm_frame: Option<String>,
    /// ngf, rmp: the hand joints of the eigenspace, in order (empty or absent for nn).
    #[serde(default)]
    pub hand_joints: Option<Vec<String>>,
    /// The features' names (n_p of them).
    pub feature_names: Vec<String>,
    /// The training step, seconds.
    pub dt: f64,
    /// Per network name, its description.
    pub networks: BTreeMap<String, NetworkMeta>,
    /// SHA-256 of the URDF trained with.
    #[serde(default)]
    pub urdf_sha256: Option<String>,
    /// Algorithm 2's update (absent: the spec's explicit Euler; see [`Integrator`]).
    #[serde(default)]
    pub integrator: Integrator,
}

/// How a rollout (Algorithm 2) advances a state with the policy's acceleration: the key
/// `integrator` of the metadata, ngf_rt's extension. Absent, the spec's explicit Euler.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// The spec's: `q' = q + qd dt`, `qd' = qd + qdd dt` (the new position uses the old
    /// velocity).
    #[default]
    ExplicitEuler,
    /// Semi-implicit (symplectic) Euler: `qd' = qd + qdd dt`, `q' = q + qd' dt`. It does not
    /// gain energy from an energy-conserving acceleration the way explicit Euler does
    /// (`docs/training.md`, tray); not the spec's, so files that use it say so.
    SemiImplicitEuler,
}

impl Integrator {
    /// The metadata value.
    pub fn as_str(self) -> &'static str {
        match self {
            Integrator::ExplicitEuler => "explicit_euler",
            Integrator::SemiImplicitEuler => "semi_implicit_euler",
        }
    }
}

/// One network's entry in [`Metadata::networks`].
#[derive(Debug, Clone, Deserialize)]
pub struct NetworkMeta {
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// `"relu"`, the only one.
    pub activation: String,
    /// Input width.
    pub inputs: usize,
    /// Output width.
    pub outputs: usize,
}

impl NetworkMeta {
    /// Layer widths: inputs, the hidden ones, outputs.
    fn widths(&self) -> Vec<usize> {
        let mut w = vec![self.inputs];
        w.extend(&self.hidden);
        w.push(self.outputs);
        w
    }
}

/// A validated policy file.
#[derive(Debug, Clone)]
pub struct PolicyFile {
    /// Policy kind.
    pub kind: PolicyKind,
    /// Joint names, equal to the robot's joint order.
    pub joint_names: Vec<String>,
    /// Palm frame name (ngf, rmp).
    pub palm_frame: Option<String>,
    /// Hand joints of the eigenspace, in order (empty for nn).
    pub hand_joints: Vec<String>,
    /// Feature names (n_p of them).
    pub feature_names: Vec<String>,
    /// Training step, seconds.
    pub dt: f64,
    /// The kind's networks, in [`PolicyKind::networks`] order (see [`PolicyFile::network`]).
    pub networks: Vec<Mlp>,
    /// Hand PCA basis, row-major n_h x k (empty for nn, and for no hand joints: k = 0).
    pub pca_basis: Vec<f64>,
    /// Hand PCA mean (n_h).
    pub pca_mean: Vec<f64>,
    /// Eigenspace dimension k (0 for nn, and for ngf / rmp with no hand joints).
    pub k: usize,
    /// Algorithm 2's update.
    pub integrator: Integrator,
    /// The whole metadata JSON object, as text.
    pub metadata_json: String,
}

impl PolicyFile {
    /// Network `which` of the file's kind (panics for a network the kind does not have).
    pub fn network(&self, which: Network) -> &Mlp {
        assert!(
            self.kind.networks().contains(&which),
            "a {:?} policy has no {:?} network",
            self.kind.as_str(),
            which.name()
        );
        &self.networks[which.slot()]
    }
}

/// A parsed file: its typed metadata and its tensors (borrowed from the bytes), not yet
/// checked against the format's rules or a robot.
pub struct Parsed<'a> {
    /// The metadata.
    pub meta: Metadata,
    /// The metadata as written.
    pub metadata_json: String,
    /// The tensors.
    pub tensors: SafeTensors<'a>,
}

/// A file that passed [`validate`]: [`Validated::load`] cannot fail.
pub struct Validated<'a> {
    parsed: Parsed<'a>,
    k: usize,
}

fn bad(msg: impl Into<String>) -> PolicyError {
    PolicyError::Invalid(msg.into())
}

/// Step 1: the container, the format's identity (format, version, kind: checked first, so
/// that a file of another version or kind is named as such) and the typed metadata.
pub fn parse(bytes: &[u8]) -> Result<Parsed<'_>, PolicyError> {
    let tensors = SafeTensors::deserialize(bytes).map_err(|e| {
        bad(format!(
            "not a safetensors file, or a truncated one ({e:?})"
        ))
    })?;
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| bad(format!("unreadable safetensors header ({e:?})")))?;
    let text = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("ngf_rt"))
        .ok_or_else(|| {
            bad("the safetensors metadata has no \"ngf_rt\" entry: not an ngf_rt policy file")
        })?
        .clone();
    let value: Value = serde_json::from_str(&text)
        .map_err(|e| bad(format!("the \"ngf_rt\" metadata is not JSON ({e})")))?;
    if !value.is_object() {
        return Err(bad("the \"ngf_rt\" metadata is not a JSON object"));
    }
    let format = value.get("format").and_then(Value::as_str);
    if format != Some(FORMAT) {
        return Err(bad(format!("format is {format:?}, expected {FORMAT:?}")));
    }
    let version = value.get("version");
    if version.and_then(Value::as_u64) != Some(VERSION) {
        return Err(bad(format!(
            "version is {}, this reader knows version {VERSION}",
            version.unwrap_or(&Value::Null)
        )));
    }
    let kind = value.get("policy").and_then(Value::as_str);
    if kind.and_then(PolicyKind::from_name).is_none() {
        let known = PolicyKind::ALL.map(|k| format!("{:?}", k.as_str()));
        return Err(bad(format!(
            "unknown policy kind {kind:?} (known: {})",
            known.join(", ")
        )));
    }
    let meta = field_path::from_value(value).map_err(|(path, e)| {
        if path.is_empty() {
            bad(format!("metadata: {e}"))
        } else {
            bad(format!("metadata {path:?}: {e}"))
        }
    })?;
    Ok(Parsed {
        meta,
        metadata_json: text,
        tensors,
    })
}

/// The tensors of network `net` with layer `widths`, by the format's names and shapes:
/// `in_mean`, `in_std`, then per layer `weight` (torch layout) and `bias`.
fn network_tensors(net: &str, widths: &[usize]) -> Vec<(String, Vec<usize>)> {
    let mut out = vec![
        (format!("{net}.in_mean"), vec![widths[0]]),
        (format!("{net}.in_std"), vec![widths[0]]),
    ];
    for (i, w) in widths.windows(2).enumerate() {
        out.push((format!("{net}.layers.{i}.weight"), vec![w[1], w[0]]));
        out.push((format!("{net}.layers.{i}.bias"), vec![w[1]]));
    }
    out
}

/// A tensor's values (float64, little-endian, as [`check_tensor`] found it).
fn values(st: &SafeTensors<'_>, name: &str) -> Vec<f64> {
    let t = st.tensor(name).expect("validated");
    t.data()
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().expect("8-byte chunk")))
        .collect()
}

/// Checks that tensor `name` is float64 of exactly `shape` with finite values, and returns
/// them.
fn check_tensor(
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
    let v = values(st, name);
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(bad(format!(
            "tensor {name:?} has a non-finite value ({}) at flat index {i}",
            v[i]
        )));
    }
    used.insert(name.to_owned());
    Ok(v)
}

/// Step 2: every rule of the format and of the robot `model`. `urdf_sha256`: the digest of
/// the URDF the model was built from, compared with the file's when both are present; `None`
/// skips that check.
pub fn validate<'a>(
    parsed: Parsed<'a>,
    model: &Model,
    urdf_sha256: Option<&str>,
) -> Result<Validated<'a>, PolicyError> {
    let (meta, st) = (&parsed.meta, &parsed.tensors);
    let kind = meta.policy;
    let n = model.dof();
    if meta.dof != n {
        return Err(PolicyError::Robot(format!(
            "dof mismatch: the policy has {} joints, the robot has {n}",
            meta.dof
        )));
    }
    let joint_names = &meta.joint_names;
    if joint_names.len() != n {
        return Err(bad(format!(
            "joint_names has {} names, dof is {n}",
            joint_names.len()
        )));
    }
    for name in joint_names {
        if model.joint_index(name).is_none() {
            return Err(PolicyError::Robot(format!(
                "joint {name:?} of the policy is not an actuated joint of the robot"
            )));
        }
    }
    if *joint_names != model.joint_names {
        return Err(PolicyError::Robot(format!(
            "the policy's joint order {joint_names:?} differs from the robot's {:?}",
            model.joint_names
        )));
    }
    let np = meta.feature_names.len();
    if !(meta.dt.is_finite() && meta.dt > 0.0) {
        return Err(bad(format!(
            "dt must be a positive finite number of seconds, got {}",
            meta.dt
        )));
    }

    let mut used = BTreeSet::new();
    let k = if !kind.has_task_space() {
        // an nn policy has no task space: hand joints would be silently ignored
        if meta.hand_joints.as_ref().is_some_and(|h| !h.is_empty()) {
            return Err(bad(
                "an nn policy has no task space: \"hand_joints\" must be empty",
            ));
        }
        0
    } else {
        let palm = meta
            .palm_frame
            .as_ref()
            .ok_or_else(|| bad("metadata \"palm_frame\" is missing or not a string"))?;
        if model.frame_id(palm).is_none() {
            return Err(PolicyError::Robot(format!(
                "palm_frame {palm:?} is not a frame of the robot"
            )));
        }
        let hand = meta
            .hand_joints
            .as_ref()
            .ok_or_else(|| bad("metadata has no \"hand_joints\""))?;
        if let Some(h) = hand
            .iter()
            .enumerate()
            .find_map(|(i, h)| hand[..i].contains(h).then_some(h))
        {
            return Err(bad(format!(
                "hand joint {h:?} appears twice in \"hand_joints\""
            )));
        }
        for h in hand {
            if model.joint_index(h).is_none() {
                return Err(PolicyError::Robot(format!(
                    "hand joint {h:?} is not an actuated joint of the robot"
                )));
            }
        }
        let nh = hand.len();
        let info = st
            .tensor("hand_pca.basis")
            .map_err(|_| bad("tensor \"hand_pca.basis\" is missing"))?;
        // no hand joints (an arm alone): the task space is the palm, k = 0, basis [0, 0]
        let k = match info.shape() {
            [0, 0] if nh == 0 => 0,
            [r, k] if *r == nh && *k >= 1 && *k <= nh => *k,
            s if nh == 0 => {
                return Err(bad(format!(
                "tensor \"hand_pca.basis\" has shape {s:?}, expected [0, 0]: with no hand joints k = 0"
            )))
            }
            s => {
                return Err(bad(format!(
                "tensor \"hand_pca.basis\" has shape {s:?}, expected [{nh}, k] with 1 <= k <= {nh} (the hand joints)"
            )))
            }
        };
        let basis = check_tensor(st, "hand_pca.basis", &[nh, k], &mut used)?;
        check_tensor(st, "hand_pca.mean", &[nh], &mut used)?;
        for a in 0..k {
            for b in 0..k {
                let dot: f64 = (0..nh).map(|i| basis[i * k + a] * basis[i * k + b]).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                if (dot - want).abs() > ORTHONORMAL_TOLERANCE {
                    return Err(bad(format!("hand_pca.basis columns are not orthonormal (column {a} . column {b} = {dot})")));
                }
            }
        }
        k
    };
    let d1 = 3 + k;

    let required = kind.networks();
    for name in meta.networks.keys() {
        if !required.iter().any(|r| r.name() == name) {
            return Err(bad(format!(
                "network {name:?} is not part of a {:?} policy",
                kind.as_str()
            )));
        }
    }
    for net in required {
        let name = net.name();
        let (inputs, outputs) = (net.input().width(n, d1, np), net.outputs(n, d1));
        let nm = meta
            .networks
            .get(name)
            .ok_or_else(|| bad(format!("network {name:?} is missing from \"networks\"")))?;
        if nm.hidden.contains(&0) {
            return Err(bad(format!(
                "network {name:?}: \"hidden\" must be positive integers"
            )));
        }
        if nm.activation != "relu" {
            return Err(bad(format!(
                "network {name:?}: activation {:?} is not supported (\"relu\")",
                nm.activation
            )));
        }
        if (nm.inputs, nm.outputs) != (inputs, outputs) {
            return Err(bad(format!(
                "network {name:?}: inputs/outputs are {}/{}, expected {inputs}/{outputs} for this robot, k = {k} and {np} features",
                nm.inputs, nm.outputs
            )));
        }
        for (tensor, shape) in network_tensors(name, &nm.widths()) {
            let v = check_tensor(st, &tensor, &shape, &mut used)?;
            let std = tensor.ends_with(".in_std");
            if let Some(j) = v.iter().position(|&s| std && s <= 0.0) {
                return Err(bad(format!(
                    "tensor {tensor:?} has a non-positive entry ({}) at index {j}",
                    v[j]
                )));
            }
        }
    }
    if let Some(extra) = st.names().into_iter().find(|t| !used.contains(*t)) {
        return Err(bad(format!(
            "tensor {extra:?} is not part of a {:?} policy",
            kind.as_str()
        )));
    }
    if let (Some(want), Some(have)) = (&meta.urdf_sha256, urdf_sha256) {
        if !want.eq_ignore_ascii_case(have) {
            return Err(PolicyError::Robot(format!(
                "the policy was trained on a URDF with sha256 {want}, the robot's URDF has {have} (pass the override to load anyway)"
            )));
        }
    }
    Ok(Validated { parsed, k })
}

impl Validated<'_> {
    /// Step 3: the networks (in [`PolicyKind::networks`] order) and the hand PCA.
    pub fn load(self) -> PolicyFile {
        let Parsed {
            meta,
            metadata_json,
            tensors: st,
        } = self.parsed;
        let kind = meta.policy;
        let networks = kind
            .networks()
            .iter()
            .map(|net| {
                let widths = meta.networks[net.name()].widths();
                let mut t = network_tensors(net.name(), &widths)
                    .into_iter()
                    .map(|(name, _)| values(&st, &name));
                let (in_mean, in_std) = (t.next().expect("in_mean"), t.next().expect("in_std"));
                let layers = widths
                    .windows(2)
                    .map(|w| {
                        let (weight, bias) = (t.next().expect("weight"), t.next().expect("bias"));
                        Layer::from_torch(&weight, &bias, w[1], w[0])
                    })
                    .collect();
                Mlp::new(in_mean, in_std, layers)
            })
            .collect();
        let (palm_frame, hand_joints, pca_basis, pca_mean) = if kind.has_task_space() {
            (
                meta.palm_frame,
                meta.hand_joints.unwrap_or_default(),
                values(&st, "hand_pca.basis"),
                values(&st, "hand_pca.mean"),
            )
        } else {
            (None, Vec::new(), Vec::new(), Vec::new())
        };
        PolicyFile {
            kind,
            joint_names: meta.joint_names,
            palm_frame,
            hand_joints,
            feature_names: meta.feature_names,
            dt: meta.dt,
            networks,
            pca_basis,
            pca_mean,
            k: self.k,
            integrator: meta.integrator,
            metadata_json,
        }
    }
}

/// Parses, validates (against `model`; `urdf_sha256` as in [`validate`]) and loads a policy
/// file.
pub fn read_policy(
    bytes: &[u8],
    model: &Model,
    urdf_sha256: Option<&str>,
) -> Result<PolicyFile, PolicyError> {
    Ok(validate(parse(bytes)?, model, urdf_sha256)?.load())
}

/// Deserialising a JSON value into a typed value, naming in an error the field where it
/// failed (`networks.h_task.hidden[1]`): serde's own messages say what was wrong, not where.
mod field_path {
    use std::cell::RefCell;

    use serde::de::{
        DeserializeOwned, DeserializeSeed, Deserializer, IntoDeserializer, MapAccess, SeqAccess,
        Visitor,
    };
    use serde_json::{Error, Value};

    type Path = RefCell<Vec<String>>;

    /// `T` from `value`; on failure, the failing field's path (empty: the value itself) and
    /// serde's message.
    pub(super) fn from_value<T: DeserializeOwned>(value: Value) -> Result<T, (String, Error)> {
        let path = RefCell::new(Vec::new());
        T::deserialize(At { value, path: &path }).map_err(|e| (path.into_inner().concat(), e))
    }

    /// A value at a place of the path: objects and arrays hand out their entries as `At`s.
    struct At<'p> {
        value: Value,
        path: &'p Path,
    }

    impl<'de> Deserializer<'de> for At<'_> {
        type Error = Error;

        fn deserialize_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Error> {
            match self.value {
                Value::Object(m) => v.visit_map(Entries {
                    iter: m.into_iter(),
                    value: None,
                    path: self.path,
                }),
                Value::Array(a) => v.visit_seq(Items {
                    iter: a.into_iter().enumerate(),
                    path: self.path,
                }),
                other => other.deserialize_any(v),
            }
        }

        fn deserialize_option<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Error> {
            if self.value.is_null() {
                v.visit_none()
            } else {
                v.visit_some(self)
            }
        }

        fn deserialize_enum<V: Visitor<'de>>(
            self,
            name: &'static str,
            variants: &'static [&'static str],
            v: V,
        ) -> Result<V::Value, Error> {
            self.value.deserialize_enum(name, variants, v)
        }

        fn deserialize_newtype_struct<V: Visitor<'de>>(
            self,
            _name: &'static str,
            v: V,
        ) -> Result<V::Value, Error> {
            v.visit_newtype_struct(self)
        }

        fn deserialize_ignored_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, Error> {
            v.visit_unit()
        }

        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes
            byte_buf unit unit_struct seq tuple tuple_struct map struct identifier
        }
    }

    struct Entries<'p> {
        iter: serde_json::map::IntoIter,
        value: Option<Value>,
        path: &'p Path,
    }

    impl<'de> MapAccess<'de> for Entries<'_> {
        type Error = Error;

        fn next_key_seed<K: DeserializeSeed<'de>>(
            &mut self,
            seed: K,
        ) -> Result<Option<K::Value>, Error> {
            let Some((key, value)) = self.iter.next() else {
                return Ok(None);
            };
            let mut path = self.path.borrow_mut();
            let segment = if path.is_empty() {
                key.clone()
            } else {
                format!(".{key}")
            };
            path.push(segment);
            drop(path);
            self.value = Some(value);
            seed.deserialize(key.into_deserializer()).map(Some)
        }

        fn next_value_seed<S: DeserializeSeed<'de>>(&mut self, seed: S) -> Result<S::Value, Error> {
            let value = self.value.take().expect("a key before its value");
            let out = seed.deserialize(At {
                value,
                path: self.path,
            })?;
            self.path.borrow_mut().pop();
            Ok(out)
        }
    }

    struct Items<'p> {
        iter: std::iter::Enumerate<std::vec::IntoIter<Value>>,
        path: &'p Path,
    }

    impl<'de> SeqAccess<'de> for Items<'_> {
        type Error = Error;

        fn next_element_seed<S: DeserializeSeed<'de>>(
            &mut self,
            seed: S,
        ) -> Result<Option<S::Value>, Error> {
            let Some((i, value)) = self.iter.next() else {
                return Ok(None);
            };
            self.path.borrow_mut().push(format!("[{i}]"));
            let out = seed.deserialize(At {
                value,
                path: self.path,
            })?;
            self.path.borrow_mut().pop();
            Ok(Some(out))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`Network::slot`] is each network's place in its kind's table, in every kind.
    #[test]
    fn slots_are_the_tables_order_in_every_kind() {
        for kind in PolicyKind::ALL {
            for (i, net) in kind.networks().iter().enumerate() {
                assert_eq!(net.slot(), i, "{:?} in {:?}", net.name(), kind.as_str());
            }
            assert_eq!(PolicyKind::from_name(kind.as_str()), Some(kind));
        }
        assert_eq!(PolicyKind::from_name("eef_gf"), None);
    }

    #[test]
    fn errors_name_the_field() {
        let meta = serde_json::json!({
            "format": FORMAT, "version": 1, "policy": "nn", "dof": 2,
            "joint_names": ["a", "b"], "feature_names": [], "dt": 0.1,
            "networks": {"accel": {"hidden": [4, -1], "activation": "relu", "inputs": 4, "outputs": 2}},
        });
        let (path, e) = field_path::from_value::<Metadata>(meta.clone()).unwrap_err();
        assert_eq!(path, "networks.accel.hidden[1]", "{e}");
        let mut m = meta;
        m["networks"]["accel"]["hidden"] = serde_json::json!([4]);
        m["dof"] = "two".into();
        let (path, _) = field_path::from_value::<Metadata>(m.clone()).unwrap_err();
        assert_eq!(path, "dof");
        m["dof"] = 2.into();
        m.as_object_mut().unwrap().remove("dt");
        let (path, e) = field_path::from_value::<Metadata>(m.clone()).unwrap_err();
        assert_eq!((path.as_str(), e.to_string().contains("`dt`")), ("", true));
        m["dt"] = 0.1.into();
        m["task"] = serde_json::json!({"anything": [1, "x", null]});
        m["palm_frame"] = Value::Null;
        let meta: Metadata = field_path::from_value(m).unwrap();
        assert_eq!(
            (meta.policy, meta.dof, meta.palm_frame),
            (PolicyKind::Nn, 2, None)
        );
    }
}
