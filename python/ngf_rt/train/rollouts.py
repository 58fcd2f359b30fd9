"""Batched rollouts of any trainable policy from its demonstrations' initial states.

Two transitions (Appendix D):

* acceleration policies (`ngf`, `rmp`, `nn`), eq. (7), explicit Euler exactly as the runtime's
  Algorithm 2: `q_{t+1} = q_t + qd_t dt`, `qd_{t+1} = qd_t + pi(q_t, qd_t, p) dt`;
* sequence policies (`lstm`, `ndp`, see `baselines.py`): their own `start` / `advance`
  (eq. (8) for the LSTM's velocity action, the DMP's Euler integration for NDP).

All demonstrations of a `Batch` are rolled out together; at step t only the prefix of
demonstrations that still need a state is computed (`Batch.active`), and the policy is not
evaluated for a state whose successor's velocity nobody needs (the last step of each
demonstration). The result is differentiable: training back-propagates through all of it
(full back-propagation through time).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Union

import numpy as np
import torch
from torch import Tensor, nn

from ngf_rt.train.baselines import SequencePolicy
from ngf_rt.train.data import Batch, make_batch
from ngf_rt.train.policies import Policy

__all__ = ["TrainablePolicy", "rollout_demos", "simulate", "unflatten"]

TrainablePolicy = Union[Policy, SequencePolicy]


def simulate(policy: nn.Module, batch: Batch, accelerations: list[Tensor] | None = None) -> Tensor:
    """Rollout positions `q_t`, t = 1..T_max, flattened like `Batch.targets()` (sum T_i, n).

    Args:
        policy: an acceleration `Policy` (evaluated as `policy(q, qd, p)`, the readable
            reference; the Rust engine is the fast path) or a `SequencePolicy`.
        batch: the demonstrations (initial states, features, lengths).
        accelerations: where given (acceleration policies only), every evaluated step's
            `qdd` (rows still running) is appended to it: the acceleration penalty's terms.
    """
    dt = batch.dt
    active = batch.active
    horizon = len(active) - 1
    q, qd, p = batch.q[:, 0], batch.qd0, batch.p
    out: list[Tensor] = []
    if isinstance(policy, SequencePolicy):
        if accelerations is not None:
            raise ValueError(f"{type(policy).__name__} has no accelerations to penalise")
        state = policy.start(q, qd, p)
        for t in range(horizon):
            m = active[t + 1]
            state = policy.advance((state[0][:m], *state[1:]), dt)
            out.append(state[0])
        return torch.cat(out, 0)
    if not isinstance(policy, Policy):
        raise TypeError(f"cannot roll out a {type(policy).__name__}")
    if policy.integrator == "semi_implicit_euler":
        # qd_{t+1} = qd_t + qdd_t dt, q_{t+1} = q_t + qd_{t+1} dt: the rows still running at t + 1
        for t in range(horizon):
            m1 = active[t + 1]
            qdd = policy(q[:m1], qd[:m1], p[:m1])
            if accelerations is not None:
                accelerations.append(qdd)
            qd = qd[:m1] + qdd * dt
            q = q[:m1] + qd * dt
            out.append(q)
        return torch.cat(out, 0)
    for t in range(horizon):
        m1 = active[t + 1]
        m2 = active[t + 2] if t + 2 <= horizon else 0
        q_next = q[:m1] + qd[:m1] * dt
        if m2 > 0:
            qdd = policy(q[:m2], qd[:m2], p[:m2])
            if accelerations is not None:
                accelerations.append(qdd)
            qd = qd[:m2] + qdd * dt
        q = q_next
        out.append(q)
    return torch.cat(out, 0)


def unflatten(flat: Tensor | np.ndarray, batch: Batch) -> list[np.ndarray]:
    """Per-demonstration rollouts (T_i + 1, n), q_0 first, in the *input* order of the batch."""
    arr = flat.detach().cpu().numpy() if isinstance(flat, Tensor) else np.asarray(flat)
    q0 = batch.q[:, 0].detach().cpu().numpy()
    rows: list[list[np.ndarray]] = [[q0[i]] for i in range(batch.size)]
    start = 0
    for t in range(1, len(batch.active)):
        m = batch.active[t]
        for i in range(m):
            rows[i].append(arr[start + i])
        start += m
    by_row = [np.stack(r) for r in rows]
    out: list[np.ndarray] = [np.empty(0)] * batch.size
    for row, i in enumerate(batch.order):
        out[i] = by_row[row]
    return out


def rollout_demos(
    policy: nn.Module,
    demos: Sequence[Any],
    dt: float,
    *,
    initial: str = "difference",
) -> list[np.ndarray]:
    """Torch rollouts (no gradient) of `policy` from each demonstration's initial state.

    Returns one (T_i + 1, n) float64 array per demonstration, in the order given.
    """
    dtype = next(iter(policy.parameters())).dtype
    batch = make_batch(demos, dt, initial=initial, dtype=dtype)
    with torch.no_grad():
        flat = simulate(policy, batch)
    return [r.astype(np.float64) for r in unflatten(flat, batch)]
