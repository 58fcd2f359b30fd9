"""Rollout-time evaluators of the exportable policies: the same function, fewer torch ops.

Why: training back-propagates through hundreds of policy evaluations per epoch, and on a CPU
most of the time of `NGFPolicy.forward` goes to per-operation overhead (about a hundred small
tensor operations per call, several of them batched 23 x 23 products that torch runs one
matrix at a time) rather than to arithmetic. The evaluators here compute exactly the policy
spec's acceleration, restructured:

* kinematics of the palm by `ChainKinematics` (vectorised over the chain);
* each network's input normalisation folded into its first layer, and the part of the first
  layer that sees only the task features `p` (constant over a rollout) computed once per
  rollout: `W z + b = (W / std) u_state + [(W / std) p_part - (W / std) mean + b]`;
* `L` from raw outputs by one gather instead of an indexed write into zeros;
* `Mt = 2 J1^T M1 J1 + M2 = G G^T` with `G = [sqrt(2) J1^T L1, L2]` (one product), and
  `ft`, `ft_f` as `G R` (two right-hand sides at once);
* `Mt^-1 [ft, ft_f]` by `spd_solve`, an autograd function whose backward is one more
  Cholesky solve and one outer product (the gradient of `X = A^-1 F` is `dF = A^-1 dX`,
  `dA = -dF X^T`), instead of differentiating through the Cholesky factorisation.

They read the policy's parameters live (gradients flow to them) and precompute only from its
buffers and `p`, so build one per rollout (`fast_policy(policy, p)`), after any change to the
normalisation or the hand PCA. Results equal `policy(q, qd, p)` to rounding (tested to 1e-10).

A prefix of the batch may be evaluated (`step(q[:m], qd[:m])` uses `p[:m]`): the trainer
sorts demonstrations by length and drops finished ones from the end.
"""

from __future__ import annotations

import math
from typing import Callable, cast

import torch
from torch import Tensor, nn

from ngf_rt.train.chain import ChainKinematics
from ngf_rt.train.nets import METRIC_DIAGONAL_OFFSET, MLP, smooth_norm, softplus, tril_size
from ngf_rt.train.policies import (
    ENERGY_EPS,
    NGFPolicy,
    NNPolicy,
    Policy,
    RMPPolicy,
    TaskSpacePolicy,
)

__all__ = ["FastPolicy", "fast_policy", "spd_solve"]

Step = Callable[[Tensor, Tensor], Tensor]


class _SPDSolve(torch.autograd.Function):
    """`X = A^-1 F` for symmetric positive definite `A` (B, n, n), `F` (B, n, r)."""

    @staticmethod
    def forward(ctx: torch.autograd.function.FunctionCtx, a: Tensor, f: Tensor) -> Tensor:
        chol, info = torch.linalg.cholesky_ex(a)
        if not torch.compiler.is_compiling() and bool((info != 0).any()):
            # (compiled graphs skip this data-dependent check: a failed factorisation gives
            # NaN, which the trainer's finite-loss check reports)
            raise FloatingPointError("the policy's metric Mt is not positive definite")
        x = torch.cholesky_solve(f, chol)
        ctx.save_for_backward(chol, x)
        return x

    @staticmethod
    def backward(ctx: torch.autograd.function.FunctionCtx, gx: Tensor) -> tuple[Tensor, Tensor]:
        chol, x = ctx.saved_tensors  # type: ignore[attr-defined]
        gf = torch.cholesky_solve(gx, chol)
        return -(gf @ x.transpose(-1, -2)), gf


def spd_solve(a: Tensor, f: Tensor) -> Tensor:
    """`A^-1 F` by one Cholesky factorisation; differentiable in `A` and `F`.

    Raises FloatingPointError when `A` is not positive definite (never silently NaN).
    """
    return _SPDSolve.apply(a, f)


