"""Write and read the policy file (format version 1: docs/policy-file.md).

A safetensors file of float64 C-order tensors (`N.in_mean`, `N.in_std`, `N.layers.{i}.weight`,
`N.layers.{i}.bias` per network `N`; `hand_pca.basis`, `hand_pca.mean` for ngf/rmp) with one
metadata key, `"ngf_rt"`, holding the JSON description. `load_policy` validates through the
Rust reader (one validator for both sides) and refuses a bad file with a `ValueError` that
names the problem.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Union, cast

import numpy as np
import torch
from safetensors import safe_open
from safetensors.numpy import save_file

import ngf_rt
from ngf_rt._atomic import atomic_path
from ngf_rt.train.policies import (
    POLICY_KINDS,
    NNPolicy,
    Policy,
    TaskSpacePolicy,
    network_shapes,
)

__all__ = ["FORMAT", "VERSION", "load_policy", "save_policy"]

FORMAT = "ngf_rt.policy"
VERSION = 1
METADATA_KEY = "ngf_rt"

PathLike = Union[str, Path]


def _sha256(path: PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _expected_tensors(meta: Mapping[str, Any], n_h: int, k: int) -> dict[str, tuple[int, ...]]:
    shapes: dict[str, tuple[int, ...]] = {}
    for name, net in meta["networks"].items():
        sizes = [net["inputs"], *net["hidden"], net["outputs"]]
        shapes[f"{name}.in_mean"] = (net["inputs"],)
        shapes[f"{name}.in_std"] = (net["inputs"],)
        for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
            shapes[f"{name}.layers.{i}.weight"] = (fan_out, fan_in)
            shapes[f"{name}.layers.{i}.bias"] = (fan_out,)
    if meta["policy"] != "nn":
        shapes["hand_pca.basis"] = (n_h, k)
        shapes["hand_pca.mean"] = (n_h,)
    return shapes


def _check_tensors(
    tensors: Mapping[str, np.ndarray], expected: Mapping[str, tuple[int, ...]], where: str
) -> None:
    missing = sorted(set(expected) - set(tensors))
    if missing:
        raise ValueError(f"{where}: missing tensor(s) {missing}")
    extra = sorted(set(tensors) - set(expected))
    if extra:
        raise ValueError(f"{where}: unexpected tensor(s) {extra}")
    for name, shape in expected.items():
        t = tensors[name]
        if t.dtype != np.float64:
            raise ValueError(f"{where}: tensor {name} has dtype {t.dtype}, expected float64")
        if tuple(t.shape) != tuple(shape):
            raise ValueError(f"{where}: tensor {name} has shape {tuple(t.shape)}, expected {shape}")
        if not np.isfinite(t).all():
            raise ValueError(f"{where}: tensor {name} has non-finite values")
        if name.endswith(".in_std") and not (t > 0).all():
            raise ValueError(f"{where}: tensor {name} has entries <= 0")


def save_policy(
    policy: Policy,
    path: PathLike,
    *,
    dt: float,
    feature_names: Sequence[str],
    urdf_path: PathLike | None = None,
    task: Any = None,
    training: Mapping[str, Any] | None = None,
    urdf_sha256: str | None = None,
) -> None:
    """Write `policy` (an `NGFPolicy`, `RMPPolicy` or `NNPolicy`) to a policy file.

    Args:
        policy: the policy module.
        path: output file.
        dt: the training step in seconds (> 0).
        feature_names: the names of the n_p task features, in `p` order.
        urdf_path: the URDF trained with; its sha256 is recorded as `urdf_sha256`.
        task: optional task description (any JSON value).
        training: optional free-form JSON object (data set, epochs, seed, losses).
        urdf_sha256: the digest to record when `urdf_path` is not given (e.g. a loaded
            robot's `urdf_sha256`).
    """
    kind = getattr(policy, "kind", None)
    if kind not in POLICY_KINDS or not isinstance(policy, POLICY_KINDS[kind]):
        raise ValueError(f"save_policy: not a known policy module: {type(policy).__name__}")
    features = [str(f) for f in feature_names]
    if len(features) != policy.n_features:
        raise ValueError(
            f"save_policy: {len(features)} feature_names for a policy with "
            f"{policy.n_features} features"
        )
    if (
        isinstance(dt, bool)
        or not isinstance(dt, (int, float))
        or not (math.isfinite(dt) and dt > 0)
    ):
        raise ValueError(f"save_policy: dt must be a positive finite number, got {dt!r}")
    meta: dict[str, Any] = {
        "format": FORMAT,
        "version": VERSION,
        "policy": kind,
        "dof": policy.dof,
        "joint_names": list(policy.joint_names),
    }
    if isinstance(policy, TaskSpacePolicy):
        meta["palm_frame"] = policy.palm_frame
        meta["hand_joints"] = list(policy.hand_joints)
    else:
        meta["hand_joints"] = []
    meta["feature_names"] = features
    meta["dt"] = float(dt)
    if policy.integrator != "explicit_euler":  # the spec's is the key's absence
        meta["integrator"] = policy.integrator
    meta["networks"] = {
        name: {
            "hidden": list(net.hidden),
            "activation": "relu",
            "inputs": net.inputs,
            "outputs": net.outputs,
        }
        for name, net in policy.networks().items()
    }
    if urdf_path is not None:
        meta["urdf_sha256"] = _sha256(urdf_path)
    elif urdf_sha256 is not None:
        meta["urdf_sha256"] = str(urdf_sha256)
    if task is not None:
        meta["task"] = task
    meta["created_by"] = f"ngf_rt {ngf_rt.__version__}"
    if training is not None:
        meta["training"] = dict(training)
    tensors = {
        name: np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float64)
        for name, t in policy.state_dict().items()
    }
    n_h, k = tuple(policy.hand_pca.basis.shape) if isinstance(policy, TaskSpacePolicy) else (0, 0)
    _check_tensors(tensors, _expected_tensors(meta, n_h, k), "save_policy")
    try:
        text = json.dumps(meta, allow_nan=False)  # strict JSON: the Rust reader refuses NaN
    except (TypeError, ValueError) as e:
        raise ValueError(f"save_policy: metadata is not strict JSON (task/training?): {e}") from e
    with atomic_path(path) as tmp:  # a kill mid-write leaves the old file or the new one
        save_file(tensors, str(tmp), metadata={METADATA_KEY: text})


def load_policy(path: PathLike, robot: ngf_rt.Robot, *, check_urdf: bool = True) -> Policy:
    """Read a policy file into the matching torch policy module (float64, eval mode).

    Args:
        path: the policy file.
        robot: the robot it is run with; joint names, palm frame and hand joints must exist
            in it (and the joint order must be the robot's).
        check_urdf: when the file records `urdf_sha256`, it must equal `robot.urdf_sha256`
            (the digest of the robot's URDF text); `False` skips that check.

    Returns:
        The policy module; the file's JSON metadata is kept as its `metadata` attribute.

    Raises:
        ValueError: the file is not a valid policy file for this robot (the message says why).
    """
    # One validator: the Rust reader checks the file against the robot (format, version,
    # kind, every tensor, the metadata's names, the PCA basis, urdf_sha256) and refuses it
    # with a `PolicyFileError` (a ValueError) naming the problem.
    if not Path(path).exists():
        raise FileNotFoundError(f"no such policy file: {path}")
    ngf_rt.Policy.load(str(path), urdf=robot, check_urdf=check_urdf)
    with safe_open(str(path), framework="numpy") as f:
        meta = json.loads((f.metadata() or {})[METADATA_KEY])
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    kind = meta["policy"]
    n_features = len(meta["feature_names"])
    nets = meta["networks"]
    k = 0 if kind == "nn" else int(tensors["hand_pca.basis"].shape[1])
    expected = network_shapes(kind, robot.dof, k, n_features)
    hidden = {name: nets[name]["hidden"] for name in expected}
    # seed=0 only keeps torch's global RNG untouched: load_state_dict overwrites every parameter
    policy: Policy
    if kind == "nn":
        policy = NNPolicy(robot, n_features, hidden, joint_names=meta["joint_names"], seed=0)
    else:
        policy = cast(type[TaskSpacePolicy], POLICY_KINDS[kind])(
            robot,
            n_features=n_features,
            hand_joints=meta["hand_joints"],
            palm_frame=meta["palm_frame"],
            k=k,
            hidden=hidden,
            pca_basis=tensors["hand_pca.basis"],
            pca_mean=tensors["hand_pca.mean"],
            joint_names=meta["joint_names"],
            seed=0,
        )
    state = {name: torch.from_numpy(np.array(t, dtype=np.float64)) for name, t in tensors.items()}
    policy.load_state_dict(state, strict=True)
    policy.metadata = meta
    policy.integrator = str(meta.get("integrator", "explicit_euler"))
    return policy.eval()
