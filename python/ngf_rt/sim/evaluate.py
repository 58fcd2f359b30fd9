"""Evaluations over a demonstration set: replays, policy episodes with a second attempt, the
tray's yaw table, reactivity, and rendering.

The protocol of the paper: each test scene (a demonstration's object pose and features) is one
episode from the demonstration's start posture (home); a failed first attempt gets a second one
from home with the object left where the first attempt put it (the features updated to its new
pose, `retarget`). Episodes run for the demonstration's duration plus `SETTLE_SECONDS`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import ngf_rt
from ngf_rt.demos.dataset import Demo, DemoSet
from ngf_rt.demos.scenes import matrix_from_pose7
from ngf_rt.profile import RobotProfile, default_profile, resolve_profile
from ngf_rt.sim.episode import (
    SETTLE_SECONDS,
    EpisodeResult,
    Perturbation,
    retarget,
    run_episode,
)
from ngf_rt.sim.scene import SimScene, build_scene

__all__ = [
    "Summary",
    "evaluate_files",
    "evaluate_policy",
    "record_episode",
    "render_episode",
    "replay_demos",
    "summarise",
    "tray_table",
]


def _demos(ds: DemoSet, split: str, limit: int | None) -> list[Demo]:
    if split not in ("train", "test", "all"):
        raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
    demos = ds.demos if split == "all" else (ds.train if split == "train" else ds.test)
    if not demos:
        raise ValueError(f"the data set has no {split} demonstrations")
    return demos[:limit] if limit is not None else demos


def _scene_for(ds: DemoSet, demo: Demo, profile: RobotProfile) -> SimScene:
    return build_scene(profile, ds.task, matrix_from_pose7(demo.features[:7]))


def _profile(profile: RobotProfile | None, robot: ngf_rt.Robot | None) -> RobotProfile:
    """The profile to run with: the given one, else the bundled one (whose robot `robot`, if
    given, must be)."""
    prof = profile or default_profile()
    if robot is not None and robot.urdf_sha256 != prof.urdf_sha256:
        raise ValueError("robot is not the profile's robot: pass profile= for another robot")
    return prof


def replay_demos(
    ds: DemoSet,
    *,
    split: str = "test",
    robot: ngf_rt.Robot | None = None,
    limit: int | None = None,
    on_episode: Callable[[EpisodeResult], None] | None = None,
    profile: RobotProfile | None = None,
) -> list[EpisodeResult]:
    """Each demonstration's recorded trajectory tracked through a tracking-only
    `ngf_rt.Controller` in MuJoCo: the check that the scene and the task definitions fit the
    demonstrations (a replay that fails means the scene, the expert or a definition is wrong).
    `profile`: the robot's drive model and gains (default: the bundled robot's)."""
    prof = _profile(profile, robot)
    out = []
    for d in _demos(ds, split, limit):
        scene = _scene_for(ds, d, prof)
        r = run_episode(
            scene,
            features=d.features,
            q0=d.q[0],
            seconds=d.steps * ds.dt + SETTLE_SECONDS,
            reference=(d.q, ds.dt),
            demo=d.name,
            kp=prof.kp,
            kd=prof.kd,
        )
        out.append(r)
        if on_episode is not None:
            on_episode(r)
    return out


def evaluate_policy(
    policy: ngf_rt.Policy,
    ds: DemoSet,
    *,
    split: str = "test",
    attempts: int = 2,
    integration: str = "control_period",
    robot: ngf_rt.Robot | None = None,
    limit: int | None = None,
    perturbation: Perturbation | None = None,
    on_episode: Callable[[EpisodeResult], None] | None = None,
    profile: RobotProfile | None = None,
) -> list[EpisodeResult]:
    """The policy in closed loop on each scene of `split`: a first attempt, and up to
    `attempts - 1` more for scenes not yet solved (from home, the object where the last attempt
    left it). One record per attempt run. `profile`: the robot's drive model and gains."""
    if attempts < 1:
        raise ValueError(f"attempts must be >= 1, got {attempts}")
    prof = _profile(profile, robot)
    if list(policy.joint_names) != list(prof.robot.joint_names):
        raise ValueError("the policy's joints are not the robot's")
    out = []
    for d in _demos(ds, split, limit):
        scene = _scene_for(ds, d, prof)
        p = np.asarray(d.features, dtype=np.float64)
        for a in range(1, attempts + 1):
            r = run_episode(
                scene,
                features=p,
                q0=d.q[0],
                seconds=d.steps * ds.dt + SETTLE_SECONDS,
                policy=policy,
                integration=integration,
                perturbation=perturbation if a == 1 else None,
                demo=d.name,
                attempt=a,
                kp=prof.kp,
                kd=prof.kd,
            )
            out.append(r)
            if on_episode is not None:
                on_episode(r)
            if r.success:
                break
            # the object stays where this attempt left it; the robot goes home
            p = retarget(ds.task, p, scene.object_pose())
    return out


