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

Divergence: where an epoch's rollouts diverge (a non-finite acceleration or loss: an Adam step
took the parameters where the explicit-Euler rollout is unstable), the trainer rewinds one
epoch (the parameters and Adam's state before the previous update), halves the learning rate
and goes on; at most `LR_BACKOFFS` times per run, then the run fails with the reason. A run
that never diverges is untouched by this (the same updates, bit for bit). The epochs at which
it happened are kept (`Trainer.lr_backoffs`, the checkpoint, the exported metadata).

Reproducibility: the initial parameters are drawn from `seed` alone, the data order is fixed
(longest first, then the file's order) and there is no sampling, so a run is a function of
(data, config). A checkpoint holds the parameters, the optimiser state, the loss history and
the state a rewind would restore; resuming from it continues the same sequence of updates as an
uninterrupted run, rewinds included (tested to be bitwise equal on one machine with one thread
count).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, cast

import torch
from torch import Tensor, nn

import ngf_rt
from ngf_rt._atomic import atomic_path
from ngf_rt.engine import ENGINES
from ngf_rt.profile import RobotProfile
from ngf_rt.train.builders import POLICY_BUILDERS, build_policy
from ngf_rt.train.config import (
    EXPORTABLE,
    LAMBDA,
    NET_SIZES,
    TrainConfig,
    default_hidden,
    network_size,
)
from ngf_rt.train.data import (
    TrainingDataError,
    check_demos,
    make_batch,
)
from ngf_rt.train.loss import FK, _EngineLoss, _rust_batch, make_targets, multi_step_loss
from ngf_rt.train.policies import Policy
from ngf_rt.train.rollouts import simulate
from ngf_rt.train.torchfile import _check_checkpoint_sizes, load_trained, save_trained

__all__ = [
    "CHECKPOINT_FORMAT",
    "ENGINES",
    "EXPORTABLE",
    "LAMBDA",
    "LR_BACKOFFS",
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

#: How many times a run may halve its learning rate after diverged rollouts before it fails.
LR_BACKOFFS = 6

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
        robot: ngf_rt.Robot | RobotProfile,
        demo_set: Any,
        *,
        threads: int | None = None,
    ) -> None:
        if isinstance(robot, RobotProfile):
            # a profile brings the robot's training settings (hand joints, palm frame, loss
            # frames, k) where the config left them at their defaults
            defaults = TrainConfig(policy=config.policy, task=config.task)
            given = {
                k: v
                for k, v in robot.train_settings().items()
                if getattr(config, k) == getattr(defaults, k)
            }
            config = dataclasses.replace(config, **given)
            robot = robot.robot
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
        #: epochs whose rollouts diverged, each answered by a rewind and a halved learning rate
        self.lr_backoffs: list[int] = []
        # the parameters and Adam's state before the last update (what a rewind restores)
        self._before_last_update: tuple[dict[str, Any], dict[str, Any]] | None = None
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
        """One epoch: rollout, loss, BPTT, clip, Adam step. Where the rollouts diverge, one
        epoch is rewound with a halved learning rate instead (see the module docstring)."""
        while True:
            try:
                return self._step()
            except FloatingPointError as e:
                if self._before_last_update is None or len(self.lr_backoffs) >= LR_BACKOFFS:
                    tried = (
                        f"after halving the learning rate {len(self.lr_backoffs)} times: "
                        if self.lr_backoffs
                        else ""
                    )
                    raise FloatingPointError(f"{tried}{e}") from e
                self._rewind(self.epoch + 1)

    def _rewind(self, failed_epoch: int) -> None:
        """Back to before the last update, with half the learning rate."""
        assert self._before_last_update is not None
        model, optim = self._before_last_update
        self.policy.load_state_dict(model)
        self.optimizer.load_state_dict(optim)
        for group in self.optimizer.param_groups:
            group["lr"] = group["lr"] * 0.5
        self._before_last_update = None  # two rewinds in a row go back one epoch only
        self.epoch -= 1
        self.history.pop()
        self.lr_backoffs.append(failed_epoch)

    def _step(self) -> EpochLog:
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
        self._before_last_update = (
            copy.deepcopy(self.policy.state_dict()),
            copy.deepcopy(self.optimizer.state_dict()),
        )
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
            "lr_backoffs": list(self.lr_backoffs),
            # what a rewind at the next epoch restores: without it, a run resumed here could
            # not rewind where the uninterrupted run does
            "before_last_update": None
            if self._before_last_update is None
            else dict(zip(("model", "optimizer"), self._before_last_update)),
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
        trainer.lr_backoffs = [int(e) for e in ckpt.get("lr_backoffs", [])]
        before = ckpt.get("before_last_update")  # absent in checkpoints of earlier versions
        if before is not None:
            trainer._before_last_update = (before["model"], before["optimizer"])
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
            "lr_backoffs": list(self.lr_backoffs),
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
