//! Every malformed URDF is refused with a message that names the problem.

use fabric_core::{Model, ModelError};

fn link(name: &str) -> String {
    format!(r#"<link name="{name}"/>"#)
}

fn joint(name: &str, kind: &str, parent: &str, child: &str, extra: &str) -> String {
    format!(
        r#"<joint name="{name}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>{extra}<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>"#
    )
}

fn robot(body: &[String]) -> String {
    format!(r#"<robot name="r">{}</robot>"#, body.concat())
}

fn err(text: &str) -> String {
    Model::from_urdf_str(text).unwrap_err().to_string()
}

#[test]
fn refuses_with_named_problem() {
    let ax = r#"<axis xyz="0 0 1"/>"#;
    let cases: Vec<(String, &str)> = vec![
        ("this is not xml <<<".into(), "invalid URDF"),
        (
            robot(&[link("a"), joint("j", "revolute", "a", "ghost", ax)]),
            "child link \"ghost\", which is not defined",
        ),
        (
            robot(&[link("a"), joint("j", "revolute", "ghost", "a", ax)]),
            "parent link \"ghost\", which is not defined",
        ),
        (
            robot(&[
                link("a"),
                link("b"),
                joint("j1", "revolute", "a", "b", ax),
                joint("j2", "revolute", "b", "a", ax),
            ]),
            "cycle",
        ),
        (
            robot(&[
                link("r"),
                link("a"),
                link("b"),
                joint("j0", "fixed", "r", "a", ""),
                joint("j1", "revolute", "a", "b", ax),
                joint("j2", "revolute", "b", "a", ax),
            ]),
            "link \"a\" has two parents",
        ),
        (robot(&[link("a"), link("b")]), "several root links"),
        (
            robot(&[
                link("a"),
                link("b"),
                joint("j", "revolute", "a", "b", r#"<axis xyz="0 0 0"/>"#),
            ]),
            "joint \"j\" has a zero axis",
        ),
        (
            format!(
                "<robot name=\"r\">{}{}</robot>",
                "<a>".repeat(100),
                "</a>".repeat(100)
            ),
            "nested more than 64 levels",
        ),
        (
            robot(&[link("a"), link("b"), joint("j", "floating", "a", "b", "")]),
            "joint \"j\" has unsupported type \"floating\"",
        ),
        (
            robot(&[link("a"), link("b"), joint("j", "planar", "a", "b", "")]),
            "joint \"j\" has unsupported type \"planar\"",
        ),
        (robot(&[]), "no links"),
        (
            robot(&[link("a"), link("a")]),
            "link \"a\" is defined twice",
        ),
    ];
    for (text, needle) in cases {
        let msg = err(&text);
        assert!(msg.contains(needle), "expected {needle:?} in {msg:?}");
    }
}

/// What kinematics does not read cannot make a robot unloadable: visuals, materials with an
/// empty texture, gazebo and transmission blocks, unknown elements; a mimic of an undefined
/// joint is an ordinary joint, with a warning.
#[test]
fn reads_only_what_kinematics_needs() {
    let ax = r#"<axis xyz="0 0 1"/>"#;
    let text = format!(
        r#"<?xml version="1.0"?>
        <!-- a comment -->
        <robot name="r">
          <material name="grey"><color rgba="0.5 0.5 0.5 1"/><texture/></material>
          <gazebo reference="a"><plugin name="x"/></gazebo>
          <link name="a"><visual><geometry><mesh/></geometry><material name="m"><texture/></material></visual>
            <inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial>
            <vendor_thing foo="bar"><deeper/></vendor_thing></link>
          <link name="b"/><link name="c"/>
          {}{}
          <transmission name="t"><type>x</type></transmission>
        </robot>"#,
        joint("j1", "revolute", "a", "b", ax),
        joint(
            "j2",
            "revolute",
            "b",
            "c",
            &format!(r#"{ax}<mimic joint="nobody"/><calibration rising="0"/>"#)
        ),
    );
    let m = Model::from_urdf_str(&text).unwrap();
    assert_eq!(m.joint_names, ["j1", "j2"]);
    assert_eq!(m.links[0].mass, 1.0);
    assert_eq!(m.warnings.len(), 1);
    assert!(m.warnings[0].contains("mimics joint \"nobody\", which is not defined"));
}

#[test]
fn missing_file_is_io() {
    match Model::from_urdf_file("/nonexistent/robot.urdf") {
        Err(ModelError::Io {
            not_found: true,
            path,
            ..
        }) => assert!(path.contains("nonexistent")),
        other => panic!("{other:?}"),
    }
}
