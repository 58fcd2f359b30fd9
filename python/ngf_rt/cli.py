"""The `ngf` command line.

Sub-commands grow with the project; each one is a thin shell over a library function, so
everything the CLI does can also be done from Python.
"""

from __future__ import annotations

import time
from pathlib import Path

import click
import numpy as np

import ngf_rt
from ngf_rt._cli_options import ROBOT_OPTION, load_data_for, profile_option_value
from ngf_rt._progress import progress
from ngf_rt.sim.commands import register as _register_sim
from ngf_rt.train.commands import register as _register_training


@click.group()
@click.version_option(ngf_rt.__version__, prog_name="ngf")
def main() -> None:
    """ngf_rt: learn neural geometric fabrics in torch, run them allocation-free in Rust."""


@main.group()
def robot() -> None:
    """Inspect a URDF robot."""


@robot.command("info")
@click.argument("urdf", type=click.Path(path_type=Path), required=False)
@ROBOT_OPTION
def robot_info(urdf: Path | None, robot_profile: str | None) -> None:
    """Joints, limits and named frames of URDF, or of the --robot profile's robot (default:
    the bundled kuka_allegro)."""
    if urdf is not None and robot_profile is not None:
        raise click.UsageError("give a URDF or --robot, not both")
    if urdf is None:
        profile = profile_option_value(robot_profile)
        click.echo(profile.describe())
        r = profile.robot
    else:
        r = ngf_rt.Robot(urdf)
    click.echo(f"{r.name}: {r.dof} actuated joints, {len(r.frame_names)} frames")
    lim, vel, eff = r.position_limits, r.velocity_limits, r.effort_limits
    click.echo(f"{'joint':<16}{'lower':>10}{'upper':>10}{'vel':>8}{'effort':>8}")
    for i, name in enumerate(r.joint_names):
        click.echo(f"{name:<16}{lim[i, 0]:>10.4f}{lim[i, 1]:>10.4f}{vel[i]:>8.3f}{eff[i]:>8.1f}")


