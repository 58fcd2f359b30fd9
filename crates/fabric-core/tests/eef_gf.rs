//! EEF-GF (issue 14 part 3): the policy file version 2 (a writer independent of the Python
//! one, every refusal), the runtime (a stateful policy over the fabric), and the training
//! engine: its gradient against central differences of its loss, its rollouts against the
//! runtime's, the same bits for any thread count, no allocation per evaluation.

#![allow(clippy::needless_range_loop)]

mod common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use fabric_core::eef_gf::{is_eef_gf, EefGf};
use fabric_core::eef_training::EefGfBatch;
use fabric_core::fabric::FabricConfig;
use fabric_core::{InitialVelocity, Model, PolicyError};
use safetensors::tensor::TensorView;
use safetensors::Dtype;
use serde_json::{json, Value};

struct Counting;

thread_local! {
    static ALLOCS: Cell<usize> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, s: usize) -> *mut u8 {
        ALLOCS.with(|c| c.set(c.get() + 1));
        unsafe { System.realloc(p, l, s) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// A file's tensors `(name, shape, values)`.
type Tensors = Vec<(String, Vec<usize>, Vec<f64>)>;
/// An edit of a file's tensors and metadata.
type Edit = Box<dyn FnOnce(&mut Tensors, &mut Value)>;

const FRAMES: [&str; 5] = ["palm", "index_tip", "middle_tip", "ring_tip", "thumb_tip"];
const NP: usize = 14;

/// Tensors and metadata of a random EEF-GF file; `edit` may change either before writing.
fn eef_file(
    model: &Model,
    hidden: &[usize],
    seed: u64,
    edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f64>)>, &mut Value),
) -> Vec<u8> {
    let cfg = FabricConfig::kuka_allegro();
    let nh = cfg.hand_joints.len();
    let (inputs, outputs) = (18 + 2 * nh + NP, 7 + nh);
    let mut rng = common::Rng(seed);
    let mut t: Vec<(String, Vec<usize>, Vec<f64>)> = Vec::new();
    // a normalisation of the order of the inputs' own spread
    let mut mean = vec![0.0; inputs];
    let mut std = vec![1.0; inputs];
    for i in 0..inputs {
        mean[i] = rng.uniform(-0.3, 0.3);
        std[i] = rng.uniform(0.1, 0.5);
    }
    t.push(("offsets.in_mean".into(), vec![inputs], mean));
    t.push(("offsets.in_std".into(), vec![inputs], std));
    let mut scale = vec![0.004; 3];
    scale.extend([0.01; 4]);
    scale.extend(vec![0.01; nh]);
    t.push(("offsets.out_scale".into(), vec![outputs], scale));
    let mut widths = vec![inputs];
    widths.extend(hidden);
    widths.push(outputs);
    for i in 0..widths.len() - 1 {
        let b = 1.0 / (widths[i] as f64).sqrt();
        t.push((
            format!("offsets.layers.{i}.weight"),
            vec![widths[i + 1], widths[i]],
            rng.vec(widths[i + 1] * widths[i], -b, b),
        ));
        t.push((
            format!("offsets.layers.{i}.bias"),
            vec![widths[i + 1]],
            rng.vec(widths[i + 1], -b, b),
        ));
    }
    let fabric: Value = serde_json::from_str(&cfg.to_json()).unwrap();
    let features: Vec<String> = (0..NP).map(|i| format!("f{i}")).collect();
    let mut meta = json!({
        "format": "ngf_rt.policy", "version": 2, "policy": "eef_gf", "dof": model.dof(),
        "joint_names": model.joint_names, "feature_names": features, "dt": 1.0 / 60.0,
        "palm_frame": cfg.palm_frame, "hand_joints": cfg.hand_joints,
        "networks": {"offsets": {"hidden": hidden, "activation": "relu",
                                 "inputs": inputs, "outputs": outputs}},
        "fabric": fabric,
        "urdf_sha256": model.urdf_sha256,
    });
    edit(&mut t, &mut meta);
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = t
        .into_iter()
        .map(|(n, s, v)| (n, s, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
        .collect();
    let views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(n, s, b)| {
            (
                n.clone(),
                TensorView::new(Dtype::F64, s.clone(), b).unwrap(),
            )
        })
        .collect();
    let mut md = std::collections::HashMap::new();
    md.insert("ngf_rt".to_string(), meta.to_string());
    safetensors::serialize(views, Some(md)).unwrap()
}

fn policy(model: &Model, hidden: &[usize], seed: u64) -> EefGf {
    EefGf::from_bytes(
        &eef_file(model, hidden, seed, |_, _| {}),
        model,
        Some(&model.urdf_sha256),
    )
    .unwrap()
}

/// Smooth synthetic demonstrations around home: `count` of them, lengths `len..`.
fn demos(model: &Model, count: usize, len: usize, seed: u64) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
    let home = FabricConfig::kuka_allegro().default_config;
    let n = model.dof();
    let mut rng = common::Rng(seed);
    let mut qs = Vec::new();
    let mut ps = Vec::new();
    for d in 0..count {
        let steps = len + 3 * d;
        let amp = rng.vec(n, -0.4, 0.4);
        let phase = rng.vec(n, 0.0, 3.0);
        let mut q = Vec::with_capacity((steps + 1) * n);
        for t in 0..=steps {
            let s = t as f64 / steps as f64;
            let row: Vec<f64> = (0..n)
                .map(|j| home[j] + amp[j] * ((s * 2.0 + phase[j]).sin() - phase[j].sin()))
                .collect();
            q.extend(common::inside_limits(model, row));
        }
        qs.push(q);
        ps.push(rng.vec(NP, -0.5, 0.5));
    }
    (qs, ps)
}

