"""Training side of ngf_rt (needs torch): differentiable kinematics, the policies, the file.

* `TorchKinematics`: frame positions, point Jacobians and `Jd qd` from `Robot.kinematic_tree()`
  (the torch policies' readable reference; training runs in the Rust engine).
* `MLP`, `softplus`, `metric_from_raw`, `smooth_norm`: the spec's building blocks.
* `fit_hand_pca`: the hand eigenspace from demonstrations.
* `NGFPolicy`, `RMPPolicy`, `NNPolicy`, `rollout`: the accelerations of the policy spec;
  `LSTMPolicy`, `NDPPolicy`: the torch-only baselines (`baselines.py`); `EEFGFPolicy`: the
  network over the hand-designed fabric, trained by the Rust engine only (`eef_gf.py`).
* `save_policy`, `load_policy`: the safetensors policy file (spec version 1).
* `Trainer`, `TrainConfig`: multi-step-prediction training (`trainer.py`; ngf / rmp / nn
  through the Rust training engine, `ngf_rt.TrainingBatch`, by default); `evaluate`: the
  imitation error (`metrics.py`); `commands`: the `ngf train / eval / study` commands;
  `study`: the sample-efficiency study; `compare`: its cells compared over seeds.

The binding contract is the policy spec (`ngf-policy.md`); everything here is float64 unless a
trainer is told otherwise. Names are imported on first use (PEP 562), so that
`ngf_rt.train.commands` can be imported, and the `ngf` CLI can start, without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ngf_rt.train.baselines import LSTMPolicy, NDPPolicy
    from ngf_rt.train.eef_gf import EEFGFPolicy
    from ngf_rt.train.export import load_policy, save_policy
    from ngf_rt.train.kinematics import TorchKinematics
    from ngf_rt.train.metrics import evaluate
    from ngf_rt.train.nets import MLP, metric_from_raw, smooth_norm, softplus
    from ngf_rt.train.pca import fit_hand_pca
    from ngf_rt.train.policies import (
        HandPCA,
        NGFEnergyPolicy,
        NGFPolicy,
        NNPolicy,
        Policy,
        RMPPolicy,
        TaskSpacePolicy,
        network_inputs,
        network_shapes,
        rollout,
    )
    from ngf_rt.train.trainer import TrainConfig, Trainer

_WHERE = {
    "load_policy": "export",
    "save_policy": "export",
    "TorchKinematics": "kinematics",
    "MLP": "nets",
    "metric_from_raw": "nets",
    "smooth_norm": "nets",
    "softplus": "nets",
    "fit_hand_pca": "pca",
    "HandPCA": "policies",
    "NGFPolicy": "policies",
    "NGFEnergyPolicy": "policies",
    "NNPolicy": "policies",
    "Policy": "policies",
    "RMPPolicy": "policies",
    "TaskSpacePolicy": "policies",
    "network_inputs": "policies",
    "network_shapes": "policies",
    "rollout": "policies",
    "LSTMPolicy": "baselines",
    "NDPPolicy": "baselines",
    "EEFGFPolicy": "eef_gf",
    "TrainConfig": "trainer",
    "Trainer": "trainer",
    "evaluate": "metrics",
}

__all__ = [
    "EEFGFPolicy",
    "HandPCA",
    "LSTMPolicy",
    "MLP",
    "NDPPolicy",
    "NGFEnergyPolicy",
    "NGFPolicy",
    "NNPolicy",
    "Policy",
    "RMPPolicy",
    "TaskSpacePolicy",
    "TorchKinematics",
    "TrainConfig",
    "Trainer",
    "evaluate",
    "fit_hand_pca",
    "load_policy",
    "metric_from_raw",
    "network_inputs",
    "network_shapes",
    "rollout",
    "save_policy",
    "smooth_norm",
    "softplus",
]


def __getattr__(name: str) -> Any:
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'ngf_rt.train' has no attribute {name!r}")
    value = getattr(importlib.import_module(f"ngf_rt.train.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
