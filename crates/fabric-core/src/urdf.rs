//! URDF document -> [`Model`]: keep the elements kinematics and dynamics read, parse them with
//! `urdf-rs`, then check that the joints form one tree and resolve names into indices, so that
//! evaluation never touches a string.
//!
//! Tolerance: a robot description from elsewhere carries much that a controller never reads
//! (visuals, materials and textures, gazebo and transmission blocks, vendor extensions). A
//! streaming pass ([`kinematic_subset`]) keeps `robot > link > {inertial, collision}` and
//! `robot > joint > {parent, child, origin, axis, limit, dynamics, mimic}` and drops the rest
//! before the strict parser sees it, so none of it can make a robot unloadable. The same pass
//! refuses documents nested deeper than [`MAX_DEPTH`] (the strict parser recurses).

use std::collections::HashMap;

use nalgebra::{Matrix3, Rotation3, Vector3};
use urdf_rs::JointType;

use crate::error::ModelError;
use crate::model::{AxisKind, Collision, JointKind, Link, Model, Shape};

fn structure(msg: impl Into<String>) -> ModelError {
    ModelError::Structure(msg.into())
}

fn rpy_matrix(rpy: &[f64; 3]) -> Matrix3<f64> {
    // URDF: R = Rz(yaw) Ry(pitch) Rx(roll), which is nalgebra's `from_euler_angles`.
    *Rotation3::from_euler_angles(rpy[0], rpy[1], rpy[2]).matrix()
}

fn check_finite(what: &str, values: &[f64]) -> Result<(), ModelError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(structure(format!(
            "{what} has a non-finite value: {values:?}"
        )))
    }
}

/// Deepest element nesting accepted (real URDFs stay below 8).
pub const MAX_DEPTH: usize = 64;

/// Whether the element at `path` (names from the root) is one the model reads.
fn kept(path: &[Vec<u8>]) -> bool {
    match path {
        [_] => true,
        [_, e] => e == b"link" || e == b"joint",
        [_, parent, e] if parent == b"link" => e == b"inertial" || e == b"collision",
        [_, parent, e] if parent == b"joint" => matches!(
            e.as_slice(),
            b"parent" | b"child" | b"origin" | b"axis" | b"limit" | b"dynamics" | b"mimic"
        ),
        _ => true,
    }
}

/// The document with only the elements the model reads (see the module doc).
fn kinematic_subset(text: &str) -> Result<String, ModelError> {
    use quick_xml::events::Event;
    let parse = |e: &dyn std::fmt::Display| ModelError::Parse(e.to_string());
    let mut reader = quick_xml::Reader::from_str(text);
    let mut writer = quick_xml::Writer::new(Vec::with_capacity(text.len()));
    let mut path: Vec<Vec<u8>> = Vec::new();
    let mut skip_from: Option<usize> = None; // depth of the outermost dropped element
    loop {
        let event = reader.read_event().map_err(|e| parse(&e))?;
        let write = match &event {
            Event::Eof => break,
            Event::Start(e) => {
                if path.len() >= MAX_DEPTH {
                    return Err(ModelError::Structure(format!(
                        "elements are nested more than {MAX_DEPTH} levels deep"
                    )));
                }
                path.push(e.name().as_ref().to_vec());
                if skip_from.is_none() && !kept(&path) {
                    skip_from = Some(path.len());
                }
                skip_from.is_none()
            }
            Event::End(_) => {
                let keep = skip_from.is_none();
                if skip_from == Some(path.len()) {
                    skip_from = None;
                }
                path.pop();
                keep
            }
            Event::Empty(e) => {
                path.push(e.name().as_ref().to_vec());
                let keep = skip_from.is_none() && kept(&path);
                path.pop();
                keep
            }
            Event::Comment(_) | Event::PI(_) | Event::DocType(_) => false,
            _ => skip_from.is_none(),
        };
        if write {
            writer.write_event(event).map_err(|e| parse(&e))?;
        }
    }
    String::from_utf8(writer.into_inner()).map_err(|e| parse(&e))
}

