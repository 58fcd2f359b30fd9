"""Building a policy of each kind from the config, with its input normalisation and hand
PCA fitted on the training demonstrations (`POLICY_BUILDERS`, `build_policy`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Callable, cast

import numpy as np
import torch
from torch import nn

import ngf_rt
from ngf_rt.train.baselines import LSTMPolicy, NDPPolicy
from ngf_rt.train.config import TrainConfig
from ngf_rt.train.data import statistics
from ngf_rt.train.nets import MLP
from ngf_rt.train.pca import fit_hand_pca
from ngf_rt.train.policies import (
    NGFEnergyPolicy,
    NGFPolicy,
    NNPolicy,
    Policy,
    RMPPolicy,
    TaskSpacePolicy,
    network_inputs,
)


def _hand_joints(robot: ngf_rt.Robot, config: TrainConfig) -> list[str]:
    if config.hand_joints is not None:
        return list(config.hand_joints)
    names = list(robot.joint_names)
    if len(names) <= 7:
        raise ValueError("cannot guess the hand joints of this robot: give hand_joints")
    return names[7:]


def _task_space_stats(
    policy: TaskSpacePolicy, demos: Sequence[Any], dt: float
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Mean and std of x1 and xd1 = J1 qd over the demonstrations (after the PCA is set)."""
    from ngf_rt.train.data import STD_FLOOR

    q = torch.as_tensor(np.concatenate([np.asarray(d.q)[:-1] for d in demos]), dtype=torch.float64)
    qd = torch.as_tensor(
        np.concatenate([np.diff(np.asarray(d.q), axis=0) / dt for d in demos]), dtype=torch.float64
    )
    with torch.no_grad():
        x1, j1, _ = policy.task_map(q, qd)
        xd1 = (j1 @ qd[..., None])[..., 0]
    out = {}
    for name, x in (("x1", x1), ("xd1", xd1)):
        arr = x.numpy()
        out[name] = (arr.mean(0), np.maximum(arr.std(0), STD_FLOOR))
    return out


def build_policy(
    config: TrainConfig,
    robot: ngf_rt.Robot,
    demos: Sequence[Any],
    dt: float,
    n_features: int,
) -> nn.Module:
    """A fresh policy of `config.policy`, seeded, with normalisation (and PCA) fitted on `demos`."""
    builder = POLICY_BUILDERS[config.policy]
    model = builder(config, robot, demos, dt, n_features)
    _scale_last_layers(model, config.init_scale)
    return model.to(config.torch_dtype)


def _scale_last_layers(model: nn.Module, scale: float) -> None:
    """Shrink the last layer of every network (weights and bias) by `scale`.

    Why: with torch's default initialisation the untrained NGF's geometry terms and the
    metrics' off-diagonal entries are large enough that explicit-Euler rollouts over the
    demonstrations' horizon (about 300 steps of 1/60 s) diverge, or make `Mt` lose positive
    definiteness in floating point, before the first gradient. Scaled by 0.1, every untrained
    policy is close to a damped, nearly isotropic system that stays near its start: the
    first rollouts are bounded and training starts from there.
    """
    if scale == 1.0:
        return
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, MLP):
                last = cast(nn.Linear, module.layers[-1])
                last.weight.mul_(scale)
                last.bias.mul_(scale)


