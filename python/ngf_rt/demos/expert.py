"""The synthetic expert: turns a scene's plan into a commanded joint trajectory, and checks it.

Why a synthetic expert: the paper's teleoperated demonstrations are not public; what the NGF
needs from them is their *kind*: smooth, at-rest-to-at-rest joint trajectories whose palm path
depends on the object pose, the same path at different speeds, and a hand that moves in a
low-dimensional synergy space. So the expert

1. times the plan's palm waypoints with minimum-jerk profiles (zero velocity and acceleration
   at every waypoint), each segment's duration scaled by a random factor in [0.7, 1.3];
2. perturbs the free-space waypoints and bends each segment's path by a smooth bump that
   vanishes at both ends (so waypoints fixed by the object stay exact);
3. tracks the palm pose by damped-least-squares inverse kinematics on the 7 arm joints,
   warm-started along the path, with a null-space pull toward the demonstration's own start
   posture that is scaled by the path speed (so it never moves the arm while the palm rests);
4. drives the 16 hand joints along two synergies (open -> pre-shape -> close) with the same
   minimum-jerk timing, with small per-demonstration amplitude noise;
5. rejects the demonstration (and the generator resamples it) if it leaves the joint position
   limits (less a margin), exceeds 90 % of a velocity limit, tracks the palm badly, or if
   the robot's collision primitives touch the table, an obstacle, or the object other than
   by the intended contact (the hand, during the plan's contact segments).

All demonstrations of a batch are tracked together (numpy over the batch, one Rust
kinematics call per demonstration per iteration), which is what makes 100 of them take
seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Union

import numpy as np

import ngf_rt
from ngf_rt.demos.collision import RobotSpheres, Table
from ngf_rt.demos.dataset import Demo, DemoSet
from ngf_rt.demos.scenes import (
    FEATURE_NAMES,
    HAND_JOINTS,
    HandSynergies,
    Scene,
    features,
    make_scene,
    pose7,
)
from ngf_rt.profile import RobotProfile, default_profile

__all__ = [
    "DT",
    "HOME_ARM",
    "ExpertConfig",
    "Outcome",
    "demo_seed",
    "demonstrate",
    "generate",
    "minimum_jerk",
    "redemonstrate",
]

#: Control step of the demonstrations (s): 60 Hz.
DT = 1.0 / 60.0

#: Home posture of the arm (rad): elbow up and bent (joint 4 at -1.33), the palm 0.42 m above
#: the table at (0.55, 0), fingers pointing down, the palm facing back and 45 deg to the left;
#: the hand open (`scenes.HAND_OPEN`). Every demonstration starts at rest near it.
#: Why this one: all three tasks work with the fingers down (the wrist then sits above the
#: palm, where the arm has room), and that palm direction lies between the tasks' palm
#: directions (pick: +y +-45 deg, push: -x +-90 deg, tray: 80..220 deg), so no demonstration
#: turns the wrist by more than about 105 deg; no joint is near a limit or a singularity
#: (joints 2, 4 and 6 are far from 0).
HOME_ARM = np.array([0.0, 0.40, 0.0, -1.33, 0.0, 1.41, 0.785])


@dataclass(frozen=True)
class ExpertConfig:
    """Knobs of the expert; the defaults are what `ngf demos generate` uses.

    Pace: a segment lasts at least its palm travel at `mean_speed` (m/s) and its turn at
    `mean_turn_rate` (rad/s), a human pace (minimum jerk peaks at 1.875 times the mean), and
    `duration_jitter` scales it by a random factor in [1 - j, 1 + j].

    Tolerances, and why: `limit_margin` 0.05 rad (3 deg) keeps commanded positions away from
    the hardware stops; `velocity_fraction` 0.9 leaves 10 % velocity headroom for the
    tracking controller; `track_pos`/`track_rot` (3 mm, 0.03 rad) bound how far the IK may
    lag the planned palm path; `final_pos`/`final_rot` (1 mm, 0.01 rad) make the last state
    the task's target; `clearance` 5 mm is the free-space distance to table, obstacles and
    object (above the 3.5 mm that the 1 cm box sampling needs, see `collision`);
    `max_penetration` 2 cm is how far commanded fingers may go into the grasped object
    (commanding past the surface is how a position-controlled hand squeezes).
    """

    dt: float = DT
    mean_speed: float = 0.25
    mean_turn_rate: float = 1.2
    duration_jitter: float = 0.30
    hold_end: float = 0.25
    start_noise_arm: float = 0.03
    start_noise_hand: float = 0.003
    orientation_noise: float = math.radians(3.0)
    pre_amplitude_noise: float = 0.06
    close_amplitude_noise: float = 0.04
    ik_iterations: int = 2
    ik_damping: float = 0.01
    rotation_weight: float = 0.3
    null_gain: float = 0.03
    limit_margin: float = 0.05
    velocity_fraction: float = 0.9
    track_pos: float = 0.003
    track_rot: float = 0.03
    final_pos: float = 0.001
    final_rot: float = 0.01
    clearance: float = 0.005
    max_penetration: float = 0.02
    max_attempts: int = 40


@dataclass
class Outcome:
    """One demonstration attempt: the trajectory and, if rejected, why.

    `segment` (T + 1,) is the index into `scene.segments` of each row of `q` (the final
    rest rows count to the last segment); `metrics` are the worst clearances (m) and palm
    tracking errors (m) the checks saw.
    """

    scene: Scene
    q: np.ndarray
    seed: int
    segment: np.ndarray
    reason: str | None = None
    metrics: dict[str, float] = field(default_factory=dict)
    target_palm: np.ndarray | None = None  # the robot's palm target (default the scene's)

    @property
    def ok(self) -> bool:
        """True when the demonstration passed every check."""
        return self.reason is None

    def features(self) -> np.ndarray:
        """p = [pose7(object), pose7(the robot's palm target)] (14,)."""
        target = self.scene.target_palm if self.target_palm is None else self.target_palm
        return features(self.scene.object_pose, target)


# --------------------------------------------------------------------------------------
# Timing and rotations


def minimum_jerk(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk phase s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and ds/dtau, tau in [0, 1]."""
    t = np.asarray(tau, dtype=np.float64)
    return t**3 * (10 - 15 * t + 6 * t * t), 30 * t * t * (1 - t) ** 2


def _so3_log(r: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices (..., 3, 3)."""
    c = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    th = np.arccos(c)
    v = 0.5 * np.stack(
        [r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1
    )
    s = np.sin(th)
    scale = np.where(s > 1e-9, th / np.where(s > 1e-9, s, 1.0), 1.0)
    out = v * scale[..., None]
    near_pi = th > math.pi - 1e-6
    if np.any(near_pi):  # axis from the symmetric part (the antisymmetric one vanishes)
        for idx in zip(*np.nonzero(near_pi)):
            m = r[idx]
            k = int(np.argmax(np.diag(m)))
            axis = (m[:, k] + np.eye(3)[k]) / math.sqrt(2 * (1 + m[k, k]))
            out[idx] = axis * th[idx]
    return out


def _so3_exp(w: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors (..., 3) (Rodrigues)."""
    th = np.linalg.norm(w, axis=-1)[..., None, None]
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -w[..., 2], w[..., 1], -w[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = w[..., 2], -w[..., 1], w[..., 0]
    small = th < 1e-9
    a = np.where(small, 1.0, np.sin(th) / np.where(small, 1.0, th))
    b = np.where(small, 0.5, (1 - np.cos(th)) / np.where(small, 1.0, th * th))
    return np.eye(3) + a * k + b * (k @ k)


# --------------------------------------------------------------------------------------
# The reference: palm path, synergy activations, null-space weight


@dataclass
class _Reference:
    pos: np.ndarray  # (T, 3) palm position targets for rows 1..T
    rot: np.ndarray  # (T, 3, 3)
    hand: np.ndarray  # (T + 1, n_hand) hand joints, rows 0..T
    null_weight: np.ndarray  # (T,)
    segment: np.ndarray  # (T + 1,) segment index of each row


def _reference(
    scene: Scene,
    start: np.ndarray,
    hand0: np.ndarray,
    hand: _Hand,
    rng: np.random.Generator,
    cfg: ExpertConfig,
) -> _Reference:
    """Timed palm targets and hand joints for one demonstration (see the module doc)."""
    syn = hand.synergies(scene)
    d_pre = (syn.pre - syn.open) * (1 + cfg.pre_amplitude_noise * rng.standard_normal())
    finger_amp = 1 + cfg.close_amplitude_noise * rng.standard_normal(len(hand.fingers))
    d_close = (syn.close - syn.pre) * np.repeat(finger_amp, hand.fingers)
    pos, rot, pre_a, close_a, w, seg_idx = [], [], [], [], [], []
    pa, ra = start[:3, 3], start[:3, :3]
    a_pre, a_close = 0.0, 0.0
    for k, seg in enumerate(scene.segments):
        palm = hand.palm(seg.palm)
        pb, rb = palm[:3, 3].copy(), palm[:3, :3]
        if seg.waypoint_noise > 0:
            pb = pb + seg.waypoint_noise * rng.standard_normal(3)
            rb = _so3_exp(cfg.orientation_noise * rng.standard_normal(3)) @ rb
        nominal = max(
            seg.duration,
            float(np.linalg.norm(pb - pa)) / cfg.mean_speed,
            float(np.linalg.norm(_so3_log(ra.T @ rb))) / cfg.mean_turn_rate,
        )
        dur = nominal * rng.uniform(1 - cfg.duration_jitter, 1 + cfg.duration_jitter)
        n = max(2, round(dur / cfg.dt))
        s, ds = minimum_jerk(np.arange(1, n + 1) / n)
        bump = seg.path_noise * rng.standard_normal(3)
        pos.append(pa + s[:, None] * (pb - pa) + np.sin(np.pi * s)[:, None] * bump)
        rot.append(ra @ _so3_exp(s[:, None] * _so3_log(ra.T @ rb)))
        pre_a.append(a_pre + s * (seg.pre - a_pre))
        close_a.append(a_close + s * (seg.close - a_close))
        w.append(ds / 1.875)
        seg_idx.append(np.full(n, k))
        pa, ra, a_pre, a_close = pb, rb, seg.pre, seg.close
    n_hold = max(1, round(cfg.hold_end / cfg.dt))
    pos.append(np.repeat(pa[None], n_hold, 0))
    rot.append(np.repeat(ra[None], n_hold, 0))
    pre_a.append(np.full(n_hold, a_pre))
    close_a.append(np.full(n_hold, a_close))
    w.append(np.zeros(n_hold))
    seg_idx.append(np.full(n_hold, len(scene.segments) - 1))
    a1 = np.concatenate([[0.0], *pre_a])
    a2 = np.concatenate([[0.0], *close_a])
    return _Reference(
        pos=np.concatenate(pos),
        rot=np.concatenate(rot),
        hand=hand0 + a1[:, None] * d_pre + a2[:, None] * d_close,
        null_weight=np.concatenate(w),
        segment=np.concatenate([[0], *seg_idx]),
    )


# --------------------------------------------------------------------------------------
# Inverse kinematics, batched over demonstrations


def _palm_batch(
    robot: ngf_rt.Robot, q: np.ndarray, frame: str, arm: _Index
) -> tuple[np.ndarray, np.ndarray]:
    """Palm poses (B, 4, 4) and arm Jacobians (B, 6, n_arm) for postures q (B, n)."""
    b = len(q)
    pose = np.empty((b, 4, 4))
    jac = np.empty((b, 6, q[0, arm].size))
    names = [frame]
    for i in range(b):
        out = robot.frames(q[i], names)
        pose[i] = out["pose"][0]
        jac[i] = out["jacobian"][0][:, arm]
    return pose, jac


def _pose_error(pos: np.ndarray, rot: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """(B, 6): target position minus the palm's, and the rotation taking the palm's to the
    target's (axis-angle, world frame)."""
    return np.concatenate(
        [pos - pose[:, :3, 3], _so3_log(rot @ np.swapaxes(pose[:, :3, :3], 1, 2))], axis=1
    )


def _dls_step(
    jac: np.ndarray, e: np.ndarray, wvec: np.ndarray, damp: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One weighted damped-least-squares step `dq = Jw^T (Jw Jw^T + damp)^-1 (w e)`, with
    the weighted Jacobian and the matrix (for a null-space projection with the same one)."""
    jw = jac * wvec[None, :, None]
    a = jw @ np.swapaxes(jw, 1, 2) + damp
    dq = np.einsum("bji,bj->bi", jw, np.linalg.solve(a, (e * wvec)[..., None])[..., 0])
    return dq, jw, a


def _track(
    robot: ngf_rt.Robot,
    refs: Sequence[_Reference],
    q0: np.ndarray,
    cfg: ExpertConfig,
    lower: np.ndarray,
    upper: np.ndarray,
    frame: str,
    arm: _Index,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Damped least squares on the palm pose for every demonstration at once (`arm`: the
    indices of the joints it moves).

    Returns the arm joints (B, Tmax + 1, n_arm) and the palm position / rotation errors
    (B, Tmax + 1) of each row against its target (row 0: against the start pose, i.e. 0).
    """
    bsz = len(refs)
    tmax = max(len(r.pos) for r in refs)
    pos = np.empty((bsz, tmax, 3))
    rot = np.empty((bsz, tmax, 3, 3))
    wn = np.zeros((bsz, tmax))
    for i, r in enumerate(refs):
        n = len(r.pos)
        pos[i, :n], rot[i, :n], wn[i, :n] = r.pos, r.rot, r.null_weight
        pos[i, n:], rot[i, n:] = r.pos[-1], r.rot[-1]
    q_full = q0.copy()
    attractor = q0[:, arm]
    out = np.empty((bsz, tmax + 1, attractor.shape[1]))
    out[:, 0] = q0[:, arm]
    err_p = np.zeros((bsz, tmax + 1))
    err_r = np.zeros((bsz, tmax + 1))
    wvec = np.array([1.0, 1.0, 1.0, cfg.rotation_weight, cfg.rotation_weight, cfg.rotation_weight])
    damp = cfg.ik_damping**2 * np.eye(6)
    for t in range(tmax):
        for it in range(cfg.ik_iterations):
            pose, jac = _palm_batch(robot, q_full, frame, arm)
            if it == 0 and t > 0:
                err_p[:, t] = np.linalg.norm(pos[:, t - 1] - pose[:, :3, 3], axis=-1)
                err_r[:, t] = np.linalg.norm(
                    _so3_log(rot[:, t - 1] @ np.swapaxes(pose[:, :3, :3], 1, 2)), axis=-1
                )
            dq, jw, a = _dls_step(jac, _pose_error(pos[:, t], rot[:, t], pose), wvec, damp)
            if it == 0:
                z = cfg.null_gain * wn[:, t, None] * (attractor - q_full[:, arm])
                jz = np.einsum("bij,bj->bi", jw, z)
                proj = np.einsum("bji,bj->bi", jw, np.linalg.solve(a, jz[..., None])[..., 0])
                dq += z - proj
            q_full[:, arm] = np.clip(q_full[:, arm] + dq, lower, upper)
        out[:, t + 1] = q_full[:, arm]
    pose, _ = _palm_batch(robot, q_full, frame, arm)
    err_p[:, tmax] = np.linalg.norm(pos[:, -1] - pose[:, :3, 3], axis=-1)
    err_r[:, tmax] = np.linalg.norm(
        _so3_log(rot[:, -1] @ np.swapaxes(pose[:, :3, :3], 1, 2)), axis=-1
    )
    return out, err_p, err_r


# --------------------------------------------------------------------------------------
# Checks


def _object_poses(scene: Scene, palm: np.ndarray, segment: np.ndarray) -> np.ndarray:
    """(T + 1, 4, 4) object pose per row: fixed, or rigidly carried by the palm in the plan's
    attached segments (a grasped box or tray; the pushed can slides with the palm)."""
    out = np.empty((len(palm), 4, 4))
    t_obj = scene.object_pose
    anchor = None
    for t in range(len(palm)):
        if scene.segments[segment[t]].attached and t > 0:
            if anchor is None:
                anchor = np.linalg.inv(palm[t - 1]) @ t_obj
            t_obj = palm[t] @ anchor
        else:
            anchor = None
        out[t] = t_obj
    return out


def _collision_metrics(
    robot: ngf_rt.Robot,
    spheres: RobotSpheres,
    scene: Scene,
    q: np.ndarray,
    segment: np.ndarray,
    palm_frame: str,
    table_exempt: np.ndarray,
) -> dict[str, float]:
    """Worst clearances (m) of the trajectory: table, obstacles, object (free / contact).

    `object_free`: every link, in the plan's free segments; `object_arm` / `object_hand`:
    the arm's and the hand's links in the contact segments (the hand's may be negative: the
    commanded fingers press into what they hold). `carried_object`: the object's surface
    against table and obstacles while it moves with the palm.
    """
    frames = [*spheres.links, palm_frame]
    poses = np.empty((len(q), len(frames), 4, 4))
    for t in range(len(q)):
        poses[t] = robot.frames(q[t], frames)["pose"]
    links, palm = poses[:, :-1], poses[:, -1]
    table = Table()
    m: dict[str, float] = {}
    m["table"] = float(spheres.clearance(links, [table], only=~table_exempt).min())
    if scene.obstacles:
        m["obstacles"] = float(spheres.clearance(links, scene.obstacles).min())
    obj = _object_poses(scene, palm, segment)
    contact = np.array([scene.segments[k].contact for k in segment])
    free = ~contact
    m["object_free"] = math.inf
    if free.any():
        m["object_free"] = float(
            spheres.clearance(links[free], scene.object_shapes, frame=obj[free]).min()
        )
    if contact.any():
        arm = spheres.clearance(
            links[contact], scene.object_shapes, frame=obj[contact], only=~spheres.hand
        )
        m["object_arm"] = float(arm.min())
        # the hand holds the object here: only penetration matters (positive values are
        # lower bounds)
        hand = spheres.clearance(
            links[contact], scene.object_shapes, frame=obj[contact], far=0.0, only=spheres.hand
        )
        m["object_hand"] = float(hand.min())
    attached = np.array([scene.segments[k].attached for k in segment])
    if attached.any():
        surf = np.concatenate([s.surface_points(0.01) for s in scene.object_shapes])
        wp = np.matmul(surf, np.swapaxes(obj[attached, :3, :3], 1, 2)) + obj[attached, None, :3, 3]
        d = table.sdf(wp)
        for s in scene.obstacles:
            d = np.minimum(d, s.sdf(wp))
        m["carried_object"] = float(d.min())
    return m


def _check(
    q: np.ndarray,
    err_p: np.ndarray,
    err_r: np.ndarray,
    lim: np.ndarray,
    vel: np.ndarray,
    coll: dict[str, float],
    cfg: ExpertConfig,
) -> str | None:
    """The first failed check, by name, or None."""
    tol = 1e-9
    margin = _limit_margin(lim, cfg)
    if (q < lim[:, 0] + margin - tol).any() or (q > lim[:, 1] - margin + tol).any():
        return "position limits"
    qd = np.abs(np.diff(q, axis=0)) / cfg.dt
    if (qd > cfg.velocity_fraction * vel).any():
        return "velocity limits"
    if err_p.max() > cfg.track_pos or err_r.max() > cfg.track_rot:
        return "palm tracking"
    if err_p[-1] > cfg.final_pos or err_r[-1] > cfg.final_rot:
        return "final palm pose"
    if coll["table"] < cfg.clearance:
        return "table collision"
    if coll.get("obstacles", math.inf) < cfg.clearance:
        return "obstacle collision"
    if coll["object_free"] < cfg.clearance:
        return "object collision"
    if coll.get("object_arm", math.inf) < cfg.clearance:
        return "arm-object collision"
    if coll.get("object_hand", math.inf) < -cfg.max_penetration:
        return "hand penetrates object"
    if coll.get("carried_object", math.inf) < -0.001:
        return "carried object collision"
    return None


# --------------------------------------------------------------------------------------
# Demonstrations


def demo_seed(seed: int, split: str, index: int, attempt: int) -> int:
    """The seed of one demonstration attempt (a 63-bit integer), from the set's seed.

    Each (split, index, attempt) has its own stream, so a demonstration does not depend on
    the batch it was computed in, nor on how many others were rejected.
    """
    code = {"train": 0, "test": 1}[split]
    state = np.random.SeedSequence([int(seed), code, int(index), int(attempt)]).generate_state(
        1, np.uint64
    )
    return int(state[0] >> np.uint64(1))


#: Joint indices: a slice where they are consecutive (the arm of most robots).
_Index = Union[slice, np.ndarray]


def _index(idx: Sequence[int]) -> _Index:
    """A slice for consecutive indices, else an index array. Why: numpy's batched kernels
    round differently on a strided view than on a gathered copy (by 1e-15), and the
    bundled robot's demonstrations are to stay bit-identical to earlier releases."""
    if idx and list(idx) == list(range(idx[0], idx[-1] + 1)):
        return slice(idx[0], idx[-1] + 1)
    return np.asarray(idx, dtype=np.intp)


@dataclass(frozen=True)
class _Hand:
    """The hand side of one task for one robot: postures, fingers, the palm frame's offset."""

    synergies_of: Callable[[Scene], HandSynergies]
    fingers: tuple[int, ...]
    palm_offset: np.ndarray  # the robot's palm frame in the plan's palm frame (4, 4)

    def synergies(self, scene: Scene) -> HandSynergies:
        return self.synergies_of(scene)

    def palm(self, plan_palm: np.ndarray) -> np.ndarray:
        """A plan's palm pose as a pose of the robot's palm frame."""
        if np.array_equal(self.palm_offset, np.eye(4)):
            return plan_palm
        return plan_palm @ self.palm_offset


class _Context:
    """Robot facts the expert needs (from its profile), computed once."""

    def __init__(self, profile: RobotProfile) -> None:
        self.profile = profile
        self.robot = robot = profile.robot
        self.palm_frame = profile.palm_frame
        names = list(robot.joint_names)
        self.hand_idx = np.array([names.index(j) for j in profile.hand_joints], dtype=np.intp)
        arm = [i for i, j in enumerate(names) if j not in profile.hand_joints]
        if len(arm) < 6:
            raise ValueError(
                f"the expert tracks a palm pose (6 DOF) with the arm's joints: {profile.name!r} "
                f"has {len(arm)} joints outside its hand joints"
            )
        self.n_arm = len(arm)
        self.arm = _index(arm)
        self.home = profile.home
        self.lim = np.asarray(robot.position_limits)
        self.vel = np.asarray(robot.velocity_limits)
        expert = profile.expert
        if expert is None:
            raise ValueError(f"profile {profile.name!r} has no expert settings")
        self.settings = expert
        try:
            self.spheres = RobotSpheres.from_urdf(
                expert.collision_urdf, hand_root=profile.hand_root
            )
        except ValueError as e:
            raise ValueError(
                f"{profile.name}: the expert checks collisions with sphere / capsule / box / "
                f"cylinder primitives and {e}; give the profile's [expert] collision_urdf: a URDF "
                "of the same robot with such primitives"
            ) from None
        if self.spheres.urdf_sha256 != robot.urdf_sha256:
            _check_same_kinematics(robot, ngf_rt.Robot(expert.collision_urdf), self.spheres.links)
        self.table_exempt = self.spheres.base | _fixed_height(robot, self.spheres.links)

    def hand(self, task: str) -> _Hand:
        """The task's hand postures: the profile's, else (the bundled Allegro, whose
        postures are tuned per scene) the scene's own; an arm alone has none."""
        st = self.settings
        given = st.hand_postures(task)
        n_hand = len(self.hand_idx)
        if given is not None:
            syn = HandSynergies(given["open"], given["preshape"], given["closed"])
            of: Callable[[Scene], HandSynergies] = lambda _scene: syn  # noqa: E731
        elif tuple(self.profile.hand_joints) == HAND_JOINTS:
            of = _scene_synergies
        elif n_hand == 0:
            empty = HandSynergies(np.zeros(0), np.zeros(0), np.zeros(0))
            of = lambda _scene: empty  # noqa: E731
        else:
            raise ValueError(
                f"profile {self.profile.name!r} gives no hand postures for {task!r}: add "
                "open, preshape and closed (one value per hand joint) to its [expert] table "
                f"(or to [expert.{task}])"
            )
        return _Hand(of, st.fingers, st.palm_offset_for(task))


def _scene_synergies(scene: Scene) -> HandSynergies:
    return scene.synergies


def _fixed_height(robot: ngf_rt.Robot, links: Sequence[str]) -> np.ndarray:
    """Links whose every point keeps its height whatever the joints do (the base, and a
    first link that turns about the vertical): they stand on the mounting, so the table
    check leaves them out, as it does the base."""
    lim = np.asarray(robot.position_limits)
    rng = np.random.default_rng(0)
    rows = np.stack(
        [
            robot.frames(rng.uniform(lim[:, 0], lim[:, 1]), list(links))["pose"][:, 2, :]
            for _ in range(6)
        ]
    )
    return np.all(np.abs(rows - rows[0]).max(axis=0) < 1e-12, axis=1)


def _check_same_kinematics(robot: ngf_rt.Robot, other: ngf_rt.Robot, links: Sequence[str]) -> None:
    """The collision URDF must move its links exactly as the robot's URDF does."""
    if list(other.joint_names) != list(robot.joint_names):
        raise ValueError(
            "the expert's collision_urdf has other joints than the robot's URDF: "
            f"{list(other.joint_names)} vs {list(robot.joint_names)}"
        )
    missing = [n for n in links if n not in robot.frame_names]
    if missing:
        raise ValueError(f"the expert's collision_urdf has links the robot lacks: {missing}")
    rng = np.random.default_rng(0)
    lim = np.asarray(robot.position_limits)
    for _ in range(4):
        q = rng.uniform(lim[:, 0], lim[:, 1])
        a, b = robot.frames(q, list(links))["pose"], other.frames(q, list(links))["pose"]
        if np.abs(a - b).max() > 1e-9:
            raise ValueError(
                "the expert's collision_urdf does not have the robot's kinematics (its links "
                f"are up to {np.abs(a - b).max():.3g} m away at the same joint positions)"
            )


def _context(robot: ngf_rt.Robot | None, profile: RobotProfile | None) -> _Context:
    """The expert's context for a profile (default: the bundled one); a bare `robot` must be
    the bundled robot (its profile is what says the rest)."""
    if profile is None:
        profile = default_profile()
        if robot is not None and robot.urdf_sha256 != profile.urdf_sha256:
            raise ValueError(
                "the expert needs the robot's profile for any robot but the bundled "
                "kuka_allegro: pass profile=load_profile(...)"
            )
    elif robot is not None and robot.urdf_sha256 != profile.urdf_sha256:
        raise ValueError(f"robot and profile {profile.name!r} disagree (another URDF)")
    return _Context(profile)


def _demonstrate_batch(
    ctx: _Context,
    task: str,
    slots: Sequence[tuple[str, int, int, int]],
    cfg: ExpertConfig,
    noise: Sequence[int | None] | None = None,
) -> list[Outcome]:
    """Attempt one demonstration per (split, index, count, seed) slot.

    `noise[i]`, when given and not None, replaces the slot's stream after the scene and the
    start state are drawn: the same scene from the same start, the expert's timing and noise
    drawn anew (`redemonstrate`).
    """
    hand = ctx.hand(task)
    arm, hand_idx = ctx.arm, ctx.hand_idx
    scenes, refs, q0s = [], [], []
    for i, (split, index, count, seed) in enumerate(slots):
        rng = np.random.default_rng(seed)
        scene = make_scene(task, rng, split, index, count)
        arm0 = ctx.home[arm] + np.clip(
            cfg.start_noise_arm * rng.standard_normal(ctx.n_arm), -0.06, 0.06
        )
        hand0 = ctx.home[hand_idx] + np.clip(
            cfg.start_noise_hand * rng.standard_normal(len(hand_idx)),
            -2 * cfg.start_noise_hand,
            2 * cfg.start_noise_hand,
        )
        if noise is not None and noise[i] is not None:
            rng = np.random.default_rng(noise[i])
        q0 = np.empty(ctx.robot.dof)
        q0[arm], q0[hand_idx] = arm0, hand0
        start = ctx.robot.frame_pose(q0, ctx.palm_frame)
        refs.append(_reference(scene, start, hand0, hand, rng, cfg))
        scenes.append(scene)
        q0s.append(q0)
    margin = _limit_margin(ctx.lim, cfg)
    lower = ctx.lim[arm, 0] + margin[arm]
    upper = ctx.lim[arm, 1] - margin[arm]
    traj, err_p, err_r = _track(
        ctx.robot, refs, np.array(q0s), cfg, lower, upper, ctx.palm_frame, arm
    )
    outcomes = []
    for i, (scene, ref) in enumerate(zip(scenes, refs)):
        n = len(ref.pos) + 1
        q = np.empty((n, ctx.robot.dof))
        q[:, arm], q[:, hand_idx] = traj[i, :n], ref.hand
        coll = _collision_metrics(
            ctx.robot, ctx.spheres, scene, q, ref.segment, ctx.palm_frame, ctx.table_exempt
        )
        reason = _check(q, err_p[i, :n], err_r[i, :n], ctx.lim, ctx.vel, coll, cfg)
        metrics = dict(coll, track_pos=float(err_p[i, :n].max()), final_pos=float(err_p[i, n - 1]))
        target = hand.palm(scene.target_palm)
        outcomes.append(Outcome(scene, q, slots[i][3], ref.segment, reason, metrics, target))
    return outcomes


#: The reach check: how many scenes it samples, and how far (m, rad) the palm may miss a
#: waypoint by static inverse kinematics before the robot counts as not reaching it.
_REACH_SCENES = 8
_REACH_POS, _REACH_ROT = 0.01, 0.1


def _check_reach(ctx: _Context, task: str, cfg: ExpertConfig) -> None:
    """Refuse a task whose object range the robot's palm cannot reach, before generating.

    Static damped-least-squares IK (from home, waypoint after waypoint, within the joint
    limits) on `_REACH_SCENES` scenes drawn from their own stream; if more than half miss a
    waypoint, the expert would only resample without end, so this says so instead.
    """
    hand = ctx.hand(task)
    arm = ctx.arm
    margin = _limit_margin(ctx.lim, cfg)
    lower, upper = ctx.lim[arm, 0] + margin[arm], ctx.lim[arm, 1] - margin[arm]
    scenes = [
        make_scene(task, np.random.default_rng([7, k]), "train", k, _REACH_SCENES)
        for k in range(_REACH_SCENES)
    ]
    q = np.repeat(ctx.home[None], len(scenes), 0)
    wvec = np.array([1.0, 1.0, 1.0, cfg.rotation_weight, cfg.rotation_weight, cfg.rotation_weight])
    damp = cfg.ik_damping**2 * np.eye(6)
    worst = np.zeros((len(scenes), 2))
    worst_seg = [""] * len(scenes)
    for k in range(len(scenes[0].segments)):
        goal = np.stack([hand.palm(sc.segments[k].palm) for sc in scenes])
        for _ in range(60):
            pose, jac = _palm_batch(ctx.robot, q, ctx.palm_frame, arm)
            e = _pose_error(goal[:, :3, 3], goal[:, :3, :3], pose)
            dq, _, _ = _dls_step(jac, e, wvec, damp)
            q[:, arm] = np.clip(q[:, arm] + dq, lower, upper)
        pose, _ = _palm_batch(ctx.robot, q, ctx.palm_frame, arm)
        e = _pose_error(goal[:, :3, 3], goal[:, :3, :3], pose)
        err = np.stack([np.linalg.norm(e[:, :3], axis=1), np.linalg.norm(e[:, 3:], axis=1)], 1)
        for m in np.nonzero((err[:, 0] > _REACH_POS) | (err[:, 1] > _REACH_ROT))[0]:
            worst_seg[m] = worst_seg[m] or scenes[m].segments[k].name  # the first missed
        worst = np.maximum(worst, err)
    missed = (worst[:, 0] > _REACH_POS) | (worst[:, 1] > _REACH_ROT)
    if 2 * missed.sum() > len(scenes):
        i = int(np.argmax(worst[:, 0]))
        obj = scenes[i].object_pose[:3, 3]
        raise ValueError(
            f"{ctx.profile.name} cannot reach the {task} task's object range: in "
            f"{int(missed.sum())} of {len(scenes)} sampled scenes its palm ({ctx.palm_frame}) "
            f"misses a waypoint (worst: {1000 * worst[i, 0]:.0f} mm, {worst[i, 1]:.2f} rad off "
            f"the {worst_seg[i] or scenes[i].segments[-1].name} pose for an object at "
            f"({obj[0]:.2f}, {obj[1]:.2f}, {obj[2]:.2f}) m); the {task} scenes are laid out for "
            "the bundled iiwa7 (ngf_rt.demos.scenes): record demonstrations of this robot and "
            "import them (`ngf demos import --robot`)"
        )


def _detail(ctx: _Context, out: Outcome, cfg: ExpertConfig) -> str:
    """Which joints a rejection for limits is about (for the error message)."""
    names = list(ctx.robot.joint_names)
    if out.reason == "position limits":
        margin = _limit_margin(ctx.lim, cfg)
        lo, hi = ctx.lim[:, 0] + margin, ctx.lim[:, 1] - margin
        bad = ((out.q < lo - 1e-9) | (out.q > hi + 1e-9)).any(axis=0)
        return ": " + ", ".join(
            f"{names[i]} reaches {out.q[:, i].min():.4g}..{out.q[:, i].max():.4g}, allowed "
            f"{lo[i]:.4g}..{hi[i]:.4g}"
            for i in np.nonzero(bad)[0]
        )
    if out.reason == "velocity limits":
        qd = np.abs(np.diff(out.q, axis=0)).max(axis=0) / cfg.dt
        bad = qd > cfg.velocity_fraction * ctx.vel
        return ": " + ", ".join(f"{names[i]} at {qd[i]:.3g}" for i in np.nonzero(bad)[0])
    return ""


def _limit_margin(lim: np.ndarray, cfg: ExpertConfig) -> np.ndarray:
    """Per joint: `cfg.limit_margin`, at most a tenth of the joint's range (a gripper's
    finger travels a few cm)."""
    return np.minimum(cfg.limit_margin, 0.1 * (lim[:, 1] - lim[:, 0]))


def demonstrate(
    task: str,
    seed: int,
    *,
    split: str = "train",
    index: int = 0,
    count: int = 1,
    robot: ngf_rt.Robot | None = None,
    config: ExpertConfig | None = None,
    profile: RobotProfile | None = None,
) -> Outcome:
    """One demonstration attempt of `task` from `seed` (accepted or not: see `Outcome.ok`).

    A stored demonstration is reproduced by passing its `seed` attribute, its split, and
    (for the tray only) its index in the split and the split's size.
    """
    ctx = _context(robot, profile)
    return _demonstrate_batch(
        ctx, task, [(split, index, count, int(seed))], config or ExpertConfig()
    )[0]


def redemonstrate(
    task: str,
    slots: Sequence[tuple[str, int, int, int]],
    noise_seeds: Sequence[int | None],
    *,
    robot: ngf_rt.Robot | None = None,
    config: ExpertConfig | None = None,
    batch_size: int = 32,
    profile: RobotProfile | None = None,
) -> list[Outcome]:
    """The expert again on stored demonstrations' scenes, with other noise: why the noise floor.

    `slots[i]` = (split, index in the split, the split's size, the demonstration's `seed`)
    fixes the scene (object pose, targets, plan) and the start state, drawn first from that
    seed's stream as in `generate`; the rest of the expert's randomness (segment timing,
    waypoint and path noise, hand amplitudes) comes from `noise_seeds[i]`. A None noise seed
    keeps the demonstration's own stream, which reproduces the stored demonstration.
    Outcomes may be rejected (`Outcome.ok`); resampling is the caller's choice.
    """
    if len(slots) != len(noise_seeds):
        raise ValueError("need one noise seed (or None) per slot")
    ctx = _context(robot, profile)
    cfg = config or ExpertConfig()
    out: list[Outcome] = []
    for k in range(0, len(slots), batch_size):
        out += _demonstrate_batch(
            ctx, task, slots[k : k + batch_size], cfg, noise_seeds[k : k + batch_size]
        )
    return out


def generate(
    task: str,
    n_train: int,
    n_test: int,
    seed: int = 0,
    *,
    robot: ngf_rt.Robot | None = None,
    config: ExpertConfig | None = None,
    batch_size: int = 32,
    progress: Callable[[int], None] | None = None,
    profile: RobotProfile | None = None,
) -> DemoSet:
    """Generate a demonstration set: `n_train` + `n_test` accepted demonstrations.

    Rejected attempts are resampled with the next attempt seed of the same slot (see
    `demo_seed`); the counts of rejections by reason are kept in `DemoSet.source`.
    `progress(k)` is called with the number of newly accepted demonstrations. `profile`: the
    robot's profile (default the bundled one; its `[expert]` table says what the expert needs
    of another robot, docs/robots.md); a robot that cannot reach the task's objects is refused
    at once (`ValueError`), a slot rejected `max_attempts` times stops it (`RuntimeError`).
    """
    if n_train < 0 or n_test < 0 or n_train + n_test == 0:
        raise ValueError("need at least one demonstration (n_train + n_test > 0)")
    if seed < 0:
        raise ValueError("seed must be >= 0")
    cfg = config or ExpertConfig()
    ctx = _context(robot, profile)
    robot = ctx.robot
    _check_reach(ctx, task, cfg)
    slots = [("train", i, n_train) for i in range(n_train)] + [
        ("test", i, n_test) for i in range(n_test)
    ]
    attempts = [0] * len(slots)
    accepted: dict[int, Outcome] = {}
    rejected: dict[str, int] = {}
    pending = list(range(len(slots)))
    while pending:
        batch, pending = pending[:batch_size], pending[batch_size:]
        args = [(*slots[j], demo_seed(seed, slots[j][0], slots[j][1], attempts[j])) for j in batch]
        retry = []
        new = 0
        for j, out in zip(batch, _demonstrate_batch(ctx, task, args, cfg)):
            if out.ok:
                accepted[j] = out
                new += 1
            else:
                rejected[out.reason or "?"] = rejected.get(out.reason or "?", 0) + 1
                attempts[j] += 1
                if attempts[j] >= cfg.max_attempts:
                    raise RuntimeError(
                        f"{task}: {slots[j][0]} demonstration {slots[j][1]} rejected "
                        f"{attempts[j]} times (last: {out.reason}{_detail(ctx, out, cfg)}); "
                        f"the task's plan does not fit {ctx.profile.name}"
                    )
                retry.append(j)
        pending = retry + pending
        if progress is not None and new:
            progress(new)
    demos = []
    for j, (split, index, _) in enumerate(slots):
        out = accepted[j]
        demos.append(
            Demo(
                name=f"{split}_{index:03d}",
                q=out.q,
                features=out.features(),
                object_pose=pose7(out.scene.object_pose),
                split=split,
                seed=out.seed,
            )
        )
    source = {
        "generator": "ngf_rt.demos.expert",
        "robot": ctx.profile.name,
        "seed": int(seed),
        "n_train": int(n_train),
        "n_test": int(n_test),
        "rejected": dict(sorted(rejected.items())),
    }
    return DemoSet(
        task=task,
        dt=cfg.dt,
        joint_names=list(robot.joint_names),
        feature_names=list(FEATURE_NAMES),
        urdf_sha256=robot.urdf_sha256,
        demos=demos,
        source=source,
    )
