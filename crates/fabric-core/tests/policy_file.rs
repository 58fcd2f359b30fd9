//! Every rule of the policy file's validator (`docs/policy-file.md`, "What a reader refuses"),
//! from the Rust entry point (`Policy::from_bytes`): a good file from the independent writer
//! (tests/common) with one thing broken is refused, with the error kind (`Invalid`: the file;
//! `Robot`: the file against the robot) and a message naming the problem. The same rules from
//! Python: tests/test_policy_runtime.py `test_bad_files_are_refused`.

mod common;

use std::collections::{BTreeMap, HashMap};

use fabric_core::{Model, Policy, PolicyError};
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use serde_json::{json, Value};

/// A file's tensors by name: dtype, shape, little-endian bytes.
type Tensors = BTreeMap<String, (Dtype, Vec<usize>, Vec<u8>)>;

/// A change to a file: edits its tensors and metadata, or returns the metadata text to write
/// instead.
type Change = fn(&mut Tensors, &mut Value) -> Option<String>;

/// Where the refusal comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Why {
    /// `PolicyError::Invalid`: the file breaks the format.
    File,
    /// `PolicyError::Robot`: the file does not fit the robot.
    Robot,
}

fn f64s(bytes: &[u8]) -> Vec<f64> {
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// `good` with `change` applied, written again (`None` metadata: no `__metadata__`).
fn rewrite(good: &[u8], change: Change) -> Vec<u8> {
    let st = SafeTensors::deserialize(good).unwrap();
    let mut tensors: Tensors = st
        .tensors()
        .into_iter()
        .map(|(name, t)| (name, (t.dtype(), t.shape().to_vec(), t.data().to_vec())))
        .collect();
    let (_, header) = SafeTensors::read_metadata(good).unwrap();
    let mut meta: Value = serde_json::from_str(&header.metadata().as_ref().unwrap()["ngf_rt"])
        .expect("the writer's metadata is JSON");
    let text = change(&mut tensors, &mut meta).unwrap_or_else(|| meta.to_string());
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .map(|(name, (dtype, shape, b))| {
            (
                name.clone(),
                TensorView::new(*dtype, shape.clone(), b).unwrap(),
            )
        })
        .collect();
    safetensors::serialize(views, Some(HashMap::from([("ngf_rt".to_string(), text)]))).unwrap()
}

/// Sets tensor `name` to `values` (float64) of `shape`.
fn set(t: &mut Tensors, name: &str, shape: &[usize], values: &[f64]) {
    t.insert(name.into(), (Dtype::F64, shape.to_vec(), bytes(values)));
}

/// Applies `f` to the float64 values of tensor `name`.
fn edit(t: &mut Tensors, name: &str, f: impl Fn(&mut Vec<f64>)) {
    let entry = t.get_mut(name).unwrap_or_else(|| panic!("{name}"));
    let mut v = f64s(&entry.2);
    f(&mut v);
    entry.2 = bytes(&v);
}

/// The rules, by name: the kind of the good file, the change, why it is refused and a part
/// of the message.
#[rustfmt::skip]
fn rules() -> Vec<(&'static str, &'static str, Change, Why, &'static str)> {
    use Why::*;
    vec![
        // the format's identity
        ("metadata not json", "ngf", |_, _| Some("{not json".into()), File, "not JSON"),
        ("metadata not an object", "ngf", |_, _| Some("[1, 2]".into()), File, "not a JSON object"),
        ("wrong format", "ngf", |_, m| { m["format"] = "other.policy".into(); None }, File, "format is Some(\"other.policy\")"),
        ("wrong version", "ngf", |_, m| { m["version"] = 2.into(); None }, File, "version is 2"),
        ("unknown kind", "ngf", |_, m| { m["policy"] = "lqr".into(); None }, File, "unknown policy kind Some(\"lqr\")"),
        // the metadata's shape (serde), naming the field
        ("missing field", "ngf", |_, m| { m.as_object_mut().unwrap().remove("dt"); None }, File, "missing field `dt`"),
        ("mistyped field", "ngf", |_, m| { m["dof"] = "23".into(); None }, File, "metadata \"dof\": invalid type: string"),
        ("mistyped entry", "ngf", |_, m| { m["joint_names"][3] = 7.into(); None }, File, "metadata \"joint_names[3]\""),
        ("mistyped network field", "ngf", |_, m| { m["networks"]["h_task"]["hidden"] = json!(["a"]); None }, File, "metadata \"networks.h_task.hidden[0]\""),
        ("mistyped urdf_sha256", "ngf", |_, m| { m["urdf_sha256"] = 5.into(); None }, File, "metadata \"urdf_sha256\""),
        // the robot's joints
        ("dof mismatch", "ngf", |_, m| { m["dof"] = 22.into(); None }, Robot, "dof mismatch: the policy has 22 joints"),
        ("joint count", "ngf", |_, m| { m["joint_names"].as_array_mut().unwrap().pop(); None }, File, "joint_names has 22 names, dof is 23"),
        ("unknown joint", "ngf", |_, m| { m["joint_names"][4] = "elbow".into(); None }, Robot, "joint \"elbow\" of the policy is not an actuated joint"),
        ("joint order", "ngf", |_, m| { m["joint_names"].as_array_mut().unwrap().swap(0, 1); None }, Robot, "joint order"),
        ("bad dt", "ngf", |_, m| { m["dt"] = (-1.0).into(); None }, File, "dt must be a positive finite number"),
        // the task space
        ("nn with hand joints", "nn", |_, m| { m["hand_joints"] = json!(["index_joint_0"]); None }, File, "nn policy has no task space"),
        ("missing palm frame", "ngf", |_, m| { m.as_object_mut().unwrap().remove("palm_frame"); None }, File, "\"palm_frame\" is missing"),
        ("unknown frame", "ngf", |_, m| { m["palm_frame"] = "wrist".into(); None }, Robot, "palm_frame \"wrist\" is not a frame"),
        ("missing hand joints", "ngf", |_, m| { m.as_object_mut().unwrap().remove("hand_joints"); None }, File, "no \"hand_joints\""),
        ("repeated hand joint", "ngf", |_, m| { m["hand_joints"][1] = m["hand_joints"][0].clone(); None }, File, "hand joint \"index_joint_0\" appears twice"),
        ("unknown hand joint", "ngf", |_, m| { m["hand_joints"][0] = "pinky_joint_0".into(); None }, Robot, "hand joint \"pinky_joint_0\" is not an actuated joint"),
        ("missing basis", "ngf", |t, _| { t.remove("hand_pca.basis"); None }, File, "tensor \"hand_pca.basis\" is missing"),
        ("basis shape", "ngf", |t, _| { set(t, "hand_pca.basis", &[16, 0], &[]); None }, File, "\"hand_pca.basis\" has shape [16, 0], expected [16, k] with 1 <= k <= 16"),
        ("basis not orthonormal", "ngf", |t, _| { edit(t, "hand_pca.basis", |v| v[0] += 1e-6); None }, File, "not orthonormal"),
        ("mean shape", "ngf", |t, _| { set(t, "hand_pca.mean", &[15], &[0.0; 15]); None }, File, "\"hand_pca.mean\" has shape [15], expected [16]"),
        // the networks
        ("unknown network", "rmp", |_, m| { m["networks"]["damping"] = m["networks"]["a_task"].clone(); None }, File, "network \"damping\" is not part of a \"rmp\" policy"),
        ("missing network", "ngf", |_, m| { m["networks"].as_object_mut().unwrap().remove("damping"); None }, File, "network \"damping\" is missing from \"networks\""),
        ("zero hidden width", "ngf", |_, m| { m["networks"]["h_task"]["hidden"] = json!([0]); None }, File, "\"hidden\" must be positive integers"),
        ("activation", "ngf", |_, m| { m["networks"]["damping"]["activation"] = "tanh".into(); None }, File, "activation \"tanh\" is not supported"),
        ("network sizes", "ngf", |_, m| { m["networks"]["h_task"]["inputs"] = 3.into(); None }, File, "network \"h_task\": inputs/outputs are 3/8, expected 22/8"),
        // the tensors
        ("missing tensor", "ngf", |t, _| { t.remove("h_task.layers.1.weight"); None }, File, "tensor \"h_task.layers.1.weight\" is missing"),
        ("wrong dtype", "ngf", |t, _| { let e = t.get_mut("damping.layers.0.bias").unwrap(); e.0 = Dtype::F32; e.2.truncate(e.2.len() / 2); None }, File, "\"damping.layers.0.bias\" has dtype F32"),
        ("wrong shape", "ngf", |t, _| { set(t, "metric_config.layers.0.bias", &[7], &[0.0; 7]); None }, File, "\"metric_config.layers.0.bias\" has shape [7], expected [8]"),
        ("nan weight", "nn", |t, _| { edit(t, "accel.layers.1.weight", |v| v[5] = f64::NAN); None }, File, "\"accel.layers.1.weight\" has a non-finite value (NaN) at flat index 5"),
        ("zero in_std", "ngf", |t, _| { edit(t, "metric_task.in_std", |v| v[3] = 0.0); None }, File, "\"metric_task.in_std\" has a non-positive entry (0) at index 3"),
        ("extra tensor", "ngf", |t, _| { set(t, "extra.bias", &[2], &[0.0; 2]); None }, File, "tensor \"extra.bias\" is not part of a \"ngf\" policy"),
        ("urdf sha256", "ngf", |_, m| { m["urdf_sha256"] = "0".repeat(64).into(); None }, Robot, "trained on a URDF with sha256 0000"),
    ]
}

/// Why and how `bytes` is refused (`None`: it loads).
fn refusal(bytes: &[u8], model: &Model, sha: Option<&str>) -> Option<(Why, String)> {
    match Policy::from_bytes(bytes, model, sha) {
        Err(PolicyError::Invalid(m)) => Some((Why::File, m)),
        Err(PolicyError::Robot(m)) => Some((Why::Robot, m)),
        Err(e) => panic!("not a validation error: {e}"),
        Ok(_) => None,
    }
}

#[test]
fn every_rule_is_refused_naming_the_problem() {
    let model = common::kuka_allegro();
    let sha = "f".repeat(64);
    let good: HashMap<&str, Vec<u8>> = ["ngf", "rmp", "nn"]
        .into_iter()
        .map(|kind| {
            let b = rewrite(
                &common::random_policy(&model, kind, &[8], 3, 1.0),
                |_, m| {
                    m["urdf_sha256"] = "F".repeat(64).into(); // compared ignoring case
                    None
                },
            );
            Policy::from_bytes(&b, &model, Some(&sha)).expect("the good file loads");
            (kind, b)
        })
        .collect();
    let mut failures = Vec::new();
    for (name, kind, change, why, want) in rules() {
        let bad = rewrite(&good[kind], change);
        match refusal(&bad, &model, Some(&sha)) {
            Some((got, msg)) if got == why && msg.contains(want) => {}
            other => failures.push(format!(
                "{name}: expected {why:?} with {want:?}, got {other:?}"
            )),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn broken_containers_are_refused() {
    let model = common::kuka_allegro();
    let good = common::random_policy(&model, "nn", &[8], 3, 1.0);
    for blob in [&good[..good.len() / 2], b"definitely not a policy", b""] {
        let (why, msg) = refusal(blob, &model, None).expect("refused");
        assert_eq!(why, Why::File);
        assert!(msg.contains("not a safetensors file"), "{msg}");
    }
    let st = SafeTensors::deserialize(&good).unwrap();
    let no_meta = safetensors::serialize(st.tensors(), None).unwrap();
    let (_, msg) = refusal(&no_meta, &model, None).expect("refused");
    assert!(msg.contains("no \"ngf_rt\" entry"), "{msg}");
}

/// What the format leaves open is allowed: unknown keys (free-form `task`, `training`), a
/// `palm_frame` or an empty / absent `hand_joints` on an nn policy, no `urdf_sha256`, and an
/// `urdf_sha256` when the caller skips the check.
#[test]
fn what_the_format_leaves_open_loads() {
    let model = common::kuka_allegro();
    let nn = common::random_policy(&model, "nn", &[8], 3, 1.0);
    let changes: [Change; 4] = [
        |_, m| {
            m["task"] = json!({"any": [1, null, "x"]});
            m["training"] = json!({"epochs": 0});
            m["created_by"] = "a test".into();
            None
        },
        |_, m| {
            m["palm_frame"] = "palm".into();
            None
        },
        |_, m| {
            m.as_object_mut().unwrap().remove("hand_joints");
            None
        },
        |_, m| {
            m["urdf_sha256"] = "0".repeat(64).into();
            None
        },
    ];
    for change in changes {
        Policy::from_bytes(&rewrite(&nn, change), &model, None).expect("loads");
    }
}