fn batch(
    model: &Model,
    pol: EefGf,
    qs: &[Vec<f64>],
    ps: &[Vec<f64>],
    threads: usize,
) -> EefGfBatch {
    let q: Vec<&[f64]> = qs.iter().map(|v| v.as_slice()).collect();
    let p: Vec<&[f64]> = ps.iter().map(|v| v.as_slice()).collect();
    let _ = model;
    EefGfBatch::new(
        pol,
        &q,
        &p,
        0.1,
        InitialVelocity::Difference,
        &FRAMES,
        threads,
    )
    .unwrap()
}

#[test]
fn gradient_matches_finite_differences() {
    let model = common::kuka_allegro();
    let pol = policy(&model, &[16, 8], 1);
    let (qs, ps) = demos(&model, 3, 14, 2);
    check_gradient(&mut batch(&model, pol, &qs, &ps, 1));
}

/// The acceleration penalty (`with_acceleration_penalty`): its gradient is that of the loss it
/// adds, it adds a positive amount linear in the weight, and 0 is the plain loss bit for bit.
#[test]
fn acceleration_penalty_gradient_matches_finite_differences() {
    let model = common::kuka_allegro();
    let pol = policy(&model, &[16, 8], 1);
    let (qs, ps) = demos(&model, 3, 14, 2);
    let make = |mu: f64| {
        batch(&model, pol.clone(), &qs, &ps, 1)
            .with_acceleration_penalty(mu)
            .unwrap()
    };
    check_gradient(&mut make(1e-2));
    let len = make(0.0).parameter_count();
    let mut params = vec![0.0; len];
    make(0.0).parameters(&mut params);
    let mut g = vec![0.0; len];
    let mut at = |mu: f64| make(mu).evaluate(&params, &mut g).unwrap();
    let (plain, zero, a, b) = (
        batch(&model, pol.clone(), &qs, &ps, 1)
            .evaluate(&params, &mut vec![0.0; len])
            .unwrap(),
        at(0.0),
        at(1e-2),
        at(2e-2),
    );
    assert_eq!(plain.loss.to_bits(), zero.loss.to_bits());
    assert_eq!(a.delta.to_bits(), plain.delta.to_bits());
    let (da, db) = (a.loss - plain.loss, b.loss - plain.loss);
    assert!(da > 0.0, "the penalty added nothing");
    assert!(
        (db - 2.0 * da).abs() < 1e-9 * db,
        "{da} {db}: not linear in mu"
    );
    assert!(make(0.0).with_acceleration_penalty(-1.0).is_err());
}

