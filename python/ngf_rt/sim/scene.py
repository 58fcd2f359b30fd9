"""The MuJoCo scene: the robot from its URDF, its drive model, the table and a task's object.

Why build from the URDF the Robot read (not a hand-written MJCF): the simulated robot is then the
same rigid bodies, limits and collision primitives as the runtime's `Robot`, for any URDF it
accepts; the drive model (armature, damping, dry friction) comes from `Robot.default_drive()`,
the one the Rust `SimulatedPlant` uses (fabric-core `drive.rs`), unless one is given.

Any robot: the hand (whose geoms count for grasps, `hand_root`) and the drive come from its
robot profile (`build_scene(profile, ...)`); URDF mimic joints are MuJoCo joint equalities and
the drive acts on the coordinate (the leader), as in the Robot's model.

World = the robot's root link; the table top is the plane z = 0 (as in `ngf_rt.demos.scenes`).
Objects carry physical properties (`OBJECTS`): YCB masses and sizes for the sugar box and the
coffee can, a stated mass for the toolbox tray. Contact friction is stated in `FRICTION`.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import numpy.typing as npt

import ngf_rt
from ngf_rt.demos.collision import Box, Capsule, Cylinder, Primitive
from ngf_rt.demos.scenes import TASKS, quat_from_matrix, scene_geometry
from ngf_rt.profile import hand_root_link

if TYPE_CHECKING:
    from ngf_rt.profile import RobotProfile

__all__ = [
    "FRICTION",
    "OBJECTS",
    "ObjectSpec",
    "SimScene",
    "build_scene",
    "hand_root_link",
    "push_frame_of",
]


@dataclass(frozen=True)
class ObjectSpec:
    """A task object's physical properties (the geometry is the scene's, `scene_geometry`)."""

    name: str
    mass: float  # kg
    source: str


#: The task objects. Sizes are the scenes' (`PICK_BOX`, `PUSH_RADIUS` x `PUSH_HEIGHT`,
#: `tray_shapes`); masses from the YCB object set (Calli et al. 2015: 004 sugar box 514 g,
#: 002 master chef can 414 g) and, for the toolbox tray (not a YCB object), our own figure for
#: an empty plastic tray of its size.
OBJECTS: dict[str, ObjectSpec] = {
    "pick": ObjectSpec("sugar box", 0.514, "YCB 004_sugar_box"),
    "push": ObjectSpec("coffee can", 0.414, "YCB 002_master_chef_can"),
    "tray": ObjectSpec("toolbox tray", 0.40, "stated: empty plastic tray, 0.36 x 0.20 x 0.06 m"),
}

#: Sliding friction coefficients (MuJoCo takes the larger of a contact's two geoms): rubber
#: fingertips and palm on cardboard / metal / plastic 1.0; objects on the table 0.5; the robot's
#: arm links 0.5. Torsional and rolling friction: MuJoCo's defaults (0.005, 0.0001).
FRICTION: dict[str, float] = {"hand": 1.0, "object": 0.5, "table": 0.5, "arm": 0.5}

#: Robot links this many moving joints apart or fewer (ancestor and descendant) do not collide
#: in the scene: their primitives meet around the joints between them by design.
NEIGHBOUR_JOINTS = 3

#: MuJoCo's ratio of frictional to normal constraint impedance (see `build_scene`).
IMPRATIO = 10.0

#: A mimic joint's equality constraint: MuJoCo's `solref` time constant in MuJoCo steps (its
#: stiffest stable setting is 2) and its `solimp` impedance (MuJoCo's largest, 0.9999). Why:
#: MuJoCo's equalities are soft; with its defaults (20 ms, 0.9 .. 0.95) the Panda's second
#: finger sags ~4 mm off its leader under gravity, with these it stays within ~1e-8 m and the
#: coupled forward dynamics equal the Robot's reduced model to ~1e-5 relative
#: (tests/test_sim_panda.py).
MIMIC_SOLREF_STEPS = 2.0
MIMIC_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)

#: The table: a slab under z = 0, large enough for every scene's range.
TABLE_HALF_SIZE = (1.2, 1.2, 0.02)


@dataclass
class SimScene:
    """A compiled scene and the maps between MuJoCo's indices and the Robot's.

    `qpos_adr[i]` / `dof_adr[i]`: the MuJoCo addresses of the Robot's joint i (`joint_names`
    order). Geoms are grouped by role: `robot_geoms` (every geom of a robot body, the base's
    included), `hand_geoms` (the bodies of link `hand_root` and below it; none when the hand is
    unknown, `hand_root` None), `table_geom`, `object_geoms`,
    `obstacle_geoms` (the toolbox body). `excluded_pairs`: robot body pairs that do not
    collide: kinematic neighbours (`NEIGHBOUR_JOINTS`) and pairs whose primitives touch in the
    reference posture `q_home`; every other robot-robot contact is a self-contact.
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    robot: ngf_rt.Robot
    task: str | None
    joint_names: list[str]
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    robot_geoms: frozenset[int]
    hand_geoms: frozenset[int]
    table_geom: int
    object_geoms: frozenset[int]
    obstacle_geoms: frozenset[int]
    object_body: int  # -1 without an object
    object_qpos_adr: int  # -1 without an object
    drive: dict[str, np.ndarray]
    excluded_pairs: frozenset[tuple[str, str]] = field(default_factory=frozenset)
    #: (follower qpos address, leader joint index, multiplier, offset) of mimic joints
    mimic: tuple[tuple[int, int, float, float], ...] = ()
    #: the link whose subtree is the hand (None: not known, no hand geoms)
    hand_root: str | None = None
    #: the robot's profile name ("kuka_allegro" for the bundled robot; None: built from a
    #: Robot or URDF without a profile)
    robot_name: str | None = None
    #: the robot's palm frame in the push plan's palm frame (`episode.push_frame_of`; None:
    #: not known, push has no success test)
    push_frame: np.ndarray | None = None

    @property
    def mimic_dof(self) -> tuple[tuple[int, int, float], ...]:
        """(follower dof address, leader joint index, multiplier) of the mimic joints."""
        m = self.model
        out = []
        for adr, lead, mult, _ in self.mimic:
            jnt = int(np.flatnonzero(m.jnt_qposadr == adr)[0])
            out.append((int(m.jnt_dofadr[jnt]), lead, mult))
        return tuple(out)

    def coordinate_map(self) -> np.ndarray:
        """(nv, n) matrix T from the Robot's joint coordinates to the robot's MuJoCo dofs:
        `qvel = T qd` when the mimic constraints hold, and `T^T f` is a MuJoCo dof force `f`
        as generalised forces of the Robot's coordinates (the object's free joint: zero rows)."""
        n = len(self.joint_names)
        t = np.zeros((self.model.nv, n))
        t[self.dof_adr, np.arange(n)] = 1.0
        for dof, lead, mult in self.mimic_dof:
            t[dof, lead] = mult
        return t

    @property
    def timestep(self) -> float:
        """MuJoCo's step, s."""
        return float(self.model.opt.timestep)

    def set_robot_state(self, q: npt.ArrayLike, qd: npt.ArrayLike | None = None) -> None:
        """Puts the robot at `q` (and `qd`, default rest), mimic joints where their leaders
        put them, and recomputes positions."""
        q = np.asarray(q, dtype=np.float64)
        v = np.zeros_like(q) if qd is None else np.asarray(qd, dtype=np.float64)
        self.data.qpos[self.qpos_adr] = q
        for adr, leader, mult, off in self.mimic:
            self.data.qpos[adr] = off + mult * q[leader]
        self.data.qvel[self.dof_adr] = v
        for dof, leader, mult in self.mimic_dof:
            self.data.qvel[dof] = mult * v[leader]
        mujoco.mj_forward(self.model, self.data)

    def robot_state(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured (q, qd) of the robot, in the Robot's joint order (copies)."""
        return self.data.qpos[self.qpos_adr].copy(), self.data.qvel[self.dof_adr].copy()

    def set_object_pose(self, pose: np.ndarray) -> None:
        """Puts the object at the (4, 4) `pose`, at rest."""
        if self.object_qpos_adr < 0:
            raise ValueError("this scene has no object")
        a = self.object_qpos_adr
        self.data.qpos[a : a + 3] = pose[:3, 3]
        self.data.qpos[a + 3 : a + 7] = quat_from_matrix(pose[:3, :3])
        jnt = self.model.body_jntadr[self.object_body]
        dof = self.model.jnt_dofadr[jnt]
        self.data.qvel[dof : dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def object_pose(self) -> np.ndarray:
        """The object's current (4, 4) pose in world."""
        if self.object_body < 0:
            raise ValueError("this scene has no object")
        t = np.eye(4)
        t[:3, :3] = self.data.xmat[self.object_body].reshape(3, 3)
        t[:3, 3] = self.data.xpos[self.object_body]
        return t


def _add_primitive(
    body: mujoco.MjsBody, shape: Primitive, name: str, friction: float, rgba: Sequence[float]
) -> mujoco.MjsGeom:
    """A MuJoCo geom for one of the scenes' primitives, at its pose in `body`'s frame."""
    g = body.add_geom()
    g.name = name
    g.pos = shape.pose[:3, 3]
    g.quat = quat_from_matrix(shape.pose[:3, :3])
    if isinstance(shape, Box):
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = 0.5 * np.asarray(shape.size)
    elif isinstance(shape, Cylinder):
        g.type = mujoco.mjtGeom.mjGEOM_CYLINDER
        g.size = [shape.radius, 0.5 * shape.height, 0.0]
    elif isinstance(shape, Capsule):
        g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
        g.size = [shape.radius, 0.5 * shape.length, 0.0]
    else:  # pragma: no cover - the scenes use only these primitives
        raise TypeError(f"no MuJoCo geom for {type(shape).__name__}")
    g.friction = [friction, 0.005, 0.0001]
    g.rgba = list(rgba)
    return g


def _descendants(model: mujoco.MjModel, root: int) -> set[int]:
    """Body `root` and every body below it."""
    out = {root}
    for b in range(root + 1, model.nbody):
        if model.body_parentid[b] in out:
            out.add(b)
    return out


def push_frame_of(profile: RobotProfile | None) -> np.ndarray | None:
    """The robot's palm frame in the push plan's palm frame (the bundled hand's: +x the push
    face's normal), or None where the profile does not say: the bundled robot's is the
    identity; another profile's is its `[expert]` palm offset (`[expert.push]`, or the table
    itself), when it states one."""
    if profile is None:
        return None
    from ngf_rt.profile import default_profile

    if profile.urdf_sha256 == default_profile().urdf_sha256:
        return np.eye(4)
    ex = profile.expert
    if ex is None or not ({"push", ""} & set(ex.palm_offset)):
        return None
    return ex.palm_offset_for("push")


def build_scene(
    robot: RobotProfile | ngf_rt.Robot | str | Path | None = None,
    task: str | None = None,
    object_pose: np.ndarray | None = None,
    *,
    drive: Mapping[str, npt.ArrayLike] | None = None,
    timestep: float = 5e-4,
    hand_root: str | None = None,
    q_home: npt.ArrayLike | None = None,
    urdf_path: str | Path | None = None,
) -> SimScene:
    """Compile a MuJoCo scene: the robot (default: the bundled one), the table, and for a
    `task` ("pick", "push", "tray") its object at `object_pose` (and the toolbox body for
    the tray).

    `robot`: a robot profile (`ngf_rt.profile.RobotProfile`: its URDF, drive and hand), a
    Robot, a URDF path, or None (the bundled robot's profile). `drive` (keys `armature`,
    `damping`, `friction`; (n,) each) overrides the profile's drive (or, without a profile,
    the robot's default drive model). `timestep` is MuJoCo's step (the controller's 1 ms period
    is a whole number of them; 0.5 ms by default, for stiff finger contacts). `hand_root`:
    the link whose subtree is the hand (its geoms get the hand's friction and count for the
    tasks' grasps); default the profile's `hand_root` (`ngf_rt.profile.hand_root_link` of its
    hand joints) (the bundled robot's
    profile for its URDF; a task needs the hand, so another robot without a profile needs
    `hand_root`). `q_home`: the posture in which touching robot geoms are recorded as
    allowed self-contacts (default: mid-range, clamped to 0 where 0 is inside the limits).
    `urdf_path`: where the robot's URDF lives, to find its mesh files (`package://NAME/...`
    is looked up in the folders above it; relative names next to it); known when `robot` is
    a profile or a path.
    """
    from ngf_rt.profile import RobotProfile, default_profile

    profile: RobotProfile | None = None
    if robot is None:
        profile = default_profile()
    elif isinstance(robot, RobotProfile):
        profile = robot
    elif not isinstance(robot, ngf_rt.Robot):
        urdf_path = Path(robot)
        robot = ngf_rt.Robot(robot)
    if profile is not None:
        robot, urdf_path = profile.robot, profile.urdf
        if drive is None:
            drive = profile.drive
    assert isinstance(robot, ngf_rt.Robot)
    if profile is None and robot.urdf_sha256 == default_profile().urdf_sha256:
        profile = default_profile()  # the bundled robot: its profile's hand
    links = list(robot.kinematic_tree()["link_names"])
    if hand_root is None and profile is not None:
        hand_root = profile.hand_root
    if hand_root is not None and hand_root not in links:
        raise ValueError(f"hand_root {hand_root!r} is not a link of the robot (links: {links})")
    if task is not None and task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
    if task is not None and hand_root is None:
        raise ValueError(
            f"task {task!r} needs the robot's hand: build the scene from the robot's profile "
            "(build_scene(profile, ...)) or give hand_root"
        )
    if task is not None and object_pose is None:
        raise ValueError(f"task {task!r} needs the object's initial pose (object_pose)")
    if not (timestep > 0.0 and np.isfinite(timestep)):
        raise ValueError(f"timestep must be a positive number of seconds, got {timestep!r}")
    n = robot.dof
    names = list(robot.joint_names)
    drv = {k: np.asarray(v, dtype=np.float64) for k, v in robot.default_drive().items()}
    if drive is not None:
        unknown = set(drive) - set(drv)
        if unknown:
            raise ValueError(f"unknown drive keys {sorted(unknown)}; expected {sorted(drv)}")
        for k, v in drive.items():
            a = np.asarray(v, dtype=np.float64).reshape(-1)
            if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0):
                raise ValueError(f"drive {k!r} must be {n} finite values >= 0")
            drv[k] = a

    try:
        spec = mujoco.MjSpec.from_string(_urdf_text(robot, urdf_path))
    except ValueError as e:  # MuJoCo's own message (a mesh it cannot read, ...)
        raise ValueError(f"MuJoCo cannot build the robot from its URDF: {e}") from e
    spec.option.timestep = float(timestep)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.gravity = [0.0, 0.0, -9.81]
    # grasps: elliptic friction cones and a high impedance ratio (friction as stiff as the
    # normal direction), MuJoCo's recommended settings for holding objects in a hand; with the
    # default pyramidal cones and ratio 1 a pinched box creeps out of the fingers
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = IMPRATIO
    by_name = {j.name: j for j in spec.joints}
    mimics = _mimic_joints(robot)
    coupled = {e.name1: e for e in spec.equalities if e.type == mujoco.mjtEq.mjEQ_JOINT}
    for follower, leader, mult, offset in mimics:  # q_follower = offset + mult q_leader
        # MuJoCo's URDF import writes one from <mimic>; else the scene adds it. Either way its
        # coefficients are the Robot's (the same coupling in both models)
        eq = coupled.get(follower) or spec.add_equality()
        eq.type = mujoco.mjtEq.mjEQ_JOINT
        eq.name1, eq.name2 = follower, leader
        eq.data[:5] = [offset, mult, 0.0, 0.0, 0.0]
        eq.solref = [MIMIC_SOLREF_STEPS * float(timestep), 1.0]
        eq.solimp = list(MIMIC_SOLIMP)
    missing = [nm for nm in names + [f for f, *_ in mimics] if nm not in by_name]
    if missing:
        raise ValueError(f"MuJoCo's URDF import lost the joints {missing}")
    for i, nm in enumerate(names):
        j = by_name[nm]
        j.armature = float(drv["armature"][i])
        j.damping = [float(drv["damping"][i]), 0.0, 0.0]  # linear term only
        j.frictionloss = float(drv["friction"][i])
    # a mimic joint has no drive of its own: the Robot's drive model acts on the coordinate
    # (the leader's joint), so MuJoCo's reduced dynamics T^T (M + A) T equal the Robot's
    # M + A; the URDF's <dynamics> of a follower (the Panda's damping 0.3) would add to it
    for follower, *_ in mimics:
        j = by_name[follower]
        j.armature, j.damping, j.frictionloss = 0.0, [0.0, 0.0, 0.0], 0.0
    world = spec.worldbody
    table = world.add_geom()
    table.name = "table"
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.size = list(TABLE_HALF_SIZE)
    table.pos = [0.0, 0.0, -TABLE_HALF_SIZE[2]]
    table.friction = [FRICTION["table"], 0.005, 0.0001]
    table.rgba = [0.55, 0.45, 0.35, 1.0]
    light = world.add_light()
    light.pos = [0.5, 0.0, 2.0]
    light.dir = [0.0, 0.0, -1.0]
    if task is not None:
        assert object_pose is not None
        shapes, obstacles = scene_geometry(task, np.eye(4))
        _, obstacles = scene_geometry(task, np.asarray(object_pose, dtype=np.float64))
        body = world.add_body()
        body.name = "object"
        body.add_freejoint()
        spec_obj = OBJECTS[task]
        for idx, shape in enumerate(shapes):
            _add_primitive(body, shape, f"object_{idx}", FRICTION["object"], (0.9, 0.7, 0.2, 1))
        # mass from the stated total, spread by volume over the shapes (uniform density)
        vols = [_volume(shape) for shape in shapes]
        for g, v in zip(body.geoms, vols, strict=True):
            g.mass = spec_obj.mass * v / sum(vols)
        for idx, shape in enumerate(obstacles):
            _add_primitive(world, shape, f"obstacle_{idx}", FRICTION["object"], (0.3, 0.3, 0.6, 1))

    model = spec.compile()
    if q_home is None:
        lim = np.asarray(robot.position_limits)
        q_home = np.clip(0.0, lim[:, 0], lim[:, 1])
    excluded = _touching_robot_bodies(model, robot, q_home) | _neighbours(robot, NEIGHBOUR_JOINTS)
    for b1, b2 in sorted(excluded):
        ex = spec.add_exclude()
        ex.bodyname1, ex.bodyname2 = b1, b2
    model = spec.compile()
    data = mujoco.MjData(model)
    jid = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, nm) for nm in names]
    qpos_adr = np.array([model.jnt_qposadr[j] for j in jid], dtype=np.int64)
    dof_adr = np.array([model.jnt_dofadr[j] for j in jid], dtype=np.int64)
    object_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    link_names = set(robot.kinematic_tree()["link_names"])
    robot_bodies = {b for b in range(1, model.nbody) if model.body(b).name in link_names}
    hand_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, hand_root) if hand_root else -1
    if hand_root is not None and hand_body < 0:  # pragma: no cover - every link is a body
        raise ValueError(f"MuJoCo's URDF import lost the hand's link {hand_root!r}")
    hand_bodies = _descendants(model, hand_body) if hand_body >= 0 else set()
    robot_geoms = frozenset(g for g in range(model.ngeom) if model.geom_bodyid[g] in robot_bodies)
    hand_geoms = frozenset(g for g in robot_geoms if model.geom_bodyid[g] in hand_bodies)
    for g in robot_geoms:
        model.geom_friction[g, 0] = FRICTION["hand"] if g in hand_geoms else FRICTION["arm"]
    geom_name = lambda g: mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""  # noqa: E731
    object_geoms = frozenset(
        g for g in range(model.ngeom) if object_body >= 0 and model.geom_bodyid[g] == object_body
    )
    obstacle_geoms = frozenset(
        g for g in range(model.ngeom) if geom_name(g).startswith("obstacle_")
    )
    object_qpos_adr = (
        int(model.jnt_qposadr[model.body_jntadr[object_body]]) if object_body >= 0 else -1
    )
    scene = SimScene(
        model=model,
        data=data,
        robot=robot,
        task=task,
        joint_names=names,
        qpos_adr=qpos_adr,
        dof_adr=dof_adr,
        robot_geoms=robot_geoms,
        hand_geoms=hand_geoms,
        table_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table"),
        object_geoms=object_geoms,
        obstacle_geoms=obstacle_geoms,
        object_body=object_body,
        object_qpos_adr=object_qpos_adr,
        drive=drv,
        excluded_pairs=frozenset(excluded),
        mimic=tuple(
            (
                int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f)]),
                names.index(lead),
                mult,
                off,
            )
            for f, lead, mult, off in mimics
        ),
        hand_root=hand_root,
        robot_name=None if profile is None else profile.name,
        push_frame=push_frame_of(profile),
    )
    if object_body >= 0:
        assert object_pose is not None
        scene.set_object_pose(np.asarray(object_pose, dtype=np.float64))
    else:
        mujoco.mj_forward(model, data)
    return scene


