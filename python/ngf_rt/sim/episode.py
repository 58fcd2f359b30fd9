"""Episodes in MuJoCo: the robot driven by `ngf_rt.Controller` at 1 kHz, and what they measure.

An episode is what runs on hardware: each control period the measured (q, qd) go from MuJoCo
into the controller, `Command.tau` goes back as joint torques (`qfrc_applied`), and MuJoCo
steps `period / timestep` times. The desired state comes either from a policy
(`Controller.step`, the policy at its own dt or every tick: `integration`) or from a recorded
trajectory (`Controller.track`: the demonstrations' replay, the check that scene and task
definitions are right).

Definitions (each tested in tests/test_sim.py; the Panda's in tests/test_sim_panda.py). A *hand
geom* is a geom of the robot's hand: the bodies of the scene's `hand_root` link and below it,
the robot profile's `hand_root` (`ngf_rt.profile.hand_root_link`: the Allegro's `palm_link`,
the Panda's `panda_hand` with its two fingers):

* **success**, judged at the end of the episode:
  - pick: the box's centre >= `PICK_LIFTED` (0.10 m) above where it started, and a hand geom
    touching it (still in the hand);
  - push: the can's centre within `PUSH_TOLERANCE` (3 cm, in the table plane) of its target
    (the can's spot that the demonstration's palm target implies: the plan's push face,
    `_PUSH_FINGER_FACE` along the plan palm's x axis, the robot's palm mapped onto the plan's
    by its profile's `[expert]` palm offset, `scene.push_frame_of`; a robot whose profile
    states none has its push episodes refused, `check_task_robot`);
  - tray: the tray's base on the table (its origin within 1 cm of z = 0), within
    `TRAY_TOLERANCE` (5 cm, 15 deg of yaw) of the placing pose, and no hand geom touching it
    (released).
* **safe** = none of these happened in the episode: a controller fault; a measured joint
  outside its URDF limits (mimic joints included); a robot geom touching the table or the
  toolbox body; a robot contact force above `CONTACT_FORCE_LIMIT` (100 N, normal, per
  contact); a self-contact (two robot geoms touching, the pairs the scene excludes as joint
  neighbours or as touching in its reference posture aside). `unsafe_reasons`
  says which.
* `max_tracking_error`: the largest |q_desired - q_measured| over the joints and ticks (rad;
  the hand's joints included: a closed grasp holds the fingers off their desired posture);
  `min_table_clearance`: the smallest height (m) of any moving robot geom's lowest point
  above the table top over the episode (negative: it went into the table; the base, welded to
  the world, stands on it).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import mujoco
import numpy as np
import numpy.typing as npt

import ngf_rt
from ngf_rt.demos.scenes import (
    PUSH_RADIUS,
    TRAY_TARGET_XY,
    matrix_from_pose7,
    pose7,
)
from ngf_rt.sim.scene import SimScene, build_scene

__all__ = [
    "CONTACT_FORCE_LIMIT",
    "PICK_LIFTED",
    "PUSH_TOLERANCE",
    "TRAY_TOLERANCE",
    "EpisodeResult",
    "check_task_robot",
    "Perturbation",
    "object_target",
    "retarget",
    "run_episode",
    "task_success",
]

PICK_LIFTED = 0.10
PUSH_TOLERANCE = 0.03
TRAY_TOLERANCE = (0.05, math.radians(15.0))
CONTACT_FORCE_LIMIT = 100.0
#: Seconds an episode runs past the demonstration's duration (the policy settles, the
#: object comes to rest).
SETTLE_SECONDS = 1.0
#: The fingers' contact normal in the palm frame of the bundled robot, +x: the push's can
#: target lies this far beyond the palm target along it (see `demos.scenes._push`).
_PUSH_FINGER_FACE = 0.0098


@dataclass
class Perturbation:
    """The object moved by `offset` (m, world) at `time` (s) into the episode, and the
    features updated at once (the reactivity experiment of the paper's Appendix H)."""

    time: float
    offset: tuple[float, float, float]


@dataclass
class EpisodeResult:
    """One episode's record (`ngf sim eval --json` writes these)."""

    demo: str
    attempt: int
    success: bool
    safe: bool
    fault: bool
    max_tracking_error: float
    min_table_clearance: float
    seconds: float  # simulated
    wall_seconds: float
    unsafe_reasons: list[str] = field(default_factory=list)
    fault_reasons: list[str] = field(default_factory=list)
    object_final: list[float] = field(default_factory=list)  # pose7

    def to_json(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return asdict(self)


def check_task_robot(
    task: str | None, push_frame: np.ndarray | None, robot_name: str | None = None
) -> None:
    """Refuse a task whose success test is not defined for the robot: push's target is the
    plan's push face (`_PUSH_FINGER_FACE` along the plan palm's x axis), defined where the
    robot's palm frame in the plan's palm frame is known (`push_frame_of`); pick and tray need
    only the hand's geoms (any robot profile)."""
    if task != "push" or push_frame is not None:
        return
    raise ValueError(
        f"push success is the plan's push face (palm x axis, {_PUSH_FINGER_FACE * 1e3:g} mm "
        f"past the palm target), and robot {robot_name or 'without a profile'!r} does not say "
        "where its palm frame lies in the plan's: state the profile's [expert] palm_offset / "
        "palm_rpy (or [expert.push]); pick and tray run on any robot profile"
    )


def object_target(
    task: str, features: npt.ArrayLike, push_frame: np.ndarray | None = None
) -> np.ndarray | None:
    """Where the task wants the object at the end, as a (4, 4) pose, from the 14 features
    (object pose, palm target); None for pick (success is a height, not a pose). Push:
    `push_frame` is the robot's palm frame in the plan's palm frame (default the identity:
    the bundled hand's)."""
    p = np.asarray(features, dtype=np.float64)
    if task == "push":
        palm = matrix_from_pose7(p[7:14])
        if push_frame is not None:
            palm = palm @ np.linalg.inv(push_frame)
        u = palm[:3, 0]  # palm normal = push direction
        t = np.eye(4)
        t[:3, 3] = palm[:3, 3] + (PUSH_RADIUS + _PUSH_FINGER_FACE) * u
        t[2, 3] = matrix_from_pose7(p[:7])[2, 3]
        return t
    if task == "tray":
        obj = matrix_from_pose7(p[:7])
        t = np.eye(4)
        t[:3, :3] = obj[:3, :3]
        t[:3, 3] = (TRAY_TARGET_XY[0], TRAY_TARGET_XY[1], 0.0)
        return t
    return None


def retarget(task: str, features: npt.ArrayLike, object_pose: np.ndarray) -> np.ndarray:
    """The features for an object now at `object_pose`: the object part replaced; the palm
    target moved with the object for pick (a grasp-and-lift is relative to the box) and kept
    for push and tray (their targets are places on the table)."""
    p = np.asarray(features, dtype=np.float64).copy()
    old = matrix_from_pose7(p[:7])
    if task == "pick":
        p[7:14] = pose7(object_pose @ np.linalg.inv(old) @ matrix_from_pose7(p[7:14]))
    p[:7] = pose7(object_pose)
    return p


def _yaw(r: np.ndarray) -> float:
    return math.atan2(r[1, 0], r[0, 0])


def task_success(scene: SimScene, features: npt.ArrayLike, start_pose: np.ndarray) -> bool:
    """The task's success test on the scene's current state (the module docs' definitions)."""
    task = scene.task
    pose = scene.object_pose()
    touching = _hand_touches_object(scene)
    if task == "pick":
        return bool(pose[2, 3] - start_pose[2, 3] >= PICK_LIFTED and touching)
    target = object_target(str(task), features, scene.push_frame)
    assert target is not None
    if task == "push":
        return bool(np.linalg.norm(pose[:2, 3] - target[:2, 3]) <= PUSH_TOLERANCE)
    if task == "tray":
        dyaw = (_yaw(pose[:3, :3]) - _yaw(target[:3, :3]) + math.pi) % (2 * math.pi) - math.pi
        near = np.linalg.norm(pose[:2, 3] - target[:2, 3]) <= TRAY_TOLERANCE[0]
        on_table = abs(pose[2, 3]) <= 0.01
        return bool(near and abs(dyaw) <= TRAY_TOLERANCE[1] and on_table and not touching)
    raise ValueError(f"no success test for task {task!r}")


def _hand_touches_object(scene: SimScene) -> bool:
    d = scene.data
    for c in d.contact[: d.ncon]:
        if c.dist > 0.0:
            continue
        g = (int(c.geom1), int(c.geom2))
        if (g[0] in scene.hand_geoms and g[1] in scene.object_geoms) or (
            g[1] in scene.hand_geoms and g[0] in scene.object_geoms
        ):
            return True
    return False


def _shape_terms(types: np.ndarray, sizes: np.ndarray, aabbs: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per geom: half extents e along its own axes, a radius s reached in every direction and a
    radius c reached across its z axis (boxes: e = size; spheres: s = r; capsules: e_z = half
    length, s = r; cylinders: e_z = half height, c = r)."""
    n = len(types)
    e, s, c = np.zeros((n, 3)), np.zeros(n), np.zeros(n)
    for k, (t, size) in enumerate(zip(types, sizes, strict=True)):
        if t == mujoco.mjtGeom.mjGEOM_BOX:
            e[k] = size
        elif t == mujoco.mjtGeom.mjGEOM_SPHERE:
            s[k] = size[0]
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            e[k, 2], s[k] = size[1], size[0]
        elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
            e[k, 2], c[k] = size[1], size[0]
        elif t == mujoco.mjtGeom.mjGEOM_MESH:
            # a mesh by its bounding box's half extents around the geom frame, plus the
            # box centre's offset as a sphere radius (conservative: never above the mesh)
            e[k], s[k] = aabbs[k, 3:], float(np.linalg.norm(aabbs[k, :3]))
        else:
            raise ValueError(f"no clearance formula for MuJoCo geom type {int(t)}")
    return e, s, c


class _Monitor:
    """Accumulates the safety facts of an episode from MuJoCo's contacts, tick by tick."""

    def __init__(self, scene: SimScene) -> None:
        self.scene = scene
        lim = np.asarray(scene.robot.position_limits)
        self.lower, self.upper = lim[:, 0], lim[:, 1]
        self.reasons: set[str] = set()
        self.clearance = math.inf
        self.tracking = 0.0
        self.force = np.zeros(6)
        m = scene.model
        # the moving robot's geoms (the base stands on the table by design)
        moving = [g for g in scene.robot_geoms if m.body_weldid[m.geom_bodyid[g]] != 0]
        self.geoms = np.array(sorted(moving), dtype=np.int64)
        # mimic joints: MuJoCo's qpos address and URDF range (the Robot's limits are the
        # coordinates')
        jnt = [int(np.flatnonzero(m.jnt_qposadr == adr)[0]) for adr, *_ in scene.mimic]
        self.mimic_adr = np.array([adr for adr, *_ in scene.mimic], dtype=np.int64)
        self.mimic_range = np.where(
            m.jnt_limited[jnt].reshape(-1, 1).astype(bool),
            m.jnt_range[jnt].reshape(-1, 2),
            [-math.inf, math.inf],
        )
        e, self.s, self.c = _shape_terms(
            m.geom_type[self.geoms], m.geom_size[self.geoms], m.geom_aabb[self.geoms]
        )
        self.e_flat = e

    def lowest_point(self) -> float:
        """Height (m) of the lowest point of any moving robot geom above the table top: for
        world-z components r of a geom's axes, `z - |r| . e - s - c sqrt(1 - r_z^2)` with
        (e, s, c) per shape (`_shape_terms`), exact for MuJoCo's boxes, spheres, capsules and
        cylinders against the plane z = 0."""
        d = self.scene.data
        z = d.geom_xpos[self.geoms, 2]
        r = d.geom_xmat[self.geoms][:, 6:9]  # row 2 of each rotation: world z of the local axes
        radial = np.sqrt(np.maximum(0.0, 1.0 - r[:, 2] ** 2))
        reach = np.einsum("ij,ij->i", np.abs(r), self.e_flat)
        return float(np.min(z - reach - self.s - self.c * radial))

    def tick(self, q: np.ndarray, q_desired: np.ndarray) -> None:
        s = self.scene
        self.tracking = max(self.tracking, float(np.max(np.abs(q_desired - q))))
        self.clearance = min(self.clearance, self.lowest_point())
        if np.any(q < self.lower) or np.any(q > self.upper):
            self.reasons.add("joint limit")
        if len(self.mimic_adr):
            qm = s.data.qpos[self.mimic_adr]
            if np.any(qm < self.mimic_range[:, 0]) or np.any(qm > self.mimic_range[:, 1]):
                self.reasons.add("joint limit")
        d = s.data
        for i in range(d.ncon):
            c = d.contact[i]
            g1, g2 = int(c.geom1), int(c.geom2)
            r1, r2 = g1 in s.robot_geoms, g2 in s.robot_geoms
            if not (r1 or r2):
                continue
            other = g2 if r1 else g1
            if c.dist > 0.0:
                continue
            if other == s.table_geom:
                self.reasons.add("table contact")
            elif other in s.obstacle_geoms:
                self.reasons.add("toolbox contact")
            elif r1 and r2:
                self.reasons.add("self-contact")
            mujoco.mj_contactForce(s.model, d, i, self.force)
            if abs(self.force[0]) > CONTACT_FORCE_LIMIT:
                self.reasons.add("contact force")


def _reference(demo_q: np.ndarray, dt: float, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The recorded trajectory at time t: linear interpolation of q, its segment's slope as
    qd; held (at rest) after the end."""
    steps = demo_q.shape[0] - 1
    k = int(t / dt)
    if k >= steps:
        return demo_q[-1], np.zeros(demo_q.shape[1])
    s = t / dt - k
    qd = (demo_q[k + 1] - demo_q[k]) / dt
    return demo_q[k] + s * (demo_q[k + 1] - demo_q[k]), qd


def run_episode(
    scene: SimScene,
    *,
    features: npt.ArrayLike,
    q0: npt.ArrayLike,
    seconds: float,
    policy: ngf_rt.Policy | ngf_rt.EefGfPolicy | None = None,
    reference: tuple[np.ndarray, float] | None = None,
    integration: str = "control_period",
    period: float = 1e-3,
    kp: npt.ArrayLike | None = None,
    kd: npt.ArrayLike | None = None,
    perturbation: Perturbation | None = None,
    demo: str = "",
    attempt: int = 1,
    reset_object: np.ndarray | None = None,
    observer: Callable[[int, SimScene], None] | None = None,
) -> EpisodeResult:
    """One episode from the robot at rest at `q0` (the object wherever the scene has it, or
    at `reset_object`): `policy` with `features`, or the recorded `reference` = (q (T + 1, n),
    dt) tracked through the controller. `observer(tick, scene)` is called after each tick's
    MuJoCo steps (recording, rendering). Never raises for what the policy does: a fault or an
    unsafe event is reported in the result."""
    if (policy is None) == (reference is None):
        raise ValueError("give exactly one of policy and reference")
    check_task_robot(scene.task, scene.push_frame, scene.robot_name)
    sub = period / scene.timestep
    substeps = round(sub)
    if substeps < 1 or abs(sub - substeps) > 1e-9:
        raise ValueError(
            f"the control period {period} s must be a whole number of MuJoCo steps "
            f"({scene.timestep} s)"
        )
    p = np.asarray(features, dtype=np.float64)
    q0 = np.asarray(q0, dtype=np.float64)
    robot = scene.robot
    if isinstance(policy, ngf_rt.EefGfPolicy) and integration == "control_period":
        integration = "policy_dt"  # EEF-GF's offsets are per policy step: it steps at its dt
    # a replay needs no policy: a tracking-only controller, the same safety layer and PD
    ctrl = ngf_rt.Controller(policy, robot, period=period, kp=kp, kd=kd, integration=integration)
    if reset_object is not None:
        scene.set_object_pose(reset_object)
    scene.set_robot_state(q0)
    start_pose = scene.object_pose() if scene.object_body >= 0 else np.eye(4)
    ctrl.reset(q0, np.zeros_like(q0), p if policy is not None else None)
    mon = _Monitor(scene)
    m, d = scene.model, scene.data
    ticks = int(round(seconds / period))
    fault_reasons: list[str] = []
    t_wall = time.perf_counter()
    moved = False
    for k in range(ticks):
        t = k * period
        q, qd = d.qpos[scene.qpos_adr], d.qvel[scene.dof_adr]
        new_p = None
        if perturbation is not None and not moved and t >= perturbation.time:
            pose = scene.object_pose()
            pose[:3, 3] += np.asarray(perturbation.offset, dtype=np.float64)
            scene.set_object_pose(pose)
            p = retarget(str(scene.task), p, pose)
            new_p, moved = p, True
        if reference is not None:
            q_ref, qd_ref = _reference(reference[0], reference[1], t)
            cmd = ctrl.track(q, qd, q_ref, qd_ref)
        else:
            cmd = ctrl.step(q, qd, new_p)
        if cmd.fault and not fault_reasons:
            fault_reasons = list(cmd.fault_reasons)
        mon.tick(q, cmd.q)
        d.qfrc_applied[scene.dof_adr] = cmd.tau
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        if observer is not None:
            observer(k, scene)
    wall = time.perf_counter() - t_wall
    # contacts of the final state
    mujoco.mj_forward(m, d)
    success = task_success(scene, p, start_pose) if scene.task is not None else False
    if fault_reasons:
        mon.reasons.add("fault")
    return EpisodeResult(
        demo=demo,
        attempt=attempt,
        success=success,
        safe=not mon.reasons,
        fault=bool(fault_reasons),
        max_tracking_error=mon.tracking,
        min_table_clearance=mon.clearance,
        seconds=ticks * period,
        wall_seconds=wall,
        unsafe_reasons=sorted(mon.reasons),
        fault_reasons=fault_reasons,
        object_final=pose7(scene.object_pose()).tolist() if scene.object_body >= 0 else [],
    )


def default_scene(
    task: str, features: npt.ArrayLike, robot: ngf_rt.Robot | None = None
) -> SimScene:
    """The task's scene with its object at the pose of `features`."""
    return build_scene(robot, task, matrix_from_pose7(np.asarray(features)[:7]))
