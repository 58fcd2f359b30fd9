"""The training loss (eq. 4 / 9) and its two engines: the torch reference (`multi_step_loss`,
`FK` on the Rust kinematics) and the Rust training engine as an autograd Function."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, cast

import numpy as np
import torch
from torch import Tensor

import ngf_rt
from ngf_rt.train.config import LAMBDA
from ngf_rt.train.data import Batch
from ngf_rt.train.export import save_policy

if TYPE_CHECKING:  # the trainer imports this module
    from ngf_rt.train.trainer import Trainer


@dataclass
class Targets:
    """The demonstrations' positions and fk at t = 1..T_max, in rollout order."""

    q: Tensor
    fk: Tensor
    total_steps: int


def make_targets(batch: Batch, fk: Callable[[Tensor], Tensor]) -> Targets:
    q = batch.targets()
    with torch.no_grad():
        f = fk(q)
    return Targets(q, f, batch.total_steps)


def multi_step_loss(
    rollout_q: Tensor, targets: Targets, fk: Callable[[Tensor], Tensor], lam: float = LAMBDA
) -> tuple[Tensor, Tensor]:
    """Eq. (4) with eq. (9), and Delta of eq. (12), from flattened rollout positions.

    Returns `(loss, delta)`; `delta` is detached.
    """
    dq = rollout_q - targets.q
    dfk = fk(rollout_q) - targets.fk
    sq_q = (dq * dq).sum()
    sq_fk = (dfk * dfk).sum()
    loss = (lam * sq_q + sq_fk) / (2.0 * targets.total_steps)
    delta = torch.sqrt(sq_fk.detach() / targets.total_steps)
    return loss, delta


class _PointsFunction(torch.autograd.Function):
    """Frame positions of a batch of configurations from the Rust kinematics; the backward
    pass contracts the output gradient with the point Jacobians."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, q: Tensor, robot: ngf_rt.Robot, frames: list[str]
    ) -> Tensor:
        want_j = q.requires_grad
        arr = q.detach().to(torch.float64).contiguous().numpy()
        out = robot.points(arr, frames, jacobians=want_j)
        b = q.shape[0]
        if want_j:
            j = torch.from_numpy(out["jacobian"]).reshape(b, -1, q.shape[1]).to(q.dtype)
            ctx.save_for_backward(j)
        return torch.from_numpy(out["position"]).reshape(b, -1).to(q.dtype)

    @staticmethod
    def backward(ctx: Any, g: Tensor) -> tuple[Tensor, None, None]:
        (j,) = ctx.saved_tensors
        return torch.bmm(g.unsqueeze(1), j).squeeze(1), None, None


class FK:
    """`fk(q)`: the positions of the named frames (default palm + four tips), (B, n) -> (B, 3F).

    Computed by the Rust kinematics (`Robot.points`, the runtime's own), differentiable in `q`
    through the point Jacobians: the torch engine's loss uses it, so forward kinematics has one
    implementation in the product (the torch policies' `TorchKinematics` is their readable
    reference).
    """

    def __init__(self, robot: ngf_rt.Robot, frames: Sequence[str]) -> None:
        if not frames:
            raise ValueError("fk needs at least one frame")
        unknown = [f for f in frames if f not in robot.frame_names]
        if unknown:
            raise ValueError(f"unknown frames {unknown}; the robot's links are {robot.frame_names}")
        self.robot = robot
        self.frames = [str(f) for f in frames]

    def __call__(self, q: Tensor) -> Tensor:
        return cast(Tensor, _PointsFunction.apply(q, self.robot, self.frames))


# -- the rust engine --------------------------------------------------------------------------


def _rust_batch(trainer: Trainer, policy: Any) -> ngf_rt.TrainingBatch:
    """The engine's batch: the policy's structure (written to a policy file, float64; an
    EEF-GF policy to a version-2 file), the training demonstrations and the loss settings of
    `trainer.config`."""
    import tempfile

    from ngf_rt.engine import make_batch
    from ngf_rt.train.eef_gf import EEFGFPolicy, save_eef_gf

    cfg = trainer.config
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "structure.safetensors"
        save = save_eef_gf if isinstance(policy, EEFGFPolicy) else save_policy
        save(
            policy,
            path,
            dt=trainer.dt,
            feature_names=trainer.feature_names,
            urdf_sha256=trainer.robot.urdf_sha256,
        )
        return make_batch(
            path,
            [np.asarray(d.q, dtype=np.float64) for d in trainer.demos],
            np.stack([np.asarray(d.features, dtype=np.float64).reshape(-1) for d in trainer.demos]),
            lam=cfg.lam,
            initial_velocity=cfg.initial_velocity,
            frames=cfg.fk_frames,
            urdf=trainer.robot,
            threads=trainer.threads,
            accel_weight=cfg.accel_weight,
        )


class _EngineLoss(torch.autograd.Function):
    """`(loss, delta)` of the rust engine as a torch function of the policy's parameters:
    forward hands their values to the engine, backward returns the engine's exact gradient."""

    @staticmethod
    def forward(  # type: ignore[override]
        ctx: Any, batch: ngf_rt.TrainingBatch, *params: Tensor
    ) -> tuple[Tensor, Tensor]:
        flat = torch.cat([p.detach().reshape(-1) for p in params]).to(torch.float64)
        loss, delta, grad = batch.evaluate(flat.numpy())
        ctx.grad = torch.from_numpy(grad)
        ctx.shapes = [p.shape for p in params]
        delta_t = torch.tensor(delta, dtype=torch.float64)
        ctx.mark_non_differentiable(delta_t)
        return torch.tensor(loss, dtype=torch.float64), delta_t

    @staticmethod
    def backward(ctx: Any, g_loss: Tensor, _g_delta: Tensor) -> tuple[Any, ...]:
        pieces = torch.split(ctx.grad * g_loss, [s.numel() for s in ctx.shapes])
        return (None, *(g.view(s) for g, s in zip(pieces, ctx.shapes)))
