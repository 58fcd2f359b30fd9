//! The policy file (spec: "The policy file"): safetensors tensors plus one JSON metadata entry.
//! Reading validates all of it against the spec and the robot, so that evaluation can trust
//! every size.

use std::collections::{BTreeMap, BTreeSet};

use safetensors::{Dtype, SafeTensors};
use serde_json::Value;

use crate::error::PolicyError;
use crate::metric::tril_len;
use crate::mlp::{Layer, Mlp};
use crate::model::Model;

/// The three policy kinds of spec v1.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PolicyKind {
    /// Neural geometric fabric (Algorithm 1, complete form).
    Ngf,
    /// Riemannian motion policy baseline.
    Rmp,
    /// Plain network acceleration baseline.
    Nn,
}

impl PolicyKind {
    /// The `policy` string of the file.
    pub fn as_str(self) -> &'static str {
        match self {
            PolicyKind::Ngf => "ngf",
            PolicyKind::Rmp => "rmp",
            PolicyKind::Nn => "nn",
        }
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
    /// Networks by name.
    pub networks: BTreeMap<String, Mlp>,
    /// Hand PCA basis, row-major n_h x k (empty for nn).
    pub pca_basis: Vec<f64>,
    /// Hand PCA mean (n_h).
    pub pca_mean: Vec<f64>,
    /// Eigenspace dimension k (0 for nn).
    pub k: usize,
    /// The whole metadata JSON object, as text.
    pub metadata_json: String,
}

fn bad(msg: impl Into<String>) -> PolicyError {
    PolicyError::Invalid(msg.into())
}

fn str_list(meta: &Value, key: &str) -> Result<Vec<String>, PolicyError> {
    let arr = meta
        .get(key)
        .ok_or_else(|| bad(format!("metadata has no {key:?}")))?
        .as_array()
        .ok_or_else(|| bad(format!("metadata {key:?} is not a list")))?;
    arr.iter()
        .map(|v| {
            v.as_str()
                .map(str::to_owned)
                .ok_or_else(|| bad(format!("metadata {key:?} has a non-string entry {v}")))
        })
        .collect()
}

/// The networks a kind needs, with their (inputs, outputs), for n joints, task dimension d1
/// and n_p features.
fn required_networks(
    kind: PolicyKind,
    n: usize,
    d1: usize,
    np: usize,
) -> Vec<(&'static str, usize, usize)> {
    match kind {
        PolicyKind::Ngf => vec![
            ("h_task", d1 + np, d1),
            ("h_config", n + np, n),
            ("metric_task", 2 * d1 + np, tril_len(d1)),
            ("metric_config", 2 * n + np, tril_len(n)),
            ("damping", 2 * n + np, 1),
        ],
        PolicyKind::Rmp => vec![
            ("a_task", 2 * d1 + np, d1),
            ("a_config", 2 * n + np, n),
            ("metric_task", 2 * d1 + np, tril_len(d1)),
            ("metric_config", 2 * n + np, tril_len(n)),
        ],
        PolicyKind::Nn => vec![("accel", 2 * n + np, n)],
    }
}

/// Reads a float64 tensor of exactly `shape`, with finite values.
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

