"""Training side of ngf_rt (needs torch): differentiable kinematics, the policies, the file.

* `TorchKinematics`: frame positions, point Jacobians and `Jd qd` from `Robot.kinematic_tree()`.
* `MLP`, `softplus`, `metric_from_raw`, `smooth_norm`: the spec's building blocks.
* `fit_hand_pca`: the hand eigenspace from demonstrations.
* `NGFPolicy`, `RMPPolicy`, `NNPolicy`, `rollout`: the accelerations of the policy spec.
* `save_policy`, `load_policy`: the safetensors policy file (spec version 1).

The binding contract is the policy spec (`ngf-policy.md`); everything here is float64.
"""

from __future__ import annotations

from ngf_rt.train.export import load_policy, save_policy
from ngf_rt.train.kinematics import TorchKinematics
from ngf_rt.train.nets import MLP, metric_from_raw, smooth_norm, softplus
from ngf_rt.train.pca import fit_hand_pca
from ngf_rt.train.policies import (
    HandPCA,
    NGFPolicy,
    NNPolicy,
    Policy,
    RMPPolicy,
    TaskSpacePolicy,
    network_shapes,
    rollout,
)

__all__ = [
    "MLP",
    "HandPCA",
    "NGFPolicy",
    "NNPolicy",
    "Policy",
    "RMPPolicy",
    "TaskSpacePolicy",
    "TorchKinematics",
    "fit_hand_pca",
    "load_policy",
    "metric_from_raw",
    "network_shapes",
    "rollout",
    "save_policy",
    "smooth_norm",
    "softplus",
]