class _FoldedMLP:
    """An `MLP` whose first `split` inputs change per step and whose others are fixed (`p`)."""

    def __init__(self, net: MLP, split: int, fixed: Tensor | None) -> None:
        linears = [cast(nn.Linear, layer) for layer in net.layers]
        first = linears[0]
        w0 = first.weight / net.in_std  # normalisation folded into the first layer
        b0 = first.bias - w0 @ net.in_mean
        self.w_state = w0[:, :split].T
        if fixed is not None and fixed.shape[-1] > 0:
            self.const = torch.addmm(b0, fixed, w0[:, split:].T)
        else:
            self.const = b0.expand(1, -1)
        self.layers = linears[1:]

    def run(self, u: Tensor) -> tuple[Tensor, list[Tensor]]:
        const = self.const if self.const.shape[0] == 1 else self.const[: u.shape[0]]
        z = torch.addmm(const, u, self.w_state) if const.shape[0] > 1 else u @ self.w_state + const
        pre: list[Tensor] = []
        for layer in self.layers:
            pre.append(z)
            z = torch.nn.functional.linear(torch.relu(z), layer.weight, layer.bias)
        return z, pre

    def __call__(self, u: Tensor) -> Tensor:
        return self.run(u)[0]

    def norm_gradient(self, u: Tensor) -> tuple[Tensor, Tensor]:
        """Output `h` and `d |h|_e / d u` (the state inputs), as `MLP.forward_and_norm_gradient`."""
        h, pre = self.run(u)
        v = h / smooth_norm(h).unsqueeze(-1)
        for i in range(len(self.layers) - 1, -1, -1):
            v = (v @ self.layers[i].weight) * (pre[i] > 0).to(v.dtype)
        return h, v @ self.w_state.T


def _tril_gather(d: int, device: torch.device) -> tuple[Tensor, Tensor]:
    """Gather index (d*d,) into `[raw, 0]` that fills L row-major, and the raw diagonal mask."""
    rows, cols = torch.tril_indices(d, d, device=device)
    index = torch.full((d * d,), tril_size(d), dtype=torch.long, device=device)
    index[rows * d + cols] = torch.arange(tril_size(d), device=device)
    return index, rows == cols


def _lower(raw: Tensor, d: int, index: Tensor, diag: Tensor) -> Tensor:
    entries = torch.where(diag, softplus(raw) + METRIC_DIAGONAL_OFFSET, raw)
    padded = torch.cat([entries, entries.new_zeros(entries.shape[0], 1)], dim=-1)
    return padded.index_select(-1, index).view(raw.shape[0], d, d)


