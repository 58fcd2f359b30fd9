"""One training run, start to finish: train, export, evaluate (test and training Delta).

Why one function: `ngf train` (with its log, progress bar and checkpoints) and every run of
`ngf study` do the same three steps; they differ only in what they watch while training runs.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ngf_rt.train.config import EXPORTABLE

__all__ = ["RunResult", "train_export_evaluate"]


@dataclass
class RunResult:
    """What a finished run gives: the trainer (history, final parameters), the exported file,
    the test (None without test demonstrations) and training evaluations, training seconds."""

    trainer: Any
    policy_file: Path
    test: Any
    train: Any
    seconds: float


def train_export_evaluate(
    trainer: Any,
    data_set: Any,
    out: str | Path,
    *,
    data: str | Path | None = None,
    callback: Callable[[Any], None] | None = None,
    checkpoint_dir: Path | None = None,
    checkpoint_every: int = 0,
) -> RunResult:
    """Run `trainer` to its configured epochs, export to `out/policy.safetensors` (ngf, rmp,
    nn) or `out/policy.pt` (lstm, ndp), and compute Delta of the exported policy on the test
    and the training demonstrations over the config's fk frames. A diverged rollout raises
    (FloatingPointError / RuntimeError) from the training, before anything is exported."""
    from ngf_rt.train.metrics import evaluate

    cfg = trainer.config
    t0 = time.perf_counter()
    trainer.run(callback=callback, checkpoint_dir=checkpoint_dir, checkpoint_every=checkpoint_every)
    seconds = time.perf_counter() - t0
    suffix = ".safetensors" if cfg.policy in EXPORTABLE else ".pt"
    path = trainer.export(Path(out) / f"policy{suffix}", data=None if data is None else str(data))

    def delta(demos: Any) -> Any:
        return evaluate(
            path,
            demos,
            dt=data_set.dt,
            robot=trainer.robot,
            initial=cfg.initial_velocity,
            frames=cfg.fk_frames,
        )

    test = delta(data_set.test) if data_set.test else None
    return RunResult(trainer, path, test, delta(trainer.demos), seconds)
