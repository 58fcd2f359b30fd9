//! Helpers shared by the integration tests.
#![allow(dead_code)]

use fabric_core::Model;

pub const KUKA_ALLEGRO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/kuka_allegro.urdf");

pub fn kuka_allegro() -> Model {
    Model::from_urdf_file(KUKA_ALLEGRO).expect("the bundled URDF loads")
}

/// The bundled robot with the Allegro hand's joints made fixed: a 7-joint arm without hand
/// joints (the hand is a rigid body on the palm).
pub fn arm_alone() -> Model {
    let text = std::fs::read_to_string(KUKA_ALLEGRO).expect("the bundled URDF");
    let text: Vec<String> = text
        .lines()
        .map(|l| {
            if l.contains("<joint name=") && !l.contains("iiwa_joint") {
                l.replace("type=\"revolute\"", "type=\"fixed\"")
            } else {
                l.to_string()
            }
        })
        .collect();
    let model = Model::from_urdf_str(&text.join("\n")).expect("the arm alone loads");
    assert_eq!(model.dof(), 7, "the arm alone has the 7 iiwa joints");
    model
}

/// `q` clamped 0.05 inside the URDF limits (a measurement past a limit faults the controller).
pub fn inside_limits(model: &Model, mut q: Vec<f64>) -> Vec<f64> {
    for (i, v) in q.iter_mut().enumerate() {
        *v = v.clamp(model.lower[i] + 0.05, model.upper[i] - 0.05);
    }
    q
}

/// A small deterministic generator (splitmix64), so tests need no rand crate.
pub struct Rng(pub u64);

impl Rng {
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        lo + (hi - lo) * ((z >> 11) as f64 / (1u64 << 53) as f64)
    }

    pub fn vec(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.uniform(lo, hi)).collect()
    }
}

use safetensors::tensor::TensorView;
use safetensors::Dtype;
use std::collections::HashMap;

/// The hand joints of the bundled robot (16 Allegro joints).
pub fn hand_joints(model: &Model) -> Vec<String> {
    model.joint_names[7..].to_vec()
}

/// A random-weight policy file of `kind` for the bundled robot, built by this test crate (an
/// independent writer of the spec's format). Weights uniform in +-`scale`/sqrt(fan_in).
pub fn random_policy(
    model: &Model,
    kind: &str,
    hidden: &[usize],
    seed: u64,
    scale: f64,
) -> Vec<u8> {
    random_policy_on(
        model,
        kind,
        hidden,
        seed,
        scale,
        &hand_joints(model),
        5,
        "palm",
    )
}