def evaluate_files(
    data: str | Path,
    policy: str | Path | None = None,
    *,
    split: str = "test",
    attempts: int = 2,
    integration: str = "control_period",
    limit: int | None = None,
    jobs: int = 1,
    perturbation: Perturbation | None = None,
    on_scene: Callable[[list[EpisodeResult]], None] | None = None,
    robot_profile: str | Path | None = None,
) -> list[EpisodeResult]:
    """`evaluate_policy` (or `replay_demos` without a policy) from files, one scene per task
    over `jobs` worker processes (MuJoCo and the controller are single-threaded; each scene
    is independent and deterministic, so the records equal a one-process run's, in the same
    order). `on_scene` gets each scene's records as it finishes."""
    from ngf_rt.demos import load_demos

    prof_arg = None if robot_profile is None else str(robot_profile)
    ds = load_demos(data, robot=resolve_profile(prof_arg).robot)
    names = [d.name for d in _demos(ds, split, limit)]
    pol_arg = None if policy is None else str(policy)
    tasks = [(str(data), pol_arg, n, attempts, integration, perturbation, prof_arg) for n in names]
    out: list[EpisodeResult] = []
    if jobs <= 1:
        for t in tasks:
            rs = _scene_worker(t)
            out += rs
            if on_scene is not None:
                on_scene(rs)
        return out
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        for rs in pool.map(_scene_worker, tasks):
            out += rs
            if on_scene is not None:
                on_scene(rs)
    return out


_WORKER_CACHE: dict[tuple[str, str | None, str | None], tuple[Any, Any, Any]] = {}


def _scene_worker(
    task: tuple[str, str | None, str, int, str, Perturbation | None, str | None],
) -> list[EpisodeResult]:
    """One scene's episodes in a worker (profile, data and policy loaded once per process)."""
    from ngf_rt.demos import load_demos

    data, policy_path, name, attempts, integration, perturbation, prof_path = task
    key = (data, policy_path, prof_path)
    if key not in _WORKER_CACHE:
        prof = resolve_profile(prof_path)
        ds = load_demos(data, robot=prof.robot)
        pol = None if policy_path is None else ngf_rt.Policy.load(policy_path, urdf=prof.robot)
        _WORKER_CACHE[key] = (prof, ds, pol)
    prof, ds, pol = _WORKER_CACHE[key]
    one = DemoSet(ds.task, ds.dt, ds.joint_names, ds.feature_names, ds.urdf_sha256, [ds[name]])
    if pol is None:
        return replay_demos(one, split="all", profile=prof)
    return evaluate_policy(
        pol,
        one,
        split="all",
        attempts=attempts,
        integration=integration,
        profile=prof,
        perturbation=perturbation,
    )


