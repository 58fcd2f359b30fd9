"""Options and loaders the `ngf` commands share: `--robot PROFILE` and reading data for it.

Why here: `ngf robot`, `ngf demos`, `ngf loop` (cli.py), `ngf train | eval | study`
(train/commands.py) and `ngf sim` (sim/commands.py) take the same option and refuse data of
another robot with the same message.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from ngf_rt.profile import ProfileError, RobotProfile, check_data_robot, resolve_profile

__all__ = ["ROBOT_OPTION", "ManyValues", "StudyCommand", "load_data_for", "profile_option_value"]

ROBOT_OPTION = click.option(
    "--robot",
    "robot_profile",
    default=None,
    metavar="PROFILE",
    help="Robot profile (TOML, docs/robots.md); default: the bundled kuka_allegro.",
)


def profile_option_value(value: str | Path | None) -> RobotProfile:
    """The profile of a `--robot` value, or a usage error naming the problem."""
    try:
        return resolve_profile(value)
    except ProfileError as e:
        raise click.BadParameter(str(e), param_hint="--robot") from None


def load_data_for(path: Path, profile: RobotProfile, task: str | None = None) -> Any:
    """A demonstration set for `profile`'s robot: refused (saying which robot the data needs)
    when it was recorded for another one; validated against the robot otherwise."""
    from ngf_rt.demos import load_demos

    try:
        ds = load_demos(path)
        check_data_robot(profile, ds.urdf_sha256, ds.source.get("robot"))
        ds.validate(profile.robot)
    except ValueError as e:
        raise click.ClickException(f"{path}: {e}") from None
    if task is not None and ds.task != task:
        raise click.BadParameter(
            f"--task {task} but {path} holds task {ds.task!r}", param_hint="--task"
        )
    return ds


class ManyValues(click.Command):
    """A command whose listed options take every value up to the next option."""

    greedy: tuple[str, ...] = ()

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        out: list[str] = []
        i = 0
        while i < len(args):
            a = args[i]
            if a in self.greedy:
                j = i + 1
                values: list[str] = []
                while j < len(args) and not args[j].startswith("-"):
                    values.extend(v for v in args[j].split(",") if v)
                    j += 1
                if not values:
                    out.append(a)  # let click report the missing value
                for v in values:
                    out += [a, v]
                i = j
            else:
                out.append(a)
                i += 1
        return super().parse_args(ctx, out)


class StudyCommand(ManyValues):
    greedy = ("--demos", "--policies", "--sizes")
