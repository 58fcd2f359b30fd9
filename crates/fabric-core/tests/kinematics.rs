//! Kinematics and dynamics on hand-checkable models, plus the bundled robot's structure.

mod common;

use fabric_core::{
    forward_kinematics, forward_velocities, frame_jacobian, gravity_torques, point_jdot_qdot, rnea,
    Data, EvalError, FrameId, Model,
};
use nalgebra::DMatrix;

/// A planar two-link arm in the x-z plane (joints about y), unit lengths, point masses at the
/// link tips: every quantity has a closed form.
const TWO_LINK: &str = r#"<robot name="two_link">
  <link name="base"/>
  <link name="l1"><inertial><origin xyz="0 0 1"/><mass value="2"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <link name="l2"><inertial><origin xyz="0 0 1"/><mass value="1"/><inertia ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"/></inertial></link>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/><origin xyz="0 0 1"/><axis xyz="0 1 0"/></joint>
  <joint name="fix" type="fixed"><parent link="l2"/><child link="tip"/><origin xyz="0 0 1"/></joint>
</robot>"#;

#[test]
fn two_link_closed_form() {
    let m = Model::from_urdf_str(TWO_LINK).unwrap();
    assert_eq!(m.dof(), 2);
    assert_eq!(m.lower[1], f64::NEG_INFINITY);
    let mut d = Data::new(&m);
    let (t1, t2, w1, w2) = (0.3_f64, -0.7_f64, 0.9_f64, -1.3_f64);
    forward_velocities(&m, &mut d, &[t1, t2], &[w1, w2]).unwrap();
    let tip = m.frame_id("tip").unwrap();
    // Rotation about +y by t maps z to (sin t, 0, cos t).
    let x = t1.sin() + (t1 + t2).sin();
    let z = t1.cos() + (t1 + t2).cos();
    let p = d.pos[tip.0];
    assert!((p.x - x).abs() < 1e-15 && p.y.abs() < 1e-15 && (p.z - z).abs() < 1e-15);
    let mut j = DMatrix::zeros(6, 2);
    frame_jacobian(&m, &d, tip, &mut j).unwrap();
    let expected = [
        (t1.cos() + (t1 + t2).cos(), (t1 + t2).cos()),
        (-t1.sin() - (t1 + t2).sin(), -(t1 + t2).sin()),
    ];
    assert!((j[(0, 0)] - expected[0].0).abs() < 1e-15 && (j[(0, 1)] - expected[0].1).abs() < 1e-15);
    assert!((j[(2, 0)] - expected[1].0).abs() < 1e-15 && (j[(2, 1)] - expected[1].1).abs() < 1e-15);
    assert_eq!((j[(4, 0)], j[(4, 1)]), (1.0, 1.0));
    // Jd*qd = centripetal acceleration: d/dt of the velocity with qdd = 0.
    let s = w1 + w2;
    let acc = point_jdot_qdot(&m, &d, tip).unwrap();
    let ax = -t1.sin() * w1 * w1 - (t1 + t2).sin() * s * s;
    let az = -t1.cos() * w1 * w1 - (t1 + t2).cos() * s * s;
    assert!(
        (acc.x - ax).abs() < 1e-14 && (acc.z - az).abs() < 1e-14,
        "{acc:?}"
    );
    // Gravity: masses 2 at link-1 tip and 1 at link-2 tip; torque = sum m g x-offset.
    let mut tau = [0.0; 2];
    gravity_torques(&m, &mut d, &[t1, t2], &mut tau).unwrap();
    let g = 9.81;
    let x1 = t1.sin();
    let x2 = x1 + (t1 + t2).sin();
    // Gravity's moment about +y of a weight -m g z at offset x is (r x F)_y = x m g; g(q) is
    // the torque that holds it, the opposite.
    assert!((tau[0] + g * (2.0 * x1 + x2)).abs() < 1e-12, "{tau:?}");
    assert!((tau[1] + g * (t1 + t2).sin()).abs() < 1e-12);
    // rnea at rest equals gravity.
    let mut tau2 = [0.0; 2];
    rnea(&m, &mut d, &[t1, t2], &[0.0, 0.0], &[0.0, 0.0], &mut tau2).unwrap();
    assert_eq!(tau, tau2);
}

