"""The imitation error Delta (eq. (12)) of a policy on demonstrations.

    Delta = sqrt( 1 / sum_i T_i  *  sum_i sum_{t=0}^{T_i} |fk(q^_t) - fk(q_t)|^2 )

with `q_t` the policy's rollout from the demonstration's initial state (`q_0 = q^_0`, and
`qd_0` as in training, see `ngf_rt.train.data`), fk = palm and the four fingertips (15
values, metres): Delta is a root-mean-square distance summed over five points, in metres.

Where the rollouts come from (`evaluate`):
* exportable policies (ngf, rmp, nn): the *exported* file, run by the Rust runtime
  (`ngf_rt.Policy.rollout`, Algorithm 2), so the number describes what runs on the robot; a
  torch module of these kinds is first written to a temporary policy file;
* lstm and ndp (torch-only): their torch rollouts.

fk is evaluated by the Rust kinematics (`Robot.frames`); `delta_from_rollouts` is the formula
alone, shared by every path (and by the trainer's torch value, tested equal).
"""

from __future__ import annotations

import re
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import numpy as np

import ngf_rt
from ngf_rt.train.data import check_demos, initial_velocity

__all__ = [
    "Evaluation",
    "delta_from_rollouts",
    "evaluate",
    "fk_positions",
    "noise_floor",
    "reference_deltas",
    "runtime_rollouts",
]

FK_FRAMES = tuple(ngf_rt.KUKA_ALLEGRO_FRAMES)
PolicyLike = Union[str, Path, "ngf_rt.Policy", Any]


def fk_positions(
    robot: ngf_rt.Robot, q: np.ndarray, frames: Sequence[str] = FK_FRAMES
) -> np.ndarray:
    """fk of every row of `q` (T, n): (T, 3 m), frame positions concatenated in frame order."""
    q = np.ascontiguousarray(q, dtype=np.float64)
    return robot.points(q, list(frames))["position"].reshape(q.shape[0], -1)


def delta_from_rollouts(
    robot: ngf_rt.Robot,
    rollouts: Sequence[np.ndarray],
    demos_q: Sequence[np.ndarray],
    frames: Sequence[str] = FK_FRAMES,
) -> tuple[float, list[float]]:
    """Eq. (12) over all demonstrations, and the same per demonstration.

    `rollouts[i]` and `demos_q[i]` are (T_i + 1, n), row 0 the shared initial state.
    """
    if len(rollouts) != len(demos_q) or not rollouts:
        raise ValueError("need one rollout per demonstration, and at least one")
    total_sq, total_steps, per_demo = 0.0, 0, []
    for r, d in zip(rollouts, demos_q):
        r, d = np.asarray(r, dtype=np.float64), np.asarray(d, dtype=np.float64)
        if r.shape != d.shape:
            raise ValueError(f"rollout shape {r.shape} != demonstration shape {d.shape}")
        diff = fk_positions(robot, r, frames) - fk_positions(robot, d, frames)
        sq = float((diff * diff).sum())
        steps = d.shape[0] - 1
        per_demo.append(float(np.sqrt(sq / steps)))
        total_sq += sq
        total_steps += steps
    return float(np.sqrt(total_sq / total_steps)), per_demo


def runtime_rollouts(
    policy: ngf_rt.Policy | ngf_rt.EefGfPolicy,
    demos: Sequence[Any],
    dt: float,
    *,
    initial: str = "difference",
) -> list[np.ndarray]:
    """Rollouts of an exported policy by the Rust runtime, one per demonstration."""
    out = []
    for d in demos:
        q = np.asarray(d.q, dtype=np.float64)
        qd0 = initial_velocity(q, dt, initial)
        rq, _ = policy.rollout(
            q[0], qd0, np.asarray(d.features, dtype=np.float64), q.shape[0] - 1, dt=dt
        )
        out.append(np.asarray(rq))
    return out


@dataclass
class Evaluation:
    """Delta on a list of demonstrations, per demonstration, and the rollouts behind it."""

    delta: float
    per_demo: list[float]
    names: list[str]
    rollouts: list[np.ndarray] = field(repr=False)
    source: str  # "rust runtime" or "torch"
    kind: str


def _is_torch_file(path: Path) -> bool:
    with path.open("rb") as fh:
        return fh.read(2) == b"PK"


