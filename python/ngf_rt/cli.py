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


@click.group()
@click.version_option(ngf_rt.__version__, prog_name="ngf")
def main() -> None:
    """ngf_rt: learn neural geometric fabrics in torch, run them allocation-free in Rust."""


@main.group()
def robot() -> None:
    """Inspect a URDF robot."""


@robot.command("info")
@click.argument("urdf", type=click.Path(path_type=Path), required=False)
def robot_info(urdf: Path | None) -> None:
    """Joints, limits and named frames of URDF (default: the bundled kuka_allegro)."""
    r = ngf_rt.Robot(urdf or ngf_rt.default_urdf())
    click.echo(f"{r.name}: {r.dof} actuated joints, {len(r.frame_names)} frames")
    lim, vel, eff = r.position_limits, r.velocity_limits, r.effort_limits
    click.echo(f"{'joint':<16}{'lower':>10}{'upper':>10}{'vel':>8}{'effort':>8}")
    for i, name in enumerate(r.joint_names):
        click.echo(f"{name:<16}{lim[i, 0]:>10.4f}{lim[i, 1]:>10.4f}{vel[i]:>8.3f}{eff[i]:>8.1f}")


@main.command()
@click.option("--calls", default=20000, show_default=True, help="Timed calls.")
def quickstart(calls: int) -> None:
    """The main job on the built-in default robot.

    Today: load kuka_allegro, evaluate the five named frames and gravity, and report the
    per-call latency of the Rust runtime from Python. Demonstrations, training and the policy
    runtime join this command as they land (see the README's roadmap).
    """
    r = ngf_rt.Robot(ngf_rt.default_urdf())
    rng = np.random.default_rng(0)
    lim = r.position_limits
    q = rng.uniform(lim[:, 0], lim[:, 1])
    qd = rng.uniform(-1.0, 1.0, r.dof)
    frames = list(ngf_rt.KUKA_ALLEGRO_FRAMES)
    out = r.frames(q, frames, qd=qd)
    click.echo(f"robot {r.name}: {r.dof} DOF; palm at {np.round(out['pose'][0][:3, 3], 4)} m")
    times = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter_ns()
        r.frames(q, frames, qd=qd)
        times[i] = time.perf_counter_ns() - t0
    click.echo(
        f"kinematics of {len(frames)} frames (pose, Jacobian, Jd*qd) from Python: "
        f"median {np.median(times) / 1e3:.2f} us, p99 {np.percentile(times, 99) / 1e3:.2f} us"
    )
    g = r.gravity_torques(q)
    click.echo(f"gravity torques: |g|max = {np.abs(g).max():.2f} N m")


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
def loop_cmd(policy: Path | None, seconds: float, integration: str, unthrottled: bool) -> None:
    """Run the 1 kHz controller against the simulated plant and report its timing.

    POLICY is a policy file; without one, an untrained (random-weight) NGF of the paper's size
    is exported to a temporary file first (needs torch).
    """
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = policy if policy is not None else _untrained_ngf(Path(tmp) / "untrained.safetensors")
        pol = ngf_rt.Policy.load(path)
        click.echo(f"policy {path} ({pol.kind}), {seconds:g} s at 1 kHz, {integration}")
        stats = ngf_rt.run_loop(
            pol, seconds, realtime=not unthrottled, integration=integration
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


if __name__ == "__main__":
    main()