def _neighbours(robot: ngf_rt.Robot, joints: int) -> set[tuple[str, str]]:
    """Link pairs (ancestor, descendant) with at most `joints` moving joints between them:
    kinematic neighbours whose primitives meet around the joints. Why 3: the bundled robot's
    arm capsules are conservative (round caps past the joints), and the Allegro's thumb base,
    opposing in the grasps, sweeps through the caps of iiwa links 6 and 7 (1 and 3 joints up)
    where the real hand clears the wrist."""
    tree = robot.kinematic_tree()
    names, parent, kind = list(tree["link_names"]), tree["parent"], list(tree["kind"])
    out: set[tuple[str, str]] = set()
    for k in range(len(names)):
        moving, a = 0, k
        while parent[a] >= 0:
            moving += kind[a] != "fixed"
            a = int(parent[a])
            if moving > joints:
                break
            out.add((min(names[a], names[k]), max(names[a], names[k])))
    return out


def _touching_robot_bodies(
    model: mujoco.MjModel, robot: ngf_rt.Robot, q_home: npt.ArrayLike
) -> set[tuple[str, str]]:
    """Robot body pairs whose primitives touch in `q_home`: neighbouring links whose
    collision primitives overlap at the joint by design (they cannot collide there), so the
    scene excludes them from contact. Other objects are moved away while probing."""
    data = mujoco.MjData(model)
    link_names = set(robot.kinematic_tree()["link_names"])
    for j, nm in enumerate(robot.joint_names):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, nm)
        data.qpos[model.jnt_qposadr[jid]] = np.asarray(q_home, dtype=np.float64)[j]
    for follower, leader, mult, off in _mimic_joints(robot):
        fid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, follower)
        lead = list(robot.joint_names).index(leader)
        data.qpos[model.jnt_qposadr[fid]] = off + mult * np.asarray(q_home, dtype=np.float64)[lead]
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    if obj >= 0:
        a = model.jnt_qposadr[model.body_jntadr[obj]]
        data.qpos[a : a + 3] = (5.0, 5.0, 1.0)
    mujoco.mj_forward(model, data)
    out: set[tuple[str, str]] = set()
    for c in data.contact[: data.ncon]:
        b1 = model.body(model.geom_bodyid[c.geom1]).name
        b2 = model.body(model.geom_bodyid[c.geom2]).name
        if c.dist <= 0.0 and b1 in link_names and b2 in link_names:
            out.add((min(b1, b2), max(b1, b2)))
    return out


