"""Training by multi-step prediction (Appendix D, eqs. (4)-(10)): full BPTT over whole rollouts.

The loss of one epoch rolls every training demonstration out from its first state (q_0 = q^_0,
qd_0 by `TrainConfig.initial_velocity`, see `ngf_rt.train.data`) under the policy's transition
(`ngf_rt.train.rollouts`) and averages, as eq. (4),

    L = 1 / (2 sum_i T_i) sum_i sum_{t=0}^{T_i} lambda |q^_t - q_t|^2 + |fk(q^_t) - fk(q_t)|^2

with lambda = 0.1 and fk = the palm and the four fingertips (15 values). The t = 0 term is zero
(the rollout starts on the demonstration). The imitation error of the same rollouts,
`Delta = sqrt(sum |fk(q^) - fk(q)|^2 / sum_i T_i)` (eq. (12)), comes for free and is logged as
the training Delta.

Optimisation (Table 3): Adam, learning rate 1e-3 by default (Table 3; Appendix D's text says
1e-2, `lr=` sets it), weight decay 1e-6 (Adam's L2 form, as `torch.optim.Adam`), gradient-norm
clip 1.0, 2000 epochs; one step per epoch on the whole set (all demonstrations batched). Network
sizes follow Table 2 (`default_hidden`). Before training: the input normalisation of every
network is fitted on the training demonstrations (per-quantity mean and std, std floored at
`STD_FLOOR`) and so is the hand PCA (k = 5).

Reproducibility: the initial parameters are drawn from `seed` alone, the data order is fixed
(longest first, then the file's order) and there is no sampling, so a run is a function of
(data, config). A checkpoint holds the parameters, the optimiser state and the loss history;
resuming from it continues the same sequence of updates as an uninterrupted run (tested to be
bitwise equal on one machine with one thread count).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, cast

import numpy as np
import torch
from torch import Tensor, nn

import ngf_rt
from ngf_rt._atomic import atomic_path
from ngf_rt.engine import ENGINES
from ngf_rt.train.baselines import LSTMPolicy, NDPPolicy, SequencePolicy
from ngf_rt.train.config import (
    EXPORTABLE,
    LAMBDA,
    NET_SIZES,
    TrainConfig,
    default_hidden,
    network_size,
)
from ngf_rt.train.data import (
    Batch,
    TrainingDataError,
    check_demos,
    make_batch,
    statistics,
)
from ngf_rt.train.export import save_policy
from ngf_rt.train.nets import MLP
from ngf_rt.train.pca import fit_hand_pca
from ngf_rt.train.policies import NGFPolicy, NNPolicy, Policy, RMPPolicy, TaskSpacePolicy
from ngf_rt.train.rollouts import simulate

__all__ = [
    "CHECKPOINT_FORMAT",
    "ENGINES",
    "EXPORTABLE",
    "LAMBDA",
    "NET_SIZES",
    "POLICY_BUILDERS",
    "TrainConfig",
    "Trainer",
    "build_policy",
    "default_hidden",
    "load_trained",
    "multi_step_loss",
    "network_size",
    "save_trained",
]

CHECKPOINT_FORMAT = "ngf_rt.checkpoint"

# -- building and fitting the policies --------------------------------------------------------


def _hand_joints(robot: ngf_rt.Robot, config: TrainConfig) -> list[str]:
    if config.hand_joints is not None:
        return list(config.hand_joints)
    names = list(robot.joint_names)
    if len(names) <= 7:
        raise ValueError("cannot guess the hand joints of this robot: give hand_joints")
    return names[7:]


_INPUTS: dict[str, tuple[str, ...]] = {
    "h_task": ("x1", "p"),
    "h_config": ("q", "p"),
    "metric_task": ("x1", "xd1", "p"),
    "metric_config": ("q", "qd", "p"),
    "damping": ("q", "qd", "p"),
    "a_task": ("x1", "xd1", "p"),
    "a_config": ("q", "qd", "p"),
    "accel": ("q", "qd", "p"),
}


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
    for name, net in policy.networks().items():
        parts = _INPUTS[name]
        mean = np.concatenate([stats[k][0] for k in parts])
        std = np.concatenate([stats[k][1] for k in parts])
        net.set_normalization(torch.as_tensor(mean), torch.as_tensor(std))


def _build_task_space(
    cls: type[TaskSpacePolicy],
) -> Callable[[TrainConfig, ngf_rt.Robot, Sequence[Any], float, int], nn.Module]:
    def build(
        config: TrainConfig, robot: ngf_rt.Robot, demos: Sequence[Any], dt: float, n_p: int
    ) -> nn.Module:
        hand = _hand_joints(robot, config)
        if not hand:
            raise ValueError(
                f"a {config.policy} policy's task space is the palm and the hand's eigenspace: "
                "this robot has no hand joints (an arm alone); train an nn policy on it"
            )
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
        return policy

    return build


def _build_nn(
    config: TrainConfig, robot: ngf_rt.Robot, demos: Sequence[Any], dt: float, n_p: int
) -> nn.Module:
    policy = NNPolicy(robot, n_p, hidden=tuple(config.hidden), seed=config.seed)
    _fit_normalisation(policy, statistics(demos, dt))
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


POLICY_BUILDERS: dict[
    str, Callable[[TrainConfig, ngf_rt.Robot, Sequence[Any], float, int], nn.Module]
] = {
    "ngf": _build_task_space(NGFPolicy),
    "rmp": _build_task_space(RMPPolicy),
    "nn": _build_nn,
    "lstm": _build_lstm,
    "ndp": _build_ndp,
}


# -- the loss ---------------------------------------------------------------------------------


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


def _rust_batch(trainer: Trainer, policy: Policy) -> ngf_rt.TrainingBatch:
    """The engine's batch: the policy's structure (written to a policy file, float64), the
    training demonstrations and the loss settings of `trainer.config`."""
    import tempfile

    from ngf_rt.engine import make_batch

    cfg = trainer.config
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "structure.safetensors"
        save_policy(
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


# -- the trainer ------------------------------------------------------------------------------


@dataclass
class EpochLog:
    epoch: int
    loss: float
    delta: float
    grad_norm: float
    seconds: float


class Trainer:
    """One training run: data checks, the policy, Adam, epochs, checkpoints, export.

    Args:
        config: the run's settings.
        robot: the robot the demonstrations were recorded with.
        demo_set: an `ngf_rt.demos.DemoSet` (or any object with `dt`, `joint_names`,
            `feature_names` and `train`, a list of demonstrations with `name`, `q`,
            `features`).

        threads: worker threads of the rust engine (None: every core; the result does not
            depend on it).

    Construction refuses bad input (TrainingDataError) before anything is built.
    """

    def __init__(
        self,
        config: TrainConfig,
        robot: ngf_rt.Robot,
        demo_set: Any,
        *,
        threads: int | None = None,
    ) -> None:
        self.config = config
        self.robot = robot
        train = list(demo_set.train)
        check_demos(
            train,
            dt=demo_set.dt,
            joint_names=demo_set.joint_names,
            feature_names=demo_set.feature_names,
            robot_joint_names=robot.joint_names,
            what="training set",
        )
        if config.demos is not None:
            if config.demos > len(train):
                raise TrainingDataError(
                    f"{config.demos} training demonstrations asked for, the set has {len(train)}"
                )
            train = train[: config.demos]
        self.demos = train
        self.dt = float(demo_set.dt)
        self.feature_names = list(demo_set.feature_names)
        self.policy = build_policy(config, robot, train, self.dt, len(self.feature_names))
        dtype = config.torch_dtype
        self.batch = make_batch(train, self.dt, initial=config.initial_velocity, dtype=dtype)
        self.fk = FK(robot, config.fk_frames)
        self.targets = make_targets(self.batch, self.fk)
        self.optimizer = torch.optim.Adam(
            self.policy.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        self.epoch = 0
        self.history: list[EpochLog] = []
        self.threads = threads
        self._engine: ngf_rt.TrainingBatch | None = None  # built at first use (after resume)
        self._engine_params: list[nn.Parameter] = []

    # -- one epoch ----------------------------------------------------------------------------

    def engine_batch(self) -> ngf_rt.TrainingBatch:
        """The rust engine's batch for this run (built once, on first use)."""
        if self._engine is None:
            self._engine = _rust_batch(self, cast(Policy, self.policy))
            named = dict(self.policy.named_parameters())
            names = list(self._engine.parameter_names)
            if set(names) != set(named):
                raise RuntimeError(
                    f"the engine's parameters {sorted(set(names) ^ set(named))} do not match "
                    "the policy's"
                )
            self._engine_params = [named[n] for n in names]
        return self._engine

    def evaluate_loss(self) -> tuple[Tensor, Tensor]:
        """Loss and training Delta of the current policy (differentiable in its parameters)."""
        if self.config.engine == "rust":
            batch = self.engine_batch()
            loss, delta = _EngineLoss.apply(batch, *self._engine_params)
            return loss, delta
        rollout_q = simulate(self.policy, self.batch)
        return multi_step_loss(rollout_q, self.targets, self.fk, self.config.lam)

    def step(self) -> EpochLog:
        """One epoch: rollout, loss, BPTT, clip, Adam step."""
        t0 = time.perf_counter()
        self.optimizer.zero_grad(set_to_none=True)
        try:
            loss, delta = self.evaluate_loss()
        except FloatingPointError as e:
            raise FloatingPointError(
                f"epoch {self.epoch + 1}: {e}; try a smaller learning rate"
            ) from e
        if not torch.isfinite(loss):
            raise FloatingPointError(
                f"epoch {self.epoch + 1}: the loss is {loss.item()} (the rollouts diverged); "
                "try a smaller learning rate"
            )
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.config.clip_norm)
        self.optimizer.step()
        self.epoch += 1
        log = EpochLog(
            self.epoch, float(loss.item()), float(delta), float(norm), time.perf_counter() - t0
        )
        self.history.append(log)
        return log

    def run(
        self,
        epochs: int | None = None,
        *,
        callback: Callable[[EpochLog], None] | None = None,
        checkpoint_dir: str | Path | None = None,
        checkpoint_every: int = 0,
    ) -> list[EpochLog]:
        """Train until `epochs` (default: `config.epochs`) epochs are done in total."""
        target = self.config.epochs if epochs is None else int(epochs)
        logs = []
        while self.epoch < target:
            log = self.step()
            logs.append(log)
            if callback is not None:
                callback(log)
            if checkpoint_dir is not None and checkpoint_every > 0:
                if self.epoch % checkpoint_every == 0 or self.epoch == target:
                    self.save_checkpoint(Path(checkpoint_dir) / f"epoch_{self.epoch:05d}.pt")
        return logs

    # -- checkpoints --------------------------------------------------------------------------

    def checkpoint(self) -> dict[str, Any]:
        return {
            "format": CHECKPOINT_FORMAT,
            "version": 1,
            "config": self.config.to_json(),
            "epoch": self.epoch,
            "demo_names": [str(getattr(d, "name", i)) for i, d in enumerate(self.demos)],
            "model": self.policy.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "history": [asdict(h) for h in self.history],
        }

    def save_checkpoint(self, path: str | Path) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp:
            torch.save(self.checkpoint(), tmp)
        return path

    @classmethod
    def resume(
        cls,
        path: str | Path,
        robot: ngf_rt.Robot,
        demo_set: Any,
        *,
        epochs: int | None = None,
        threads: int | None = None,
    ) -> Trainer:
        """Rebuild a run from a checkpoint (same data required); `epochs` may extend it."""
        try:
            ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise
        except Exception as e:  # noqa: BLE001 - torch raises RuntimeError, EOFError, ...
            raise ValueError(
                f"{path}: not a readable checkpoint ({type(e).__name__}: {e})"
            ) from None
        if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
            raise ValueError(f"{path}: not an ngf_rt training checkpoint")
        config = TrainConfig.from_json(ckpt["config"])
        _check_checkpoint_sizes(path, config, ckpt)
        if epochs is not None:
            config.epochs = int(epochs)
        trainer = cls(config, robot, demo_set, threads=threads)
        names = [str(getattr(d, "name", i)) for i, d in enumerate(trainer.demos)]
        if names != ckpt["demo_names"]:
            raise ValueError(f"{path}: the checkpoint was trained on other demonstrations")
        try:
            trainer.policy.load_state_dict(ckpt["model"])
            trainer.optimizer.load_state_dict(ckpt["optimizer"])
        except (RuntimeError, KeyError, ValueError, TypeError) as e:
            raise ValueError(f"{path}: the checkpoint does not fit its own config ({e})") from None
        trainer.epoch = int(ckpt["epoch"])
        trainer.history = [EpochLog(**h) for h in ckpt["history"]]
        return trainer

    # -- the result ---------------------------------------------------------------------------

    def training_metadata(self, **extra: Any) -> dict[str, Any]:
        last = self.history[-1] if self.history else None
        meta = {
            "config": self.config.to_json(),
            "epochs_done": self.epoch,
            "demos": len(self.demos),
            "final_loss": None if last is None else last.loss,
            "final_train_delta_torch": None if last is None else last.delta,
        }
        meta.update(extra)
        return json.loads(json.dumps(meta, default=str))

    def export(self, path: str | Path, **extra: Any) -> Path:
        """Write the trained policy: a spec policy file (ngf, rmp, nn) or a torch file."""
        return save_trained(
            self.policy,
            path,
            dt=self.dt,
            feature_names=self.feature_names,
            urdf_sha256=self.robot.urdf_sha256,
            urdf_path=None,
            task=self.config.task,
            training=self.training_metadata(**extra),
        )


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
    """ngf / rmp / nn: the spec's safetensors policy file (float64). lstm / ndp: a torch file.

    The torch file (`torch.save` of a dict) holds `kind`, the constructor `config`, the
    `state_dict`, `dt`, `feature_names` and `training`; `load_trained` reads both kinds.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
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


def load_trained(path: str | Path, robot: ngf_rt.Robot) -> tuple[nn.Module, dict[str, Any]]:
    """Read what `save_trained` wrote: `(policy module, info)`; info has `kind`, `dt`, ..."""
    from ngf_rt.train.export import load_policy

    path = Path(path)
    with path.open("rb") as fh:
        is_zip = fh.read(2) == b"PK"  # torch.save writes a zip archive; safetensors does not
    if not is_zip:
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