/// The engine's gradient of `b`'s loss against central finite differences: every parameter
/// of the last layer, a sample of the others, and one random direction of all at once.
fn check_gradient(b: &mut EefGfBatch) {
    let len = b.parameter_count();
    let mut params = vec![0.0; len];
    b.parameters(&mut params);
    let mut grad = vec![0.0; len];
    let v = b.evaluate(&params, &mut grad).unwrap();
    assert!(v.loss > 0.0 && v.loss.is_finite());
    let gmax = grad.iter().fold(0.0f64, |m, g| m.max(g.abs()));
    assert!(gmax > 0.0);
    let mut rng = common::Rng(3);
    let mut scratch = vec![0.0; len];
    let mut loss_at = |p: &[f64]| b.evaluate(p, &mut scratch).unwrap().loss;
    let mut worst = 0.0f64;
    // every parameter of the last layer, a sample of the others
    let last = (len - (7 + 16) * 9)..len;
    let mut idx: Vec<usize> = last.collect();
    for _ in 0..60 {
        idx.push((rng.uniform(0.0, len as f64) as usize).min(len - 1));
    }
    for &i in &idx {
        let h = 1e-6;
        let mut pp = params.clone();
        pp[i] += h;
        let lp = loss_at(&pp);
        pp[i] -= 2.0 * h;
        let lm = loss_at(&pp);
        let fd = (lp - lm) / (2.0 * h);
        let err = (fd - grad[i]).abs() / gmax;
        worst = worst.max(err);
        assert!(
            err < 1e-5,
            "parameter {i}: engine {} vs finite differences {fd}",
            grad[i]
        );
    }
    // and along a random direction of every parameter at once
    let dir = rng.vec(len, -1.0, 1.0);
    let h = 1e-6;
    let shifted = |s: f64| -> Vec<f64> {
        params
            .iter()
            .zip(&dir)
            .map(|(p, d)| p + s * h * d)
            .collect()
    };
    let fd = (loss_at(&shifted(1.0)) - loss_at(&shifted(-1.0))) / (2.0 * h);
    let an: f64 = grad.iter().zip(&dir).map(|(g, d)| g * d).sum();
    assert!(
        (fd - an).abs() <= 1e-6 * an.abs().max(gmax),
        "directional: {an} vs {fd}"
    );
    eprintln!("gradient: worst error {worst:.2e} of the largest entry ({gmax:.3e}); directional {an:.6e} vs {fd:.6e}");
}

#[test]
fn engine_rollouts_are_the_runtimes() {
    let model = common::kuka_allegro();
    let pol = policy(&model, &[32, 16], 4);
    let runtime = pol.clone();
    let (qs, ps) = demos(&model, 3, 40, 5);
    let mut b = batch(&model, pol, &qs, &ps, 1);
    let mut params = vec![0.0; b.parameter_count()];
    b.parameters(&mut params);
    let rolled = b.rollouts(&params).unwrap();
    let n = model.dof();
    let dt = runtime.file.dt;
    let mut d = runtime.data();
    for (i, q) in qs.iter().enumerate() {
        let steps = q.len() / n - 1;
        let qd0: Vec<f64> = (0..n).map(|j| (q[n + j] - q[j]) / dt).collect();
        let (mut qo, mut qdo) = (vec![0.0; (steps + 1) * n], vec![0.0; (steps + 1) * n]);
        runtime
            .rollout(&mut d, &q[..n], &qd0, &ps[i], steps, dt, &mut qo, &mut qdo)
            .unwrap();
        let worst = qo
            .iter()
            .zip(&rolled[i])
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(
            worst <= 1e-8,
            "demonstration {i}: runtime and engine differ by {worst}"
        );
        // the policy moved the arm (the test is not vacuous)
        let moved = (0..n)
            .map(|j| (qo[steps * n + j] - q[j]).abs())
            .fold(0.0, f64::max);
        assert!(
            moved > 1e-3,
            "demonstration {i}: the rollout did not move ({moved})"
        );
    }
}

