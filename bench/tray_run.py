"""The tray study's NGF run (seed 0, the paper's settings) as the tray analysis scripts start
it: `bench/tray_divergence.py`, `bench/tray_energy.py`, `bench/bits_fingerprint.py`."""

from __future__ import annotations

from pathlib import Path

import torch

import ngf_rt
from ngf_rt.demos import load_demos
from ngf_rt.demos.dataset import DemoSet
from ngf_rt.train.trainer import TrainConfig, Trainer, network_size


def tray_trainer(data: Path, policy: str = "ngf") -> tuple[ngf_rt.Robot, DemoSet, Trainer]:
    """The robot, the data set and a fresh one-thread Trainer of the tray NGF, seed 0
    (`policy="ngf_energy"`: the NGF kind with the plain-gradient forcing, the same settings)."""
    torch.set_num_threads(1)
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    ds = load_demos(data, robot)
    cfg = TrainConfig(
        policy=policy,
        task="tray",
        epochs=2000,
        lr=1e-3,
        seed=0,
        demos=6,
        hidden=network_size(policy, "tray"),
    )
    return robot, ds, Trainer(cfg, robot, ds, threads=1)