/// Parses and validates a policy file against `model`. `urdf_sha256`: the digest of the URDF
/// the model was built from, compared with the file's when both are present; pass `None` to
/// skip that check.
pub fn read_policy(
    bytes: &[u8],
    model: &Model,
    urdf_sha256: Option<&str>,
) -> Result<PolicyFile, PolicyError> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| {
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
        })?;
    let meta: Value = serde_json::from_str(text)
        .map_err(|e| bad(format!("the \"ngf_rt\" metadata is not JSON ({e})")))?;
    if !meta.is_object() {
        return Err(bad("the \"ngf_rt\" metadata is not a JSON object"));
    }
    match meta.get("format").and_then(Value::as_str) {
        Some("ngf_rt.policy") => {}
        other => {
            return Err(bad(format!(
                "format is {other:?}, expected \"ngf_rt.policy\""
            )))
        }
    }
    match meta.get("version").and_then(Value::as_i64) {
        Some(1) => {}
        _ => {
            return Err(bad(format!(
                "version is {}, this reader knows version 1",
                meta.get("version").unwrap_or(&Value::Null)
            )))
        }
    }
    let kind = match meta.get("policy").and_then(Value::as_str) {
        Some("ngf") => PolicyKind::Ngf,
        Some("rmp") => PolicyKind::Rmp,
        Some("nn") => PolicyKind::Nn,
        other => {
            return Err(bad(format!(
                "unknown policy kind {other:?} (known: \"ngf\", \"rmp\", \"nn\")"
            )))
        }
    };

    let n = model.dof();
    let dof = meta
        .get("dof")
        .and_then(Value::as_u64)
        .ok_or_else(|| bad("metadata \"dof\" is missing or not an integer"))?;
    if dof as usize != n {
        return Err(PolicyError::Robot(format!(
            "dof mismatch: the policy has {dof} joints, the robot has {n}"
        )));
    }
    let joint_names = str_list(&meta, "joint_names")?;
    if joint_names.len() != n {
        return Err(bad(format!(
            "joint_names has {} names, dof is {n}",
            joint_names.len()
        )));
    }
    for name in &joint_names {
        if model.joint_index(name).is_none() {
            return Err(PolicyError::Robot(format!(
                "joint {name:?} of the policy is not an actuated joint of the robot"
            )));
        }
    }
    if joint_names != model.joint_names {
        return Err(PolicyError::Robot(format!(
            "the policy's joint order {joint_names:?} differs from the robot's {:?}",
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

    let mut used = BTreeSet::new();
    let (palm_frame, hand_joints, pca_basis, pca_mean, k) = if kind == PolicyKind::Nn {
        // an nn policy has no task space: hand joints would be silently ignored
        if meta
            .get("hand_joints")
            .and_then(Value::as_array)
            .is_some_and(|a| !a.is_empty())
        {
            return Err(bad(
                "an nn policy has no task space: \"hand_joints\" must be empty",
            ));
        }
        (None, Vec::new(), Vec::new(), Vec::new(), 0)
    } else {
        let palm = meta
            .get("palm_frame")
            .and_then(Value::as_str)
            .ok_or_else(|| bad("metadata \"palm_frame\" is missing or not a string"))?
            .to_owned();
        if model.frame_id(&palm).is_none() {
            return Err(PolicyError::Robot(format!(
                "palm_frame {palm:?} is not a frame of the robot"
            )));
        }
        let hand = str_list(&meta, "hand_joints")?;
        if let Some(h) = hand
            .iter()
            .enumerate()
            .find_map(|(i, h)| hand[..i].contains(h).then_some(h))
        {
            return Err(bad(format!(
                "hand joint {h:?} appears twice in \"hand_joints\""
            )));
        }
        for h in &hand {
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
        let k = match info.shape() {
            [r, k] if *r == nh && *k >= 1 && *k <= nh => *k,
            s => {
                return Err(bad(format!(
                "tensor \"hand_pca.basis\" has shape {s:?}, expected [{nh}, k] with 1 <= k <= {nh}"
            )))
            }
        };
        let basis = tensor(&st, "hand_pca.basis", &[nh, k], &mut used)?;
        let mean = tensor(&st, "hand_pca.mean", &[nh], &mut used)?;
        for a in 0..k {
            for b in 0..k {
                let dot: f64 = (0..nh).map(|i| basis[i * k + a] * basis[i * k + b]).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                if (dot - want).abs() > 1e-8 {
                    return Err(bad(format!("hand_pca.basis columns are not orthonormal (column {a} . column {b} = {dot})")));
                }
            }
        }
        (Some(palm), hand, basis, mean, k)
    };
    let d1 = 3 + k;

    let nets_meta = meta
        .get("networks")
        .and_then(Value::as_object)
        .ok_or_else(|| bad("metadata \"networks\" is missing or not an object"))?;
    let required = required_networks(kind, n, d1, np);
    for name in nets_meta.keys() {
        if !required.iter().any(|(r, _, _)| r == name) {
            return Err(bad(format!(
                "network {name:?} is not part of a {:?} policy",
                kind.as_str()
            )));
        }
    }
    let mut networks = BTreeMap::new();
    for (name, inputs, outputs) in required {
        let nm = nets_meta
            .get(name)
            .ok_or_else(|| bad(format!("network {name:?} is missing from \"networks\"")))?;
        let hidden: Vec<usize> = nm
            .get("hidden")
            .and_then(Value::as_array)
            .ok_or_else(|| {
                bad(format!(
                    "network {name:?}: \"hidden\" is missing or not a list"
                ))
            })?
            .iter()
            .map(|v| v.as_u64().filter(|&h| h > 0).map(|h| h as usize))
            .collect::<Option<_>>()
            .ok_or_else(|| {
                bad(format!(
                    "network {name:?}: \"hidden\" must be positive integers"
                ))
            })?;
        match nm.get("activation").and_then(Value::as_str) {
            Some("relu") => {}
            other => {
                return Err(bad(format!(
                    "network {name:?}: activation {other:?} is not supported (\"relu\")"
                )))
            }
        }
        let (fi, fo) = (
            nm.get("inputs").and_then(Value::as_u64),
            nm.get("outputs").and_then(Value::as_u64),
        );
        if fi != Some(inputs as u64) || fo != Some(outputs as u64) {
            return Err(bad(format!(
                "network {name:?}: inputs/outputs are {fi:?}/{fo:?}, expected {inputs}/{outputs} for this robot, k = {k} and {np} features"
            )));
        }
        let in_mean = tensor(&st, &format!("{name}.in_mean"), &[inputs], &mut used)?;
        let in_std = tensor(&st, &format!("{name}.in_std"), &[inputs], &mut used)?;
        if let Some(i) = in_std.iter().position(|&s| s <= 0.0) {
            return Err(bad(format!(
                "tensor \"{name}.in_std\" has a non-positive entry ({}) at index {i}",
                in_std[i]
            )));
        }
        let mut widths = vec![inputs];
        widths.extend(&hidden);
        widths.push(outputs);
        let mut layers = Vec::new();
        for i in 0..widths.len() - 1 {
            let (wi, wo) = (widths[i], widths[i + 1]);
            let w = tensor(
                &st,
                &format!("{name}.layers.{i}.weight"),
                &[wo, wi],
                &mut used,
            )?;
            let b = tensor(&st, &format!("{name}.layers.{i}.bias"), &[wo], &mut used)?;
            layers.push(Layer::from_torch(&w, &b, wo, wi));
        }
        networks.insert(name.to_owned(), Mlp::new(in_mean, in_std, layers));
    }
    if let Some(extra) = st.names().into_iter().find(|t| !used.contains(*t)) {
        return Err(bad(format!(
            "tensor {extra:?} is not part of a {:?} policy",
            kind.as_str()
        )));
    }
    if let (Some(want), Some(have)) = (meta.get("urdf_sha256").and_then(Value::as_str), urdf_sha256)
    {
        if !want.eq_ignore_ascii_case(have) {
            return Err(PolicyError::Robot(format!(
                "the policy was trained on a URDF with sha256 {want}, the robot's URDF has {have} (pass the override to load anyway)"
            )));
        }
    }
    Ok(PolicyFile {
        kind,
        joint_names,
        palm_frame,
        hand_joints,
        feature_names,
        dt,
        networks,
        pca_basis,
        pca_mean,
        k,
        metadata_json: text.clone(),
    })
}
