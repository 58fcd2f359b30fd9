"""Closed-loop evaluation in MuJoCo (optional extra `sim`: `pip install 'ngf_rt[sim]'`).

The robot, built from the URDF the runtime reads, is driven by `ngf_rt.Controller` at 1 kHz as
on hardware (measured q, qd in; torques out) in a scene with the table and the task's object:

* `scene`: `build_scene(robot, task, object_pose)` -> `SimScene` (MuJoCo model and data, the
  index maps, the drive model, the objects' physical properties);
* `episode`: `run_episode(scene, features=..., q0=..., seconds=..., policy=... | reference=...)`
  -> `EpisodeResult`, and the definitions of success and safety;
* `evaluate`: replays of a data set, policy evaluation with a second attempt, the tray's yaw
  table, rendering;
* `commands`: `ngf sim replay | eval | render`.

Names are loaded on first use, so importing `ngf_rt.sim` needs MuJoCo only when they are.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SimScene": "scene",
    "build_scene": "scene",
    "OBJECTS": "scene",
    "FRICTION": "scene",
    "EpisodeResult": "episode",
    "Perturbation": "episode",
    "run_episode": "episode",
    "task_success": "episode",
    "replay_demos": "evaluate",
    "evaluate_policy": "evaluate",
    "summarise": "evaluate",
    "tray_table": "evaluate",
    "record_episode": "evaluate",
    "render_episode": "evaluate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"ngf_rt.sim.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'ngf_rt.sim' has no attribute {name!r}")
