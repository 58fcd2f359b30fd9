//! Kinematics update of the bundled 23-DOF robot: poses, point Jacobians and Jd*qd of the five
//! named frames (what the policy and the loss need each step). Target: <= 2 us median.

use criterion::{criterion_group, criterion_main, Criterion};
use fabric_core::{
    forward_velocities, gravity_torques, point_jacobian, point_jdot_qdot, Data, Model,
};
use nalgebra::{DMatrix, Vector3};
use std::hint::black_box;

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../urdf/kuka_allegro.urdf");
const FRAMES: [&str; 5] = ["palm", "index_tip", "middle_tip", "ring_tip", "thumb_tip"];

fn bench(c: &mut Criterion) {
    let model = Model::from_urdf_file(URDF).unwrap();
    let mut data = Data::new(&model);
    let n = model.dof();
    let frames: Vec<_> = FRAMES.iter().map(|f| model.frame_id(f).unwrap()).collect();
    let q: Vec<f64> = (0..n).map(|i| 0.1 * i as f64 - 1.0).collect();
    let qd: Vec<f64> = (0..n).map(|i| 0.5 - 0.03 * i as f64).collect();
    let mut jac: Vec<DMatrix<f64>> = (0..5).map(|_| DMatrix::zeros(3, n)).collect();
    let mut jdq = [Vector3::zeros(); 5];
    let mut tau = vec![0.0; n];

    c.bench_function("kinematics_5_frames_23dof", |b| {
        b.iter(|| {
            forward_velocities(&model, &mut data, black_box(&q), black_box(&qd)).unwrap();
            for (k, &f) in frames.iter().enumerate() {
                point_jacobian(&model, &data, f, &mut jac[k]).unwrap();
                jdq[k] = point_jdot_qdot(&model, &data, f).unwrap();
            }
            black_box((&jac, &jdq, &data.pos));
        })
    });
    c.bench_function("gravity_torques_23dof", |b| {
        b.iter(|| {
            gravity_torques(&model, &mut data, black_box(&q), &mut tau).unwrap();
            black_box(&tau);
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches, parts);

fn forward_only(c: &mut Criterion) {
    let model = Model::from_urdf_file(URDF).unwrap();
    let mut data = Data::new(&model);
    let q: Vec<f64> = (0..model.dof()).map(|i| 0.1 * i as f64 - 1.0).collect();
    c.bench_function("forward_kinematics_23dof", |b| {
        b.iter(|| fabric_core::forward_kinematics(&model, &mut data, black_box(&q)).unwrap())
    });
}

criterion_group!(parts, forward_only);
