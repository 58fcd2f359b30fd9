"""The baselines that are not acceleration policies: LSTM (Appendix E.3) and NDP (Appendix K).

Both are torch-only: the policy file format (spec v1) knows `ngf`, `rmp` and `nn`, and a reader
refuses other kinds, so these are saved as torch checkpoints by the trainer and rolled out in
torch for the imitation error.

They share a small rollout protocol with the trainer (`ngf_rt.train.rollouts`):
`start(q0, qd0, p) -> state` and `advance(state, dt) -> state`, every state a tuple of
batch-first tensors whose first entry is the joint position, so that the trainer can drop
finished demonstrations from the end of the batch by slicing.

* `LSTMPolicy` (`kind = "lstm"`): input `[q_t, p]` (joint positions and the task features; the
  paper: "23 joint positions and the initial object pose"), an `nn.LSTMCell` (tanh; hidden 256
  for pick / push, 128 for tray, Table 2) and an MLP head ((128, 64) for pick / push, none for
  tray). The head's output is a joint velocity in units of the demonstrations' per-joint
  velocity spread, `v_t = head(h_t) * v_scale`, summed into positions with eq. (8):
  `q_{t+1} = q_t + v_t dt` (the "position offset" of E.3 is `v_t dt`). Scaling the output by
  the data's spread is what input normalisation is for the inputs: the network then predicts
  numbers of order one.
* `NDPPolicy` (`kind = "ndp"`): a neural dynamic movement primitive. One MLP ((256, 128), the
  paper's median size; (128, 64) for tray) is evaluated once, at the start, on `[q_0, p]`, and
  gives per joint a goal `g = q_0 + dg * goal_scale` and `n_basis = 10` forcing weights
  `w = dw * weight_scale`. The second-order DMP is then integrated with explicit Euler:

      x' = -alpha_x x / tau
      y' = z / tau
      z' = (alpha (beta (g - y) - z) + f(x)) / tau,   f(x) = x sum_i psi_i(x) w_i / sum_i psi_i(x)

  with `psi_i(x) = exp(-h_i (x - c_i)^2)`, `c_i = exp(-alpha_x i / (n_basis - 1))`,
  `h_i = n_basis^1.5 / (c_i alpha_x)`, `alpha = 25`, `beta = alpha / 4` (critically damped),
  `alpha_x = 4` (the forcing has decayed to 2 % at `t = tau`, so the goal attractor finishes the
  motion), `y_0 = q_0`, `z_0 = tau qd_0`, and `tau` the mean duration of the training
  demonstrations. The classic amplitude factor `(g - y_0)` of f is left out: many hand joints
  start at their goal, and it would switch their forcing off. `goal_scale` is the per-joint
  spread of `q_T - q_0` over the training demonstrations, and `weight_scale = alpha beta
  goal_scale` (a unit weight pushes like the spring does at one goal spread).

EEF-GF (Appendix E.4) is not here: it is a network over the hand-designed geometric fabric,
trained by the Rust engine through the fabric's reverse mode and exported to the policy file
(`ngf_rt.train.eef_gf`).
"""

from __future__ import annotations

import abc
import math
from collections.abc import Sequence
from typing import ClassVar

import torch
from torch import Tensor, nn

from ngf_rt.train.nets import MLP

__all__ = ["LSTMPolicy", "NDPPolicy", "SequencePolicy"]

State = tuple[Tensor, ...]


def _seeded(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(seed))


class SequencePolicy(nn.Module, abc.ABC):
    """Base of the torch-only policies: dof, feature count and the rollout protocol."""

    kind: ClassVar[str]

    def __init__(self, dof: int, n_features: int) -> None:
        super().__init__()
        self.dof = int(dof)
        self.n_features = int(n_features)

    @abc.abstractmethod
    def start(self, q0: Tensor, qd0: Tensor, p: Tensor) -> State:
        """The rollout's state at t = 0 (first entry: q0)."""

    @abc.abstractmethod
    def advance(self, state: State, dt: float) -> State:
        """The state one step later (first entry: q)."""

    @abc.abstractmethod
    def config(self) -> dict[str, object]:
        """Constructor arguments (JSON), to rebuild the module from a checkpoint."""