pub(crate) fn model_from_str(text: &str) -> Result<Model, ModelError> {
    let subset = kinematic_subset(text)?;
    let robot = urdf_rs::read_from_string(&subset).map_err(|e| ModelError::Parse(e.to_string()))?;
    let mut warnings = Vec::new();
    if robot.links.is_empty() {
        return Err(structure("the robot has no links"));
    }

    let mut link_index: HashMap<&str, usize> = HashMap::new();
    for (i, l) in robot.links.iter().enumerate() {
        if link_index.insert(l.name.as_str(), i).is_some() {
            return Err(structure(format!("link {:?} is defined twice", l.name)));
        }
    }
    let mut joint_index: HashMap<&str, usize> = HashMap::new();
    for (i, j) in robot.joints.iter().enumerate() {
        if joint_index.insert(j.name.as_str(), i).is_some() {
            return Err(structure(format!("joint {:?} is defined twice", j.name)));
        }
    }

    // Parent joint of every link, and per-joint checks.
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    let mut children: Vec<Vec<usize>> = vec![Vec::new(); robot.links.len()];
    for (ji, j) in robot.joints.iter().enumerate() {
        match j.joint_type {
            JointType::Fixed
            | JointType::Revolute
            | JointType::Continuous
            | JointType::Prismatic => (),
            ref other => {
                return Err(ModelError::UnsupportedJoint {
                    joint: j.name.clone(),
                    kind: format!("{other:?}").to_lowercase(),
                })
            }
        };
        let parent = *link_index.get(j.parent.link.as_str()).ok_or_else(|| {
            structure(format!(
                "joint {:?} names parent link {:?}, which is not defined",
                j.name, j.parent.link
            ))
        })?;
        let child = *link_index.get(j.child.link.as_str()).ok_or_else(|| {
            structure(format!(
                "joint {:?} names child link {:?}, which is not defined",
                j.name, j.child.link
            ))
        })?;
        if parent == child {
            return Err(structure(format!(
                "joint {:?} connects link {:?} to itself",
                j.name, j.child.link
            )));
        }
        if let Some(other) = parent_joint[child] {
            return Err(structure(format!(
                "link {:?} has two parents: joints {:?} and {:?}",
                j.child.link, robot.joints[other].name, j.name
            )));
        }
        parent_joint[child] = Some(ji);
        children[parent].push(ji);
        check_finite(
            &format!("joint {:?} origin", j.name),
            &[&j.origin.xyz[..], &j.origin.rpy[..]].concat(),
        )?;
        if j.joint_type != JointType::Fixed {
            check_finite(&format!("joint {:?} axis", j.name), &j.axis.xyz[..])?;
            let a = Vector3::from_column_slice(&j.axis.xyz[..]);
            if a.norm() < 1e-12 {
                return Err(structure(format!("joint {:?} has a zero axis", j.name)));
            }
        }
    }

    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&i| parent_joint[i].is_none())
        .collect();
    match roots.len() {
        0 => {
            return Err(structure(
                "the joints form a cycle: every link has a parent, so there is no root link",
            ))
        }
        1 => {}
        _ => {
            let names: Vec<&str> = roots
                .iter()
                .map(|&i| robot.links[i].name.as_str())
                .collect();
            return Err(structure(format!(
                "the robot has several root links (links without a parent joint): {names:?}"
            )));
        }
    }

    // Actuated joints in document order; mimic joints resolved to their master.
    let is_movable = |j: &urdf_rs::Joint| j.joint_type != JointType::Fixed;
    let mut coord_of_joint: Vec<Option<usize>> = vec![None; robot.joints.len()];
    let mut joint_names = Vec::new();
    let (mut lower, mut upper, mut velocity, mut effort) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    // A mimic of a joint the document does not define is an ordinary joint (as pinocchio
    // reads it), with a warning.
    let mimics = |j: &urdf_rs::Joint| {
        j.mimic
            .as_ref()
            .is_some_and(|m| joint_index.contains_key(m.joint.as_str()))
    };
    for j in &robot.joints {
        if let Some(m) = j.mimic.as_ref().filter(|_| is_movable(j) && !mimics(j)) {
            warnings.push(format!(
                "joint {:?} mimics joint {:?}, which is not defined: read as an ordinary joint",
                j.name, m.joint
            ));
        }
    }
    for (ji, j) in robot.joints.iter().enumerate() {
        if is_movable(j) && !mimics(j) {
            coord_of_joint[ji] = Some(joint_names.len());
            joint_names.push(j.name.clone());
            if j.joint_type == JointType::Continuous {
                lower.push(f64::NEG_INFINITY);
                upper.push(f64::INFINITY);
            } else {
                lower.push(j.limit.lower);
                upper.push(j.limit.upper);
            }
            velocity.push(j.limit.velocity);
            effort.push(j.limit.effort);
        }
    }
    let mut mimic: Vec<(f64, f64)> = vec![(1.0, 0.0); robot.joints.len()];
    for (ji, j) in robot.joints.iter().enumerate() {
        let Some(m) = j.mimic.as_ref().filter(|_| is_movable(j) && mimics(j)) else {
            continue;
        };
        let master = joint_index[m.joint.as_str()];
        let Some(coord) = coord_of_joint[master] else {
            return Err(structure(format!(
                "joint {:?} mimics joint {:?}, which is not an actuated joint (fixed or itself a mimic)",
                j.name, m.joint
            )));
        };
        coord_of_joint[ji] = Some(coord);
        let (mul, off) = (m.multiplier.unwrap_or(1.0), m.offset.unwrap_or(0.0));
        check_finite(&format!("joint {:?} mimic", j.name), &[mul, off])?;
        mimic[ji] = (mul, off);
    }

    // Breadth-first from the root, children in document order: a topological order.
    let mut order = vec![roots[0]];
    let mut head = 0;
    while head < order.len() {
        let l = order[head];
        head += 1;
        for &ji in &children[l] {
            order.push(link_index[robot.joints[ji].child.link.as_str()]);
        }
    }
    if order.len() != robot.links.len() {
        let mut seen = vec![false; robot.links.len()];
        order.iter().for_each(|&i| seen[i] = true);
        let names: Vec<&str> = (0..robot.links.len())
            .filter(|&i| !seen[i])
            .map(|i| robot.links[i].name.as_str())
            .collect();
        return Err(structure(format!(
            "the joints form a cycle through links {names:?}"
        )));
    }
    let mut position = vec![0usize; robot.links.len()];
    for (pos, &l) in order.iter().enumerate() {
        position[l] = pos;
    }

    let mut links = Vec::with_capacity(order.len());
    for &li in &order {
        let ul = &robot.links[li];
        let inertial = &ul.inertial;
        let inertia_in = Matrix3::new(
            inertial.inertia.ixx,
            inertial.inertia.ixy,
            inertial.inertia.ixz,
            inertial.inertia.ixy,
            inertial.inertia.iyy,
            inertial.inertia.iyz,
            inertial.inertia.ixz,
            inertial.inertia.iyz,
            inertial.inertia.izz,
        );
        check_finite(
            &format!("link {:?} inertial", ul.name),
            inertia_in.as_slice(),
        )?;
        check_finite(
            &format!("link {:?} inertial origin", ul.name),
            &[&inertial.origin.xyz[..], &inertial.origin.rpy[..]].concat(),
        )?;
        if !(inertial.mass.value.is_finite() && inertial.mass.value >= 0.0) {
            return Err(structure(format!(
                "link {:?} has an invalid mass {}",
                ul.name, inertial.mass.value
            )));
        }
        let r_in = rpy_matrix(&inertial.origin.rpy);
        let mut link = Link {
            name: ul.name.clone(),
            parent: None,
            joint_name: String::new(),
            kind: JointKind::Fixed,
            origin_rot: Matrix3::identity(),
            origin_pos: Vector3::zeros(),
            axis: Vector3::z(),
            axis_kind: AxisKind::Z(1.0),
            origin_is_identity: true,
            coord: None,
            multiplier: 1.0,
            offset: 0.0,
            mass: inertial.mass.value,
            com: Vector3::from_column_slice(&inertial.origin.xyz[..]),
            inertia: r_in * inertia_in * r_in.transpose(),
        };
        if let Some(ji) = parent_joint[li] {
            let j = &robot.joints[ji];
            link.parent = Some(position[link_index[j.parent.link.as_str()]]);
            link.joint_name = j.name.clone();
            link.origin_rot = rpy_matrix(&j.origin.rpy);
            link.origin_pos = Vector3::from_column_slice(&j.origin.xyz[..]);
            link.origin_is_identity = link.origin_rot == Matrix3::identity();
            link.kind = match j.joint_type {
                JointType::Revolute | JointType::Continuous => JointKind::Revolute,
                JointType::Prismatic => JointKind::Prismatic,
                _ => JointKind::Fixed,
            };
            if link.kind != JointKind::Fixed {
                link.axis = Vector3::from_column_slice(&j.axis.xyz[..]).normalize();
                link.axis_kind = AxisKind::of(&link.axis);
                link.coord = coord_of_joint[ji];
                (link.multiplier, link.offset) = mimic[ji];
            }
        }
        links.push(link);
    }

    let mut collisions = Vec::new();
    for (pos, &li) in order.iter().enumerate() {
        let ul = &robot.links[li];
        for c in &ul.collision {
            let shape = match &c.geometry {
                urdf_rs::Geometry::Sphere { radius } => Shape::Sphere { radius: *radius },
                urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
                    radius: *radius,
                    length: *length,
                },
                urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
                    radius: *radius,
                    length: *length,
                },
                urdf_rs::Geometry::Box { size } => Shape::Box { size: size.0 },
                urdf_rs::Geometry::Mesh { .. } => Shape::Mesh,
            };
            let sizes: Vec<f64> = match shape {
                Shape::Sphere { radius } => vec![radius],
                Shape::Capsule { radius, length } | Shape::Cylinder { radius, length } => {
                    vec![radius, length]
                }
                Shape::Box { size } => size.to_vec(),
                Shape::Mesh => Vec::new(),
            };
            let origin = [&c.origin.xyz[..], &c.origin.rpy[..]].concat();
            if !sizes.iter().chain(&origin).all(|v| v.is_finite()) || sizes.iter().any(|&v| v < 0.0)
            {
                warnings.push(format!(
                    "link {:?} has a collision element with a non-finite or negative size or origin: left out",
                    ul.name
                ));
                continue;
            }
            collisions.push(Collision {
                link: pos,
                rot: rpy_matrix(&c.origin.rpy),
                pos: Vector3::from_column_slice(&c.origin.xyz[..]),
                shape,
            });
        }
    }

    let movable_above = Model::build_support(&links);
    Ok(Model {
        name: robot.name,
        urdf_sha256: sha256_hex(text.as_bytes()),
        links,
        joint_names,
        lower,
        upper,
        velocity,
        effort,
        movable_above,
        collisions,
        warnings,
    })
}

/// Lower-case hex SHA-256 of `bytes`.
pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    sha2::Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}