@dataclass
class Summary:
    """Rates over the scenes of an evaluation (each scene counted once)."""

    scenes: int
    first_attempt: float  # success rate of attempt 1
    after_second: float  # success rate within two attempts
    safe: float  # share of scenes whose every attempt was safe
    faults: int  # episodes with a controller fault

    def row(self) -> str:
        """One line for the command's table."""
        return (
            f"{self.scenes} scenes: success {100 * self.first_attempt:.0f} % first attempt, "
            f"{100 * self.after_second:.0f} % within two; safe {100 * self.safe:.0f} %; "
            f"{self.faults} faulted episodes"
        )


def summarise(results: Sequence[EpisodeResult]) -> Summary:
    """Success after the first and second attempt, and the safe-deploy rate, per scene."""
    by_demo: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by_demo.setdefault(r.demo, []).append(r)
    n = len(by_demo)
    if n == 0:
        return Summary(0, math.nan, math.nan, math.nan, 0)
    first = sum(rs[0].success for rs in by_demo.values())
    second = sum(any(r.success for r in rs if r.attempt <= 2) for rs in by_demo.values())
    safe = sum(all(r.safe for r in rs) for rs in by_demo.values())
    faults = sum(r.fault for r in results)
    return Summary(n, first / n, second / n, safe / n, faults)


def tray_table(results: Iterable[EpisodeResult], yaws: dict[str, float]) -> dict[float, str]:
    """The paper's Table 1 cell per test yaw (deg): "S" succeeded at the first attempt, "F"
    succeeded only after a failure, "U" unsuccessful; several scenes of one yaw are joined."""
    by_demo: dict[str, list[EpisodeResult]] = {}
    for r in results:
        by_demo.setdefault(r.demo, []).append(r)
    out: dict[float, str] = {}
    for demo, rs in by_demo.items():
        cell = "S" if rs[0].success else ("F" if any(r.success for r in rs) else "U")
        yaw = round(yaws[demo], 1)
        out[yaw] = out.get(yaw, "") + cell
    return dict(sorted(out.items()))


def render_episode(
    scene: SimScene,
    out: str | Path,
    *,
    frames: Sequence[np.ndarray],
    fps: float = 30.0,
    width: int = 480,
    height: int = 360,
) -> Path:
    """Write recorded MuJoCo states (`qpos` vectors) as an image strip (`.png`, 6 frames side
    by side) or a video (`.mp4`, imageio-ffmpeg).

    The OpenGL work runs in a child process (headless: `MUJOCO_GL=egl` there unless the
    caller's environment sets it; the caller's own environment is left as it was).
    Why: Mesa's software renderer loads its own LLVM, and a process that later loads torch's
    triton (its own LLVM) crashes; the child keeps the caller's process free of it.
    """
    import multiprocessing as mp
    import os

    out = Path(out)
    suffix = out.suffix.lower()
    if suffix not in (".png", ".mp4"):
        raise ValueError(f"render writes .png or .mp4, not {out.suffix!r}")
    if suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as e:
            raise RuntimeError(
                "writing .mp4 needs imageio and imageio-ffmpeg: pip install 'ngf_rt[sim]'"
            ) from e
    chosen = list(frames)
    if suffix == ".png":  # a strip shows six frames: render only those
        pick = np.linspace(0, len(chosen) - 1, min(6, len(chosen))).round().astype(int)
        chosen = [chosen[i] for i in pick]
    # between the robot's shoulder and the object's start, from the front-left
    target = scene.object_pose()[:3, 3] if scene.object_body >= 0 else np.array([0.55, 0, 0])
    lookat = 0.6 * target + 0.4 * np.array([0.0, 0.0, 0.6])
    points = _body_points(scene, chosen)
    distance = camera_distance(
        points, lookat, CAMERA[1], CAMERA[2], float(scene.model.vis.global_.fovy), width / height
    )
    job = (scene.model, chosen, lookat, distance, width, height, str(out), fps)
    # MuJoCo picks its GL platform when the child imports it (to unpickle the model, before
    # any code of ours runs there): the child's environment has to say EGL from the start
    unset = "MUJOCO_GL" not in os.environ
    if unset:
        os.environ["MUJOCO_GL"] = "egl"
    try:
        with mp.get_context("spawn").Pool(1) as pool:
            pool.apply(_render_in_child, (job,))
    finally:
        if unset:
            del os.environ["MUJOCO_GL"]
    return out


