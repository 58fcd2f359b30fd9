"""EEF-GF (Appendix E.4): a network over the hand-designed geometric fabric (`ngf_rt.Fabric`).

At policy step t the network `offsets` reads the previous and current palm pose (position and
the palm's x and z axes, 9 values each: continuous, unlike a quaternion), the previous and
current hand joints (the fabric's `hand_joints`) and the task features `p` (the data set's
initial object pose and target palm pose), and outputs offsets of the fabric's targets: a
palm pose `(dx, dy, dz, dqw, dqx, dqy, dqz)` and one per hand joint, times `out_scale`, summed
from the initial palm pose (quaternion with qw >= 0) and hand joints:

    c_{-1} = [x_palm(q_0), quat(q_0), h(q_0)],   c_t = c_{t-1} + out_scale * offsets(u_t)
    qdd_t = fabric(q_t, qd_t, palm_target=c_t[:7], hand_target=c_t[7:])

with `q_{-1} = q_0 - qd_0 dt`. Table 2's sizes: (512, 256) for pick / push, (256, 128) for tray.

Training goes through the Rust engine only (`engine="rust"`): the loss (eq. 9 on the
rollout's q and fk(q)) and its exact gradient come from back-propagation through the rollout,
the fabric's reverse mode included (`ngf_rt.TrainingBatch` on the exported structure); torch
is the optimiser, as for every policy. There is no torch implementation of the fabric, so this
module holds the parameters and the statistics but has no `forward`. The exported file is the
policy-file format version 2 (`docs/policy-file.md`), run by `ngf_rt.Policy.load` (an
`ngf_rt.EefGfPolicy`) and `ngf_rt.Controller` without torch.

Normalisation and scales, fitted on the training demonstrations: the inputs by their mean and
spread (the previous pose and hand share the current ones' statistics; std floored at
`STD_FLOOR`); `out_scale` per target component by the root mean square of its per-step change
along the demonstrations (quaternion signs kept continuous), floored at `OUT_SCALE_FLOOR`, so
that an output of order one moves a target as fast as the demonstrations do.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar, Union

import numpy as np
import torch
from safetensors.numpy import save_file
from torch import Tensor, nn

import ngf_rt
from ngf_rt._atomic import atomic_path
from ngf_rt.train.nets import MLP

__all__ = [
    "EEFGFPolicy",
    "OUT_SCALE_FLOOR",
    "POSE",
    "VERSION",
    "demo_statistics",
    "save_eef_gf",
]

#: The policy-file format version that carries EEF-GF.
VERSION = 2
#: Values of one palm pose input: position, x axis, z axis.
POSE = 9
#: Smallest `out_scale` (a target component the demonstrations never move still gets a
#: usable output scale).
OUT_SCALE_FLOOR = 1e-4

PathLike = Union[str, Path]


def _quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, w >= 0 (Shepperd's method)."""
    t = np.trace(r)
    if t > 0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = np.array(
            [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        )
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k])
        q = np.empty(4)
        q[0] = (r[k, j] - r[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (r[j, i] + r[i, j]) / s
        q[1 + k] = (r[k, i] + r[i, k]) / s
    return q if q[0] >= 0 else -q


def _poses(robot: ngf_rt.Robot, palm: str, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per configuration: the pose input (9) and the palm quaternion (4)."""
    pose = np.empty((q.shape[0], POSE))
    quat = np.empty((q.shape[0], 4))
    for t in range(q.shape[0]):
        m = np.asarray(robot.frame_pose(q[t], palm))
        pose[t] = np.concatenate([m[:3, 3], m[:3, 0], m[:3, 2]])
        quat[t] = _quaternion(m[:3, :3])
    return pose, quat


def demo_statistics(
    robot: ngf_rt.Robot,
    fabric_config: Mapping[str, Any],
    demos: Sequence[Any],
) -> dict[str, tuple[np.ndarray, np.ndarray] | np.ndarray]:
    """`{"pose": (mean, std), "hand": (mean, std), "p": (mean, std), "out_scale": array}`."""
    from ngf_rt.train.data import STD_FLOOR

    names = list(robot.joint_names)
    hand_idx = [names.index(h) for h in fabric_config["hand_joints"]]
    palm = str(fabric_config["palm_frame"])
    poses, hands, steps = [], [], []
    for d in demos:
        q = np.asarray(d.q, dtype=np.float64)
        pose, quat = _poses(robot, palm, q)
        for t in range(1, quat.shape[0]):  # continuous signs along the demonstration
            if np.dot(quat[t], quat[t - 1]) < 0:
                quat[t] = -quat[t]
        targets = np.concatenate([pose[:, :3], quat, q[:, hand_idx]], axis=1)
        poses.append(pose)
        hands.append(q[:, hand_idx])
        steps.append(np.diff(targets, axis=0))
    pose_all, hand_all = np.concatenate(poses), np.concatenate(hands)
    p_all = np.stack([np.asarray(d.features, dtype=np.float64).reshape(-1) for d in demos])

    def ms(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x.mean(0), np.maximum(x.std(0), STD_FLOOR)

    step_all = np.concatenate(steps)
    scale = np.maximum(np.sqrt((step_all * step_all).mean(0)), OUT_SCALE_FLOOR)
    return {"pose": ms(pose_all), "hand": ms(hand_all), "p": ms(p_all), "out_scale": scale}


class EEFGFPolicy(nn.Module):
    """The EEF-GF network and what it needs around it (see the module docstring).

    Args:
        robot: the robot.
        n_features: n_p, the task features.
        fabric_config: the fabric's complete parameters (`ngf_rt.Fabric(robot, ...).config()`);
            its `palm_frame` and `hand_joints` are the network's.
        hidden: hidden widths of `offsets`.
        seed: draws the initial parameters (as every policy's).
    """

    kind: ClassVar[str] = "eef_gf"
    network_names: ClassVar[tuple[str, ...]] = ("offsets",)
    out_scale: Tensor

    def __init__(
        self,
        robot: ngf_rt.Robot,
        n_features: int,
        *,
        fabric_config: Mapping[str, Any],
        hidden: Sequence[int] = (512, 256),
        seed: int | None = 0,
    ) -> None:
        super().__init__()
        self.fabric_config = json.loads(json.dumps(dict(fabric_config)))
        ngf_rt.Fabric(robot, self.fabric_config)  # refuses a config that does not fit
        self.joint_names = list(robot.joint_names)
        self.dof = robot.dof
        self.n_features = int(n_features)
        self.palm_frame = str(self.fabric_config["palm_frame"])
        self.hand_joints = [str(h) for h in self.fabric_config["hand_joints"]]
        nh = len(self.hand_joints)
        self.inputs = 2 * POSE + 2 * nh + self.n_features
        self.outputs = 7 + nh
        gen = None if seed is None else torch.Generator().manual_seed(int(seed))
        self.offsets = MLP(self.inputs, hidden, self.outputs, generator=gen)
        self.register_buffer("out_scale", torch.ones(self.outputs, dtype=torch.float64))

    def networks(self) -> dict[str, MLP]:
        return {"offsets": self.offsets}

    def fit(self, robot: ngf_rt.Robot, demos: Sequence[Any]) -> None:
        """Input normalisation and `out_scale` from the training demonstrations."""
        st = demo_statistics(robot, self.fabric_config, demos)
        (pm, ps), (hm, hs), (fm, fs) = st["pose"], st["hand"], st["p"]  # type: ignore[misc]
        mean = np.concatenate([pm, pm, hm, hm, fm])
        std = np.concatenate([ps, ps, hs, hs, fs])
        self.offsets.set_normalization(torch.as_tensor(mean), torch.as_tensor(std))
        with torch.no_grad():
            self.out_scale.copy_(torch.as_tensor(np.asarray(st["out_scale"])))

    def forward(self, *args: Any) -> Tensor:  # noqa: ARG002 - no torch fabric on purpose
        raise NotImplementedError(
            "EEF-GF has no torch forward (the fabric is Rust's): train it with the rust engine "
            "and run the exported file with ngf_rt.Policy.load"
        )


def save_eef_gf(
    policy: EEFGFPolicy,
    path: PathLike,
    *,
    dt: float,
    feature_names: Sequence[str],
    urdf_sha256: str | None = None,
    task: Any = None,
    training: Mapping[str, Any] | None = None,
) -> None:
    """Write `policy` as a policy file of format version 2 (docs/policy-file.md)."""
    features = [str(f) for f in feature_names]
    if len(features) != policy.n_features:
        raise ValueError(
            f"save_eef_gf: {len(features)} feature_names for a policy with "
            f"{policy.n_features} features"
        )
    if (
        isinstance(dt, bool)
        or not isinstance(dt, (int, float))
        or not (math.isfinite(dt) and dt > 0)
    ):
        raise ValueError(f"save_eef_gf: dt must be a positive finite number, got {dt!r}")
    net = policy.offsets
    meta: dict[str, Any] = {
        "format": "ngf_rt.policy",
        "version": VERSION,
        "policy": "eef_gf",
        "dof": policy.dof,
        "joint_names": list(policy.joint_names),
        "palm_frame": policy.palm_frame,
        "hand_joints": list(policy.hand_joints),
        "feature_names": features,
        "dt": float(dt),
        "networks": {
            "offsets": {
                "hidden": list(net.hidden),
                "activation": "relu",
                "inputs": net.inputs,
                "outputs": net.outputs,
            }
        },
        "fabric": policy.fabric_config,
        "created_by": f"ngf_rt {ngf_rt.__version__}",
    }
    if urdf_sha256 is not None:
        meta["urdf_sha256"] = str(urdf_sha256)
    if task is not None:
        meta["task"] = task
    if training is not None:
        meta["training"] = dict(training)
    tensors = {
        f"offsets.{name}": np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float64)
        for name, t in net.state_dict().items()
    }
    tensors["offsets.out_scale"] = np.ascontiguousarray(
        policy.out_scale.detach().cpu().numpy(), dtype=np.float64
    )
    try:
        text = json.dumps(meta, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"save_eef_gf: metadata is not strict JSON (task/training?): {e}") from e
    with atomic_path(path) as tmp:
        save_file(tensors, str(tmp), metadata={"ngf_rt": text})


def load_eef_gf(path: PathLike, robot: ngf_rt.Robot, *, check_urdf: bool = True) -> EEFGFPolicy:
    """Read a version-2 file back into an `EEFGFPolicy` (validated by the Rust reader)."""
    from safetensors import safe_open

    if not Path(path).exists():
        raise FileNotFoundError(f"no such policy file: {path}")
    ngf_rt.Policy.load(str(path), urdf=robot, check_urdf=check_urdf)
    with safe_open(str(path), framework="numpy") as f:
        meta = json.loads((f.metadata() or {})["ngf_rt"])
        tensors = {name: f.get_tensor(name) for name in f.keys()}
    if meta.get("policy") != "eef_gf":
        raise ValueError(f"{path}: not an eef_gf policy file")
    policy = EEFGFPolicy(
        robot,
        len(meta["feature_names"]),
        fabric_config=meta["fabric"],
        hidden=meta["networks"]["offsets"]["hidden"],
        seed=None,
    )
    state = {
        name[len("offsets.") :]: torch.from_numpy(np.array(t, dtype=np.float64))
        for name, t in tensors.items()
        if name != "offsets.out_scale"
    }
    policy.offsets.load_state_dict(state, strict=True)
    with torch.no_grad():
        policy.out_scale.copy_(torch.from_numpy(np.array(tensors["offsets.out_scale"])))
    policy.metadata = meta  # type: ignore[assignment]
    return policy.eval()