def contact_pairs(scene: SimScene) -> list[tuple[int, int]]:
    """The geom pairs (smaller id first) in contact now (penetrating or touching)."""
    d = scene.data
    return [
        (min(int(c.geom1), int(c.geom2)), max(int(c.geom1), int(c.geom2)))
        for c in d.contact[: d.ncon]
        if c.dist <= 0.0
    ]


def _urdf_text(robot: ngf_rt.Robot, urdf_path: str | Path | None) -> str:
    """The robot's URDF with MuJoCo's import options (visual meshes dropped; every link kept as
    a body, so geoms keep their link) and its mesh file names made absolute."""
    text = robot.urdf
    if urdf_path is not None:
        base = Path(urdf_path).resolve().parent
        text = re.sub(
            r'filename="([^"]+)"', lambda m: f'filename="{_mesh_path(m.group(1), base)}"', text
        )
    opts = '<mujoco><compiler discardvisual="true" fusestatic="false"/></mujoco>'
    m = re.search(r"<robot\b[^>]*>", text)
    if m is None:
        raise ValueError("the URDF has no <robot> element")
    return text[: m.end()] + opts + text[m.end() :]


def _mimic_joints(robot: ngf_rt.Robot) -> list[tuple[str, str, float, float]]:
    """(follower, leader, multiplier, offset) of every URDF mimic joint: the Robot drives it
    from its leader's coordinate; MuJoCo gets a joint equality constraint to match."""
    tree = robot.kinematic_tree()
    joints = list(robot.joint_names)
    out = []
    for name, coord, mult, off in zip(
        tree["joint_names"], tree["coord"], tree["multiplier"], tree["offset"], strict=True
    ):
        if coord >= 0 and name != joints[coord]:
            out.append((str(name), joints[coord], float(mult), float(off)))
    return out


def _mesh_path(name: str, base: Path) -> str:
    """A mesh file name as an absolute path: `package://PKG/rest` is `rest` in the nearest
    folder named PKG above the URDF (the ROS layout), a relative name is next to the URDF."""
    if name.startswith("package://"):
        pkg, _, rest = name[len("package://") :].partition("/")
        for folder in (base, *base.parents):
            if folder.name == pkg:
                return str(folder / rest)
        return name  # MuJoCo's error will name it
    if name.startswith("file://"):
        return name[len("file://") :]
    return str(base / name) if not Path(name).is_absolute() else name


def _volume(s: Primitive) -> float:
    if isinstance(s, Box):
        return float(np.prod(s.size))
    if isinstance(s, Cylinder):
        return float(np.pi * s.radius**2 * s.height)
    if isinstance(s, Capsule):
        return float(np.pi * s.radius**2 * s.length + 4.0 / 3.0 * np.pi * s.radius**3)
    raise TypeError(type(s).__name__)  # pragma: no cover
