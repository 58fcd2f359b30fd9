//! The immutable kinematic and inertial model: a flat, index-based tree of links.
//!
//! Links are stored in topological order (a parent always precedes its children), so one forward
//! sweep over the array visits the tree root-to-leaves and one backward sweep leaves-to-root,
//! with no recursion and no pointer chasing. Every link is a frame.

use nalgebra::{Matrix3, Vector3};

use crate::error::ModelError;

/// Gravity in world axes, m/s^2.
pub const GRAVITY: [f64; 3] = [0.0, 0.0, -9.81];

/// How a link moves relative to its parent. A URDF `continuous` joint is a `Revolute` one
/// without position limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// Rigidly attached (also the root link, which has no joint).
    Fixed,
    /// Rotation about `axis` through the joint origin.
    Revolute,
    /// Translation along `axis`.
    Prismatic,
}

/// A joint axis that is a signed coordinate axis lets the joint rotation be applied as a
/// two-column mix instead of a 3x3 product (every joint of the reference robot is one).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AxisKind {
    /// +-x; the payload is the sign.
    X(f64),
    /// +-y.
    Y(f64),
    /// +-z.
    Z(f64),
    /// Any other unit axis.
    General,
}

impl AxisKind {
    /// Classifies a unit axis.
    pub fn of(axis: &Vector3<f64>) -> Self {
        match (axis.x, axis.y, axis.z) {
            (x, 0.0, 0.0) if x.abs() == 1.0 => AxisKind::X(x),
            (0.0, y, 0.0) if y.abs() == 1.0 => AxisKind::Y(y),
            (0.0, 0.0, z) if z.abs() == 1.0 => AxisKind::Z(z),
            _ => AxisKind::General,
        }
    }
}

/// Index of a frame (= link) in [`Model::links`]. Resolve names once, outside the tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameId(pub usize);

/// One link and the joint that connects it to its parent.
#[derive(Debug, Clone)]
pub struct Link {
    /// Link (= frame) name.
    pub name: String,
    /// Parent link index; `None` for the root.
    pub parent: Option<usize>,
    /// Name of the joint from the parent (empty for the root).
    pub joint_name: String,
    /// Joint type.
    pub kind: JointKind,
    /// Rotation of the joint frame in the parent link frame (URDF `<origin rpy>`).
    pub origin_rot: Matrix3<f64>,
    /// Position of the joint frame in the parent link frame (URDF `<origin xyz>`).
    pub origin_pos: Vector3<f64>,
    /// Unit joint axis in the joint frame.
    pub axis: Vector3<f64>,
    /// `axis` classified, for the fast rotation path.
    pub axis_kind: AxisKind,
    /// Whether `origin_rot` is exactly the identity (skips a 3x3 product).
    pub origin_is_identity: bool,
    /// Index into q of the coordinate that drives this joint (the master, for a mimic joint).
    pub coord: Option<usize>,
    /// Joint value = `multiplier * q[coord] + offset` (1 and 0 unless mimic).
    pub multiplier: f64,
    /// See `multiplier`.
    pub offset: f64,
    /// Mass, kg.
    pub mass: f64,
    /// Centre of mass in the link frame.
    pub com: Vector3<f64>,
    /// Rotational inertia about the centre of mass, in link axes.
    pub inertia: Matrix3<f64>,
}

/// The shape of a URDF `<collision>` element, in its own frame (URDF conventions: a capsule's
/// and a cylinder's axis is the frame's z, `length` the straight part / the height).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Sphere of `radius` about the origin.
    Sphere {
        /// Radius, m.
        radius: f64,
    },
    /// Segment of `length` along z, swept by a sphere of `radius`.
    Capsule {
        /// Radius, m.
        radius: f64,
        /// Length of the segment, m.
        length: f64,
    },
    /// Solid cylinder along z, `length` its full height.
    Cylinder {
        /// Radius, m.
        radius: f64,
        /// Full height, m.
        length: f64,
    },
    /// Box of full edge lengths `size`, centred on the origin.
    Box {
        /// Full edge lengths along x, y, z, m.
        size: [f64; 3],
    },
    /// A mesh (not modelled: kept so users can tell that a link had one).
    Mesh,
}