def evaluate(
    policy: PolicyLike,
    demos: Sequence[Any],
    *,
    dt: float,
    robot: ngf_rt.Robot,
    initial: str = "difference",
    joint_names: Sequence[str] | None = None,
    feature_names: Sequence[str] | None = None,
    frames: Sequence[str] = FK_FRAMES,
) -> Evaluation:
    """Delta of `policy` on `demos` (see the module docstring for where rollouts come from);
    `frames`: the fk frames of eq. 12 (a robot profile's `fk_frames`).

    Args:
        policy: a policy file path (spec file or trainer's torch file), an `ngf_rt.Policy`,
            or a torch policy module (`NGFPolicy`, ..., `LSTMPolicy`, `NDPPolicy`).
        demos: demonstrations (`name`, `q`, `features`).
        dt: the demonstrations' time step; the rollouts use it.
        robot: the robot (fk, and the runtime's model).
        initial: the initial-velocity rule (as in training).
        joint_names, feature_names: when given, checked like training data.
    """
    demos = list(demos)
    if joint_names is not None and feature_names is not None:
        check_demos(
            demos,
            dt=dt,
            joint_names=joint_names,
            feature_names=feature_names,
            robot_joint_names=robot.joint_names,
            what="evaluation set",
        )
    names = [str(getattr(d, "name", i)) for i, d in enumerate(demos)]
    qs = [np.asarray(d.q, dtype=np.float64) for d in demos]
    if isinstance(policy, (str, Path)):
        path = Path(policy)
        if not path.exists():
            raise FileNotFoundError(f"no such policy file: {path}")
        if _is_torch_file(path):
            from ngf_rt.train.trainer import load_trained

            module, _ = load_trained(path, robot)
            return evaluate(module, demos, dt=dt, robot=robot, initial=initial, frames=frames)
        policy = ngf_rt.Policy.load(str(path), urdf=robot)
    if isinstance(policy, (ngf_rt.Policy, ngf_rt.EefGfPolicy)):
        rollouts = runtime_rollouts(policy, demos, dt, initial=initial)
        delta, per = delta_from_rollouts(robot, rollouts, qs, frames)
        return Evaluation(delta, per, names, rollouts, "rust runtime", str(policy.kind))
    # a torch module
    from ngf_rt.train.eef_gf import EEFGFPolicy
    from ngf_rt.train.policies import Policy as TorchPolicy
    from ngf_rt.train.rollouts import rollout_demos

    if isinstance(policy, (TorchPolicy, EEFGFPolicy)):
        from ngf_rt.train.trainer import save_trained

        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "policy.safetensors"
            save_trained(
                policy,
                path,
                dt=dt,
                feature_names=[f"p{i}" for i in range(policy.n_features)],
                urdf_sha256=robot.urdf_sha256,
                urdf_path=None,
                task=None,
                training={},
            )
            return evaluate(path, demos, dt=dt, robot=robot, initial=initial, frames=frames)
    rollouts = rollout_demos(policy, demos, dt, initial=initial)
    delta, per = delta_from_rollouts(robot, rollouts, qs, frames)
    return Evaluation(delta, per, names, rollouts, "torch", str(getattr(policy, "kind", "?")))


REFERENCES = ("stand still", "mean demo", "nearest demo")
#: The reference row `noise_floor` gives (not from `reference_deltas`: it needs the generator).
NOISE_FLOOR = "noise floor"


def _replay(q0: np.ndarray, source: np.ndarray, steps: int) -> np.ndarray:
    """`source`'s displacement from its first state, started at `q0`, cut or held to `steps`."""
    disp = source - source[0]
    if disp.shape[0] < steps + 1:
        disp = np.vstack([disp, np.repeat(disp[-1:], steps + 1 - disp.shape[0], axis=0)])
    return q0 + disp[: steps + 1]


def reference_deltas(
    robot: ngf_rt.Robot,
    train: Sequence[Any],
    test: Sequence[Any],
    frames: Sequence[str] = FK_FRAMES,
) -> dict[str, float]:
    """Delta on `test` of three references that learn nothing, to read a policy's Delta against.

    * ``stand still``: `q_t = q^_0` (what an untrained, heavily damped policy does);
    * ``mean demo``: the time-indexed mean displacement of the training demonstrations (each
      held at its last state), replayed from the test demonstration's `q^_0`: the motion
      that ignores the features;
    * ``nearest demo``: the displacement of the training demonstration whose features are
      nearest (each feature scaled by its training std), replayed from `q^_0`.

    A policy that uses the features should beat ``nearest demo``; one that only learned the
    average motion lands near ``mean demo``.
    """
    if not train or not test:
        raise ValueError("reference_deltas needs training and test demonstrations")
    tq = [np.asarray(d.q, dtype=np.float64) for d in train]
    length = max(q.shape[0] for q in tq)
    mean = np.mean([_replay(np.zeros(q.shape[1]), q, length - 1) for q in tq], axis=0)
    feats = np.stack([np.asarray(d.features, dtype=np.float64) for d in train])
    scale = np.where(feats.std(0) > 1e-12, feats.std(0), 1.0)
    demos_q = [np.asarray(d.q, dtype=np.float64) for d in test]
    preds: dict[str, list[np.ndarray]] = {name: [] for name in REFERENCES}
    for d, q in zip(test, demos_q):
        steps = q.shape[0] - 1
        near = int(np.argmin((((feats - np.asarray(d.features)) / scale) ** 2).sum(1)))
        preds["stand still"].append(np.repeat(q[:1], steps + 1, axis=0))
        preds["mean demo"].append(_replay(q[0], mean, steps))
        preds["nearest demo"].append(_replay(q[0], tq[near], steps))
    return {k: delta_from_rollouts(robot, v, demos_q, frames)[0] for k, v in preds.items()}


#: Expert re-draws per test demonstration behind the noise floor (their Deltas are averaged).
NOISE_DRAWS = 8