#[test]
fn same_bits_for_any_thread_count() {
    let model = common::kuka_allegro();
    let (qs, ps) = demos(&model, 5, 10, 6);
    let mut out = Vec::new();
    for threads in [1, 2, 3] {
        let mut b = batch(&model, policy(&model, &[16, 8], 7), &qs, &ps, threads);
        let mut params = vec![0.0; b.parameter_count()];
        b.parameters(&mut params);
        let mut g = vec![0.0; params.len()];
        let v = b.evaluate(&params, &mut g).unwrap();
        out.push((
            v.loss.to_bits(),
            g.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        ));
    }
    assert!(out.windows(2).all(|w| w[0] == w[1]));
}

#[test]
fn evaluations_and_steps_do_not_allocate() {
    let model = common::kuka_allegro();
    let pol = policy(&model, &[16, 8], 8);
    let runtime = pol.clone();
    let (qs, ps) = demos(&model, 3, 12, 9);
    let mut b = batch(&model, pol, &qs, &ps, 1);
    let mut params = vec![0.0; b.parameter_count()];
    b.parameters(&mut params);
    let mut g = vec![0.0; params.len()];
    b.evaluate(&params, &mut g).unwrap();
    let before = ALLOCS.with(Cell::get);
    for _ in 0..2 {
        b.evaluate(&params, &mut g).unwrap();
    }
    assert_eq!(
        ALLOCS.with(Cell::get) - before,
        0,
        "an evaluation allocated"
    );
    let n = model.dof();
    let mut d = runtime.data();
    let (q0, qd0) = (&qs[0][..n], vec![0.0; n]);
    let (mut qo, mut qdo) = (vec![0.0; 31 * n], vec![0.0; 31 * n]);
    let before = ALLOCS.with(Cell::get);
    runtime.reset(&mut d, q0, &qd0).unwrap();
    runtime.step(&mut d, q0, &qd0, &ps[0]).unwrap();
    runtime
        .rollout(&mut d, q0, &qd0, &ps[0], 30, 1.0 / 60.0, &mut qo, &mut qdo)
        .unwrap();
    assert!(runtime.step(&mut d, &q0[1..], &qd0, &ps[0]).is_err());
    assert_eq!(
        ALLOCS.with(Cell::get) - before,
        0,
        "a runtime step allocated"
    );
}

#[test]
fn a_step_needs_a_reset() {
    let model = common::kuka_allegro();
    let pol = policy(&model, &[8], 10);
    let mut d = pol.data();
    let q = FabricConfig::kuka_allegro().default_config;
    let e = pol.step(&mut d, &q, &[0.0; 23], &[0.0; NP]).unwrap_err();
    assert!(e.to_string().contains("reset"), "{e}");
    pol.reset(&mut d, &q, &[0.0; 23]).unwrap();
    pol.step(&mut d, &q, &[0.0; 23], &[0.0; NP]).unwrap();
    // the initial targets are the palm pose and the hand at q
    assert_eq!(pol.targets(&d).len(), 23);
}

fn refused(edit: impl FnOnce(&mut Vec<(String, Vec<usize>, Vec<f64>)>, &mut Value)) -> PolicyError {
    let model = common::kuka_allegro();
    let bytes = eef_file(&model, &[8], 11, edit);
    match EefGf::from_bytes(&bytes, &model, Some(&model.urdf_sha256)) {
        Ok(_) => panic!("a bad file loaded"),
        Err(e) => e,
    }
}

