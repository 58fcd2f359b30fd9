"""Plots of demonstrations: joint trajectories over time, palm and fingertip paths in 3-D.

Why a picture: a demonstration set is thousands of numbers per trajectory; a glance at the
joint curves (smooth, at rest at both ends, inside the limits) and at the paths around the
drawn object (approach, contact, lift) is the quickest check that a set makes sense.
Matplotlib runs on its non-interactive Agg backend, so this works on headless machines.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ngf_rt.demos.collision import Box, Capsule, Cylinder
from ngf_rt.demos.dataset import DemoSet
from ngf_rt.demos.scenes import matrix_from_pose7, scene_geometry

__all__ = ["plot_demos"]

_TIPS = ("index_tip", "middle_tip", "ring_tip", "thumb_tip")


def _edges(shape: object) -> list[np.ndarray]:
    """Wireframe polylines (each (k, 3), world) of a primitive."""
    if isinstance(shape, Box):
        h = 0.5 * np.asarray(shape.size)
        c = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
        w = c @ shape.pose[:3, :3].T + shape.pose[:3, 3]
        pairs = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
        return [w[[i, j]] for i, j in pairs]
    if isinstance(shape, (Cylinder, Capsule)):
        half = 0.5 * (shape.height if isinstance(shape, Cylinder) else shape.length)
        a = np.linspace(0, 2 * np.pi, 33)
        out = []
        for z in (-half, half):
            ring = np.stack(
                [shape.radius * np.cos(a), shape.radius * np.sin(a), np.full_like(a, z)], 1
            )
            out.append(ring @ shape.pose[:3, :3].T + shape.pose[:3, 3])
        for k in range(0, 32, 8):
            seg = np.array(
                [
                    [shape.radius * np.cos(a[k]), shape.radius * np.sin(a[k]), z]
                    for z in (-half, half)
                ]
            )
            out.append(seg @ shape.pose[:3, :3].T + shape.pose[:3, 3])
        return out
    return []


def _radial(p: np.ndarray) -> tuple[float, float]:
    """(distance from the base axis, height) of a point: the side view's coordinates."""
    return float(np.hypot(p[0], p[1])), float(p[2])


