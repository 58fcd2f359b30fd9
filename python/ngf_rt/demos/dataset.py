"""The demonstration data set format (HDF5, version 1): `Demo`, `DemoSet` and their validation
(the reader is `hdf5.py`, the importers `importers.py`).

Why one strict format: training, the sample-efficiency study and evaluation all read it, and
a user's own recordings enter the project only through it. So the reader refuses anything it
cannot vouch for (a missing attribute, a wrong version, a wrong shape, a NaN, joint names
that are not the robot's) with a `ValueError` that names the problem, and the writer and the
importers run the same validation before they write.

Layout (the full description, for people writing their own files, is `docs/demos.md`):

    /                     attrs: format = "ngf_rt.demos", version = 1, task, dt,
                                 joint_names (JSON list), feature_names (JSON list),
                                 urdf_sha256; optional source (JSON object)
    /demos/<name>/q            (T + 1, n) float64   commanded joint positions, row 0 at t = 0
    /demos/<name>/features     (n_p,)     float64   the task features p
    /demos/<name>/object_pose  (7,)       float64   x, y, z, qw, qx, qy, qz (qw >= 0)
                          attrs: split ("train" | "test"), seed (integer >= 0)

Same content, same bytes: datasets are written without timestamps and in name order, so a
generator with a fixed seed makes byte-identical files.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["FORMAT", "VERSION", "Demo", "DemoSet"]

FORMAT = "ngf_rt.demos"
VERSION = 1
_SPLITS = ("train", "test")
_NAME = re.compile(r"^(?!\.+$)[A-Za-z0-9_.\-]+$")  # an HDF5 group name; not "." or ".."
_QUAT_TOL = 1e-6  # |norm - 1| allowed in a stored quaternion
_IMPORT_QUAT_TOL = 1e-3  # importers normalise quaternions this close to unit norm
_LIMIT_TOL = 1e-6  # rad (or m) a stored q may pass a position limit by


@dataclass
class Demo:
    """One demonstration: commanded joint positions q (T + 1, n) sampled every `dt`."""

    name: str
    q: np.ndarray
    features: np.ndarray
    object_pose: np.ndarray
    split: str
    seed: int

    @property
    def steps(self) -> int:
        """T, the number of steps (q has T + 1 rows)."""
        return int(self.q.shape[0]) - 1


@dataclass
class DemoSet:
    """A demonstration set: the file's attributes and its demonstrations (in name order)."""

    task: str
    dt: float
    joint_names: list[str]
    feature_names: list[str]
    urdf_sha256: str
    demos: list[Demo]
    source: dict[str, Any] = field(default_factory=dict)

    @property
    def train(self) -> list[Demo]:
        """The demonstrations of the training split."""
        return [d for d in self.demos if d.split == "train"]

    @property
    def test(self) -> list[Demo]:
        """The demonstrations of the test split."""
        return [d for d in self.demos if d.split == "test"]

    def __len__(self) -> int:
        return len(self.demos)

    def __getitem__(self, name: str) -> Demo:
        for d in self.demos:
            if d.name == name:
                return d
        raise KeyError(name)

    def validate(self, robot: object | None = None, *, check_urdf: bool = True) -> None:
        """Raise ValueError naming the first problem (see `load_demos` for what is checked)."""
        _validate_header(self.task, self.dt, self.joint_names, self.feature_names, self.urdf_sha256)
        if not self.demos:
            raise ValueError("the set holds no demonstrations")
        seen = set()
        for d in self.demos:
            if d.name in seen:
                raise ValueError(f"demonstration name {d.name!r} appears twice")
            seen.add(d.name)
            _validate_demo(d, len(self.joint_names), self.feature_names)
        if robot is not None:
            _validate_robot(self, robot, check_urdf)


# --------------------------------------------------------------------------------------
# Validation


def _validate_header(
    task: object, dt: object, joint_names: object, feature_names: object, urdf_sha256: object
) -> None:
    if not isinstance(task, str) or not task:
        raise ValueError(f"attribute 'task' must be a non-empty string, got {task!r}")
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"attribute 'dt' must be a positive finite number of seconds, got {dt!r}")
    for key, names in (("joint_names", joint_names), ("feature_names", feature_names)):
        if not isinstance(names, list) or not all(isinstance(s, str) and s for s in names):
            raise ValueError(f"attribute {key!r} must be a JSON list of non-empty strings")
        if len(set(names)) != len(names):
            raise ValueError(f"attribute {key!r} has repeated names")
    if not joint_names:
        raise ValueError("attribute 'joint_names' is empty")
    if not isinstance(urdf_sha256, str) or not re.fullmatch(r"[0-9a-f]{64}", urdf_sha256):
        raise ValueError(
            f"attribute 'urdf_sha256' must be 64 lowercase hex digits, got {urdf_sha256!r}"
        )