#[test]
fn kuka_allegro_structure() {
    let m = common::kuka_allegro();
    let mut names: Vec<String> = (1..=7).map(|i| format!("iiwa_joint_{i}")).collect();
    for f in ["index", "middle", "ring", "thumb"] {
        names.extend((0..4).map(|k| format!("{f}_joint_{k}")));
    }
    assert_eq!(m.joint_names, names);
    for f in [
        "palm",
        "index_tip",
        "middle_tip",
        "ring_tip",
        "thumb_tip",
        "palm_link",
        "iiwa_link_7",
    ] {
        assert!(m.frame_id(f).is_some(), "{f}");
    }
    let deg = std::f64::consts::PI / 180.0;
    for (i, (p, v, e)) in [
        (170., 98., 176.),
        (120., 98., 176.),
        (170., 100., 110.),
        (120., 130., 110.),
        (170., 140., 110.),
        (120., 180., 40.),
        (175., 180., 40.),
    ]
    .iter()
    .enumerate()
    {
        assert!((m.upper[i] - p * deg).abs() < 1e-12 && (m.lower[i] + p * deg).abs() < 1e-12);
        assert!((m.velocity[i] - v * deg).abs() < 1e-12);
        assert_eq!(m.effort[i], *e);
    }
    // The palm is mounted 0.145 m along link 7's z: at q = 0 the arm is straight up.
    let mut d = Data::new(&m);
    forward_kinematics(&m, &mut d, &[0.0; 23]).unwrap();
    let palm = d.pos[m.frame_id("palm").unwrap().0];
    let l7 = d.pos[m.frame_id("iiwa_link_7").unwrap().0];
    assert!((palm - l7 - nalgebra::Vector3::new(0.0, 0.0, 0.145)).norm() < 1e-12);
}

#[test]
fn same_inputs_same_bits() {
    let m = common::kuka_allegro();
    let mut rng = common::Rng(9);
    let (q, qd) = (rng.vec(23, -1.0, 1.0), rng.vec(23, -1.0, 1.0));
    let run = |d: &mut Data| {
        forward_velocities(&m, d, &q, &qd).unwrap();
        let mut j = DMatrix::zeros(6, 23);
        frame_jacobian(&m, d, m.frame_id("thumb_tip").unwrap(), &mut j).unwrap();
        let mut tau = vec![0.0; 23];
        gravity_torques(&m, d, &q, &mut tau).unwrap();
        (j, tau, d.acc.clone())
    };
    let mut d1 = Data::new(&m);
    let a = run(&mut d1);
    // A dirty workspace (used for another state first) gives the same bits.
    forward_velocities(&m, &mut d1, &[0.5; 23], &[-3.0; 23]).unwrap();
    let b = run(&mut d1);
    let c = run(&mut Data::new(&m));
    for other in [&b, &c] {
        assert_eq!(
            a.0.as_slice()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>(),
            other
                .0
                .as_slice()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        );
        assert_eq!(
            a.1.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            other.1.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(a.2, other.2);
    }
}

#[test]
fn evaluation_errors_name_the_argument() {
    let m = common::kuka_allegro();
    let mut d = Data::new(&m);
    assert_eq!(
        forward_kinematics(&m, &mut d, &[0.0; 3]),
        Err(EvalError::Length {
            what: "q",
            expected: 23,
            got: 3
        })
    );
    let mut wrong = DMatrix::zeros(3, 23);
    let err = frame_jacobian(&m, &d, FrameId(0), &mut wrong).unwrap_err();
    assert_eq!(
        err.to_string(),
        "jacobian has shape (3, 23), expected (6, 23)"
    );
    assert_eq!(
        point_jdot_qdot(&m, &d, FrameId(999)),
        Err(EvalError::Frame(999))
    );
}
