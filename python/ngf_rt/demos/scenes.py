"""The three task scenes: geometry, random object poses and targets, and the expert's plan.

Why plans live with the scenes: every waypoint is a palm pose *relative to the object* (the
palm against the box's face, the fingers against the can's far side, hooked round the tray's
handle), so the scene that knows the object is the one that can say where the palm goes.
`expert.py` then decides how the robot moves between these waypoints (timing, noise, inverse
kinematics, fingers).

World frame = the robot's root link; the table top is the plane z = 0; the robot's base
stands on it at the origin. Poses are (4, 4) homogeneous matrices; `pose7` turns one into
the feature layout (x, y, z, qw, qx, qy, qz) with qw >= 0 (see `canonical_quat`).

Palm frame facts used below (bundled kuka_allegro): the palm frame's origin sits at the
finger bases; its +z points along the straight fingers, +x is the palm normal (the side the
fingers curl towards; the palm's surface is the plane x = +0.011), +y points from the ring
finger to the index finger (the open thumb sticks out along +y).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import numpy.typing as npt

from ngf_rt.demos.collision import Box, Capsule, Cylinder, Primitive, pose_matrix

__all__ = [
    "FEATURE_NAMES",
    "HAND_JOINTS",
    "TASKS",
    "HandSynergies",
    "Scene",
    "Segment",
    "canonical_quat",
    "features",
    "make_scene",
    "matrix_from_pose7",
    "pose7",
    "quat_from_matrix",
    "rot_z",
    "scene_geometry",
]

#: The 14 feature names (p): the object's initial pose, then the palm's target pose.
FEATURE_NAMES: tuple[str, ...] = tuple(
    f"{prefix}_{c}"
    for prefix in ("object", "palm_target")
    for c in ("x", "y", "z", "qw", "qx", "qy", "qz")
)

#: Hand joints of the bundled robot, in joint order (index, middle, ring, thumb; 0..3 each).
HAND_JOINTS: tuple[str, ...] = tuple(
    f"{finger}_joint_{k}" for finger in ("index", "middle", "ring", "thumb") for k in range(4)
)

#: Task names, in the order of the paper (sugar box, coffee can, toolbox tray).
TASKS: tuple[str, ...] = ("pick", "push", "tray")


# --------------------------------------------------------------------------------------
# Rotations and the pose7 layout


def rot_z(yaw: float) -> np.ndarray:
    """Rotation about world z by `yaw` radians."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def frame_from_axes(x: npt.ArrayLike, z: npt.ArrayLike) -> np.ndarray:
    """Rotation whose x axis is `x` and whose z axis is `z` made orthogonal to it."""
    xa = np.asarray(x, dtype=np.float64)
    xa = xa / np.linalg.norm(xa)
    za = np.asarray(z, dtype=np.float64)
    za = za - xa * (xa @ za)
    za = za / np.linalg.norm(za)
    return np.stack([xa, np.cross(za, xa), za], axis=1)


def canonical_quat(q: npt.ArrayLike) -> np.ndarray:
    """The unit quaternion of `q`'s rotation in the stored sign: qw >= 0, and for a half-turn
    (qw = 0, e.g. a palm turned fingers-down) the largest of |qx|, |qy|, |qz| positive.

    Why the tie-break: q and -q are the same rotation; qw >= 0 picks one except at qw = 0,
    where a rounding error in qw would otherwise flip the whole feature vector.
    """
    a = np.asarray(q, dtype=np.float64)
    a = a / np.linalg.norm(a)
    if abs(a[0]) <= _HALF_TURN_TOL:
        a[0] = 0.0
        flip = a[1 + int(np.argmax(np.abs(a[1:])))] < 0
    else:
        flip = a[0] < 0
    return -a if flip else a


