"""The policy's building blocks: the MLP, softplus, the metric from raw outputs, the smooth norm.

Every formula is the one in the policy spec (`ngf-policy.md`, "Building blocks"), written so
that the Rust runtime can repeat the same arithmetic.

Initialisation: an `MLP` built with a `torch.Generator` draws its parameters exactly as torch's
default `nn.Linear` initialisation does (weight: `kaiming_uniform_(a=sqrt(5))`, i.e.
U(-1/sqrt(in), 1/sqrt(in)); bias: U(-1/sqrt(in), 1/sqrt(in))), from that generator, layer by
layer, weight before bias. Without a generator it is plain `nn.Linear` (torch's global RNG).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import torch
from torch import Tensor, nn

__all__ = ["MLP", "metric_from_raw", "smooth_norm", "softplus"]

#: Added to each softplus'ed diagonal entry of the metric's Cholesky factor.
METRIC_DIAGONAL_OFFSET = 1e-5
#: Inside the square root of the smooth norm.
SMOOTH_NORM_EPS = 1e-12


def softplus(z: Tensor) -> Tensor:
    """`max(z, 0) + log1p(exp(-|z|))`, exactly (unlike `F.softplus`, no switch to identity)."""
    return torch.clamp_min(z, 0.0) + torch.log1p(torch.exp(-torch.abs(z)))


def smooth_norm(v: Tensor) -> Tensor:
    """`|v|_e = sqrt(v.v + 1e-12)` over the last axis."""
    return torch.sqrt((v * v).sum(dim=-1) + SMOOTH_NORM_EPS)


def tril_size(d: int) -> int:
    """Number of raw outputs, `d (d + 1) / 2`, for a d x d metric."""
    return d * (d + 1) // 2


def metric_from_raw(r: Tensor, d: int) -> Tensor:
    """SPD metric `M = L L^T` from raw outputs `r` (..., d(d+1)/2) -> (..., d, d).

    `L` is lower triangular, filled in `torch.tril_indices(d, d)` order ((0,0), (1,0), (1,1),
    (2,0), ...); each diagonal entry `L_ii` is replaced by `softplus(L_ii) + 1e-5`.
    """
    if r.shape[-1] != tril_size(d):
        raise ValueError(f"metric_from_raw: expected {tril_size(d)} raw entries for d={d}")
    rows, cols = torch.tril_indices(d, d, device=r.device)
    on_diagonal = rows == cols
    entries = torch.where(on_diagonal, softplus(r) + METRIC_DIAGONAL_OFFSET, r)
    lower = r.new_zeros(r.shape[:-1] + (d, d))
    lower[..., rows, cols] = entries
    return lower @ lower.transpose(-1, -2)


class MLP(nn.Module):
    """`u -> z0 = (u - in_mean) / in_std -> z_{i+1} = W_i z_i + b_i`, ReLU between layers.

    Args:
        inputs: input size.
        hidden: hidden layer sizes (may be empty: one linear layer).
        outputs: output size.
        generator: draw the initial parameters from it (see the module docstring).

    Buffers `in_mean`, `in_std` (inputs,) start at 0 and 1; `layers` is an `nn.ModuleList` of
    float64 `nn.Linear`, so parameters are `layers.{i}.weight` (out x in) and `layers.{i}.bias`.
    """

    in_mean: Tensor
    in_std: Tensor

    def __init__(
        self,
        inputs: int,
        hidden: Sequence[int],
        outputs: int,
        *,
        generator: torch.Generator | None = None,
    ) -> None:
        super().__init__()
        sizes = [int(inputs), *(int(h) for h in hidden), int(outputs)]
        if any(s <= 0 for s in sizes):
            raise ValueError(f"MLP sizes must be positive, got {sizes}")
        self.inputs = sizes[0]
        self.hidden = tuple(sizes[1:-1])
        self.outputs = sizes[-1]
        self.register_buffer("in_mean", torch.zeros(self.inputs, dtype=torch.float64))
        self.register_buffer("in_std", torch.ones(self.inputs, dtype=torch.float64))
        layers = []
        for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
            if generator is None:
                layers.append(nn.Linear(fan_in, fan_out, dtype=torch.float64))
                continue
            layer = torch.nn.utils.skip_init(nn.Linear, fan_in, fan_out, dtype=torch.float64)
            with torch.no_grad():
                nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
                bound = 1.0 / math.sqrt(fan_in)
                nn.init.uniform_(layer.bias, -bound, bound, generator=generator)
            layers.append(layer)
        self.layers = nn.ModuleList(layers)

    def set_normalization(
        self, mean: Tensor | Sequence[float], std: Tensor | Sequence[float]
    ) -> None:
        """Set `in_mean`, `in_std` (shape (inputs,)); refuses non-finite values or `std <= 0`."""
        mean_t = torch.as_tensor(mean, dtype=torch.float64).reshape(-1)
        std_t = torch.as_tensor(std, dtype=torch.float64).reshape(-1)
        for name, t in (("mean", mean_t), ("std", std_t)):
            if t.shape != (self.inputs,):
                raise ValueError(f"{name} must have shape ({self.inputs},), got {tuple(t.shape)}")
            if not torch.isfinite(t).all():
                raise ValueError(f"{name} has non-finite entries")
        if not (std_t > 0).all():
            raise ValueError("std must be > 0 everywhere")
        with torch.no_grad():
            self.in_mean.copy_(mean_t)
            self.in_std.copy_(std_t)

    def _run(self, u: Tensor) -> tuple[Tensor, list[Tensor]]:
        """Output and the pre-activations of the hidden layers."""
        if u.shape[-1] != self.inputs:
            raise ValueError(f"MLP expects {self.inputs} inputs, got {u.shape[-1]}")
        z = (u - self.in_mean) / self.in_std
        pre: list[Tensor] = []
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            z = layer(z)
            if i < last:
                pre.append(z)
                z = torch.relu(z)
        return z, pre

    def forward(self, u: Tensor) -> Tensor:
        """(..., inputs) -> (..., outputs)."""
        return self._run(u)[0]

    def forward_and_norm_gradient(self, u: Tensor, idx: Sequence[int]) -> tuple[Tensor, Tensor]:
        """`h = MLP(u)` and `d |h|_e / d u[idx]`, the latter computed analytically.

        The gradient back-propagates `v = h / |h|_e` through the layers (`v <- v W_i`, times the
        ReLU mask `z_i > 0` of the layer below), then divides by `in_std[idx]`. It is made of
        torch ops, so it is itself differentiable (the masks count as constants).
        """
        h, pre = self._run(u)
        v = h / smooth_norm(h).unsqueeze(-1)
        for i in range(len(self.layers) - 1, -1, -1):
            v = v @ cast(nn.Linear, self.layers[i]).weight
            if i > 0:
                v = v * (pre[i - 1] > 0).to(v.dtype)
        index = torch.as_tensor(list(idx), dtype=torch.long, device=u.device)
        return h, v.index_select(-1, index) / self.in_std.index_select(0, index)
