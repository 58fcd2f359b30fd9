"""Torch-file I/O of trained policies: `save_trained` (the policy file for ngf / rmp / nn,
a torch file for lstm / ndp) and `load_trained`; checkpoint size checks."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

import ngf_rt
from ngf_rt._atomic import atomic_path
from ngf_rt.train.baselines import LSTMPolicy, NDPPolicy, SequencePolicy
from ngf_rt.train.config import TrainConfig
from ngf_rt.train.export import save_policy
from ngf_rt.train.policies import Policy


def _widths(hidden: Any) -> list[int]:
    if isinstance(hidden, dict):
        return [w for v in hidden.values() for w in _widths(v)]
    if isinstance(hidden, (list, tuple)):
        return [w for v in hidden for w in _widths(v)]
    return [int(hidden)] if isinstance(hidden, (int, float)) else []


def _check_checkpoint_sizes(path: str | Path, config: TrainConfig, ckpt: dict[str, Any]) -> None:
    """Refuse a checkpoint whose config asks for networks wider than its own tensors before
    anything is built from it (a 2 MB file must not be able to ask for 176 GB)."""
    model = ckpt.get("model")
    if not isinstance(model, dict) or not model:
        raise ValueError(f"{path}: the checkpoint holds no model tensors")
    biggest = max((int(d) for t in model.values() for d in getattr(t, "shape", ())), default=0)
    widths = _widths(config.hidden)
    if any(w > biggest for w in widths):
        raise ValueError(
            f"{path}: the checkpoint's config asks for hidden sizes {widths}, but its tensors "
            f"are at most {biggest} wide: damaged or forged"
        )


def save_trained(
    policy: nn.Module,
    path: str | Path,
    *,
    dt: float,
    feature_names: Sequence[str],
    urdf_sha256: str | None,
    urdf_path: str | Path | None,
    task: str | None,
    training: dict[str, Any],
) -> Path:
    """ngf / rmp / nn: the spec's safetensors policy file (float64); eef_gf: the same format's
    version 2 (its network and the fabric's parameters). lstm / ndp: a torch file.

    The torch file (`torch.save` of a dict) holds `kind`, the constructor `config`, the
    `state_dict`, `dt`, `feature_names` and `training`; `load_trained` reads both kinds.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    from ngf_rt.train.eef_gf import EEFGFPolicy, save_eef_gf

    if isinstance(policy, EEFGFPolicy):
        save_eef_gf(
            policy,
            path,
            dt=dt,
            feature_names=feature_names,
            urdf_sha256=urdf_sha256,
            task=task,
            training=training,
        )
        return path
    if isinstance(policy, Policy):
        save_policy(
            policy,
            path,
            dt=dt,
            feature_names=feature_names,
            urdf_path=urdf_path,
            urdf_sha256=urdf_sha256,
            task=task,
            training=training,
        )
        return path
    if not isinstance(policy, SequencePolicy):
        raise TypeError(f"cannot save a {type(policy).__name__}")
    blob = {
        "format": "ngf_rt.torch_policy",
        "version": 1,
        "kind": policy.kind,
        "config": policy.config(),
        "state_dict": {k: v.double() for k, v in policy.state_dict().items()},
        "dt": float(dt),
        "feature_names": list(feature_names),
        "task": task,
        "training": training,
    }
    with atomic_path(path) as tmp:
        torch.save(blob, tmp)
    return path


def _policy_kind(path: Path) -> str | None:
    """The `policy` of a policy file's metadata (None when unreadable: the readers say why)."""
    import json

    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="numpy") as f:
            kind = json.loads((f.metadata() or {}).get("ngf_rt", "{}")).get("policy")
    except Exception:  # noqa: BLE001 - any unreadable file: left to the validating readers
        return None
    return kind if isinstance(kind, str) else None


def load_trained(path: str | Path, robot: ngf_rt.Robot) -> tuple[nn.Module, dict[str, Any]]:
    """Read what `save_trained` wrote: `(policy module, info)`; info has `kind`, `dt`, ..."""
    from ngf_rt.train.export import load_policy

    path = Path(path)
    with path.open("rb") as fh:
        is_zip = fh.read(2) == b"PK"  # torch.save writes a zip archive; safetensors does not
    if not is_zip:
        if _policy_kind(path) == "eef_gf":
            from ngf_rt.train.eef_gf import load_eef_gf

            eef = load_eef_gf(path, robot)
            meta_e: dict[str, Any] = dict(getattr(eef, "metadata", {}))
            info_e = {k: meta_e.get(k) for k in ("dt", "feature_names", "task", "training")}
            info_e["kind"] = "eef_gf"
            return eef, info_e
        policy = load_policy(path, robot)
        meta: dict[str, Any] = dict(getattr(policy, "metadata", {}))
        info = {k: meta.get(k) for k in ("dt", "feature_names", "task", "training")}
        info["kind"] = meta["policy"]
        return policy, info
    blob = torch.load(str(path), map_location="cpu", weights_only=True)
    if not isinstance(blob, dict) or blob.get("format") != "ngf_rt.torch_policy":
        raise ValueError(f"{path}: neither a policy file nor an ngf_rt torch policy")
    kind = blob["kind"]
    cfg = dict(blob["config"])
    model: SequencePolicy
    if kind == "lstm":
        model = LSTMPolicy(cfg["dof"], cfg["n_features"], hidden=cfg["hidden"], head=cfg["head"])
    elif kind == "ndp":
        model = NDPPolicy(
            cfg["dof"], cfg["n_features"], hidden=cfg["hidden"], n_basis=cfg["n_basis"]
        )
    else:
        raise ValueError(f"{path}: unknown torch policy kind {kind!r}")
    model.load_state_dict(blob["state_dict"])
    info = {k: blob.get(k) for k in ("kind", "dt", "feature_names", "task", "training")}
    return model.eval(), info