def plot_demos(
    demos: DemoSet,
    out: str | Path,
    *,
    names: Sequence[str] | None = None,
    max_demos: int = 6,
    robot: Any = None,
    frames: Sequence[str] | None = None,
) -> Path:
    """Write a PNG: the first selected demonstration's arm and hand joints over time (with
    the position limits dashed), and the palm paths of up to `max_demos` demonstrations
    (the first one's fingertip paths too) in 3-D with its object, obstacles and target.

    `names` picks demonstrations (default: the first training ones, then test ones).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import ngf_rt

    robot = robot or ngf_rt.Robot(ngf_rt.default_urdf())
    chosen = [demos[n] for n in names] if names else [*demos.train, *demos.test][:max_demos]
    if not chosen:
        raise ValueError("no demonstrations to plot")
    first = chosen[0]
    t = np.arange(first.q.shape[0]) * demos.dt
    lim = np.asarray(robot.position_limits)
    n_arm = 7 if robot.dof == 23 else robot.dof

    fig = plt.figure(figsize=(16, 9))
    grid = fig.add_gridspec(2, 3, width_ratios=[1.25, 1.0, 1.0])
    ax_arm = fig.add_subplot(grid[0, 0])
    ax_hand = fig.add_subplot(grid[1, 0])
    ax3: Any = fig.add_subplot(grid[:, 1], projection="3d")  # Axes3D (untyped in matplotlib)
    ax_top = fig.add_subplot(grid[0, 2])
    ax_side = fig.add_subplot(grid[1, 2])
    for j in range(n_arm):
        (line,) = ax_arm.plot(t, first.q[:, j], lw=1.4, label=demos.joint_names[j])
        for b in lim[j]:
            if np.isfinite(b) and abs(b) < 3.2:
                ax_arm.axhline(b, color=line.get_color(), lw=0.5, ls="--", alpha=0.4)
    ax_arm.set_ylabel("arm joints (rad)")
    ax_arm.set_title(
        f"{demos.task}: {first.name} ({first.split}), {first.steps} steps of {demos.dt:.4f} s"
    )
    ax_arm.legend(fontsize=7, ncol=4, loc="best")
    ax_arm.grid(alpha=0.3)
    colors = {"index": "tab:blue", "middle": "tab:green", "ring": "tab:orange", "thumb": "tab:red"}
    for j in range(n_arm, first.q.shape[1]):
        name = demos.joint_names[j]
        ax_hand.plot(t, first.q[:, j], lw=1.0, color=colors.get(name.split("_")[0], "k"), alpha=0.8)
    ax_hand.set_ylabel("hand joints (rad)")
    ax_hand.set_xlabel("time (s)")
    ax_hand.set_title("hand: index (blue), middle (green), ring (orange), thumb (red)")
    ax_hand.grid(alpha=0.3)

    frames = list(frames) if frames is not None else ["palm", *_TIPS]  # the palm first
    shapes, obstacles = scene_geometry(demos.task, matrix_from_pose7(first.object_pose))
    fn = list(demos.feature_names)
    target = first.features[fn.index("palm_target_x") :][:3] if "palm_target_x" in fn else None
    all_pts = []
    for k, d in enumerate(chosen):
        pos = np.array([robot.frames(q, frames)["pose"][:, :3, 3] for q in d.q])  # (T+1, 5, 3)
        all_pts.append(pos.reshape(-1, 3))
        style: dict[str, Any] = {"lw": 2.0, "color": "k"} if k == 0 else {"lw": 0.8, "color": "0.6"}
        ax3.plot(*pos[:, 0].T, **style)
        ax_top.plot(pos[:, 0, 0], pos[:, 0, 1], **style)
        ax_side.plot(np.hypot(pos[:, 0, 0], pos[:, 0, 1]), pos[:, 0, 2], **style)
        start = pos[0, 0]
        ax3.scatter(*start, color="tab:green", s=20, zorder=3)
        ax_top.scatter(start[0], start[1], color="tab:green", s=20, zorder=3)
        ax_side.scatter(*_radial(start), color="tab:green", s=20, zorder=3)
        if k == 0:
            tip_colors = list(colors.values())
            for i in range(len(frames) - 1):
                c = tip_colors[i % len(tip_colors)]
                ax3.plot(*pos[:, i + 1].T, lw=0.8, color=c, alpha=0.8)
                ax_side.plot(
                    np.hypot(pos[:, i + 1, 0], pos[:, i + 1, 1]),
                    pos[:, i + 1, 2],
                    lw=0.6,
                    color=c,
                    alpha=0.7,
                )
    for group, color, lw in ((shapes, "tab:brown", 1.2), (obstacles, "tab:gray", 0.8)):
        for s in group:
            for e in _edges(s):
                ax3.plot(*e.T, color=color, lw=lw)
                ax_top.plot(e[:, 0], e[:, 1], color=color, lw=lw)
                ax_side.plot(np.hypot(e[:, 0], e[:, 1]), e[:, 2], color=color, lw=lw)
    if not shapes:
        ax3.scatter(*first.object_pose[:3], color="tab:brown", s=40, marker="s")
    if target is not None:
        ax3.scatter(*target, color="tab:purple", s=90, marker="*", label="palm target", zorder=4)
        ax_top.scatter(target[0], target[1], color="tab:purple", s=90, marker="*", zorder=4)
        ax_side.scatter(*_radial(target), color="tab:purple", s=90, marker="*", zorder=4)
        ax3.legend(loc="upper left", fontsize=8)
    pts = np.concatenate(all_pts)
    lo, hi = pts.min(0), pts.max(0)
    mid, span = 0.5 * (lo + hi), max(float((hi - lo).max()), 0.3)
    ax3.set_xlim(mid[0] - span / 2, mid[0] + span / 2)
    ax3.set_ylim(mid[1] - span / 2, mid[1] + span / 2)
    ax3.set_zlim(0.0, span)
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title(
        f"palm paths of {len(chosen)} demonstrations\n"
        f"(black: {first.name} with its fingertips; green: start)",
        fontsize=10,
    )
    ax_top.set_aspect("equal", adjustable="datalim")
    ax_top.set_xlabel("x (m)")
    ax_top.set_ylabel("y (m)")
    ax_top.set_title("top view (palm)", fontsize=10)
    ax_top.grid(alpha=0.3)
    ax_side.axhline(0.0, color="k", lw=0.8)
    ax_side.set_aspect("equal", adjustable="datalim")
    ax_side.set_xlabel("distance from the base axis (m)")
    ax_side.set_ylabel("z (m)")
    ax_side.set_title("side view (palm, fingertips; table at z = 0)", fontsize=10)
    ax_side.grid(alpha=0.3)
    fig.tight_layout()
    p = Path(out)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p