def _noise_seed(seed: int, draw: int, attempt: int) -> int:
    """The expert's noise seed of one re-draw of a demonstration (its own 63-bit stream)."""
    ss = np.random.SeedSequence([int(seed), 0x6E6F6973, int(draw), int(attempt)])
    return int(ss.generate_state(1, np.uint64)[0] >> np.uint64(1))


def noise_floor(
    robot: ngf_rt.Robot,
    demo_set: Any,
    *,
    draws: int = NOISE_DRAWS,
    frames: Sequence[str] = FK_FRAMES,
) -> tuple[float | None, str]:
    """The expert's noise floor on the test split: (Delta or None, how it was got or why not).

    For each test demonstration, the scene (object pose, palm target, plan) and the start
    state are kept and the expert demonstrates it again with `draws` other noise seeds
    (timing, waypoint and path noise, hand amplitudes drawn anew, `expert.redemonstrate`;
    a rejected re-draw is resampled, as `generate` does). Each re-draw, cut or held at its last
    state to the demonstration's length, is scored against it with eq. (12) exactly as a
    policy's rollouts are; the value is the mean over draws of that Delta. It is the part of
    Delta that the expert's timing and noise make unpredictable from the scene: a policy
    that imitated the expert perfectly, noise included, would score it. It is not a lower
    bound: a policy that predicts the expert's *average* motion scores below it (for
    independent noise two draws differ by about sqrt(2) times a draw's distance from the
    mean), so the string also gives the Delta of the re-draws' time-indexed mean, an estimate
    (high by the draws' finite number) of that lower floor.

    Needs the file's own generator: the set's `source` must name `ngf_rt.demos.expert`, and the
    expert must still reproduce the stored test demonstrations bit for bit from their seeds
    (same robot, generator and settings), else the row is absent and the string says why.
    """
    from ngf_rt.demos.expert import ExpertConfig, redemonstrate
    from ngf_rt.demos.scenes import TASKS

    src = dict(getattr(demo_set, "source", None) or {})
    if src.get("generator") != "ngf_rt.demos.expert":
        how = src.get("importer") or src.get("generator")
        what = f"imported data ({how})" if how else "data of unknown origin"
        return None, f"not computed: {what}, no generator to re-demonstrate its scenes with"
    task, test = str(demo_set.task), list(demo_set.test)
    if task not in TASKS or not test or draws < 1:
        return None, f"not computed: task {task!r} or no test demonstrations"
    cfg = ExpertConfig()
    if abs(float(demo_set.dt) - cfg.dt) > 1e-12:
        return None, f"not computed: dt {demo_set.dt} is not the expert's {cfg.dt}"
    count = int(src.get("n_test", len(test)))
    slots = []
    for d in test:
        m = re.fullmatch(r"test_(\d+)", str(d.name))
        if m is None:
            return None, f"not computed: {d.name!r} is not a generated test demonstration's name"
        slots.append(("test", int(m.group(1)), count, int(d.seed)))
    own = redemonstrate(task, slots, [None] * len(slots), robot=robot, config=cfg)
    for d, o in zip(test, own):
        if o.q.shape != d.q.shape or not np.allclose(o.q, d.q, rtol=0.0, atol=1e-9):
            return None, (
                f"not computed: the expert no longer reproduces {d.name} from its seed (the robot, "
                "the generator or its settings changed since the file was written)"
            )
    demos_q = [np.asarray(d.q, dtype=np.float64) for d in test]
    deltas, redraws = [], []
    for k in range(int(draws)):
        got: dict[int, np.ndarray] = {}
        attempt = 0
        while len(got) < len(test):
            todo = [i for i in range(len(test)) if i not in got]
            if attempt >= cfg.max_attempts:
                names = [test[i].name for i in todo]
                raise RuntimeError(f"noise floor: re-draws of {names} rejected {attempt} times")
            seeds: list[int | None] = [_noise_seed(slots[i][3], k, attempt) for i in todo]
            outs = redemonstrate(task, [slots[i] for i in todo], seeds, robot=robot, config=cfg)
            for i, o in zip(todo, outs):
                if o.ok:
                    got[i] = _replay(demos_q[i][0], o.q, demos_q[i].shape[0] - 1)
            attempt += 1
        redraws.append([got[i] for i in range(len(test))])
        deltas.append(delta_from_rollouts(robot, redraws[-1], demos_q, frames)[0])
    average = [np.mean([r[i] for r in redraws], axis=0) for i in range(len(test))]
    mean_motion = delta_from_rollouts(robot, average, demos_q, frames)[0]
    per_draw = ", ".join(f"{1e3 * v:.1f}" for v in deltas)
    how = (
        f"mean over {draws} expert re-draws of each of the {len(test)} test demonstrations "
        f"(same scene and start, new timing and noise): {per_draw} mm; the re-draws' "
        f"time-indexed mean (the expert's average motion, what a policy that predicts it "
        f"can reach; high by the finite number of draws) scores {1e3 * mean_motion:.1f} mm"
    )
    return float(np.mean(deltas)), how