def _quaternion_groups(names: Sequence[str]) -> list[int]:
    """Start indices of (prefix_qw, prefix_qx, prefix_qy, prefix_qz) runs among feature names."""
    out = []
    for i in range(len(names) - 3):
        if names[i].endswith("_qw"):
            prefix = names[i][:-3]
            if list(names[i : i + 4]) == [f"{prefix}_q{c}" for c in "wxyz"]:
                out.append(i)
    return out


def _check_quaternion(q: np.ndarray, what: str) -> None:
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > _QUAT_TOL:
        raise ValueError(
            f"{what}: quaternion (qw, qx, qy, qz) must have unit norm, got norm {n:.9g}"
        )
    if q[0] < 0:
        raise ValueError(f"{what}: quaternion must have qw >= 0, got qw = {q[0]:.9g}")
    if q[0] == 0 and q[1 + int(np.argmax(np.abs(q[1:])))] < 0:
        raise ValueError(
            f"{what}: a half-turn quaternion (qw = 0) must have its largest component positive"
        )


def _validate_demo(d: Demo, n: int, feature_names: Sequence[str]) -> None:
    where = f"demonstration {d.name!r}"
    if not isinstance(d.name, str) or not _NAME.match(d.name):
        raise ValueError(f"demonstration name {d.name!r} must be letters, digits, '_', '-' or '.'")
    for key, arr, shape in (
        ("q", d.q, None),
        ("features", d.features, (len(feature_names),)),
        ("object_pose", d.object_pose, (7,)),
    ):
        if not isinstance(arr, np.ndarray) or arr.dtype != np.float64:
            raise ValueError(
                f"{where}: {key!r} must be a float64 array, got {getattr(arr, 'dtype', type(arr))}"
            )
        if shape is not None and arr.shape != shape:
            raise ValueError(f"{where}: {key!r} must have shape {shape}, got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{where}: {key!r} holds NaN or infinite values")
    if d.q.ndim != 2 or d.q.shape[1] != n or d.q.shape[0] < 2:
        raise ValueError(f"{where}: 'q' must have shape (T + 1, {n}) with T >= 1, got {d.q.shape}")
    _check_quaternion(d.object_pose[3:], f"{where}: 'object_pose'")
    for i in _quaternion_groups(feature_names):
        _check_quaternion(d.features[i : i + 4], f"{where}: features {feature_names[i][:-3]}_q*")
    if d.split not in _SPLITS:
        raise ValueError(f"{where}: attribute 'split' must be 'train' or 'test', got {d.split!r}")
    if isinstance(d.seed, bool) or not isinstance(d.seed, (int, np.integer)) or d.seed < 0:
        raise ValueError(f"{where}: attribute 'seed' must be an integer >= 0, got {d.seed!r}")


def _validate_robot(s: DemoSet, robot: Any, check_urdf: bool) -> None:
    names = list(robot.joint_names)
    if s.joint_names != names:
        missing = [j for j in names if j not in s.joint_names]
        extra = [j for j in s.joint_names if j not in names]
        detail = (
            f"missing {missing}, unknown {extra}"
            if missing or extra
            else "same names, different order"
        )
        raise ValueError(f"joint_names do not match the robot {robot.name!r} ({detail})")
    if check_urdf and s.urdf_sha256 != robot.urdf_sha256:
        raise ValueError(
            f"urdf_sha256 {s.urdf_sha256[:12]}... is not the robot's URDF "
            f"({robot.urdf_sha256[:12]}...); pass check_urdf=False to load it anyway"
        )
    lim = np.asarray(robot.position_limits)
    for d in s.demos:
        low = d.q < lim[:, 0] - _LIMIT_TOL
        high = d.q > lim[:, 1] + _LIMIT_TOL
        if low.any() or high.any():
            t, j = np.argwhere(low | high)[0]
            raise ValueError(
                f"demonstration {d.name!r}: q[{t}, {names[j]}] = {d.q[t, j]:.6g} is outside the "
                f"position limits [{lim[j, 0]:.6g}, {lim[j, 1]:.6g}]"
            )
