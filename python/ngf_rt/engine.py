"""The training engine from Python, without torch: the multi-step imitation loss of a set of
demonstrations under a policy file, and its exact gradient with respect to every network
parameter (back-propagation through time, computed by the Rust core).

`TrainingBatch` holds the demonstrations and every buffer once, and evaluates the loss and
gradient at any flat parameter vector (what the trainer calls each epoch);
`loss_and_gradient` is the one-call form at the file's own parameters, with the gradient as
a dict keyed by the file's tensor names.
"""

from __future__ import annotations

from collections.abc import Sequence
from os import PathLike
from typing import Any, Union

import numpy as np

from ngf_rt._core import TrainingBatch

__all__ = ["ENGINES", "TrainingBatch", "loss_and_gradient", "make_batch", "split_parameters"]

#: The trainer's engines: this module's (the Rust core) and torch autograd.
ENGINES = ("rust", "torch")

_Path = Union[str, "PathLike[str]"]


def _demos(demos_q: Sequence[Any]) -> list[np.ndarray]:
    out = []
    for i, d in enumerate(demos_q):
        a = np.asarray(d)
        if a.dtype.kind not in "iuf":
            raise ValueError(f"demonstration {i}: q must be numeric, got dtype {a.dtype}")
        if a.ndim != 2:
            raise ValueError(f"demonstration {i}: q must be a (T + 1, n) array, got {a.shape}")
        out.append(np.ascontiguousarray(a, dtype=np.float64))
    return out


def _features(features: Any, count: int) -> np.ndarray:
    f = np.asarray(features)
    if f.dtype.kind not in "iuf":
        raise ValueError(f"features must be numeric, got dtype {f.dtype}")
    if f.ndim == 1 and count == 1:
        f = f[None, :]
    if f.ndim != 2:
        raise ValueError(f"features must be an (N, n_p) array, got shape {f.shape}")
    return np.ascontiguousarray(f, dtype=np.float64)


def make_batch(
    policy_path: _Path,
    demos_q: Sequence[Any],
    features: Any,
    *,
    lam: float = 0.1,
    initial_velocity: str = "difference",
    frames: Sequence[str] | None = None,
    urdf: Any = None,
    check_urdf: bool = True,
    threads: int | None = None,
    accel_weight: float = 0.0,
) -> TrainingBatch:
    """A `TrainingBatch` from array-likes (converted to contiguous float64, checked);
    `accel_weight`: the acceleration penalty's weight (0: the paper's loss)."""
    qs = _demos(demos_q)
    return TrainingBatch(
        policy_path,
        qs,
        _features(features, len(qs)),
        lam=float(lam),
        initial_velocity=initial_velocity,
        frames=None if frames is None else [str(f) for f in frames],
        urdf=urdf,
        check_urdf=check_urdf,
        threads=threads,
        accel_weight=float(accel_weight),
    )


def split_parameters(batch: TrainingBatch, flat: np.ndarray) -> dict[str, np.ndarray]:
    """A flat parameter (or gradient) vector as `{tensor name: array of its torch shape}`."""
    out: dict[str, np.ndarray] = {}
    start = 0
    for name, shape in zip(batch.parameter_names, batch.parameter_shapes):
        size = int(np.prod(shape))
        out[name] = np.asarray(flat[start : start + size]).reshape(shape)
        start += size
    return out


def loss_and_gradient(
    policy_path: _Path,
    demos_q: Sequence[Any],
    features: Any,
    *,
    lam: float = 0.1,
    initial_velocity: str = "difference",
    frames: Sequence[str] | None = None,
    urdf: Any = None,
    check_urdf: bool = True,
    threads: int | None = None,
) -> tuple[float, dict[str, np.ndarray]]:
    """Loss (eqs. 4 and 9) of the policy file on the demonstrations, and its gradient.

    Args:
        policy_path: an ngf / rmp / nn / ngf_energy policy file.
        demos_q: per demonstration, its positions, a (T_i + 1, n) array (T_i >= 1).
        features: (N, n_p), one row of task features per demonstration.
        lam: weight of the joint-space term (Appendix D: 0.1).
        initial_velocity: "difference" ((q_1 - q_0) / dt) or "zero".
        frames: the fk frames of the loss (default: palm and the four fingertips).
        urdf: a `Robot`, a URDF path, or None for the bundled robot.
        check_urdf: compare the file's `urdf_sha256` with the robot's.
        threads: worker threads (None: every core); the result does not depend on it.

    Returns:
        `(loss, grads)`: `grads` maps every trainable tensor name of the file
        (`h_task.layers.0.weight`, ...) to an array of that tensor's shape.
    """
    batch = make_batch(
        policy_path,
        demos_q,
        features,
        lam=lam,
        initial_velocity=initial_velocity,
        frames=frames,
        urdf=urdf,
        check_urdf=check_urdf,
        threads=threads,
    )
    loss, _delta, grad = batch.evaluate(batch.parameters())
    return loss, split_parameters(batch, grad)
