"""Differentiable forward kinematics in torch, rebuilt from `Robot.kinematic_tree()`.

The tree (joint origins, axes, multipliers, offsets) is copied from the compiled core once, so
torch and Rust share one parse of the URDF. Link `i` with parent `p` (world = root link frame):

* revolute:  `R_i = R_p origin_rot_i Rot(axis_i, v)`,  `x_i = x_p + R_p origin_pos_i`
* prismatic: `R_i = R_p origin_rot_i`,  `x_i = x_p + R_p origin_pos_i + (R_p origin_rot_i axis_i) v`
* fixed:     as prismatic with `v = 0`

with joint value `v = multiplier_i * q[coord_i] + offset_i`. Point Jacobians and `Jd qd` (the
classical acceleration of the point at `qdd = 0`) are in world axes, as in the policy spec.
Everything is float64, batched over a leading dimension, and differentiable in `q` and `qd`.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

import ngf_rt

__all__ = ["TorchKinematics"]

_KINDS = ("fixed", "revolute", "prismatic")


def _rotation(axis: Tensor, angle: Tensor) -> Tensor:
    """Rodrigues: (3,) unit axis, (B,) angles -> (B, 3, 3)."""
    x, y, z = axis[0], axis[1], axis[2]
    zero = torch.zeros((), dtype=axis.dtype, device=axis.device)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero]).reshape(3, 3)
    s = torch.sin(angle)[:, None, None]
    c = torch.cos(angle)[:, None, None]
    eye = torch.eye(3, dtype=axis.dtype, device=axis.device)
    return eye + s * k + (1.0 - c) * (k @ k)


def _cross(a: Tensor, b: Tensor) -> Tensor:
    return torch.linalg.cross(a, b, dim=-1)


class TorchKinematics(nn.Module):
    """Positions, point Jacobians and `Jd qd` of named frames (link origins) of a robot.

    Args:
        robot: the `ngf_rt.Robot` whose `kinematic_tree()` is copied.
        frames: frame (link) names; outputs follow this order.

    The tree is held in non-persistent float64 buffers (`origin_rot`, `origin_pos`, `axis`,
    `multiplier`, `offset`), so it moves with `.to()` but never enters a `state_dict`.
    Only the links that support one of the frames are evaluated.
    """

    origin_rot: Tensor
    origin_pos: Tensor
    axis: Tensor
    multiplier: Tensor
    offset: Tensor

    def __init__(self, robot: ngf_rt.Robot, frames: Sequence[str]) -> None:
        super().__init__()
        tree = robot.kinematic_tree()
        names = list(tree["link_names"])
        frames = list(frames)
        if not frames:
            raise ValueError("TorchKinematics needs at least one frame")
        unknown = [f for f in frames if f not in names]
        if unknown:
            raise ValueError(f"unknown frame(s) {unknown}; the robot's links are {names}")
        parent = [int(v) for v in tree["parent"]]
        kind = [str(v) for v in tree["kind"]]
        coord = [int(v) for v in tree["coord"]]
        bad = sorted({k for k in kind if k not in _KINDS})
        if bad:
            raise ValueError(f"kinematic_tree has unknown joint kind(s) {bad}")
        for i, p in enumerate(parent):
            if p >= i:
                raise ValueError("kinematic_tree links are not in topological order")
        self.dof = int(robot.dof)
        self.frames = tuple(frames)
        self._frame_links = tuple(names.index(f) for f in frames)
        self._parent = tuple(parent)
        self._kind = tuple(kind)
        self._coord = tuple(coord)
        # the links on the way from the root to any requested frame, in topological order
        needed: set[int] = set()
        for link in self._frame_links:
            while link >= 0 and link not in needed:
                needed.add(link)
                link = parent[link]
        self._links = tuple(sorted(needed))
        # per frame: the moving joints (link index) that support it, root to frame
        chains = []
        for link in self._frame_links:
            chain = []
            while link >= 0:
                if kind[link] != "fixed" and coord[link] >= 0:
                    chain.append(link)
                link = parent[link]
            chains.append(tuple(reversed(chain)))
        self._chains = tuple(chains)

        def buf(name: str, value: object) -> None:
            self.register_buffer(
                name, torch.as_tensor(value, dtype=torch.float64).clone(), persistent=False
            )

        buf("origin_rot", tree["origin_rot"])
        buf("origin_pos", tree["origin_pos"])
        buf("axis", tree["axis"])
        buf("multiplier", tree["multiplier"])
        buf("offset", tree["offset"])

    # -- internals ---------------------------------------------------------------------------

    def _check(self, q: Tensor, name: str) -> None:
        if q.dim() != 2 or q.shape[1] != self.dof:
            raise ValueError(f"{name} must have shape (B, {self.dof}), got {tuple(q.shape)}")

    def _value(self, link: int, q: Tensor) -> Tensor:
        c = self._coord[link]
        if c < 0:
            return self.offset[link].expand(q.shape[0])
        return self.multiplier[link] * q[:, c] + self.offset[link]

    def _rate(self, link: int, qd: Tensor) -> Tensor:
        c = self._coord[link]
        if c < 0:
            return torch.zeros_like(qd[:, 0])
        return self.multiplier[link] * qd[:, c]

    def _poses(self, q: Tensor) -> tuple[dict[int, Tensor], dict[int, Tensor], dict[int, Tensor]]:
        """World rotation (B,3,3), origin (B,3) and joint axis in world (B,3) of needed links."""
        batch = q.shape[0]
        rot: dict[int, Tensor] = {}
        pos: dict[int, Tensor] = {}
        axis_w: dict[int, Tensor] = {}
        for i in self._links:
            p = self._parent[i]
            if p < 0:
                rot[i] = torch.eye(3, dtype=q.dtype, device=q.device).expand(batch, 3, 3)
                pos[i] = torch.zeros(batch, 3, dtype=q.dtype, device=q.device)
                continue
            r_joint = rot[p] @ self.origin_rot[i]
            x = pos[p] + rot[p] @ self.origin_pos[i]
            kind = self._kind[i]
            if kind == "revolute":
                rot[i] = r_joint @ _rotation(self.axis[i], self._value(i, q))
                axis_w[i] = r_joint @ self.axis[i]
            elif kind == "prismatic":
                rot[i] = r_joint
                axis_w[i] = r_joint @ self.axis[i]
                x = x + axis_w[i] * self._value(i, q)[:, None]
            else:
                rot[i] = r_joint
            pos[i] = x
        return rot, pos, axis_w

    # -- public API --------------------------------------------------------------------------

    def forward(self, q: Tensor) -> Tensor:
        """Frame origins in world, (B, n) -> (B, m, 3)."""
        self._check(q, "q")
        _, pos, _ = self._poses(q)
        return torch.stack([pos[link] for link in self._frame_links], dim=1)

    def fk(self, q: Tensor) -> Tensor:
        """Frame origins concatenated in frame order, (B, n) -> (B, 3 m)."""
        return self.forward(q).flatten(start_dim=1)

    def with_jacobians(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Positions (B,m,3), point Jacobians (B,m,3,n) and `Jd qd` (B,m,3), world axes.

        Jacobian column `j` of frame `F` sums, over the moving joints supporting `F` driven by
        `q[j]`, `multiplier * a_w x (x_F - x_joint)` (revolute) or `multiplier * a_w`
        (prismatic). `Jd qd` is the classical linear acceleration of the point at `qdd = 0`,
        propagated link to link (angular velocity, angular and linear acceleration).
        """
        self._check(q, "q")
        self._check(qd, "qd")
        _, pos, axis_w = self._poses(q)
        batch = q.shape[0]
        zero = torch.zeros(batch, 3, dtype=q.dtype, device=q.device)
        omega: dict[int, Tensor] = {}
        alpha: dict[int, Tensor] = {}
        acc: dict[int, Tensor] = {}
        for i in self._links:
            p = self._parent[i]
            if p < 0:
                omega[i], alpha[i], acc[i] = zero, zero, zero
                continue
            w_p, al_p = omega[p], alpha[p]
            r = pos[i] - pos[p]
            acc_i = acc[p] + _cross(al_p, r) + _cross(w_p, _cross(w_p, r))
            kind = self._kind[i]
            if kind == "revolute":
                w_rel = axis_w[i] * self._rate(i, qd)[:, None]
                omega[i] = w_p + w_rel
                alpha[i] = al_p + _cross(w_p, w_rel)
            else:
                omega[i], alpha[i] = w_p, al_p
                if kind == "prismatic":
                    v_rel = axis_w[i] * self._rate(i, qd)[:, None]
                    acc_i = acc_i + 2.0 * _cross(w_p, v_rel)
            acc[i] = acc_i

        jacobians = []
        for link, chain in zip(self._frame_links, self._chains):
            columns = [zero] * self.dof
            for j in chain:
                if self._kind[j] == "revolute":
                    col = _cross(axis_w[j], pos[link] - pos[j])
                else:
                    col = axis_w[j]
                c = self._coord[j]
                columns[c] = columns[c] + self.multiplier[j] * col
            jacobians.append(torch.stack(columns, dim=-1))
        positions = torch.stack([pos[link] for link in self._frame_links], dim=1)
        jdot_qdot = torch.stack([acc[link] for link in self._frame_links], dim=1)
        return positions, torch.stack(jacobians, dim=1), jdot_qdot