#: The render camera: distance (m; the least: farther when the bodies need it), azimuth and
#: elevation (degrees): from the front-left, a little above.
CAMERA = (1.25, 215.0, -18.0)


def _body_points(scene: SimScene, frames: Sequence[np.ndarray]) -> np.ndarray:
    """Every body's position (but the world's) in every frame to be drawn, (F * B, 3)."""
    import mujoco

    d = mujoco.MjData(scene.model)
    out = []
    for qpos in frames:
        d.qpos[:] = qpos
        mujoco.mj_kinematics(scene.model, d)
        out.append(d.xpos[1:].copy())
    return np.concatenate(out) if out else np.zeros((0, 3))


def camera_distance(
    points: np.ndarray,
    lookat: np.ndarray,
    azimuth: float,
    elevation: float,
    fovy: float,
    aspect: float,
    *,
    least: float = CAMERA[0],
    fill: float = 0.9,
) -> float:
    """The camera distance (>= `least`) at which every point lies inside `fill` of the view
    (MuJoCo's free camera: looking along azimuth / elevation at `lookat`, vertical field of
    view `fovy` degrees, width / height `aspect`). Why: a camera framed for the bundled
    robot's workspace cut a tall robot's reach off at the top."""
    az, el = np.radians(azimuth), np.radians(elevation)
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    rel = np.asarray(points, dtype=np.float64) - np.asarray(lookat, dtype=np.float64)
    depth, x, y = rel @ fwd, np.abs(rel @ right), np.abs(rel @ up)
    tan_y = fill * np.tan(np.radians(fovy) / 2)
    tan_x = tan_y * aspect
    # a point at (x, y, depth) from lookat is in view from distance D when
    # x <= tan_x (D + depth) and y <= tan_y (D + depth)
    need = np.maximum(x / tan_x, y / tan_y) - depth if len(rel) else np.zeros(1)
    return float(max(least, need.max()))


def _render_in_child(
    job: tuple[Any, list[np.ndarray], np.ndarray, float, int, int, str, float],
) -> None:
    """The rendering itself (in `render_episode`'s child process)."""
    import mujoco

    model, frames, lookat, distance, width, height, out, fps = job
    renderer = mujoco.Renderer(model, height, width)
    cam = mujoco.MjvCamera()
    cam.lookat[:] = lookat
    cam.distance, cam.azimuth, cam.elevation = distance, CAMERA[1], CAMERA[2]
    d = mujoco.MjData(model)
    images = []
    for qpos in frames:
        d.qpos[:] = qpos
        mujoco.mj_forward(model, d)
        renderer.update_scene(d, cam)
        images.append(renderer.render().copy())
    renderer.close()
    if out.lower().endswith(".png"):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        plt.imsave(out, np.concatenate(images, axis=1))
    else:
        import imageio.v2 as imageio

        imageio.mimsave(out, images, fps=fps)


def record_episode(
    scene: SimScene, every: float = 1.0 / 30.0, **episode: Any
) -> tuple[EpisodeResult, list[np.ndarray]]:
    """`run_episode(scene, **episode)`, also keeping MuJoCo's `qpos` every `every` seconds
    (for `render_episode`)."""
    frames: list[np.ndarray] = []
    stride = max(1, round(every / float(episode.get("period", 1e-3))))

    def keep(tick: int, s: SimScene) -> None:
        if tick % stride == 0:
            frames.append(s.data.qpos.copy())

    r = run_episode(scene, observer=keep, **episode)
    return r, frames