#[test]
fn bad_and_mismatched_files_are_refused() {
    let model = common::kuka_allegro();
    let ok = eef_file(&model, &[8], 11, |_, _| {});
    assert!(is_eef_gf(&ok));
    assert!(!is_eef_gf(&common::random_policy(
        &model,
        "ngf",
        &[8],
        1,
        0.1
    )));
    assert!(!is_eef_gf(b"not a file"));
    // the v1 reader refuses it, naming the version
    let e = fabric_core::Policy::from_bytes(&ok, &model, None).unwrap_err();
    assert!(e.to_string().contains("version"), "{e}");
    let cases: Vec<(&str, Edit, bool)> = vec![
        ("version", Box::new(|_, m| m["version"] = json!(1)), false),
        ("dof mismatch", Box::new(|_, m| m["dof"] = json!(7)), true),
        (
            "not the robot's",
            Box::new(|_, m| {
                let mut j: Vec<String> = serde_json::from_value(m["joint_names"].clone()).unwrap();
                j.swap(0, 1);
                m["joint_names"] = json!(j);
            }),
            true,
        ),
        (
            "urdf_sha256",
            Box::new(|_, m| m["urdf_sha256"] = json!("00ff")),
            true,
        ),
        (
            "\"fabric\"",
            Box::new(|_, m| {
                m.as_object_mut()
                    .unwrap()
                    .remove("fabric")
                    .map(|_| ())
                    .unwrap()
            }),
            false,
        ),
        (
            "palm_frame",
            Box::new(|_, m| m["fabric"]["palm_frame"] = json!("no_such_link")),
            true,
        ),
        (
            "hand_joints",
            Box::new(|_, m| m["hand_joints"] = json!(["index_joint_0"])),
            false,
        ),
        (
            "inputs",
            Box::new(|_, m| m["networks"]["offsets"]["inputs"] = json!(10)),
            false,
        ),
        (
            "one network",
            Box::new(|_, m| m["networks"]["extra"] = json!({})),
            false,
        ),
        (
            "out_scale",
            Box::new(|t, _| {
                let s = t.iter_mut().find(|x| x.0 == "offsets.out_scale").unwrap();
                s.2[0] = 0.0;
            }),
            false,
        ),
        (
            "in_std",
            Box::new(|t, _| {
                let s = t.iter_mut().find(|x| x.0 == "offsets.in_std").unwrap();
                s.2[3] = -1.0;
            }),
            false,
        ),
        (
            "shape",
            Box::new(|t, _| {
                let s = t
                    .iter_mut()
                    .find(|x| x.0 == "offsets.layers.0.bias")
                    .unwrap();
                s.1 = vec![4];
                s.2.truncate(4);
            }),
            false,
        ),
        (
            "non-finite",
            Box::new(|t, _| {
                let s = t
                    .iter_mut()
                    .find(|x| x.0 == "offsets.layers.1.weight")
                    .unwrap();
                s.2[2] = f64::NAN;
            }),
            false,
        ),
        (
            "missing",
            Box::new(|t, _| t.retain(|x| x.0 != "offsets.layers.1.bias")),
            false,
        ),
        (
            "not part of",
            Box::new(|t, _| t.push(("hand_pca.mean".into(), vec![16], vec![0.0; 16]))),
            false,
        ),
        ("dt", Box::new(|_, m| m["dt"] = json!(-1.0)), false),
    ];
    for (needle, edit, robot) in cases {
        let e = refused(edit);
        let msg = e.to_string();
        assert!(msg.contains(needle), "{needle}: {msg}");
        assert_eq!(matches!(e, PolicyError::Robot(_)), robot, "{needle}: {e:?}");
    }
    // another robot: the arm alone has other joints
    let arm = Model::from_urdf_str(
        &std::fs::read_to_string(common::KUKA_ALLEGRO)
            .unwrap()
            .replace("name=\"index_joint_0\"", "name=\"renamed_joint\""),
    )
    .unwrap();
    let e = EefGf::from_bytes(&ok, &arm, None).unwrap_err();
    assert!(matches!(e, PolicyError::Robot(_)), "{e:?}");
}

#[test]
fn training_steps_lower_the_loss() {
    // a few plain gradient steps (the trainer uses Adam from torch; here: the gradient is a
    // descent direction the engine can follow)
    let model = common::kuka_allegro();
    let (qs, ps) = demos(&model, 3, 20, 12);
    let mut b = batch(&model, policy(&model, &[16, 8], 13), &qs, &ps, 1);
    let mut params = vec![0.0; b.parameter_count()];
    b.parameters(&mut params);
    let mut g = vec![0.0; params.len()];
    let first = b.evaluate(&params, &mut g).unwrap().loss;
    let mut loss = first;
    for _ in 0..5 {
        let norm = g.iter().map(|x| x * x).sum::<f64>().sqrt();
        let mut step = 0.05 / norm;
        loop {
            let trial: Vec<f64> = params.iter().zip(&g).map(|(p, gi)| p - step * gi).collect();
            let mut g2 = vec![0.0; params.len()];
            let l = b.evaluate(&trial, &mut g2).unwrap().loss;
            if l < loss {
                params = trial;
                g = g2;
                loss = l;
                break;
            }
            step *= 0.5;
            assert!(step > 1e-12, "no descent along the negative gradient");
        }
    }
    assert!(loss < first, "{loss} vs {first}");
    eprintln!("loss {first:.6} -> {loss:.6}");
}

