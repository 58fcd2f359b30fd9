"""Robot profiles: everything the product needs to know about a robot beyond its URDF.

A profile is one small TOML file (the bundled one: `ngf_rt/data/kuka_allegro.toml`):

```toml
name = "panda"                      # what data sets and messages call the robot
urdf = "panda.urdf"                 # relative to this file
palm_frame = "panda_hand"           # the task space's palm (NGF / RMP: its position)
hand_joints = ["panda_finger_joint1"]   # may be empty: an arm alone
fk_frames = ["panda_hand", "panda_leftfinger", "panda_rightfinger"]  # loss and Delta
k = 1                               # hand eigen-synergies, <= len(hand_joints)
home = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.02]   # inside the limits

[drive]                             # optional; default: Robot.default_drive()
armature = 0.1                      # a number for every joint, or one per joint
damping = [1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.1]
friction = 0.0

[gains]                             # optional; default: the controller's
kp = [...]
kd = [...]
```

`load_profile(path)` parses and validates it (frames and joints exist, `home` within the limits,
gains and drive finite and positive where they must be, k in range) with errors that name the
file and the key; `default_profile()` is the bundled kuka_allegro. The same object is what the
commands (`--robot PROFILE`), the trainer's robot settings, `Controller` (`profile.controller`)
and the MuJoCo scene (`profile.drive`) take. Torch-free.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import ngf_rt

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.9 / 3.10
    import tomli as tomllib

__all__ = [
    "ExpertSettings",
    "ProfileError",
    "RobotProfile",
    "default_profile",
    "hand_root_link",
    "starter_profile",
    "load_profile",
    "resolve_profile",
]

_KEYS = {
    "name",
    "urdf",
    "palm_frame",
    "hand_joints",
    "fk_frames",
    "k",
    "home",
    "drive",
    "gains",
    "hand_root",
    "expert",
}
#: `ngf_rt.demos.scenes.TASKS` (stated here: the demos import this module, not the reverse)
_TASKS = ("pick", "push", "tray")
_POSTURE_KEYS = ("open", "preshape", "closed")
_EXPERT_TASK_KEYS = (*_POSTURE_KEYS, "palm_offset", "palm_rpy")
_EXPERT_KEYS = ("collision_urdf", "fingers", *_EXPERT_TASK_KEYS)
_DRIVE_KEYS = ("armature", "damping", "friction")
_GAIN_KEYS = ("kp", "kd", "brake")
#: The controller's braking loop is a sampled velocity loop: stable while
#: brake_gain * period / inertia < 2 (docs/controller.md); the profile is checked against it.
_BRAKE_STABILITY = 2.0


class ProfileError(ValueError):
    """A profile that cannot be used; the message names the file and the key."""


@dataclass(frozen=True)
class ExpertSettings:
    """What the synthetic expert (`ngf demos generate`) needs beyond the URDF: the profile's
    optional `[expert]` table, with per-task overrides in `[expert.pick]` etc.

    `collision_urdf`: the URDF whose `<collision>` primitives the expert checks (default the
    profile's; a URDF of the same kinematics with sphere / capsule / box / cylinder geometry
    where the profile's has meshes). `fingers`: how many consecutive hand joints
    each finger has (each finger's closing amplitude varies on its own). `postures[task]`:
    the hand's open / preshape / closed postures (hand joints, in `hand_joints` order; the
    hand starts at `home`, and moves by preshape - open, then by closed - preshape; open
    defaults to home's hand joints), key "" for every task; none where the profile gives
    none. `palm_offset[task]`: the robot's
    palm frame in the plan's palm frame (4, 4), key "" for every task: the task plans are
    poses of a palm whose +z points along the fingers and whose +x is the palm normal (see
    `ngf_rt.demos.scenes`), and this maps them onto another hand's frame.
    """

    collision_urdf: Path
    fingers: tuple[int, ...]
    postures: dict[str, dict[str, np.ndarray]]
    palm_offset: dict[str, np.ndarray]

    def hand_postures(self, task: str) -> dict[str, np.ndarray] | None:
        """The task's open / preshape / closed postures, or None if the profile gives none."""
        return self.postures.get(task, self.postures.get(""))

    def palm_offset_for(self, task: str) -> np.ndarray:
        """The robot's palm frame in the plan's palm frame for `task` (4, 4)."""
        return self.palm_offset.get(task, self.palm_offset.get("", np.eye(4)))


@dataclass(frozen=True)
class RobotProfile:
    """A validated robot profile (see the module docs). Arrays are in the URDF's joint order."""

    name: str
    path: Path | None  # the TOML file (None: built in code)
    urdf: Path
    palm_frame: str
    hand_joints: tuple[str, ...]
    fk_frames: tuple[str, ...]
    k: int
    home: np.ndarray
    drive: dict[str, np.ndarray]
    kp: np.ndarray | None = None
    kd: np.ndarray | None = None
    brake_gain: np.ndarray | None = None
    hand_root: str = ""  # the link whose subtree is the hand (`hand_root_link` by default)
    expert: ExpertSettings | None = None
    robot_cache: list[ngf_rt.Robot] = field(default_factory=list, repr=False, compare=False)

    @property
    def robot(self) -> ngf_rt.Robot:
        """The profile's `ngf_rt.Robot` (loaded once)."""
        if not self.robot_cache:
            self.robot_cache.append(ngf_rt.Robot(self.urdf))
        return self.robot_cache[0]

    @property
    def urdf_sha256(self) -> str:
        """The digest data sets and policy files record."""
        return self.robot.urdf_sha256

    def controller(self, policy: ngf_rt.Policy | None, **settings: Any) -> ngf_rt.Controller:
        """`ngf_rt.Controller(policy, profile)`: the profile's robot and gains (settings
        override)."""
        return ngf_rt.Controller(policy, self, **settings)

    def train_settings(self) -> dict[str, Any]:
        """The `TrainConfig` fields that come from the robot: hand joints, palm frame, loss
        frames and the number of hand synergies."""
        return {
            "hand_joints": list(self.hand_joints),
            "palm_frame": self.palm_frame,
            "fk_frames": list(self.fk_frames),
            "k": self.k,
        }

    def describe(self) -> str:
        """A few lines for `ngf robot info`."""
        return "\n".join(
            [
                f"profile {self.name} ({self.path or 'built in'})",
                f"  urdf {self.urdf}",
                f"  palm frame {self.palm_frame}; hand joints {len(self.hand_joints)} "
                f"(k = {self.k}); loss frames {', '.join(self.fk_frames)}",
                f"  drive armature {_short(self.drive['armature'])}, damping "
                f"{_short(self.drive['damping'])}, friction {_short(self.drive['friction'])}",
                f"  gains kp {_short(self.kp)}, kd {_short(self.kd)}, brake "
                f"{_short(self.brake_gain) if self.brake_gain is not None else 'by the kd rule'}",
                f"  hand root {self.hand_root}",
                *([self._describe_expert()] if self.expert is not None else []),
            ]
        )

    def _describe_expert(self) -> str:
        ex = self.expert
        assert ex is not None
        tasks = sorted(t or "every task" for t in ex.postures)
        own = (
            "hand postures for " + ", ".join(tasks)
            if tasks
            else "no hand postures (the bundled Allegro: the scenes' own)"
        )
        col = "" if ex.collision_urdf == self.urdf else f", collisions from {ex.collision_urdf}"
        return f"  expert: {own}; fingers {list(ex.fingers)}{col}"


def _short(v: np.ndarray | None) -> str:
    if v is None:
        return "controller defaults"
    u = np.unique(v)
    return f"{u[0]:g}" if len(u) == 1 else "[" + ", ".join(f"{x:g}" for x in v) + "]"


def _fail(where: str, key: str, msg: str) -> ProfileError:
    return ProfileError(f"{where}: {key}: {msg}")


def _names(doc: Mapping[str, Any], key: str, where: str, *, required: bool = True) -> list[str]:
    if key not in doc:
        if required:
            raise _fail(where, key, "missing")
        return []
    v = doc[key]
    if not isinstance(v, list) or not all(isinstance(x, str) and x for x in v):
        raise _fail(where, key, "must be a list of names")
    if len(set(v)) != len(v):
        raise _fail(where, key, "names repeat")
    return list(v)


def _per_joint(v: Any, n: int, where: str, key: str, *, positive: bool) -> np.ndarray:
    """A number for every joint or a list of n numbers; finite, >= 0 (> 0 if `positive`)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, list)):
        raise _fail(where, key, f"must be a number or a list of {n} numbers")
    if isinstance(v, list):
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise _fail(where, key, f"must be a number or a list of {n} numbers")
        if len(v) != n:
            raise _fail(where, key, f"has {len(v)} values for {n} joints")
        a = np.asarray(v, dtype=np.float64)
    else:
        a = np.full(n, float(v))
    bad = ~np.isfinite(a) | ((a <= 0) if positive else (a < 0))
    if bad.any():
        i = int(np.argmax(bad))
        bound = "> 0" if positive else ">= 0"
        raise _fail(where, key, f"value {float(a[i])!r} of joint {i} must be {bound}")
    return a


def profile_from_dict(doc: Mapping[str, Any], *, base: Path | None, where: str) -> RobotProfile:
    """Validate a parsed profile (`base`: the folder `urdf` is relative to)."""
    unknown = sorted(set(doc) - _KEYS)
    if unknown:
        raise ProfileError(f"{where}: unknown keys {unknown}; known: {sorted(_KEYS)}")
    name = doc.get("name")
    if not isinstance(name, str) or not name:
        raise _fail(where, "name", "missing or not a non-empty string")
    urdf_v = doc.get("urdf")
    if not isinstance(urdf_v, str) or not urdf_v:
        raise _fail(where, "urdf", "missing or not a path")
    urdf = Path(urdf_v)
    if not urdf.is_absolute() and base is not None:
        urdf = base / urdf
    if not urdf.is_file():
        raise _fail(where, "urdf", f"no such file {urdf}")
    try:
        robot = ngf_rt.Robot(urdf)
    except (OSError, ValueError) as e:
        raise _fail(where, "urdf", f"{urdf} does not load: {e}") from e
    n, joints, frames = robot.dof, list(robot.joint_names), list(robot.frame_names)
    palm = doc.get("palm_frame")
    if not isinstance(palm, str) or palm not in frames:
        raise _fail(where, "palm_frame", f"{palm!r} is not a frame of the URDF (frames: {frames})")
    hand = _names(doc, "hand_joints", where)
    missing = [j for j in hand if j not in joints]
    if missing:
        raise _fail(where, "hand_joints", f"not joints of the URDF: {missing} (joints: {joints})")
    fk = _names(doc, "fk_frames", where)
    if not fk:
        raise _fail(where, "fk_frames", "needs at least one frame")
    missing = [f for f in fk if f not in frames]
    if missing:
        raise _fail(where, "fk_frames", f"not frames of the URDF: {missing}")
    k = doc.get("k", min(5, len(hand)))
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= len(hand):
        raise _fail(
            where, "k", f"must be an integer in 0..{len(hand)} (the hand joints), got {k!r}"
        )
    if hand and k == 0:
        raise _fail(where, "k", "a robot with hand joints needs k >= 1")
    home_v = doc.get("home")
    if not isinstance(home_v, list) or len(home_v) != n:
        raise _fail(where, "home", f"must be a list of {n} joint positions")
    if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in home_v):
        raise _fail(where, "home", "must be numbers")
    home = np.asarray(home_v, dtype=np.float64)
    lim = np.asarray(robot.position_limits)
    out = (home < lim[:, 0]) | (home > lim[:, 1]) | ~np.isfinite(home)
    if out.any():
        i = int(np.argmax(out))
        raise _fail(
            where,
            "home",
            f"{joints[i]} = {home[i]:g} is outside its limits [{lim[i, 0]:g}, {lim[i, 1]:g}]",
        )
    drive = {k2: np.asarray(v, dtype=np.float64) for k2, v in robot.default_drive().items()}
    drive_doc = doc.get("drive", {})
    if not isinstance(drive_doc, dict):
        raise _fail(where, "drive", "must be a table")
    for key, v in drive_doc.items():
        if key not in _DRIVE_KEYS:
            raise _fail(where, f"drive.{key}", f"unknown; known: {list(_DRIVE_KEYS)}")
        drive[key] = _per_joint(v, n, where, f"drive.{key}", positive=False)
    gains_doc = doc.get("gains", {})
    if not isinstance(gains_doc, dict):
        raise _fail(where, "gains", "must be a table")
    gains: dict[str, np.ndarray | None] = {"kp": None, "kd": None, "brake": None}
    for key, v in gains_doc.items():
        if key not in _GAIN_KEYS:
            raise _fail(where, f"gains.{key}", f"unknown; known: {list(_GAIN_KEYS)}")
        gains[key] = _per_joint(v, n, where, f"gains.{key}", positive=key == "kp")
    _check_brake(where, robot, home, drive, gains)
    links = list(robot.kinematic_tree()["link_names"])
    hand_root = doc.get("hand_root")
    if hand_root is None:
        try:
            hand_root = hand_root_link(robot, hand, palm)
        except ValueError as e:
            raise _fail(where, "hand_root", str(e)) from None
    elif not isinstance(hand_root, str) or hand_root not in links:
        raise _fail(where, "hand_root", f"{hand_root!r} is not a link of the URDF")
    expert = _expert_settings(doc.get("expert", {}), where, base, urdf, robot, hand, home)
    return RobotProfile(
        name=name,
        path=None,
        urdf=urdf.resolve(),
        palm_frame=palm,
        hand_joints=tuple(hand),
        fk_frames=tuple(fk),
        k=int(k),
        home=home,
        drive=drive,
        kp=gains["kp"],
        kd=gains["kd"],
        brake_gain=gains["brake"],
        hand_root=hand_root,
        expert=expert,
        robot_cache=[robot],
    )


def starter_profile(
    urdf: str | Path,
    output: str | Path,
    *,
    palm_frame: str | None = None,
    hand_joints: Sequence[str] = (),
    name: str | None = None,
) -> str:
    """The text of a first profile for `urdf`, to be written at `output` (`ngf robot init`).

    Defaults, each marked in the text for the user to check: palm frame = the frame with the
    most moving joints above it outside the hand (an arm's tool flange), loss frames = the
    palm and the hand's leaf links, k = min(5, hand joints), home = the middle of every
    joint's limits, a 0.1 kg m^2 armature on every joint (a reflected rotor inertia; the
    generic 0.01 leaves light wrists' brakes unstable) and the controller's default gains.
    The caller validates the result with `load_profile`.
    """
    robot = ngf_rt.Robot(urdf)
    tree = robot.kinematic_tree()
    links, parent, kind = list(tree["link_names"]), tree["parent"], list(tree["kind"])
    joints, coord = list(robot.joint_names), tree["coord"]
    unknown = [j for j in hand_joints if j not in joints]
    if unknown:
        raise ProfileError(f"hand joints {unknown} are not joints of {urdf} (joints: {joints})")
    hand = {joints.index(j) for j in hand_joints}
    children = {k for k in range(len(links)) if parent[k] >= 0}
    has_child = {int(parent[k]) for k in children}
    leaves = [k for k in range(len(links)) if k not in has_child]

    def moving(k: int, *, arm_only: bool) -> int:
        n = 0
        while k >= 0:
            if kind[k] != "fixed" and not (arm_only and coord[k] in hand):
                n += 1
            if arm_only and coord[k] in hand:
                return -1  # below a hand joint: a finger, not the palm
            k = int(parent[k])
        return n

    if palm_frame is None:
        palm_frame = links[max(leaves, key=lambda k: (moving(k, arm_only=True), -k))]
    if palm_frame not in robot.frame_names:
        raise ProfileError(f"palm frame {palm_frame!r} is not a frame of {urdf}")
    fk = [palm_frame] + [links[k] for k in leaves if hand and moving(k, arm_only=True) < 0]
    lim = np.asarray(robot.position_limits)
    home = np.where(np.isfinite(lim).all(axis=1), lim.mean(axis=1), 0.0)
    out_dir = Path(output).resolve().parent
    try:
        rel = Path(urdf).resolve().relative_to(out_dir)
    except ValueError:
        rel = Path(urdf).resolve()

    def lst(v: Sequence[object]) -> str:
        return "[" + ", ".join(json_str(x) for x in v) + "]"

    def json_str(x: object) -> str:
        return f"{x:.6g}" if isinstance(x, float) else f'"{x}"'

    return "\n".join(
        [
            f"# Robot profile for {robot.name} (written by `ngf robot init`; docs/robots.md).",
            "# Check every line marked CHECK before training on it.",
            f'name = "{name or robot.name}"',
            f'urdf = "{rel}"',
            f'palm_frame = "{palm_frame}"   # CHECK: the task space\'s palm (tool flange)',
            f"hand_joints = {lst(list(hand_joints))}",
            f"fk_frames = {lst(fk)}   # CHECK: the frames of the loss and of Delta",
            f"k = {min(5, len(hand_joints))}",
            f"home = {lst([float(x) for x in home])}   # CHECK: mid-limits, not a posture",
            "",
            "[drive]   # CHECK: your motors' reflected inertia and friction",
            "armature = 0.1",
            "damping = 0.5",
            "friction = 0.0",
            "",
            "# [gains]   # the controller's defaults (Kp 100, Kd 10; brake 20 Kd) unless given",
            "# kp = ...",
            "# kd = ...",
            "",
        ]
    )


def _check_brake(
    where: str,
    robot: ngf_rt.Robot,
    home: np.ndarray,
    drive: Mapping[str, np.ndarray],
    gains: Mapping[str, np.ndarray | None],
) -> None:
    """Refuse gains whose braking loop is unstable on the robot: per joint, the smallest
    inertia seen (the mass matrix's diagonal at home and at 16 random postures within the
    limits, plus the drive's armature) against the controller's brake gain and period."""
    names = {"kp": "kp", "kd": "kd", "brake": "brake_gain"}
    settings: dict[str, Any] = {names[k]: v for k, v in gains.items() if v is not None}
    cfg = ngf_rt.Controller(None, robot, **settings).config()
    brake, period = np.asarray(cfg["brake_gain"]), float(cfg["period"])
    n = robot.dof
    lim = np.asarray(robot.position_limits)
    rng = np.random.default_rng(0)
    postures = [home] + [rng.uniform(lim[:, 0], lim[:, 1]) for _ in range(16)]
    inertia = np.full(n, np.inf)
    zero = np.zeros(n)
    for q in postures:
        g = np.asarray(robot.inverse_dynamics(q, zero, zero))
        for j in range(n):
            e = np.zeros(n)
            e[j] = 1.0
            inertia[j] = min(inertia[j], float(robot.inverse_dynamics(q, zero, e)[j] - g[j]))
    inertia = inertia + drive["armature"]
    ratio = brake * period / inertia
    if (ratio >= _BRAKE_STABILITY).any():
        j = int(np.argmax(ratio))
        key = "gains.brake" if gains["brake"] is not None else "gains.kd"
        raise _fail(
            where,
            key,
            f"the controller's brake on {robot.joint_names[j]} (gain {brake[j]:g}) is unstable: "
            f"gain * period / inertia = {ratio[j]:.2g} >= {_BRAKE_STABILITY:g} with its "
            f"inertia {inertia[j]:.3g} (links at their lightest plus drive.armature); lower "
            "gains.brake (default 20 kd) or kd, or state the drive's armature",
        )


def hand_root_link(
    robot: ngf_rt.Robot, hand_joints: Sequence[str], palm_frame: str | None = None
) -> str:
    """The link whose subtree is the hand: the deepest common ancestor of the links that carry
    the hand joints (and their mimic followers): the Allegro's `palm_link`, the Panda's
    `panda_hand`. An arm without hand joints: the link of the last moving joint above
    `palm_frame` (its flange). What may touch the object: in the synthetic expert's
    collision check and in MuJoCo's success tests."""
    tree = robot.kinematic_tree()
    links, parent, kind = list(tree["link_names"]), tree["parent"], list(tree["kind"])
    joints, coord = list(robot.joint_names), tree["coord"]
    unknown = [j for j in hand_joints if j not in joints]
    if unknown:
        raise ValueError(f"hand joints {unknown} are not joints of the robot")
    hand = {joints.index(j) for j in hand_joints}

    def chain(k: int) -> list[int]:  # k, its parent, ..., the root
        out = [k]
        while parent[out[-1]] >= 0:
            out.append(int(parent[out[-1]]))
        return out

    carriers = [int(parent[k]) for k in range(len(links)) if coord[k] in hand and parent[k] >= 0]
    if carriers:
        common = set(chain(carriers[0]))
        for c in carriers[1:]:
            common &= set(chain(c))
        return links[max(common, key=lambda k: len(chain(k)))]  # the deepest
    if palm_frame is None or palm_frame not in links:
        raise ValueError(
            f"no hand joints and palm frame {palm_frame!r} is not a link: give hand_root"
        )
    k = links.index(palm_frame)
    while kind[k] == "fixed" and parent[k] >= 0:
        k = int(parent[k])
    return links[k]


def _transform(where: str, key: str, doc: Mapping[str, Any]) -> np.ndarray:
    """palm_offset (xyz, m) and palm_rpy (rad, URDF convention) -> (4, 4)."""
    t = np.eye(4)
    xyz = doc.get("palm_offset", [0.0, 0.0, 0.0])
    rpy = doc.get("palm_rpy", [0.0, 0.0, 0.0])
    for name, v in (("palm_offset", xyz), ("palm_rpy", rpy)):
        ok = isinstance(v, list) and len(v) == 3
        if not ok or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise _fail(where, f"{key}{name}", "must be a list of 3 numbers")
        if not np.all(np.isfinite(np.asarray(v, dtype=np.float64))):
            raise _fail(where, f"{key}{name}", "must be finite")
    r, p, y = (float(x) for x in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    t[:3, :3] = np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )
    t[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return t


def _postures(
    where: str, key: str, doc: Mapping[str, Any], home_hand: np.ndarray, lim: np.ndarray
) -> dict[str, np.ndarray] | None:
    """preshape and closed (both or neither) and open (default: home's hand joints), each
    one value per hand joint within the limits."""
    if "preshape" not in doc and "closed" not in doc:
        if "open" in doc:
            raise _fail(where, f"{key}open", "given without preshape and closed")
        return None
    for k in ("preshape", "closed"):
        if k not in doc:
            raise _fail(where, f"{key}{k}", "missing (preshape and closed go together)")
    n_hand = len(home_hand)
    out = {"open": home_hand}
    for k in _POSTURE_KEYS:
        if k not in doc:
            continue
        v = doc[k]
        if not isinstance(v, list) or len(v) != n_hand:
            raise _fail(where, f"{key}{k}", f"must be a list of {n_hand} hand joint positions")
        if not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            raise _fail(where, f"{key}{k}", "must be numbers")
        a = np.asarray(v, dtype=np.float64)
        bad = ~np.isfinite(a) | (a < lim[:, 0]) | (a > lim[:, 1])
        if bad.any():
            i = int(np.argmax(bad))
            raise _fail(
                where,
                f"{key}{k}",
                f"hand joint {i} = {a[i]:g} is outside its limits [{lim[i, 0]:g}, {lim[i, 1]:g}]",
            )
        out[k] = a
    return out


def _expert_settings(
    doc: Any,
    where: str,
    base: Path | None,
    urdf: Path,
    robot: ngf_rt.Robot,
    hand: Sequence[str],
    home: np.ndarray,
) -> ExpertSettings:
    """Validate the optional `[expert]` table (see `ExpertSettings`)."""
    if not isinstance(doc, dict):
        raise _fail(where, "expert", "must be a table")
    for key in doc:
        if key not in _EXPERT_KEYS and key not in _TASKS:
            raise _fail(where, f"expert.{key}", f"unknown; known: {[*_EXPERT_KEYS, *_TASKS]}")
    joints = list(robot.joint_names)
    hand_idx = [joints.index(h) for h in hand]
    hand_lim = np.asarray(robot.position_limits)[hand_idx].reshape(len(hand), 2)
    col = doc.get("collision_urdf")
    if col is None:
        col_path = urdf
    else:
        if not isinstance(col, str) or not col:
            raise _fail(where, "expert.collision_urdf", "must be a path")
        col_path = Path(col)
        if not col_path.is_absolute() and base is not None:
            col_path = base / col_path
        if not col_path.is_file():
            raise _fail(where, "expert.collision_urdf", f"no such file {col_path}")
    fingers = doc.get("fingers", [len(hand)] if hand else [])
    if (
        not isinstance(fingers, list)
        or not all(isinstance(x, int) and not isinstance(x, bool) and x > 0 for x in fingers)
        or sum(fingers) != len(hand)
    ):
        raise _fail(
            where,
            "expert.fingers",
            f"must be positive joint counts that add up to the {len(hand)} hand joints",
        )
    postures: dict[str, dict[str, np.ndarray]] = {}
    offsets: dict[str, np.ndarray] = {}
    for task, sub, key in [("", doc, "expert.")] + [
        (t, doc[t], f"expert.{t}.") for t in _TASKS if t in doc
    ]:
        if task:
            if not isinstance(sub, dict):
                raise _fail(where, f"expert.{task}", "must be a table")
            for k in sub:
                if k not in _EXPERT_TASK_KEYS:
                    raise _fail(where, f"{key}{k}", f"unknown; known: {list(_EXPERT_TASK_KEYS)}")
        got = _postures(where, key, sub, home[hand_idx], hand_lim)
        if got is not None:
            postures[task] = got
        if "palm_offset" in sub or "palm_rpy" in sub:
            offsets[task] = _transform(where, key, sub)
    return ExpertSettings(
        collision_urdf=col_path.resolve(),
        fingers=tuple(fingers),
        postures=postures,
        palm_offset=offsets,
    )


def load_profile(path: str | Path) -> RobotProfile:
    """Read and validate a profile file (a `ProfileError` names the problem and the key)."""
    p = Path(path)
    if not p.is_file():
        raise ProfileError(f"{p}: no such profile file")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise ProfileError(f"{p}: not a TOML file: {e}") from e
    prof = profile_from_dict(doc, base=p.parent, where=str(p))
    return RobotProfile(**{**prof.__dict__, "path": p.resolve()})


@functools.lru_cache(maxsize=1)
def default_profile() -> RobotProfile:
    """The bundled kuka_allegro profile (the default of every command)."""
    return load_profile(Path(ngf_rt.__file__).parent / "data" / "kuka_allegro.toml")


def resolve_profile(value: str | Path | RobotProfile | None) -> RobotProfile:
    """A profile from a `--robot` value: None (the bundled one), a path, or a profile."""
    if isinstance(value, RobotProfile):
        return value
    if value is None or str(value) == "kuka_allegro":
        return default_profile()
    return load_profile(value)


def check_data_robot(profile: RobotProfile, urdf_sha256: str, robot_name: str | None) -> None:
    """Refuse data recorded for another robot, saying which robot it needs."""
    if urdf_sha256 == profile.urdf_sha256:
        return
    needs = f"robot {robot_name!r}" if robot_name else "another robot"
    raise ProfileError(
        f"the data is for {needs} (URDF sha256 {urdf_sha256[:12]}...), not {profile.name!r} "
        f"({profile.urdf_sha256[:12]}...): pass --robot with that robot's profile"
    )
