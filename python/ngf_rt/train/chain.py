"""Vectorised kinematics of one frame: position, point Jacobian and `Jd qd` in ~40 torch ops.

Why: `TorchKinematics` walks the tree link by link in Python (a dozen small tensor operations
per link, fixed links included). That is fine for one evaluation but it dominates a
back-propagation-through-time rollout, where the policy's palm kinematics run once per time
step, forward and backward, for every step of every epoch. In a tree, the links that support
one frame form a serial chain, so everything can be done over the whole chain at once:

* fixed links (and joints not driven by any coordinate) are folded into constant transforms
  at construction, leaving `m` moving joints, each with a constant transform `F_j` from the
  previous moving joint's frame to its own origin;
* all `m` joint rotations come from one batched Rodrigues formula; the world rotations are a
  prefix product (`m - 1` 3x3 batched products), the joint origins a cumulative sum;
* the Jacobian columns are `a_j x (x - p_j)` (revolute) or `a_j` (prismatic), gathered into the
  `n` joint columns by one product with a constant (m, n) matrix holding the multipliers (so
  mimic joints add up);
* `Jd qd`, the classical acceleration of the point at `qdd = 0`, is `sum_j s_j d/dt(col_j)` with
  joint rates `s_j`, world angular contributions `w_j = a_j s_j` (revolute) and linear ones
  `v_j = a_j s_j` (prismatic):

      d/dt col_j = (W_<j x w_j) x (x - p_j) + w_j x (xd - pd_j)     (revolute, times s_j)
                 = W_<j x v_j                                         (prismatic, times s_j)

  where `W_<j = sum_{i<j} w_i` is the angular velocity of the link carrying joint j,
  `pd_j = W_<j x p_j - sum_{i<j} w_i x p_i + sum_{i<j} v_i` the velocity of its origin and
  `xd` that of the frame; all of them exclusive cumulative sums over the chain.

`ChainKinematics.with_jacobians` has `TorchKinematics.with_jacobians`'s signature (one frame),
so a policy can use either; the two agree to rounding (tested to 1e-12).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

import ngf_rt
from ngf_rt.train.kinematics import TorchKinematics

__all__ = ["ChainKinematics"]


def _rodrigues_np(axis: np.ndarray, angle: float) -> np.ndarray:
    k = np.array(
        [[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]],
        dtype=np.float64,
    )
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


class ChainKinematics(nn.Module):
    """Position, point Jacobian and `Jd qd` of one frame (link origin), vectorised over its chain.

    Args:
        robot: the `ngf_rt.Robot` whose `kinematic_tree()` is copied, or a `TorchKinematics`
            (the same tree, e.g. a policy's `kinematics`) that evaluates `frame`.
        frame: the frame (link) name.
        base: an ancestor link of `frame` (`robot` must then be an `ngf_rt.Robot`): positions
            and rotations are then relative to that link's frame, so a branch of the tree can
            be evaluated on top of a trunk computed once (see `forward_pose`).

    Buffers are non-persistent (they never enter a `state_dict`) and follow `.to()`, so a
    float32 copy of a policy computes in float32.
    """

    fixed_rot: Tensor
    fixed_pos: Tensor
    axis_local: Tensor
    skew: Tensor
    skew2: Tensor
    revolute: Tensor
    prismatic: Tensor
    select: Tensor
    value_offset: Tensor
    end_rot: Tensor
    end_pos: Tensor

    def __init__(
        self, robot: ngf_rt.Robot | TorchKinematics, frame: str, base: str | None = None
    ) -> None:
        super().__init__()
        base_link = -1
        if isinstance(robot, TorchKinematics):
            if base is not None:
                raise ValueError("a base link needs an ngf_rt.Robot, not a TorchKinematics")
            # the same tree, copied from a TorchKinematics that was built with this frame
            if frame not in robot.frames:
                raise ValueError(f"frame {frame!r} is not one of {list(robot.frames)}")
            link = robot._frame_links[robot.frames.index(frame)]
            parent = list(robot._parent)
            kind = list(robot._kind)
            coord = list(robot._coord)
            origin_rot = robot.origin_rot.detach().cpu().double().numpy()
            origin_pos = robot.origin_pos.detach().cpu().double().numpy()
            axis = robot.axis.detach().cpu().double().numpy()
            mult = robot.multiplier.detach().cpu().double().numpy()
            offset = robot.offset.detach().cpu().double().numpy()
            dof = int(robot.dof)
        else:
            tree = robot.kinematic_tree()
            names = list(tree["link_names"])
            if frame not in names:
                raise ValueError(f"unknown frame {frame!r}; the robot's links are {names}")
            link = names.index(frame)
            parent = [int(v) for v in tree["parent"]]
            kind = [str(v) for v in tree["kind"]]
            coord = [int(v) for v in tree["coord"]]
            origin_rot = np.asarray(tree["origin_rot"], dtype=np.float64)
            origin_pos = np.asarray(tree["origin_pos"], dtype=np.float64)
            axis = np.asarray(tree["axis"], dtype=np.float64)
            mult = np.asarray(tree["multiplier"], dtype=np.float64)
            offset = np.asarray(tree["offset"], dtype=np.float64)
            dof = int(robot.dof)
            if base is not None:
                if base not in names:
                    raise ValueError(f"unknown base {base!r}; the robot's links are {names}")
                base_link = names.index(base)
        for k in kind:
            if k not in ("fixed", "revolute", "prismatic"):
                raise ValueError(f"kinematic_tree has unknown joint kind {k!r}")
        chain = []
        while link >= 0 and link != base_link:
            chain.append(link)
            link = parent[link]
        if link != base_link:
            raise ValueError(f"{base!r} is not an ancestor of {frame!r}")
        chain.reverse()  # root (or the link after base) first

        # walk the chain, folding fixed links (and undriven joints) into the pending transform
        pend_r, pend_p = np.eye(3), np.zeros(3)
        fixed_rot, fixed_pos, axes, kinds, coords, mults, offs = [], [], [], [], [], [], []
        for i in chain:
            if parent[i] < 0:
                continue  # the root link is the world frame (and the base's frame is ours)
            # pending (after the previous moving joint) composed with this link's origin
            r_o = pend_r @ origin_rot[i]
            p_o = pend_p + pend_r @ origin_pos[i]
            moving = kind[i] != "fixed" and coord[i] >= 0
            if not moving:
                if kind[i] == "revolute":
                    r_o = r_o @ _rodrigues_np(axis[i], float(offset[i]))
                elif kind[i] == "prismatic":
                    p_o = p_o + r_o @ axis[i] * float(offset[i])
                pend_r, pend_p = r_o, p_o
                continue
            fixed_rot.append(r_o)
            fixed_pos.append(p_o)
            axes.append(axis[i])
            kinds.append(kind[i])
            coords.append(coord[i])
            mults.append(mult[i])
            offs.append(offset[i])
            pend_r, pend_p = np.eye(3), np.zeros(3)
        m = len(kinds)
        self.frame = frame
        self.dof = dof
        self.frames = (frame,)
        self.moving = m
        a = np.asarray(axes, dtype=np.float64).reshape(m, 3)
        skew = np.zeros((m, 3, 3))
        for j in range(m):
            if kinds[j] == "revolute":
                x, y, z = a[j]
                skew[j] = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]]
        select = np.zeros((m, dof))
        for j in range(m):
            select[j, coords[j]] = mults[j]

        def buf(name: str, value: np.ndarray) -> None:
            self.register_buffer(
                name, torch.as_tensor(np.asarray(value, dtype=np.float64)).clone(), persistent=False
            )

        buf("fixed_rot", np.asarray(fixed_rot).reshape(m, 3, 3))
        buf("fixed_pos", np.asarray(fixed_pos).reshape(m, 3))
        # b_j = F_j axis_j: the joint axis in the frame of the previous moving joint
        buf("axis_local", np.einsum("jab,jb->ja", np.asarray(fixed_rot).reshape(m, 3, 3), a))
        buf("skew", skew)
        buf("skew2", skew @ skew)
        buf("revolute", np.array([k == "revolute" for k in kinds], dtype=np.float64))
        buf("prismatic", np.array([k == "prismatic" for k in kinds], dtype=np.float64))
        buf("select", select)
        buf("value_offset", np.asarray(offs, dtype=np.float64).reshape(m))
        buf("end_rot", pend_r)
        buf("end_pos", pend_p)

    def _check(self, q: Tensor, name: str) -> None:
        if q.dim() != 2 or q.shape[1] != self.dof:
            raise ValueError(f"{name} must have shape (B, {self.dof}), got {tuple(q.shape)}")

    def _chain(self, q: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """World axes `a` (B,m,3), joint origins `p` (B,m,3), frame position and rotation."""
        batch = q.shape[0]
        v = q @ self.select.T + self.value_offset  # (B, m) joint values
        s = torch.sin(v)[..., None, None]
        c = (1.0 - torch.cos(v))[..., None, None]
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        rot = eye + s * self.skew + c * self.skew2  # identity for prismatic joints (skew = 0)
        local = self.fixed_rot @ rot  # (B, m, 3, 3): previous moving frame -> this joint's frame
        world = [local[:, 0]]
        for j in range(1, self.moving):
            world.append(world[-1] @ local[:, j])
        prev = torch.stack([eye.expand(batch, 3, 3), *world[:-1]], dim=1)  # R_{j-1}
        a = (prev @ self.axis_local[..., None])[..., 0]
        d = (prev @ self.fixed_pos[..., None])[..., 0] + a * (v * self.prismatic)[..., None]
        p = torch.cumsum(d, dim=1)
        r_last = world[-1]
        x = p[:, -1] + (r_last @ self.end_pos[:, None])[..., 0]
        return a, p, x, (r_last @ self.end_rot)

    def forward_pose(self, q: Tensor) -> tuple[Tensor, Tensor]:
        """Frame origin (B, 3) and rotation (B, 3, 3), relative to `base` (world if none)."""
        self._check(q, "q")
        if self.moving == 0:
            return (
                self.end_pos.to(q.dtype).expand(q.shape[0], 3),
                self.end_rot.to(q.dtype).expand(q.shape[0], 3, 3),
            )
        _, _, x, rot = self._chain(q)
        return x, rot

    def forward(self, q: Tensor) -> Tensor:
        """Frame origin in world, (B, n) -> (B, 1, 3) (like `TorchKinematics.forward`)."""
        self._check(q, "q")
        if self.moving == 0:
            return self.end_pos.expand(q.shape[0], 1, 3).to(q.dtype)
        return self._chain(q)[2][:, None]

    def with_jacobians(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Position (B,1,3), point Jacobian (B,1,3,n) and `Jd qd` (B,1,3), world axes."""
        self._check(q, "q")
        self._check(qd, "qd")
        batch = q.shape[0]
        if self.moving == 0:
            zero = q.new_zeros(batch, 1, 3)
            return (
                self.end_pos.to(q.dtype).expand(batch, 1, 3),
                q.new_zeros(batch, 1, 3, self.dof),
                zero,
            )
        a, p, x, _ = self._chain(q)
        rev, pris = self.revolute[:, None], self.prismatic[:, None]
        lever = x[:, None] - p  # (B, m, 3)
        cols = rev * torch.linalg.cross(a, lever, dim=-1) + pris * a
        jac = cols.transpose(1, 2) @ self.select  # (B, 3, n)
        rate = (qd @ self.select.T)[..., None]  # (B, m, 1)
        w = a * (rate * rev)
        v = a * (rate * pris)
        wp = torch.linalg.cross(w, p, dim=-1)
        w_incl, wp_incl, v_incl = torch.cumsum(w, 1), torch.cumsum(wp, 1), torch.cumsum(v, 1)
        w_excl, wp_excl, v_excl = w_incl - w, wp_incl - wp, v_incl - v
        pd = torch.linalg.cross(w_excl, p, dim=-1) - wp_excl + v_excl
        xd = torch.linalg.cross(w_incl[:, -1], x, dim=-1) - wp_incl[:, -1] + v_incl[:, -1]
        terms = (
            torch.linalg.cross(torch.linalg.cross(w_excl, w, dim=-1), lever, dim=-1)
            + torch.linalg.cross(w, xd[:, None] - pd, dim=-1)
            + torch.linalg.cross(w_excl, v, dim=-1)
        )
        jdqd = terms.sum(dim=1)
        return x[:, None], jac[:, None], jdqd[:, None]
