"""Demonstrations as training tensors: validation, batching of unequal lengths, statistics.

Why a separate step: the trainer rolls every demonstration out together, so the set is
turned once into padded tensors sorted by length (longest first). At time step t only the
first `active[t]` demonstrations still have a target (`T_i >= t`), so finished ones fall off
the end of the batch by slicing: no masked arithmetic on finished rollouts, no padding
values that could become NaN in a policy evaluated past its demonstration's end.

Everything a trainer can be fed is checked here first (`check_demos`), so that bad input is
refused with a message naming the problem before any training starts.

Initial state (eqs. 6 and 10): `q_0 = q^_0`; the initial velocity is, by default, the forward
difference `(q^_1 - q^_0) / dt` of the demonstration ("difference"). With explicit Euler that
makes the first rollout step land exactly on `q^_1`, and it is the only estimate of `qd^_0`
that the recorded positions give. `"zero"` (start at rest, as a robot does) is the option.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from ngf_rt.train.config import INITIAL_VELOCITIES

__all__ = [
    "INITIAL_VELOCITIES",
    "STD_FLOOR",
    "Batch",
    "TrainingDataError",
    "check_demos",
    "initial_velocity",
    "make_batch",
    "statistics",
]

#: A quantity that varies less than this in training is not amplified by normalisation
#: (1 cm, 0.01 rad, 0.01 rad/s, 0.01 of a quaternion component).
STD_FLOOR = 1e-2


class TrainingDataError(ValueError):
    """The demonstrations cannot be trained on; the message says why."""


def initial_velocity(q: np.ndarray, dt: float, mode: str) -> np.ndarray:
    """`qd_0` of a demonstration `q` (T + 1, n): see the module docstring."""
    if mode == "difference":
        return (q[1] - q[0]) / dt
    if mode == "zero":
        return np.zeros(q.shape[1])
    raise ValueError(f"initial velocity must be one of {INITIAL_VELOCITIES}, got {mode!r}")


def check_demos(
    demos: Sequence[Any],
    *,
    dt: float,
    joint_names: Sequence[str],
    feature_names: Sequence[str],
    robot_joint_names: Sequence[str],
    n_features: int | None = None,
    what: str = "training set",
) -> None:
    """Refuse demonstrations that cannot be trained on (TrainingDataError naming the problem).

    Checked: at least one demonstration; `dt` positive and finite; the set's joint names are
    the robot's, in the robot's order; `feature_names` has `n_features` entries (when given);
    per demonstration: `q` is a (T + 1, n) array with T >= 1, `features` has one value per
    feature name, and both are finite.
    """
    if len(demos) == 0:
        raise TrainingDataError(f"the {what} is empty: no demonstrations to train on")
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise TrainingDataError(f"dt must be a positive number of seconds, got {dt!r}")
    names, robot_names = list(joint_names), list(robot_joint_names)
    if names != robot_names:
        missing = [j for j in robot_names if j not in names]
        extra = [j for j in names if j not in robot_names]
        detail = (
            f"missing {missing}, unknown {extra}"
            if missing or extra
            else "same names in a different order"
        )
        raise TrainingDataError(
            f"the {what}'s joint_names do not match the robot's joints ({detail})"
        )
    n, n_p = len(robot_names), len(feature_names)
    if n_features is not None and n_p != n_features:
        raise TrainingDataError(
            f"the {what} has {n_p} feature names, the policy expects {n_features}"
        )
    for d in demos:
        where = f"{what}: demonstration {getattr(d, 'name', '?')!r}"
        q = np.asarray(d.q)
        if q.ndim != 2 or q.shape[1] != n or q.shape[0] < 2:
            raise TrainingDataError(
                f"{where}: q must have shape (T + 1, {n}) with T >= 1, got {q.shape}"
            )
        f = np.asarray(d.features).reshape(-1) if np.ndim(d.features) <= 1 else None
        if f is None or f.shape != (n_p,):
            raise TrainingDataError(
                f"{where}: features must have {n_p} values (one per feature name), "
                f"got shape {np.shape(d.features)}"
            )
        if not np.isfinite(q.astype(np.float64)).all():
            t, j = np.argwhere(~np.isfinite(q.astype(np.float64)))[0]
            raise TrainingDataError(f"{where}: q[{t}, {robot_names[j]}] is {q[t, j]} (not finite)")
        if not np.isfinite(f.astype(np.float64)).all():
            i = int(np.argwhere(~np.isfinite(f.astype(np.float64)))[0, 0])
            raise TrainingDataError(f"{where}: feature {feature_names[i]!r} is {f[i]} (not finite)")


@dataclass
class Batch:
    """Demonstrations as padded tensors, longest first.

    `q` (B, T_max + 1, n) is padded with each demonstration's last row; `p` (B, n_p);
    `qd0` (B, n); `steps` the T_i; `active[t]` the number of demonstrations with T_i >= t
    (t = 0..T_max), a non-increasing sequence, so they are a prefix of the batch; `order`
    the index of each row in the input sequence.
    """

    names: list[str]
    q: Tensor
    p: Tensor
    qd0: Tensor
    steps: list[int]
    active: list[int]
    order: list[int]
    dt: float

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def total_steps(self) -> int:
        """`sum_i T_i`, the normaliser of eqs. (4) and (12)."""
        return int(sum(self.steps))

    def targets(self) -> Tensor:
        """The demonstrated `q^_t` for t = 1..T_max, flattened in rollout order (sum T_i, n).

        Row order: for each t, the `active[t]` demonstrations of the prefix (see `flatten`).
        """
        return torch.cat([self.q[: self.active[t], t] for t in range(1, len(self.active))], 0)


def make_batch(
    demos: Sequence[Any],
    dt: float,
    *,
    initial: str = "difference",
    dtype: torch.dtype = torch.float64,
) -> Batch:
    """Sort by length (longest first, then input order) and pad; see `Batch`."""
    if len(demos) == 0:
        raise TrainingDataError("no demonstrations")
    lengths = [int(np.asarray(d.q).shape[0]) - 1 for d in demos]
    order = sorted(range(len(demos)), key=lambda i: (-lengths[i], i))
    t_max = lengths[order[0]]
    n = int(np.asarray(demos[0].q).shape[1])
    q = np.empty((len(demos), t_max + 1, n))
    qd0 = np.empty((len(demos), n))
    feats = []
    for row, i in enumerate(order):
        qi = np.asarray(demos[i].q, dtype=np.float64)
        q[row, : qi.shape[0]] = qi
        q[row, qi.shape[0] :] = qi[-1]
        qd0[row] = initial_velocity(qi, dt, initial)
        feats.append(np.asarray(demos[i].features, dtype=np.float64).reshape(-1))
    steps = [lengths[i] for i in order]
    active = [sum(1 for s in steps if s >= t) for t in range(t_max + 1)]
    return Batch(
        names=[str(getattr(demos[i], "name", i)) for i in order],
        q=torch.as_tensor(q, dtype=dtype),
        p=torch.as_tensor(np.stack(feats), dtype=dtype),
        qd0=torch.as_tensor(qd0, dtype=dtype),
        steps=steps,
        active=active,
        order=order,
        dt=float(dt),
    )


def _mean_std(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = x.mean(axis=0)
    std = x.std(axis=0)
    return mean, np.maximum(std, STD_FLOOR)


def statistics(demos: Sequence[Any], dt: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-quantity (mean, std) over the demonstrations, std floored at `STD_FLOOR`.

    `q` over all samples; `qd` over the forward differences `(q_{t+1} - q_t) / dt`; `p` over
    the demonstrations' features; `dq_goal` over `q_T - q_0` (NDP's goal spread).
    """
    qs = [np.asarray(d.q, dtype=np.float64) for d in demos]
    q_all = np.concatenate(qs, 0)
    qd_all = np.concatenate([np.diff(q, axis=0) / dt for q in qs], 0)
    p_all = np.stack([np.asarray(d.features, dtype=np.float64).reshape(-1) for d in demos])
    goal = np.stack([q[-1] - q[0] for q in qs])
    out = {"q": _mean_std(q_all), "qd": _mean_std(qd_all), "p": _mean_std(p_all)}
    out["dq_goal"] = _mean_std(goal)
    return out
