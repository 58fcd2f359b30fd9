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
            robot(&[
                link("a"),
                link("b"),
                joint("j", "revolute", "a", "b", r#"<mimic joint="nobody"/>"#),
            ]),
            "joint \"j\" mimics joint \"nobody\", which is not defined",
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