@robot.command("init")
@click.argument("urdf", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@click.option("--palm-frame", help="The palm frame (default: the arm's tool flange).")
@click.option("--hand-joint", "hand_joints", multiple=True, help="A hand joint (repeat).")
@click.option("--name", help="The robot's name (default: the URDF's).")
def robot_init(
    urdf: Path,
    output: Path,
    palm_frame: str | None,
    hand_joints: tuple[str, ...],
    name: str | None,
) -> None:
    """Write a first robot profile for URDF (validated; the lines to check are marked)."""
    from ngf_rt._atomic import write_text
    from ngf_rt.profile import ProfileError, load_profile, starter_profile

    if output.exists():
        raise click.ClickException(f"{output} exists; remove it or choose another -o")
    try:
        text = starter_profile(
            urdf, output, palm_frame=palm_frame, hand_joints=hand_joints, name=name
        )
    except (ProfileError, ValueError) as e:
        raise click.ClickException(str(e)) from None
    write_text(output, text)
    try:
        prof = load_profile(output)
    except ProfileError as e:
        output.unlink()
        raise click.ClickException(f"the starter profile does not validate: {e}") from None
    click.echo(prof.describe())
    click.echo(f"wrote {output}: check the lines marked CHECK (docs/robots.md)")


@main.command()
@click.option("--demos", default=10, show_default=True, help="Training demonstrations.")
@click.option("--test", "n_test", default=4, show_default=True, help="Held-out demonstrations.")
@click.option("--epochs", default=200, show_default=True, help="Training epochs (paper: 2000).")
@click.option("--seed", default=0, show_default=True)
@click.option(
    "--threads",
    type=int,
    default=None,
    help="Training engine worker threads (default: every core; the result does not depend on it).",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(path_type=Path),
    default=Path("runs/quickstart"),
    show_default=True,
)
@ROBOT_OPTION
def quickstart(
    demos: int,
    n_test: int,
    epochs: int,
    seed: int,
    threads: int | None,
    out: Path,
    robot_profile: str | None,
) -> None:
    """The main job, end to end, on the built-in default (the pick task, kuka_allegro), or
    on the --robot profile's robot (its [expert] table: docs/robots.md).

    Generates demonstrations, trains a small NGF (hidden (64, 32); the loss and its exact
    gradient from the Rust training engine, torch's Adam), exports it, runs it in the Rust
    runtime and prints the imitation error (Delta, eq. 12, on the training and the held-out
    demonstrations, before and after training) and the runtime's step latency. The defaults
    take well under a minute on two cores; the paper's settings are `ngf train`'s.
    """
    import torch

    from ngf_rt.demos import generate, save_demos
    from ngf_rt.train import TrainConfig, Trainer, evaluate

    torch.set_num_threads(1)  # torch only runs Adam here: small tensors, one thread
    out.mkdir(parents=True, exist_ok=True)
    profile = profile_option_value(robot_profile)
    robot = profile.robot
    t0 = time.perf_counter()
    try:
        data = generate("pick", demos, n_test, seed, profile=profile)
    except (ValueError, RuntimeError) as e:
        raise click.ClickException(str(e)) from None
    save_demos(out / "pick.h5", data, robot)
    click.echo(
        f"1. demonstrations: {len(data.train)} train + {len(data.test)} test {profile.name} "
        "pick demos "
        f"({time.perf_counter() - t0:.1f} s) -> {out / 'pick.h5'}"
    )

    config = TrainConfig(policy="ngf", task="pick", epochs=epochs, seed=seed, hidden=(64, 32))
    trainer = Trainer(config, profile, data, threads=threads)
    before = out / "untrained.safetensors"
    trainer.export(before)
    t0 = time.perf_counter()
    with progress(epochs, "2. training NGF", "epoch") as bar:
        for _ in range(epochs):
            log = trainer.step()
            bar.update(1)
    click.echo(f"   {epochs} epochs in {time.perf_counter() - t0:.0f} s, final loss {log.loss:.3e}")
    path = trainer.export(out / "policy.safetensors")
    click.echo(f"3. exported -> {path}")

    policy = ngf_rt.Policy.load(path, robot)
    click.echo("4. imitation error Delta (Rust runtime rollouts), mm:")
    for name, f in (("untrained", before), ("trained", path)):
        frames = profile.fk_frames
        tr = evaluate(f, data.train, dt=data.dt, robot=robot, frames=frames).delta
        te = evaluate(f, data.test, dt=data.dt, robot=robot, frames=frames).delta
        click.echo(f"   {name:<9}  train {1e3 * tr:8.2f}   test {1e3 * te:8.2f}")

    demo = data.test[0]
    q0, qd0 = demo.q[0], (demo.q[1] - demo.q[0]) / data.dt
    for _ in range(200):
        policy.acceleration(q0, qd0, demo.features)
    times = np.empty(5000)
    for i in range(times.size):
        t = time.perf_counter_ns()
        policy.acceleration(q0, qd0, demo.features)
        times[i] = time.perf_counter_ns() - t
    ctl = profile.controller(policy)
    ctl.reset(q0, qd0, demo.features)
    ticks = np.empty(5000)
    for i in range(ticks.size):
        ctl.step(q0, qd0)
        ticks[i] = ctl.last_tick_ns
    click.echo(
        f"5. Rust step latency (from Python, {times.size} calls): policy step median "
        f"{np.median(times) / 1e3:.1f} us (p99 {np.percentile(times, 99) / 1e3:.1f}); "
        f"controller tick median {np.median(ticks) / 1e3:.1f} us"
    )


@main.command("loop")
@click.argument("policy", type=click.Path(path_type=Path), required=False)
@click.option("--seconds", default=60.0, show_default=True, help="Robot time to run.")
@click.option(
    "--integration",
    type=click.Choice(["control_period", "policy_dt"]),
    default="control_period",
    show_default=True,
)
@click.option("--unthrottled", is_flag=True, help="No sleeping: as fast as possible.")
@ROBOT_OPTION
def loop_cmd(
    policy: Path | None,
    seconds: float,
    integration: str,
    unthrottled: bool,
    robot_profile: str | None,
) -> None:
    """Run the 1 kHz controller against the simulated plant and report its timing.

    POLICY is a policy file; without one, an untrained (random-weight) NGF of the paper's size
    is exported to a temporary file first (needs torch; the bundled robot only). With --robot,
    the profile's gains, drive model and home posture are used.
    """
    import tempfile

    profile = profile_option_value(robot_profile)
    if policy is None and robot_profile is not None:
        raise click.UsageError("with --robot, give the POLICY file to run")
    with tempfile.TemporaryDirectory() as tmp:
        path = policy if policy is not None else _untrained_ngf(Path(tmp) / "untrained.safetensors")
        try:
            pol = ngf_rt.Policy.load(path, urdf=profile.robot)
        except ValueError as e:
            raise click.ClickException(f"{path}: {e}") from None
        click.echo(
            f"policy {path} ({pol.kind}) on {profile.name}, {seconds:g} s at 1 kHz, {integration}"
        )
        stats = ngf_rt.run_loop(
            pol,
            seconds,
            realtime=not unthrottled,
            integration=integration,
            q0=profile.home,
            kp=profile.kp,
            kd=profile.kd,
            brake_gain=profile.brake_gain,
            drive=profile.drive,
        )
    click.echo(stats["report"])


def _untrained_ngf(path: Path) -> Path:
    """An untrained NGF (hidden (128, 64), k = 5, 14 features) written to `path`."""
    from ngf_rt.train import NGFPolicy, save_policy

    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    pol = NGFPolicy(robot, n_features=14, hand_joints=robot.joint_names[7:], seed=0)
    names = [f"p{i}" for i in range(14)]
    save_policy(pol, path, dt=1 / 60, feature_names=names, urdf_path=ngf_rt.default_urdf())
    return path


# --------------------------------------------------------------------------------------
# ngf demos: generate, info, plot, import (ngf_rt.demos; no torch)

#: Default sizes per task: the paper's largest pick/push training sets (80) with 20 test
#: scenes, and the tray's 6 training demonstrations with its 9 test yaws.
_DEMO_SIZES = {"pick": (80, 20), "push": (80, 20), "tray": (6, 9)}


@main.group()
def demos() -> None:
    """Demonstrations: generate with the synthetic expert, inspect, plot, import."""


@demos.command("generate")
@click.option("--task", type=click.Choice(["pick", "push", "tray"]), required=True)
@click.option(
    "--n", "n_train", type=click.IntRange(min=0), default=None, help="Training demos [80; tray 6]."
)
@click.option(
    "--test", "n_test", type=click.IntRange(min=0), default=None, help="Test demos [20; tray 9]."
)
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@ROBOT_OPTION
def demos_generate(
    task: str,
    n_train: int | None,
    n_test: int | None,
    seed: int,
    output: Path,
    robot_profile: str | None,
) -> None:
    """Generate a demonstration set with the synthetic expert and write it (HDF5).

    The same options give a byte-identical file. For another robot than the bundled one,
    the --robot profile's [expert] table says what the expert needs (docs/robots.md); a
    robot that cannot reach the task's objects is refused with the reason.
    """
    from ngf_rt.demos import generate, save_demos

    profile = profile_option_value(robot_profile)
    d_train, d_test = _DEMO_SIZES[task]
    n_train = d_train if n_train is None else n_train
    n_test = d_test if n_test is None else n_test
    if n_train + n_test == 0:
        raise click.BadParameter("need at least one demonstration", param_hint="--n/--test")
    t0 = time.perf_counter()
    with progress(n_train + n_test, f"{task} demonstrations", "demo") as bar:
        try:
            s = generate(task, n_train, n_test, seed, progress=bar.update, profile=profile)
        except (ValueError, RuntimeError) as e:
            raise click.ClickException(str(e)) from None
    elapsed = time.perf_counter() - t0
    save_demos(output, s)
    rejected = s.source.get("rejected", {})
    extra = ", ".join(f"{k} {v}" for k, v in rejected.items())
    click.echo(
        f"wrote {len(s)} {task} demonstrations ({n_train} train, {n_test} test) to {output}; "
        f"generated in {elapsed:.2f} s"
        + (f" ({sum(rejected.values())} rejected and resampled: {extra})" if rejected else "")
    )


@demos.command("info")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@ROBOT_OPTION
def demos_info(file: Path, robot_profile: str | None) -> None:
    """Summarise a demonstration file (validated first against the --robot profile's robot:
    data of another robot is refused, saying which robot it needs)."""
    import json

    profile = profile_option_value(robot_profile)
    s = load_data_for(file, profile)
    steps = np.array([d.steps for d in s.demos])
    click.echo(f"{file}: ngf_rt.demos v1, task {s.task!r}, dt {s.dt:.6g} s")
    click.echo(f"demonstrations: {len(s)} ({len(s.train)} train, {len(s.test)} test)")
    click.echo(
        f"steps T: min {steps.min()}, median {int(np.median(steps))}, max {steps.max()} "
        f"({steps.min() * s.dt:.2f}-{steps.max() * s.dt:.2f} s)"
    )
    click.echo(f"joints: {len(s.joint_names)}; robot: {profile.name}")
    feats = np.stack([d.features for d in s.demos])
    click.echo(f"features ({len(s.feature_names)}): min .. max over the set")
    for i, name in enumerate(s.feature_names):
        click.echo(f"  {name:<16}{feats[:, i].min():>10.4f} .. {feats[:, i].max():<10.4f}")
    if s.source:
        click.echo(f"source: {json.dumps(s.source, sort_keys=True)}")


@demos.command("plot")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@click.option("--demo", "names", multiple=True, help="Demonstration(s) to plot (repeatable).")
@click.option("--max", "max_demos", type=click.IntRange(min=1), default=6, show_default=True)
@ROBOT_OPTION
def demos_plot(
    file: Path, output: Path, names: tuple[str, ...], max_demos: int, robot_profile: str | None
) -> None:
    """Plot joint trajectories and palm/fingertip paths (PNG)."""
    from ngf_rt.demos.plot import plot_demos

    profile = profile_option_value(robot_profile)
    s = load_data_for(file, profile)
    missing = [n for n in names if n not in {d.name for d in s.demos}]
    if missing:
        raise click.BadParameter(
            f"no demonstration named {', '.join(missing)}", param_hint="--demo"
        )
    plot_demos(
        s,
        output,
        names=list(names) or None,
        max_demos=max_demos,
        robot=profile.robot,
        frames=profile.fk_frames,
    )
    click.echo(f"wrote {output}")


@demos.command("import")
@click.argument("source", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
@click.option("--task", default=None, help="Task name (required unless the .npz stores one).")
@click.option("--dt", type=click.FloatRange(min=0, min_open=True), default=None, help="Step (s).")
@ROBOT_OPTION
def demos_import(
    source: Path, output: Path, task: str | None, dt: float | None, robot_profile: str | None
) -> None:
    """Import recordings (.npz, or a CSV index file) into the HDF5 format (docs/demos.md),
    for the --robot profile's robot (default: the bundled one)."""
    from ngf_rt.demos import import_csv, import_npz, save_demos

    profile = profile_option_value(robot_profile)
    try:
        if source.suffix.lower() == ".npz":
            s = import_npz(source, task=task, dt=dt, robot=profile.robot)
        elif source.suffix.lower() == ".csv":
            if task is None or dt is None:
                raise click.UsageError("CSV import needs --task and --dt")
            s = import_csv(source, task=task, dt=dt, robot=profile.robot)
        else:
            raise click.UsageError(f"{source}: expected a .npz file or a .csv index file")
    except ValueError as e:
        raise click.ClickException(str(e)) from None
    s.source["robot"] = profile.name
    save_demos(output, s, robot=profile.robot)
    click.echo(
        f"imported {len(s)} demonstrations ({len(s.train)} train, {len(s.test)} test) into {output}"
    )


# `ngf train`, `ngf eval`, `ngf study` (torch is imported inside them, not here).
_register_training(main)
_register_sim(main)

if __name__ == "__main__":
    main()