def _fit_normalisation(policy: Policy, stats: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    inputs = network_inputs(policy.kind)
    for name, net in policy.networks().items():
        parts = inputs[name]
        mean = np.concatenate([stats[k][0] for k in parts])
        std = np.concatenate([stats[k][1] for k in parts])
        net.set_normalization(torch.as_tensor(mean), torch.as_tensor(std))


def _build_task_space(
    cls: type[TaskSpacePolicy],
) -> Callable[[TrainConfig, ngf_rt.Robot, Sequence[Any], float, int], nn.Module]:
    def build(
        config: TrainConfig, robot: ngf_rt.Robot, demos: Sequence[Any], dt: float, n_p: int
    ) -> nn.Module:
        hand = _hand_joints(robot, config)  # empty for an arm alone: k = 0, the palm alone
        idx = [list(robot.joint_names).index(j) for j in hand]
        basis, mean = fit_hand_pca([np.asarray(d.q) for d in demos], idx, k=config.k)
        policy = cls(
            robot,
            n_features=n_p,
            hand_joints=hand,
            palm_frame=config.palm_frame,
            k=config.k,
            hidden=tuple(config.hidden),
            pca_basis=basis,
            pca_mean=mean,
            seed=config.seed,
        )
        stats = statistics(demos, dt)
        stats.update(_task_space_stats(policy, demos, dt))
        _fit_normalisation(policy, stats)
        policy.integrator = config.integrator
        return policy

    return build


def _build_nn(
    config: TrainConfig, robot: ngf_rt.Robot, demos: Sequence[Any], dt: float, n_p: int
) -> nn.Module:
    policy = NNPolicy(robot, n_p, hidden=tuple(config.hidden), seed=config.seed)
    _fit_normalisation(policy, statistics(demos, dt))
    policy.integrator = config.integrator
    return policy


def _build_lstm(
    config: TrainConfig, robot: ngf_rt.Robot, demos: Sequence[Any], dt: float, n_p: int
) -> nn.Module:
    h = config.hidden
    policy = LSTMPolicy(
        robot.dof, n_p, hidden=int(h["hidden"]), head=tuple(h["head"]), seed=config.seed
    )
    stats = statistics(demos, dt)
    with torch.no_grad():
        policy.in_mean.copy_(torch.as_tensor(np.concatenate([stats["q"][0], stats["p"][0]])))
        policy.in_std.copy_(torch.as_tensor(np.concatenate([stats["q"][1], stats["p"][1]])))
        policy.v_scale.copy_(torch.as_tensor(stats["qd"][1]))
    return policy


def _build_ndp(
    config: TrainConfig, robot: ngf_rt.Robot, demos: Sequence[Any], dt: float, n_p: int
) -> nn.Module:
    from ngf_rt.train.data import STD_FLOOR

    h = config.hidden  # (widths) or {"hidden": (widths), "n_basis": k} (Table 4's sizes)
    widths, n_basis = (h["hidden"], int(h["n_basis"])) if isinstance(h, dict) else (h, 10)
    policy = NDPPolicy(robot.dof, n_p, hidden=tuple(widths), n_basis=n_basis, seed=config.seed)
    stats = statistics(demos, dt)
    q0 = np.stack([np.asarray(d.q)[0] for d in demos])
    mean = np.concatenate([q0.mean(0), stats["p"][0]])
    std = np.concatenate([np.maximum(q0.std(0), STD_FLOOR), stats["p"][1]])
    policy.set_normalization(torch.as_tensor(mean), torch.as_tensor(std))
    goal = torch.as_tensor(stats["dq_goal"][1])
    with torch.no_grad():
        policy.goal_scale.copy_(goal)
        policy.weight_scale.copy_(NDPPolicy.ALPHA * NDPPolicy.BETA * goal)
        policy.tau.fill_(float(np.mean([np.asarray(d.q).shape[0] - 1 for d in demos])) * dt)
    return policy


def _build_eef_gf(
    config: TrainConfig, robot: ngf_rt.Robot, demos: Sequence[Any], dt: float, n_p: int
) -> nn.Module:
    from ngf_rt.train.eef_gf import EEFGFPolicy

    fabric = ngf_rt.Fabric(robot, config.fabric)
    policy = EEFGFPolicy(
        robot,
        n_p,
        fabric_config=fabric.config(),
        hidden=tuple(config.hidden),
        seed=config.seed,
    )
    policy.fit(robot, demos)
    return policy


POLICY_BUILDERS: dict[
    str, Callable[[TrainConfig, ngf_rt.Robot, Sequence[Any], float, int], nn.Module]
] = {
    "ngf": _build_task_space(NGFPolicy),
    "ngf_energy": _build_task_space(NGFEnergyPolicy),
    "rmp": _build_task_space(RMPPolicy),
    "nn": _build_nn,
    "lstm": _build_lstm,
    "ndp": _build_ndp,
    "eef_gf": _build_eef_gf,
}