_HALF_TURN_TOL = 1e-12


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """(w, x, y, z) unit quaternion of a rotation matrix, in `canonical_quat`'s sign."""
    m = np.asarray(r, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = np.array(
            [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
        )
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = np.array(
            [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
        )
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = np.array(
            [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
        )
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = np.array(
            [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
        )
    return canonical_quat(q)


def matrix_from_quat(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    a = np.asarray(q, dtype=np.float64)
    w, x, y, z = a / np.linalg.norm(a)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose7(t: np.ndarray) -> np.ndarray:
    """(x, y, z, qw, qx, qy, qz), qw >= 0, of a (4, 4) pose: the feature layout."""
    return np.concatenate([t[:3, 3], quat_from_matrix(t[:3, :3])])


def matrix_from_pose7(p: npt.ArrayLike) -> np.ndarray:
    """The (4, 4) pose of a pose7 vector."""
    a = np.asarray(p, dtype=np.float64)
    return pose_matrix(matrix_from_quat(a[3:7]), a[:3])


# --------------------------------------------------------------------------------------
# What a scene is


@dataclass(frozen=True)
class HandSynergies:
    """Three hand postures (16 joints each, `HAND_JOINTS` order): open, pre-shape, closed.

    The expert moves the fingers only along `open -> pre -> close` (two directions), so the
    hand's motion is low-dimensional like a human's (the NGF's hand eigenspace relies on it).
    """

    open: np.ndarray
    pre: np.ndarray
    close: np.ndarray


@dataclass(frozen=True)
class Segment:
    """One leg of the plan: the palm moves to `palm` while the fingers reach `pre`/`close`.

    `duration` (s) is the nominal duration's lower bound: the expert lengthens segments whose
    palm travel or turn needs more at a human pace (see `expert.ExpertConfig`).
    `pre` and `close` are the synergy activations (0..1) reached at the end of the segment.
    `contact`: the hand may touch the object during this segment (the intended contact).
    `attached`: the object moves rigidly with the palm during this segment (grasped or
    pushed). `waypoint_noise` (m, std) perturbs the goal position, `path_noise` (m, std) the
    path between the ends; both are 0 where the pose is fixed by the object (a grasp, a
    contact, the target).
    """

    name: str
    palm: np.ndarray
    duration: float
    pre: float
    close: float
    contact: bool = False
    attached: bool = False
    waypoint_noise: float = 0.0
    path_noise: float = 0.0


@dataclass(frozen=True)
class Scene:
    """A sampled task instance: the object, the obstacles, the target and the expert's plan.

    `object_shapes` are in the object frame (`object_pose` maps them to world);
    `obstacles` are static and in world; the table (z = 0) is always there.
    """

    task: str
    object_pose: np.ndarray
    object_shapes: tuple[Primitive, ...]
    obstacles: tuple[Primitive, ...]
    target_palm: np.ndarray
    segments: tuple[Segment, ...]
    synergies: HandSynergies
    info: dict[str, float] = field(default_factory=dict)

    def features(self) -> np.ndarray:
        """The 14 features p (`FEATURE_NAMES`)."""
        return features(self.object_pose, self.target_palm)


def features(object_pose: np.ndarray, target_palm: np.ndarray) -> np.ndarray:
    """p = [pose7(object), pose7(palm target)] (14,)."""
    return np.concatenate([pose7(object_pose), pose7(target_palm)])


def _translate(t: np.ndarray, d: npt.ArrayLike) -> np.ndarray:
    out = t.copy()
    out[:3, 3] += np.asarray(d, dtype=np.float64)
    return out


def _hand(
    fingers: Sequence[float], thumb: Sequence[float], ring: Sequence[float] | None = None
) -> np.ndarray:
    """A 16-joint hand posture: the same four values for index and middle (and ring unless
    given), then the thumb's four."""
    f = list(fingers)
    return np.array(f + f + list(ring if ring is not None else f) + list(thumb), dtype=np.float64)


#: The open hand every demonstration starts (and the push keeps) with: fingers straight
#: with a slight natural curl, thumb beside the palm.
HAND_OPEN = _hand([0.0, 0.1, 0.1, 0.1], [0.45, 0.15, 0.1, 0.1])


# --------------------------------------------------------------------------------------
# pick: the sugar box


#: The box: 0.089 (x) by 0.038 (y) by 0.175 m (z), standing on the table; its frame is at
#: its centre. At yaw 0 the wide faces look along world +-y.
PICK_BOX = (0.089, 0.038, 0.175)
PICK_LIFT = 0.20
#: Gap between the palm's surface and the box's face at the grasp pose (m): the palm stops
#: just short of the face (the clearance margin is 5 mm) and the fingers close the rest.
PICK_GAP = 0.007


def _pick(rng: np.random.Generator, split: str, index: int, count: int) -> Scene:
    """Grasp from above: fingers pointing down, the palm and fingers flat against one wide
    face of the box's upper part, the thumb coming round the top onto the other wide face;
    then lift 0.20 m.

    Why from above: the palm frame is 0.23 m from the iiwa's wrist centre, and an elbow
    that cannot fold past 120 deg puts a sideways- or forward-pointing hand out of reach at
    x = 0.5 m; with the fingers down the wrist sits above the palm at shoulder height, well
    inside the reach for every pose of the sampled range.
    """
    x, y = rng.uniform(0.50, 0.70), rng.uniform(-0.20, 0.20)
    yaw = math.radians(rng.uniform(-45.0, 45.0))
    r_box = rot_z(yaw)
    t_obj = pose_matrix(r_box, (x, y, 0.5 * PICK_BOX[2]))
    box_y = r_box[:, 1]
    r_palm = frame_from_axes(box_y, (0.0, 0.0, -1.0))  # palm normal +box_y, fingers down
    # The box centre in the palm frame: half its thickness past the palm surface plus the
    # gap; centred across the fingers; its top 1.0 cm above the finger bases, so that the
    # thumb (which reaches no lower than the finger bases) presses the far face just below
    # the top edge while the straight fingertips stay 1.7 cm above the table (a tracking
    # controller's lag at the end of the approach takes a few mm of that in MuJoCo).
    c = np.array([0.011 + PICK_GAP + 0.5 * PICK_BOX[1], 0.0, 0.5 * PICK_BOX[2] - 0.010])
    grasp = pose_matrix(r_palm, t_obj[:3, 3] - r_palm @ c)
    # above the box (fingertips 4 cm over its top) and 2 cm back from the face: the
    # approach comes down beside the face with the thumb reaching over the top
    pre = _translate(grasp, np.array([0.0, 0.0, 0.20]) - 0.02 * box_y)
    lift = _translate(grasp, (0.0, 0.0, PICK_LIFT))
    syn = HandSynergies(
        open=HAND_OPEN,
        pre=_hand([0.0, -0.05, 0.0, 0.0], [1.0, 0.3, 0.5, 0.4]),
        # the thumb's closed posture lies ~2 cm inside the box's far face: the squeeze that
        # makes a PD-driven hand (Kp 3) hold the 514 g box (MuJoCo replays: 0 of 10 lifted
        # with a thumb that closed only onto the face)
        close=_hand([0.0, 0.05, 0.05, 0.05], [0.95, 0.7, 1.4, 0.9]),
    )
    segs = (
        Segment("reach", pre, 2.0, pre=1.0, close=0.0, waypoint_noise=0.01, path_noise=0.02),
        Segment("approach", grasp, 1.0, pre=1.0, close=0.0, path_noise=0.001),
        Segment("close", grasp, 0.8, pre=1.0, close=1.0, contact=True),
        Segment("lift", lift, 1.2, pre=1.0, close=1.0, contact=True, attached=True),
    )
    return Scene("pick", t_obj, (Box(np.eye(4), PICK_BOX),), (), lift, segs, syn, {"yaw": yaw})


# --------------------------------------------------------------------------------------
# push: the coffee can


PUSH_RADIUS = 0.05
PUSH_HEIGHT = 0.14
#: Height of the palm frame (finger bases) while pushing: the fingertips hang 2 cm above
#: the table and the fingers cover the can's side from 2 to 14 cm.
PUSH_PALM_Z = 0.17
#: How far behind the can (m, finger faces to can) the hand comes down before touching it.
PUSH_BEHIND = 0.04


#: Distance (m) from the shoulder (the iiwa's joint 2, 0.34 m above the base) to the wrist
#: centre that every palm waypoint of the push keeps. With two 0.4 m links the elbow then
#: bends between 36 and 110 deg: nearer, it would fold past its 120 deg limit (less the
#: margin; the expert rejects the few near misses), farther, the arm would be nearly
#: straight (a singularity). 0.46 is the largest bound that leaves every can position of
#: the range a reachable target.
PUSH_REACH = (0.46, 0.76)
_SHOULDER = np.array([0.0, 0.0, 0.34])
#: The wrist centre in the palm frame of the bundled robot (joint 6's axis).
_WRIST_IN_PALM = np.array([-0.061, 0.0, -0.226])


def _wrist_distance(palm: np.ndarray) -> float:
    """Shoulder-to-wrist distance (m) when the palm is at `palm` (4, 4)."""
    return float(np.linalg.norm(palm[:3, :3] @ _WRIST_IN_PALM + palm[:3, 3] - _SHOULDER))


def _push(rng: np.random.Generator, split: str, index: int, count: int) -> Scene:
    """Fingers down, palm facing the push direction u: go over the can to its far side (the
    side away from the target), down behind it, touch it with the fingers, push it to the
    target.

    The target lies 0.15-0.25 m from the can, in a direction within +-60 deg of "towards
    the robot", so the side to touch is the one away from the robot and the hand has to get
    round (over) the can; distance and direction are drawn again until every palm waypoint
    is within `PUSH_REACH` (for the few cans so near the robot that no such target is, the
    cone widens to +-90 deg, then to any direction).
    """
    x, y = rng.uniform(0.45, 0.65), rng.uniform(-0.15, 0.15)
    t_obj = pose_matrix(np.eye(3), (x, y, 0.5 * PUSH_HEIGHT))
    for attempt in range(900):
        # the cone of directions widens for the few cans near the robot that cannot be
        # pushed towards it within reach
        cone = (60.0, 90.0, 180.0)[attempt // 300]
        dist = rng.uniform(0.15, 0.25)
        ang = math.pi + math.radians(rng.uniform(-cone, cone))
        u = np.array([math.cos(ang), math.sin(ang), 0.0])
        r_palm = frame_from_axes(u, (0.0, 0.0, -1.0))  # palm normal u, fingers down
        # fingers' front faces (x = +0.0098 in the palm frame) touch the can's far side
        contact = pose_matrix(r_palm, np.array([x, y, PUSH_PALM_Z]) - (PUSH_RADIUS + 0.0098) * u)
        behind = _translate(contact, -PUSH_BEHIND * u)
        above = _translate(behind, (0.0, 0.0, 0.15))
        target = _translate(contact, dist * u)
        lo, hi = PUSH_REACH
        if all(lo <= _wrist_distance(t) <= hi for t in (above, behind, contact, target)):
            break
    else:  # pragma: no cover - every can position of the range has feasible directions
        raise RuntimeError(f"push: no reachable target for a can at ({x:.3f}, {y:.3f})")
    tx, ty = x + dist * u[0], y + dist * u[1]
    flat = _hand([0.0, 0.0, 0.0, 0.0], [0.4, 0.1, 0.1, 0.1])
    syn = HandSynergies(open=HAND_OPEN, pre=flat, close=flat)
    segs = (
        Segment("over", above, 1.8, pre=1.0, close=0.0, waypoint_noise=0.01, path_noise=0.02),
        Segment("down", behind, 0.9, pre=1.0, close=0.0, path_noise=0.003),
        Segment("touch", contact, 0.6, pre=1.0, close=0.0, contact=True),
        Segment("push", target, 1.5, pre=1.0, close=0.0, contact=True, attached=True),
    )
    info = {"target_x": tx, "target_y": ty, "distance": dist, "direction": ang}
    return Scene(
        "push", t_obj, (Cylinder(np.eye(4), PUSH_RADIUS, PUSH_HEIGHT),), (), target, segs, syn, info
    )


# --------------------------------------------------------------------------------------
# tray: the toolbox's top tray


#: The toolbox body (a static obstacle) and the tray that sits on it; the tray's frame is at
#: the centre of its bottom face, its x along the handle.
TOOLBOX_XY = (0.62, -0.18)
TOOLBOX_SIZE = (0.36, 0.20, 0.08)
TRAY_SIZE = (0.36, 0.20, 0.06)
HANDLE_RADIUS = 0.012
HANDLE_LENGTH = 0.20
HANDLE_Z = 0.19  # handle axis above the tray's bottom face (0.13 above its rim)
TRAY_LIFT = 0.12
#: Where the tray is put down: on the table, left of the toolbox, same yaw.
TRAY_TARGET_XY = (0.45, 0.25)
#: Rotation of the hand about the handle: fingers pitched down by this angle from horizontal
#: (a hook grasp is free to turn about a round handle; pitching keeps the wrist high).
TRAY_HAND_PITCH = math.radians(60.0)
TRAY_TRAIN_YAWS = (0.0, 120.0)
TRAY_TEST_YAWS = (-10.0, 130.0, 0.0, 20.0, 40.0, 60.0, 80.0, 100.0, 120.0)


def tray_shapes() -> tuple[Primitive, ...]:
    """The tray in its own frame: the tray body, two handle posts, the round handle."""
    z_top = TRAY_SIZE[2]
    post_h = HANDLE_Z - z_top
    half = 0.5 * HANDLE_LENGTH
    return (
        Box(pose_matrix(None, (0, 0, 0.5 * z_top)), TRAY_SIZE),
        Box(pose_matrix(None, (-half, 0, z_top + 0.5 * post_h)), (0.02, 0.02, post_h)),
        Box(pose_matrix(None, (half, 0, z_top + 0.5 * post_h)), (0.02, 0.02, post_h)),
        Capsule(
            pose_matrix(frame_from_axes((0, 0, 1), (1, 0, 0)), (0, 0, HANDLE_Z)),
            HANDLE_RADIUS,
            HANDLE_LENGTH - 0.04,
        ),
    )


def _toolbox(t_tray: np.ndarray) -> Box:
    """The toolbox body under a tray standing on it (the tray's frame is on its top face)."""
    return Box(t_tray @ pose_matrix(None, (0.0, 0.0, -0.5 * TOOLBOX_SIZE[2])), TOOLBOX_SIZE)


def _tray(rng: np.random.Generator, split: str, index: int, count: int) -> Scene:
    """Hook grasp on the round handle (the palm just above it, the fingers hanging down over
    its far side and curling under it), lift, carry to the target spot, put the tray down on
    the table, let go.

    Training yaws are stratified over [0, 120] deg (one draw per equal sub-interval, so six
    demonstrations cover the range like the paper's); test yaws cycle through
    `TRAY_TEST_YAWS`, which starts with the two outside the training range (-10, 130).
    """
    if split == "test":
        yaw_deg = TRAY_TEST_YAWS[index % len(TRAY_TEST_YAWS)]
    else:
        lo, hi = TRAY_TRAIN_YAWS
        yaw_deg = lo + (hi - lo) * (index + rng.uniform()) / max(count, 1)
    yaw = math.radians(yaw_deg)
    r_tray = rot_z(yaw)
    base_z = TOOLBOX_SIZE[2]
    t_obj = pose_matrix(r_tray, (TOOLBOX_XY[0], TOOLBOX_XY[1], base_z))
    toolbox = _toolbox(t_obj)
    h = r_tray[:, 0]
    # palm normal: straight down turned about the handle by the pitch; the fingers then
    # point across the handle and down
    up = np.array([0.0, 0.0, 1.0])
    side = np.cross(h, up)  # horizontal, across the handle, away from the robot at yaw 90
    cb, sb = math.cos(TRAY_HAND_PITCH), math.sin(TRAY_HAND_PITCH)
    normal = -sb * side - cb * up
    r_palm = frame_from_axes(normal, cb * side - sb * up)  # thumb side (+y) along the handle
    # handle axis in the palm frame: in front of the palm surface by the gap, under the
    # proximal finger links
    c = np.array([0.011 + HANDLE_RADIUS + 0.007, 0.0, 0.045])

    def palm_for(t_tray: np.ndarray) -> np.ndarray:
        handle = t_tray[:3, :3] @ np.array([0.0, 0.0, HANDLE_Z]) + t_tray[:3, 3]
        return pose_matrix(r_palm, handle - r_palm @ c)

    grasp = palm_for(t_obj)
    pre = _translate(grasp, -0.06 * normal + np.array([0.0, 0.0, 0.22]))
    lift = _translate(grasp, (0.0, 0.0, TRAY_LIFT))
    t_place = pose_matrix(r_tray, (TRAY_TARGET_XY[0], TRAY_TARGET_XY[1], 0.002))
    place = palm_for(t_place)
    carry = _translate(place, (0.0, 0.0, lift[2, 3] - place[2, 3]))
    syn = HandSynergies(
        open=HAND_OPEN,
        pre=_hand([0.0, 0.05, 0.1, 0.1], [0.45, 0.2, 0.15, 0.15]),
        close=_hand([0.0, 0.5, 1.2, 1.0], [1.0, 0.5, 0.5, 0.5]),
    )
    segs = (
        Segment("reach", pre, 1.4, pre=1.0, close=0.0, waypoint_noise=0.01, path_noise=0.02),
        Segment("approach", grasp, 0.7, pre=1.0, close=0.0, path_noise=0.002),
        Segment("close", grasp, 0.5, pre=1.0, close=1.0, contact=True),
        Segment("lift", lift, 0.6, pre=1.0, close=1.0, contact=True, attached=True),
        Segment(
            "carry", carry, 1.6, pre=1.0, close=1.0, contact=True, attached=True, path_noise=0.01
        ),
        Segment("lower", place, 0.7, pre=1.0, close=1.0, contact=True, attached=True),
        Segment("release", place, 0.6, pre=1.0, close=0.0, contact=True),
    )
    info = {"yaw": yaw, "target_x": TRAY_TARGET_XY[0], "target_y": TRAY_TARGET_XY[1]}
    return Scene("tray", t_obj, tray_shapes(), (toolbox,), place, segs, syn, info)


_MAKERS: dict[str, Callable[[np.random.Generator, str, int, int], Scene]] = {
    "pick": _pick,
    "push": _push,
    "tray": _tray,
}


def scene_geometry(task: str, object_pose: np.ndarray) -> tuple[list[Primitive], list[Primitive]]:
    """The object's shapes and the obstacles, in world, for an object at `object_pose`.

    For plots of stored demonstrations (a file holds the object's pose, not the scene);
    an unknown task gives nothing to draw.
    """
    if task == "pick":
        return [Box(object_pose, PICK_BOX)], []
    if task == "push":
        return [Cylinder(object_pose, PUSH_RADIUS, PUSH_HEIGHT)], []
    if task == "tray":
        return [s.local(object_pose) for s in tray_shapes()], [_toolbox(object_pose)]
    return [], []


def make_scene(
    task: str, rng: np.random.Generator, split: str = "train", index: int = 0, count: int = 1
) -> Scene:
    """Sample a scene of `task` ("pick", "push" or "tray").

    `split`, `index` and `count` only matter for the tray, whose yaws are stratified over
    the training set and fixed for the test set; the other tasks draw everything from `rng`.
    """
    if task not in _MAKERS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    return _MAKERS[task](rng, split, index, count)