#[test]
fn the_controller_steps_it_at_its_dt() {
    use fabric_core::controller::{ControllerConfig, Integration};
    use fabric_core::Controller;
    let model = common::kuka_allegro();
    let pol = policy(&model, &[16, 8], 14);
    let mut cfg = ControllerConfig::defaults(&model);
    let e = Controller::with_eef_gf(pol.clone(), cfg.clone())
        .err()
        .unwrap();
    assert!(e.message.contains("training dt"), "{}", e.message);
    cfg.integration = Integration::PolicyDt;
    let q0 = FabricConfig::kuka_allegro().default_config;
    let qd0 = [0.0; 23];
    let p: Vec<f64> = (0..NP).map(|i| 0.1 * i as f64 - 0.5).collect();
    let other: Vec<f64> = p.iter().map(|v| v + 0.3).collect();
    let mut a = Controller::with_eef_gf(pol.clone(), cfg.clone()).unwrap();
    let mut b = Controller::with_eef_gf(pol, cfg).unwrap();
    a.reset(&q0, &qd0, &p).unwrap();
    b.reset(&q0, &qd0, &p).unwrap();
    // a re-plans the current segment twice (other features, then the first again): it steps
    // from the policy's state at the segment's start, so it ends where b does
    for tick in 0..200 {
        let pa = match tick {
            40 => Some(other.as_slice()),
            41 => Some(p.as_slice()),
            _ => None,
        };
        let ca = a.step(&q0, &qd0, pa).clone();
        let cb = b.step(&q0, &qd0, None).clone();
        assert_eq!(ca.fault, 0);
        assert_eq!(ca.q, cb.q, "tick {tick}");
    }
}

/// Mutated files (bit flips, truncations, inserted and repeated runs) load or are refused
/// with a message; a file that loads steps without panicking. 600 cases
/// (`NGF_RT_FUZZ_CASES` for more).
#[test]
fn mutated_files_load_or_error() {
    use std::panic::{catch_unwind, AssertUnwindSafe};
    let model = common::kuka_allegro();
    let bytes = eef_file(&model, &[8, 4], 15, |_, _| {});
    let cases: usize = std::env::var("NGF_RT_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(600);
    let mut rng = common::Rng(16);
    let mut below = |n: usize| (rng.uniform(0.0, n.max(1) as f64) as usize).min(n.max(1) - 1);
    let q = FabricConfig::kuka_allegro().default_config;
    let mut loaded = 0;
    for i in 0..cases {
        let mut b = bytes.clone();
        for _ in 0..1 + below(4) {
            let pos = below(b.len() + 1);
            match below(4) {
                0 if !b.is_empty() => {
                    let k = pos.min(b.len() - 1);
                    b[k] ^= 1 << below(8);
                }
                1 => b.truncate(pos),
                2 => {
                    let ins: Vec<u8> = (0..1 + below(16)).map(|_| below(256) as u8).collect();
                    b.splice(pos..pos, ins);
                }
                _ if !b.is_empty() => {
                    let n = 1 + below(64.min(b.len()));
                    let start = below(b.len() - n + 1);
                    let run = b[start..start + n].to_vec();
                    b.splice(pos..pos, run);
                }
                _ => {}
            }
        }
        match catch_unwind(AssertUnwindSafe(|| EefGf::from_bytes(&b, &model, None))) {
            Ok(Ok(p)) => {
                loaded += 1;
                let mut d = p.data();
                let r = catch_unwind(AssertUnwindSafe(|| {
                    p.reset(&mut d, &q, &[0.0; 23])
                        .and_then(|_| p.step(&mut d, &q, &[0.0; 23], &[0.0; NP]))
                }));
                assert!(r.is_ok(), "case {i}: a step panicked");
            }
            Ok(Err(e)) => assert!(!e.to_string().is_empty()),
            Err(_) => panic!("case {i}: the eef_gf reader panicked"),
        }
    }
    eprintln!("{loaded} of {cases} mutated files loaded");
}
