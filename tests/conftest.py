"""Shared fixtures: robot model paths (ours and example-robot-data's); a study run claimed by
another live process."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

import ngf_rt

ROOT = Path(__file__).resolve().parents[1]


def erd_robots_dir() -> Path:
    """example-robot-data's `robots/` folder (the PyPI package installs it under cmeel.prefix)."""
    for entry in sys.path:
        cand = Path(entry) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
        if cand.is_dir():
            return cand
    raise RuntimeError(
        "example-robot-data is not installed: pip install example-robot-data (see .ci/run)"
    )


REFERENCE_ROBOTS = {
    "kuka_allegro": lambda: ROOT / "urdf" / "kuka_allegro.urdf",
    "allegro_right_hand": lambda: (
        erd_robots_dir() / "allegro_hand_description/urdf/allegro_right_hand.urdf"
    ),
    "panda": lambda: erd_robots_dir() / "panda_description/urdf/panda.urdf",
    "ur5_robot": lambda: erd_robots_dir() / "ur_description/urdf/ur5_robot.urdf",
}


@pytest.fixture(scope="session")
def kuka_allegro() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@contextmanager
def claimed_by_a_live_process(run_dir: Path) -> Iterator[str]:
    """`run_dir` claimed (as `ngf_rt.train.study` claims a run) by a live process of this
    machine, which ends when the block does; yields the claim's holder."""
    from ngf_rt.train import study

    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        host, boot, _ = study._this_process().split()
        holder = f"{host} {boot} {other.pid}"
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "claim.txt").write_text(holder + "\n")
        yield holder
    finally:
        other.kill()
        other.wait()