class LSTMPolicy(SequencePolicy):
    """LSTM velocity (position offset) policy, Appendix E.3; see the module docstring."""

    kind = "lstm"
    in_mean: Tensor
    in_std: Tensor
    v_scale: Tensor

    def __init__(
        self,
        dof: int,
        n_features: int,
        *,
        hidden: int = 256,
        head: Sequence[int] = (128, 64),
        seed: int = 0,
    ) -> None:
        super().__init__(dof, n_features)
        self.hidden = int(hidden)
        self.head_hidden = tuple(int(h) for h in head)
        inputs = self.dof + self.n_features
        self.register_buffer("in_mean", torch.zeros(inputs, dtype=torch.float64))
        self.register_buffer("in_std", torch.ones(inputs, dtype=torch.float64))
        self.register_buffer("v_scale", torch.ones(self.dof, dtype=torch.float64))
        gen = _seeded(seed)
        self.cell = nn.LSTMCell(inputs, self.hidden, dtype=torch.float64)
        bound = 1.0 / math.sqrt(self.hidden)  # torch's LSTM init, drawn from the seed
        with torch.no_grad():
            for par in self.cell.parameters():
                par.uniform_(-bound, bound, generator=gen)
        self.head = MLP(self.hidden, self.head_hidden, self.dof, generator=gen)

    def start(self, q0: Tensor, qd0: Tensor, p: Tensor) -> State:
        zero = q0.new_zeros(q0.shape[0], self.hidden)
        return (q0, zero, zero, (p - self.in_mean[self.dof :]) / self.in_std[self.dof :])

    def advance(self, state: State, dt: float) -> State:
        q, h, c, p_norm = state
        b = q.shape[0]
        u = torch.cat([(q - self.in_mean[: self.dof]) / self.in_std[: self.dof], p_norm[:b]], -1)
        h, c = self.cell(u, (h[:b], c[:b]))
        v = self.head(h) * self.v_scale
        return (q + v * dt, h, c, p_norm)

    def config(self) -> dict[str, object]:
        return {
            "dof": self.dof,
            "n_features": self.n_features,
            "hidden": self.hidden,
            "head": list(self.head_hidden),
        }


class NDPPolicy(SequencePolicy):
    """Neural dynamic movement primitive, Appendix K; see the module docstring."""

    kind = "ndp"
    in_mean: Tensor
    in_std: Tensor
    goal_scale: Tensor
    weight_scale: Tensor
    tau: Tensor
    centers: Tensor
    widths: Tensor

    ALPHA: ClassVar[float] = 25.0
    BETA: ClassVar[float] = 25.0 / 4.0
    ALPHA_X: ClassVar[float] = 4.0

    def __init__(
        self,
        dof: int,
        n_features: int,
        *,
        hidden: Sequence[int] = (256, 128),
        n_basis: int = 10,
        seed: int = 0,
    ) -> None:
        super().__init__(dof, n_features)
        if int(n_basis) < 2:
            raise ValueError(f"n_basis must be >= 2, got {n_basis}")
        self.n_basis = int(n_basis)
        self.hidden = tuple(int(h) for h in hidden)
        self.net = MLP(
            self.dof + self.n_features,
            self.hidden,
            self.dof * (1 + self.n_basis),
            generator=_seeded(seed),
        )
        f64 = torch.float64
        self.register_buffer("goal_scale", torch.ones(self.dof, dtype=f64))
        self.register_buffer("weight_scale", torch.ones(self.dof, dtype=f64))
        self.register_buffer("tau", torch.ones((), dtype=f64))
        i = torch.arange(self.n_basis, dtype=f64)
        centers = torch.exp(-self.ALPHA_X * i / (self.n_basis - 1))
        self.register_buffer("centers", centers)
        self.register_buffer("widths", self.n_basis**1.5 / (centers * self.ALPHA_X))

    def set_normalization(self, mean: Tensor, std: Tensor) -> None:
        """Input normalisation of the network (inputs `[q0, p]`)."""
        self.net.set_normalization(mean, std)

    def start(self, q0: Tensor, qd0: Tensor, p: Tensor) -> State:
        out = self.net(torch.cat([q0, p], -1))
        n = self.dof
        goal = q0 + out[:, :n] * self.goal_scale
        weights = out[:, n:].reshape(-1, n, self.n_basis) * self.weight_scale[:, None]
        x = q0.new_ones(q0.shape[0], 1)
        return (q0, self.tau * qd0, x, goal, weights)

    def advance(self, state: State, dt: float) -> State:
        y, z, x, goal, weights = state
        b = y.shape[0]
        goal, weights, x, z = goal[:b], weights[:b], x[:b], z[:b]
        psi = torch.exp(-self.widths * (x - self.centers) ** 2)  # (B, n_basis)
        forcing = x * (weights @ psi[..., None])[..., 0] / psi.sum(-1, keepdim=True)
        tau = self.tau
        zd = (self.ALPHA * (self.BETA * (goal - y) - z) + forcing) / tau
        return (y + z / tau * dt, z + zd * dt, x - self.ALPHA_X * x / tau * dt, goal, weights)

    def config(self) -> dict[str, object]:
        return {
            "dof": self.dof,
            "n_features": self.n_features,
            "hidden": list(self.hidden),
            "n_basis": self.n_basis,
        }