class FastPolicy:
    """`step(q, qd) -> qdd` for one rollout of `policy` with task features `p` (B, n_p)."""

    def __init__(self, policy: Policy, p: Tensor) -> None:
        if p.dim() != 2 or p.shape[1] != policy.n_features:
            raise ValueError(f"p must be (B, {policy.n_features}), got {tuple(p.shape)}")
        self.policy = policy
        self.kind = policy.kind
        n = policy.dof
        self.dof = n
        nets = policy.networks()
        if isinstance(policy, NNPolicy):
            self.accel = _FoldedMLP(nets["accel"], 2 * n, p)
            return
        if not isinstance(policy, TaskSpacePolicy):
            raise TypeError(f"no fast evaluator for {type(policy).__name__}")
        dtype, device = p.dtype, p.device
        k = policy.k
        self.k = k
        self.d1 = 3 + k
        self.chain = _chain_for(policy).to(dtype=dtype, device=device)
        basis, mean = policy.hand_pca.basis.to(dtype), policy.hand_pca.mean.to(dtype)
        hand = torch.zeros(n, len(policy.hand_joints), dtype=dtype, device=device)
        hand[list(policy._hand_idx), range(len(policy.hand_joints))] = 1.0
        self.hand_map = hand @ basis  # (n, k): eigen = q @ hand_map - mean @ basis
        self.hand_shift = -(mean @ basis)
        self.hand_rows = self.hand_map.T  # (k, n): the hand rows of J1
        self.index1, self.diag1 = _tril_gather(self.d1, device)
        self.index2, self.diag2 = _tril_gather(n, device)
        d1 = self.d1
        self.metric_task = _FoldedMLP(nets["metric_task"], 2 * d1, p)
        self.metric_config = _FoldedMLP(nets["metric_config"], 2 * n, p)
        if isinstance(policy, NGFPolicy):
            self.h_task = _FoldedMLP(nets["h_task"], d1, p)
            self.h_config = _FoldedMLP(nets["h_config"], n, p)
            self.damping = _FoldedMLP(nets["damping"], 2 * n, p)
        elif isinstance(policy, RMPPolicy):
            self.a_task = _FoldedMLP(nets["a_task"], 2 * d1, p)
            self.a_config = _FoldedMLP(nets["a_config"], 2 * n, p)
        else:
            raise TypeError(f"no fast evaluator for {type(policy).__name__}")

    def _task(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        x_palm, j_palm, jd_palm = self.chain.with_jacobians(q, qd)
        b = q.shape[0]
        eigen = torch.addmm(self.hand_shift.expand(b, -1), q, self.hand_map)
        x1 = torch.cat([x_palm[:, 0], eigen], dim=-1)
        j1 = torch.cat([j_palm[:, 0], self.hand_rows.expand(b, -1, -1)], dim=1)
        xd1 = torch.cat([(j_palm[:, 0] @ qd[..., None])[..., 0], qd @ self.hand_map], -1)
        jd1 = torch.cat([jd_palm[:, 0], q.new_zeros(b, self.k)], dim=-1)
        return x1, j1, xd1, jd1

    def _metric_factors(
        self, q: Tensor, qd: Tensor, x1: Tensor, xd1: Tensor, j1: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        l1 = _lower(self.metric_task(torch.cat([x1, xd1], -1)), self.d1, self.index1, self.diag1)
        l2 = _lower(self.metric_config(torch.cat([q, qd], -1)), self.dof, self.index2, self.diag2)
        u = j1.transpose(1, 2) @ l1  # (B, n, d1): J1^T L1
        return l1, l2, u

    def __call__(self, q: Tensor, qd: Tensor) -> Tensor:
        if self.kind == "nn":
            return self.accel(torch.cat([q, qd], -1))
        x1, j1, xd1, jd1 = self._task(q, qd)
        l1, l2, u = self._metric_factors(q, qd, x1, xd1, j1)
        qq = (qd * qd).sum(-1, keepdim=True)
        if self.kind == "rmp":
            a1 = self.a_task(torch.cat([x1, xd1], -1))
            a2 = self.a_config(torch.cat([q, qd], -1))
            g = torch.cat([u, l2], dim=2)
            mt = g @ g.transpose(1, 2)  # J1^T M1 J1 + M2
            r = torch.cat(
                [
                    (l1.transpose(1, 2) @ (a1 + jd1)[..., None]),
                    (l2.transpose(1, 2) @ a2[..., None]),
                ],
                dim=1,
            )
            return -spd_solve(mt, (g @ r))[..., 0]
        h1, grad = self.h_task.norm_gradient(x1)
        pi1 = h1 * (xd1 * xd1).sum(-1, keepdim=True)
        pi2 = self.h_config(q) * qq
        root2 = math.sqrt(2.0)
        g = torch.cat([root2 * u, l2], dim=2)  # Mt = 2 J1^T M1 J1 + M2 = G G^T
        mt = g @ g.transpose(1, 2)
        c = l1.transpose(1, 2) @ torch.stack([pi1 + jd1, grad + jd1], -1)  # (B,d1,2)
        lower = torch.cat(
            [
                (l2.transpose(1, 2) @ pi2[..., None]),
                pi2.new_zeros(pi2.shape[0], self.dof, 1),
            ],
            -1,
        )
        r = torch.cat([c / root2, lower], dim=1)  # ft = G r[:, :, 0], ft_f = G r[:, :, 1]
        x = spd_solve(mt, (g @ r))
        a_geo, potential = x[..., 0], x[..., 1]
        moving = qq > ENERGY_EPS
        safe_qq = torch.where(moving, qq, torch.ones_like(qq))
        along = (qd * a_geo).sum(-1, keepdim=True) / safe_qq
        projected = torch.where(moving, a_geo - qd * along, a_geo)
        b = softplus(self.damping(torch.cat([q, qd], -1)))
        return -projected - potential - b * qd


def _chain_for(policy: TaskSpacePolicy) -> ChainKinematics:
    """The palm's `ChainKinematics`, built from the policy's own tree once and cached on it."""
    kin = policy.kinematics
    if isinstance(kin, ChainKinematics):
        return kin
    chain = getattr(policy, "_palm_chain", None)
    if chain is None:
        chain = ChainKinematics(kin, policy.palm_frame)
        object.__setattr__(policy, "_palm_chain", chain)  # a cache, not a submodule
    return chain


def fast_policy(policy: Policy, p: Tensor) -> Step:
    """`step(q, qd) -> qdd`, equal to `policy(q, qd, p[:B])` for a batch prefix of size B."""
    return FastPolicy(policy, p)
