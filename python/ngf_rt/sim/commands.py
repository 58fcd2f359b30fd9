"""Click commands `ngf sim replay | eval | render` (registered on the `ngf` group by cli.py).

MuJoCo is imported inside the commands, so `ngf` works without the `sim` extra and says how
to install it when a `sim` command is run without it.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from ngf_rt._cli_options import ROBOT_OPTION

_SPLIT = click.option(
    "--split",
    type=click.Choice(["test", "train", "all"]),
    default="test",
    show_default=True,
    help="Which demonstrations' scenes to run.",
)
_DATA = click.option(
    "--data",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    required=True,
    help="Demonstration set (HDF5).",
)
_LIMIT = click.option("--limit", type=click.IntRange(min=1), help="At most this many scenes.")
_JSON = click.option(
    "--json",
    "json_path",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Write one record per episode (demo, attempt, success, safe, fault, ...) here.",
)


def _need_mujoco() -> None:
    try:
        import mujoco  # noqa: F401
    except ImportError as e:
        raise click.ClickException("the sim commands need MuJoCo: pip install 'ngf_rt[sim]'") from e


def _load(data: Path, robot_profile: str | None) -> Any:
    """(profile, data set) for `--robot`; data of another robot is refused, and so is a task
    the scene has no object and success test for on this robot."""
    from ngf_rt._cli_options import load_data_for, profile_option_value
    from ngf_rt.demos.scenes import TASKS
    from ngf_rt.sim.episode import check_task_robot
    from ngf_rt.sim.scene import push_frame_of

    profile = profile_option_value(robot_profile)
    ds = load_data_for(data, profile)
    if ds.task not in TASKS:
        raise click.ClickException(
            f"{data}: task {ds.task!r} has no MuJoCo scene; the sim commands run {', '.join(TASKS)}"
        )
    try:
        check_task_robot(ds.task, push_frame_of(profile), profile.name)
    except ValueError as e:
        raise click.ClickException(f"{data}: {e}") from None
    return profile, ds


def _table(results: Sequence[Any]) -> None:
    click.echo(
        f"{'demo':<10} {'try':>3} {'success':>7} {'safe':>5} {'fault':>5} "
        f"{'track err':>9} {'clearance':>9} {'sim s':>6}  unsafe"
    )
    for r in results:
        click.echo(
            f"{r.demo:<10} {r.attempt:>3} {str(r.success):>7} {str(r.safe):>5} "
            f"{str(r.fault):>5} {r.max_tracking_error:>9.4f} {r.min_table_clearance:>9.4f} "
            f"{r.seconds:>6.2f}  {', '.join(r.unsafe_reasons)}"
        )


def _write_json(path: Path | None, results: Sequence[Any], extra: dict[str, Any]) -> None:
    if path is None:
        return
    from ngf_rt._atomic import write_text

    doc = {**extra, "episodes": [r.to_json() for r in results]}
    write_text(path, json.dumps(doc, indent=1) + "\n")
    click.echo(f"wrote {path}")


def _progress(total: int, label: str) -> Any:
    from ngf_rt._progress import progress

    return progress(total, label, "episode", leave=False)


@click.group("sim")
def sim() -> None:
    """Closed-loop evaluation in MuJoCo: replays, policy episodes, renders."""


_JOBS = click.option(
    "--jobs",
    type=click.IntRange(min=1),
    default=1,
    show_default=True,
    help="Worker processes, one scene each (records do not depend on it).",
)


def _count(data: Path, split: str, limit: int | None, robot_profile: str | None) -> tuple[Any, int]:
    _, ds = _load(data, robot_profile)
    n = len(ds.test if split == "test" else ds.train if split == "train" else ds.demos)
    return ds, min(n, limit or n)


@sim.command("replay")
@_DATA
@_SPLIT
@_LIMIT
@_JOBS
@_JSON
@ROBOT_OPTION
def replay_cmd(
    data: Path,
    split: str,
    limit: int | None,
    jobs: int,
    json_path: Path | None,
    robot_profile: str | None,
) -> None:
    """Track the demonstrations' recorded trajectories through the controller in MuJoCo.

    The check that the scene and the task definitions fit the demonstrations.
    """
    _need_mujoco()

    ds, n = _count(data, split, limit, robot_profile)
    results = _run_scenes(
        f"replay {ds.task}", n, data, None, split=split, limit=limit, jobs=jobs,
        robot_profile=robot_profile,
    )  # fmt: skip
    _write_json(json_path, results, {"command": "replay", "data": str(data), "task": ds.task})


def _run_scenes(label: str, n: int, data: Path, policy: Path | None, **run: Any) -> list[Any]:
    """`evaluate_files` with a progress bar, then the per-episode table, the summary line and
    the cost line: what `replay` and `eval` print."""
    from ngf_rt.sim.evaluate import evaluate_files, summarise

    bar = _progress(n, label)
    t0 = time.perf_counter()
    results = evaluate_files(data, policy, on_scene=lambda rs: bar.update(), **run)
    wall = time.perf_counter() - t0
    bar.close()
    _table(results)
    click.echo(f"{label}: {summarise(results).row()}")
    _rate(results, wall, int(run.get("jobs", 1)))
    return results


def _rate(results: Sequence[Any], wall: float, jobs: int) -> None:
    sim_s = sum(r.seconds for r in results)
    ep_wall = sum(r.wall_seconds for r in results)
    click.echo(
        f"{len(results)} episodes in {wall:.1f} s ({jobs} process{'es' if jobs > 1 else ''}): "
        f"{60 * len(results) / wall:.1f} episodes/min; {sim_s / ep_wall:.2f} simulated s per "
        "wall s per episode (controller + MuJoCo)"
    )


@sim.command("eval")
@click.argument("policy", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@_DATA
@_SPLIT
@click.option("--attempts", type=click.IntRange(1, 5), default=2, show_default=True)
@click.option(
    "--integration",
    type=click.Choice(["control_period", "policy_dt"]),
    default="control_period",
    show_default=True,
    help="The policy every tick, or at its own dt with interpolation.",
)
@click.option(
    "--move-object",
    nargs=2,
    type=float,
    metavar="DX DY",
    help="Reactivity: move the object by (DX, DY) m during the first attempt ...",
)
@click.option(
    "--at",
    "move_at",
    type=click.FloatRange(min=0.0),
    default=1.0,
    show_default=True,
    help="... at this time (s); the features follow at once.",
)
@_LIMIT
@_JOBS
@_JSON
@ROBOT_OPTION
def eval_cmd(
    policy: Path,
    data: Path,
    split: str,
    attempts: int,
    integration: str,
    move_object: tuple[float, float] | None,
    move_at: float,
    limit: int | None,
    jobs: int,
    json_path: Path | None,
    robot_profile: str | None,
) -> None:
    """Run POLICY in closed loop on the data set's scenes (first and second attempt).

    For a tray data set the table of the paper's Table 1 follows: per test yaw, S (success at
    the first attempt), F (after a failure) or U (unsuccessful).
    """
    _need_mujoco()
    import math

    import ngf_rt
    from ngf_rt.sim.episode import Perturbation
    from ngf_rt.sim.evaluate import tray_table

    profile, ds = _load(data, robot_profile)
    try:
        pol = ngf_rt.Policy.load(policy, urdf=profile.robot)
    except ValueError as e:
        raise click.ClickException(f"{policy}: {e}") from e
    perturbation = (
        Perturbation(move_at, (move_object[0], move_object[1], 0.0)) if move_object else None
    )
    n = min(
        len(ds.test if split == "test" else ds.train if split == "train" else ds.demos),
        limit or 10**9,
    )
    results = _run_scenes(
        f"eval {pol.kind} on {ds.task}",
        n,
        data,
        policy,
        split=split,
        attempts=attempts,
        integration=integration,
        limit=limit,
        jobs=jobs,
        perturbation=perturbation,
        robot_profile=robot_profile,
    )
    extra: dict[str, Any] = {
        "command": "eval",
        "policy": str(policy),
        "data": str(data),
        "task": ds.task,
        "attempts": attempts,
        "integration": integration,
    }
    if perturbation is not None:
        extra["move_object"] = {"offset": list(perturbation.offset), "at": move_at}
    if ds.task == "tray":
        from ngf_rt.demos.scenes import matrix_from_pose7

        yaws = {
            d.name: math.degrees(math.atan2(*matrix_from_pose7(d.features[:7])[[1, 0], 0]))
            for d in ds.demos
        }
        table = tray_table(results, yaws)
        click.echo("tray yaw (deg): " + "  ".join(f"{y:g}:{c}" for y, c in table.items()))
        extra["tray_table"] = {f"{y:g}": c for y, c in table.items()}
    _write_json(json_path, results, extra)


@sim.command("render")
@_DATA
@click.option("--demo", "demo_name", help="Demonstration name (default: the split's first).")
@_SPLIT
@click.option(
    "--policy",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Render this policy's episode (default: the demonstration's replay).",
)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@ROBOT_OPTION
def render_cmd(
    data: Path,
    demo_name: str | None,
    split: str,
    policy: Path | None,
    output: Path,
    robot_profile: str | None,
) -> None:
    """Render one episode to OUTPUT: an image strip (.png) or a video (.mp4)."""
    _need_mujoco()
    import ngf_rt
    from ngf_rt.demos.scenes import matrix_from_pose7
    from ngf_rt.sim.episode import SETTLE_SECONDS
    from ngf_rt.sim.evaluate import record_episode, render_episode
    from ngf_rt.sim.scene import build_scene

    if output.suffix.lower() not in (".png", ".mp4"):
        raise click.ClickException(f"OUTPUT must end in .png or .mp4, not {output.suffix!r}")
    profile, ds = _load(data, robot_profile)
    robot = profile.robot
    demos = ds.demos if split == "all" else (ds.train if split == "train" else ds.test)
    try:
        d = ds[demo_name] if demo_name else demos[0]
    except (KeyError, IndexError) as e:
        raise click.ClickException(f"no demonstration {demo_name or '(empty split)'}") from e
    scene = build_scene(profile, ds.task, matrix_from_pose7(d.features[:7]))
    episode: dict[str, Any] = {
        "features": d.features,
        "q0": d.q[0],
        "seconds": d.steps * ds.dt + SETTLE_SECONDS,
        "demo": d.name,
        "kp": profile.kp,
        "kd": profile.kd,
    }
    if policy is not None:
        episode["policy"] = ngf_rt.Policy.load(policy, urdf=robot)
    else:
        episode["reference"] = (d.q, ds.dt)
    result, frames = record_episode(scene, **episode)
    try:
        render_episode(scene, output, frames=frames)
    except RuntimeError as e:  # a missing video writer: its own message
        raise click.ClickException(str(e)) from e
    except Exception as e:  # the GL back end is the usual failure: say which and how
        raise click.ClickException(
            f"rendering failed ({e}); headless rendering needs EGL (Debian: libegl1 "
            "libegl-mesa0) with MUJOCO_GL=egl, or OSMesa (libosmesa6) with MUJOCO_GL=osmesa"
        ) from e
    click.echo(
        f"{d.name}: success {result.success}, safe {result.safe}; wrote {output} "
        f"({len(frames)} frames)"
    )


def register(group: click.Group) -> None:
    """Add `sim` to `group` (the `ngf` CLI)."""
    group.add_command(sim)
