"""Plots of training: rollouts against demonstrations (`ngf eval`), and training curves read
back from runs' `history.csv` (`ngf curves`). matplotlib is imported inside the functions."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ngf_rt._atomic import atomic_path

__all__ = ["plot_histories", "plot_rollouts", "read_history"]


def plot_rollouts(
    robot: Any,
    demos: Sequence[Any],
    rollouts: Sequence[Any],
    path: Path,
    *,
    title: str,
    max_demos: int = 4,
    frames: Sequence[str] | None = None,
) -> Path:
    """Palm and fingertip coordinates over time: demonstration (solid) vs rollout (dashed);
    `frames`: the fk frames (default: the bundled robot's)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from ngf_rt.train.metrics import FK_FRAMES, fk_positions

    names = tuple(frames) if frames is not None else FK_FRAMES

    count = min(max_demos, len(demos))
    fig, axes = plt.subplots(count, 3, figsize=(11, 2.4 * count), squeeze=False, sharex="row")
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for row in range(count):
        d, r = demos[row], rollouts[row]
        fd = fk_positions(robot, np.asarray(d.q), names)
        fr = fk_positions(robot, np.asarray(r), names)
        t = np.arange(fd.shape[0])
        for c, axis in enumerate("xyz"):
            ax = axes[row, c]
            for f, frame in enumerate(names):
                color = colors[f % len(colors)]
                ax.plot(
                    t,
                    fd[:, 3 * f + c],
                    color=color,
                    lw=1.2,
                    label=frame if (row == 0 and c == 0) else None,
                )
                ax.plot(t, fr[:, 3 * f + c], color=color, lw=1.2, ls="--")
            ax.set_ylabel(f"{getattr(d, 'name', row)}: {axis} (m)", fontsize=8)
            ax.grid(alpha=0.3)
            if row == count - 1:
                ax.set_xlabel("step")
    axes[0, 0].legend(fontsize=7, loc="best")
    fig.suptitle(title + "  (solid: demonstration, dashed: rollout)", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path


def read_history(path: Path) -> dict[str, list[float]]:
    """A run's `history.csv` as columns (empty cells: NaN). `path`: the file or its run folder."""
    import math

    file = path / "history.csv" if path.is_dir() else path
    if not file.exists():
        raise FileNotFoundError(f"{file} not found (a run folder of `ngf train` has one)")
    with file.open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows or "epoch" not in rows[0]:
        raise ValueError(f"{file} is not a training history (no 'epoch' column)")
    return {k: [float(r[k]) if r[k] != "" else math.nan for r in rows] for k in rows[0]}


def plot_histories(runs: Sequence[Path], path: Path, *, labels: Sequence[str] = ()) -> Path:
    """Training curves of several runs: loss (log scale), then train and test Delta (mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax_loss, ax_delta) = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, run in enumerate(runs):
        h = read_history(run)
        label = labels[i] if i < len(labels) else (run.name if run.is_dir() else run.parent.name)
        color = colors[i % len(colors)]
        epoch = np.asarray(h["epoch"])
        ax_loss.semilogy(epoch, h["loss"], color=color, lw=1.2, label=label)
        ax_delta.semilogy(epoch, 1e3 * np.asarray(h["train_delta"]), color=color, lw=0.8, alpha=0.6)
        test = 1e3 * np.asarray(h.get("test_delta", [np.nan] * len(epoch)))
        has = np.isfinite(test)
        ax_delta.semilogy(epoch[has], test[has], color=color, lw=1.6, marker="o", ms=3, label=label)
    ax_loss.set(xlabel="epoch", ylabel="loss (eq. 4)", title="training loss")
    ax_delta.set(
        xlabel="epoch", ylabel="Delta (mm)", title="Delta: test (markers), train (thin line)"
    )
    for ax in (ax_loss, ax_delta):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format=path.suffix.lstrip(".") or "png")
    plt.close(fig)
    return path