/// One URDF `<collision>` element: a shape rigidly attached to a link.
#[derive(Debug, Clone)]
pub struct Collision {
    /// Index of its link in [`Model::links`].
    pub link: usize,
    /// Rotation of the shape's frame in the link frame.
    pub rot: Matrix3<f64>,
    /// Position of the shape's frame in the link frame.
    pub pos: Vector3<f64>,
    /// The shape.
    pub shape: Shape,
}

/// One entry of a frame's support: a movable joint on the path from the root to the frame.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SupportEntry {
    /// Link whose parent joint this is.
    pub link: usize,
    /// Column of the Jacobian it contributes to.
    pub coord: usize,
    /// Scale of its contribution (mimic multiplier, else 1).
    pub multiplier: f64,
}

/// A kinematic tree built from a URDF. Immutable after construction; evaluate it with a
/// [`crate::Data`] workspace.
#[derive(Debug, Clone)]
pub struct Model {
    /// Robot name from the URDF.
    pub name: String,
    /// SHA-256 (hex) of the URDF text the model was built from; policy files record it.
    pub urdf_sha256: String,
    /// Links in topological order.
    pub links: Vec<Link>,
    /// Actuated joint names, in joint (= URDF document) order.
    pub joint_names: Vec<String>,
    /// Lower position limits (rad or m), `-inf` for continuous joints.
    pub lower: Vec<f64>,
    /// Upper position limits, `+inf` for continuous joints.
    pub upper: Vec<f64>,
    /// Velocity limits (URDF `velocity`).
    pub velocity: Vec<f64>,
    /// Effort limits (URDF `effort`).
    pub effort: Vec<f64>,
    /// Per link, the nearest link at or above it (itself first) moved by a joint with a
    /// coordinate: a frame's support is walked through it in O(depth), stored in O(links).
    pub(crate) movable_above: Vec<Option<usize>>,
    /// The links' collision elements, in link order (then document order within a link).
    /// Elements with a non-finite or negative size are left out (with a warning).
    pub collisions: Vec<Collision>,
    /// What was odd but readable in the URDF (e.g. a mimic of an undefined joint).
    pub warnings: Vec<String>,
}

impl Model {
    /// Parses a URDF document.
    pub fn from_urdf_str(urdf: &str) -> Result<Self, ModelError> {
        crate::urdf::model_from_str(urdf)
    }

    /// Reads and parses a URDF file.
    pub fn from_urdf_file(path: impl AsRef<std::path::Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| match e.kind() {
            std::io::ErrorKind::InvalidData => {
                ModelError::Parse(format!("{} is not UTF-8 text", path.display()))
            }
            _ => ModelError::Io {
                path: path.display().to_string(),
                message: e.to_string(),
                not_found: e.kind() == std::io::ErrorKind::NotFound,
            },
        })?;
        Self::from_urdf_str(&text)
    }

    /// Number of actuated joints (length of q).
    pub fn dof(&self) -> usize {
        self.joint_names.len()
    }

    /// Number of frames (= links).
    pub fn nframes(&self) -> usize {
        self.links.len()
    }

    /// Looks a frame up by name.
    pub fn frame_id(&self, name: &str) -> Option<FrameId> {
        self.links.iter().position(|l| l.name == name).map(FrameId)
    }

    /// Index of an actuated joint by name.
    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joint_names.iter().position(|j| j == name)
    }

    /// Movable joints between `frame` and the root, the frame's own first.
    pub(crate) fn support_of(&self, frame: usize) -> impl Iterator<Item = SupportEntry> + '_ {
        let mut cur = self.movable_above[frame];
        std::iter::from_fn(move || {
            let l = cur?;
            let link = &self.links[l];
            cur = link.parent.and_then(|p| self.movable_above[p]);
            Some(SupportEntry {
                link: l,
                coord: link.coord.expect("movable links have a coordinate"),
                multiplier: link.multiplier,
            })
        })
    }

    /// [`Model::movable_above`] from links in topological order.
    pub(crate) fn build_support(links: &[Link]) -> Vec<Option<usize>> {
        let mut above: Vec<Option<usize>> = Vec::with_capacity(links.len());
        for (i, l) in links.iter().enumerate() {
            let movable =
                matches!(l.kind, JointKind::Revolute | JointKind::Prismatic) && l.coord.is_some();
            above.push(if movable {
                Some(i)
            } else {
                l.parent.and_then(|p| above[p])
            });
        }
        above
    }
}