/// [`random_policy`] with the task space's hand joints, eigenspace dimension `k` and palm
/// frame given (no hand joints and k = 0: the palm alone, a `hand_pca.basis` of shape [0, 0]).
#[allow(clippy::too_many_arguments)]
pub fn random_policy_on(
    model: &Model,
    kind: &str,
    hidden: &[usize],
    seed: u64,
    scale: f64,
    hand: &[String],
    k: usize,
    palm: &str,
) -> Vec<u8> {
    let n = model.dof();
    let np = 14;
    let d1 = 3 + k;
    let tril = |d: usize| d * (d + 1) / 2;
    let nets: Vec<(&str, usize, usize)> = match kind {
        "ngf" | "ngf_energy" => vec![
            ("h_task", d1 + np, d1),
            ("h_config", n + np, n),
            ("metric_task", 2 * d1 + np, tril(d1)),
            ("metric_config", 2 * n + np, tril(n)),
            ("damping", 2 * n + np, 1),
        ],
        "rmp" => vec![
            ("a_task", 2 * d1 + np, d1),
            ("a_config", 2 * n + np, n),
            ("metric_task", 2 * d1 + np, tril(d1)),
            ("metric_config", 2 * n + np, tril(n)),
        ],
        _ => vec![("accel", 2 * n + np, n)],
    };
    let mut rng = Rng(seed);
    let mut tensors: Vec<(String, Vec<usize>, Vec<f64>)> = Vec::new();
    let mut net_meta = serde_json::Map::new();
    for (name, inputs, outputs) in &nets {
        tensors.push((
            format!("{name}.in_mean"),
            vec![*inputs],
            rng.vec(*inputs, -0.1, 0.1),
        ));
        tensors.push((
            format!("{name}.in_std"),
            vec![*inputs],
            rng.vec(*inputs, 0.5, 2.0),
        ));
        let mut widths = vec![*inputs];
        widths.extend(hidden);
        widths.push(*outputs);
        for i in 0..widths.len() - 1 {
            let b = scale / (widths[i] as f64).sqrt();
            tensors.push((
                format!("{name}.layers.{i}.weight"),
                vec![widths[i + 1], widths[i]],
                rng.vec(widths[i + 1] * widths[i], -b, b),
            ));
            tensors.push((
                format!("{name}.layers.{i}.bias"),
                vec![widths[i + 1]],
                rng.vec(widths[i + 1], -b, b),
            ));
        }
        net_meta.insert(
            name.to_string(),
            serde_json::json!({"hidden": hidden, "activation": "relu", "inputs": inputs, "outputs": outputs}),
        );
    }
    let hand = hand.to_vec();
    if kind != "nn" {
        // Orthonormal basis: Gram-Schmidt on random columns.
        let nh = hand.len();
        let mut cols: Vec<Vec<f64>> = Vec::new();
        while cols.len() < k {
            let mut v = rng.vec(nh, -1.0, 1.0);
            for c in &cols {
                let d: f64 = v.iter().zip(c).map(|(a, b)| a * b).sum();
                v.iter_mut().zip(c).for_each(|(a, b)| *a -= d * b);
            }
            let norm = v.iter().map(|a| a * a).sum::<f64>().sqrt();
            cols.push(v.iter().map(|a| a / norm).collect());
        }
        let basis: Vec<f64> = (0..nh)
            .flat_map(|i| cols.iter().map(move |c| c[i]))
            .collect::<Vec<_>>();
        tensors.push(("hand_pca.basis".into(), vec![nh, k], basis));
        tensors.push(("hand_pca.mean".into(), vec![nh], rng.vec(nh, -0.2, 0.5)));
    }
    let features: Vec<String> = (0..np).map(|i| format!("f{i}")).collect();
    let mut meta = serde_json::json!({
        "format": "ngf_rt.policy", "version": 1, "policy": kind, "dof": n,
        "joint_names": model.joint_names, "feature_names": features, "dt": 1.0 / 60.0,
        "networks": net_meta,
        "hand_joints": if kind == "nn" { Vec::new() } else { hand },
    });
    if kind != "nn" {
        meta["palm_frame"] = palm.into();
    }
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .into_iter()
        .map(|(name, shape, v)| {
            (
                name,
                shape,
                v.iter().flat_map(|x| x.to_le_bytes()).collect(),
            )
        })
        .collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(name, shape, b)| {
            (
                name.clone(),
                TensorView::new(Dtype::F64, shape.clone(), b).unwrap(),
            )
        })
        .collect();
    let info = HashMap::from([("ngf_rt".to_string(), meta.to_string())]);
    safetensors::serialize(views, Some(info)).unwrap()
}

/// `bytes` (a policy file) with the `ngf_rt` metadata's `key` set to `value`, tensors kept.
pub fn with_metadata(bytes: &[u8], key: &str, value: serde_json::Value) -> Vec<u8> {
    let st = safetensors::SafeTensors::deserialize(bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes).unwrap();
    let text = header.metadata().as_ref().unwrap()["ngf_rt"].clone();
    let mut meta: serde_json::Value = serde_json::from_str(&text).unwrap();
    meta[key] = value;
    let views: Vec<(String, TensorView<'_>)> = st
        .tensors()
        .into_iter()
        .map(|(name, t)| {
            let view = TensorView::new(t.dtype(), t.shape().to_vec(), t.data()).unwrap();
            (name, view)
        })
        .collect();
    let info = HashMap::from([("ngf_rt".to_string(), meta.to_string())]);
    safetensors::serialize(views, Some(info)).unwrap()
}
