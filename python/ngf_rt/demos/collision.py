"""Simple collision checks: the robot's URDF primitives against table, obstacles and objects.

Why signed distances to a few primitives: the scenes are made of boxes, cylinders, capsules and
the table plane, whose exact signed distance functions (SDFs) are a few lines of numpy and
vectorise over thousands of points and hundreds of time steps at once.

The robot side is a set of spheres (centre in a link frame, radius), built from the URDF's
`<collision>` elements:

* a `sphere` is itself;
* a `capsule` (axis = collision frame z, `length` = the cylinder part) is spheres of its
  radius along the axis, at most `capsule_spacing` (s) apart. Between two spheres the union
  is thinner than the capsule by at most `r - sqrt(r^2 - (s/2)^2)` (1.6 mm for the arm's
  7 cm capsules at 3 cm);
* a `box` is a grid of points (radius 0) over its surface, at most `spacing` (s) apart. An
  object edge can poke between grid points without touching one, but a right-angle edge
  that penetrates by `d` comes within `(s/2 - d)/sqrt(2)` of one, so a clearance margin of
  at least `s/(2*sqrt(2))` (3.5 mm at 1 cm) also refuses every penetration.

Every sphere lies inside the primitive it stands for, so the test never reports a contact
that is not there; the margins above bound what it can miss.
"""

from __future__ import annotations

import hashlib
import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Union

import numpy as np
import numpy.typing as npt

__all__ = [
    "Box",
    "Capsule",
    "Cylinder",
    "Primitive",
    "RobotSpheres",
    "Table",
    "box_surface_points",
    "pose_matrix",
]


def pose_matrix(
    rotation: np.ndarray | None = None, position: npt.ArrayLike = (0, 0, 0)
) -> np.ndarray:
    """A (4, 4) homogeneous transform from a rotation matrix and a position."""
    t = np.eye(4)
    if rotation is not None:
        t[:3, :3] = rotation
    t[:3, 3] = position
    return t


def _rpy_matrix(rpy: Sequence[float]) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = (
        math.cos(r),
        math.sin(r),
        math.cos(p),
        math.sin(p),
        math.cos(y),
        math.sin(y),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _to_local(pose: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Points (..., 3) in world -> the primitive's frame. `pose` is (4, 4)."""
    return (points - pose[:3, 3]) @ pose[:3, :3]


@dataclass(frozen=True)
class Table:
    """The table top: the half-space z <= `height` is solid."""

    height: float = 0.0

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (positive above the table)."""
        return points[..., 2] - self.height


@dataclass(frozen=True)
class Box:
    """A solid box of full `size` (3,), centred at `pose`'s origin, edges along its axes."""

    pose: np.ndarray
    size: tuple[float, float, float]

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (negative inside)."""
        d = np.abs(_to_local(self.pose, points)) - 0.5 * np.asarray(self.size)
        pos = np.maximum(d, 0.0)
        outside = np.sqrt(np.einsum("...i,...i->...", pos, pos))
        inside = np.minimum(np.maximum(np.maximum(d[..., 0], d[..., 1]), d[..., 2]), 0.0)
        return outside + inside

    def bound(self) -> tuple[np.ndarray, float]:
        """A bounding sphere (centre, radius)."""
        return self.pose[:3, 3], 0.5 * float(np.linalg.norm(self.size))

    def local(self, transform: np.ndarray) -> Box:
        """This box with its pose premultiplied by `transform` (object frame -> world)."""
        return Box(transform @ self.pose, self.size)

    def surface_points(self, spacing: float) -> np.ndarray:
        """Surface grid in world, at most `spacing` apart."""
        return box_surface_points(self.size, spacing) @ self.pose[:3, :3].T + self.pose[:3, 3]


@dataclass(frozen=True)
class Cylinder:
    """A solid cylinder along `pose`'s z, centred at its origin (`height` is the full height)."""

    pose: np.ndarray
    radius: float
    height: float

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (negative inside)."""
        p = _to_local(self.pose, points)
        d = np.stack(
            [np.hypot(p[..., 0], p[..., 1]) - self.radius, np.abs(p[..., 2]) - 0.5 * self.height],
            axis=-1,
        )
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)

    def bound(self) -> tuple[np.ndarray, float]:
        """A bounding sphere (centre, radius)."""
        return self.pose[:3, 3], math.hypot(self.radius, 0.5 * self.height)

    def local(self, transform: np.ndarray) -> Cylinder:
        """This cylinder with its pose premultiplied by `transform`."""
        return Cylinder(transform @ self.pose, self.radius, self.height)

    def surface_points(self, spacing: float) -> np.ndarray:
        """Points on the side and both caps, at most about `spacing` apart."""
        n_a = max(8, math.ceil(2 * math.pi * self.radius / spacing))
        n_z = max(2, math.ceil(self.height / spacing) + 1)
        a = np.linspace(0, 2 * math.pi, n_a, endpoint=False)
        z = np.linspace(-0.5 * self.height, 0.5 * self.height, n_z)
        side = np.stack(
            [
                np.tile(self.radius * np.cos(a), n_z),
                np.tile(self.radius * np.sin(a), n_z),
                np.repeat(z, n_a),
            ],
            axis=1,
        )
        rings = []
        for rr in np.linspace(0, self.radius, max(2, math.ceil(self.radius / spacing) + 1))[:-1]:
            m = max(1, math.ceil(2 * math.pi * rr / spacing))
            b = np.linspace(0, 2 * math.pi, m, endpoint=False)
            for zz in (-0.5 * self.height, 0.5 * self.height):
                rings.append(np.stack([rr * np.cos(b), rr * np.sin(b), np.full(m, zz)], axis=1))
        pts = np.concatenate([side, *rings])
        return pts @ self.pose[:3, :3].T + self.pose[:3, 3]


@dataclass(frozen=True)
class Capsule:
    """A capsule along `pose`'s z, centred at its origin; `length` is the cylinder part."""

    pose: np.ndarray
    radius: float
    length: float

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (distance to the axis segment minus the radius)."""
        p = _to_local(self.pose, points)
        z = np.clip(p[..., 2], -0.5 * self.length, 0.5 * self.length)
        return np.linalg.norm(p - np.stack([0 * z, 0 * z, z], axis=-1), axis=-1) - self.radius

    def bound(self) -> tuple[np.ndarray, float]:
        """A bounding sphere (centre, radius)."""
        return self.pose[:3, 3], self.radius + 0.5 * self.length

    def local(self, transform: np.ndarray) -> Capsule:
        """This capsule with its pose premultiplied by `transform`."""
        return Capsule(transform @ self.pose, self.radius, self.length)

    def surface_points(self, spacing: float) -> np.ndarray:
        """Points on the cylinder part and the two hemispherical caps' rims (world)."""
        n_a = max(8, math.ceil(2 * math.pi * self.radius / spacing))
        n_z = max(2, math.ceil((self.length + 2 * self.radius) / spacing) + 1)
        a = np.linspace(0, 2 * math.pi, n_a, endpoint=False)
        z = np.linspace(-0.5 * self.length - self.radius, 0.5 * self.length + self.radius, n_z)
        rz = np.sqrt(
            np.clip(self.radius**2 - np.maximum(np.abs(z) - 0.5 * self.length, 0.0) ** 2, 0, None)
        )
        pts = np.stack(
            [np.outer(rz, np.cos(a)).ravel(), np.outer(rz, np.sin(a)).ravel(), np.repeat(z, n_a)],
            axis=1,
        )
        return pts @ self.pose[:3, :3].T + self.pose[:3, 3]


#: The solid shapes a scene is made of (the table is separate: it is a half-space).
Primitive = Union[Box, Cylinder, Capsule]


def box_surface_points(size: Sequence[float], spacing: float) -> np.ndarray:
    """A grid over the surface of a box of full `size` centred at the origin, <= `spacing` apart."""
    half = 0.5 * np.asarray(size, dtype=np.float64)
    axes = [np.linspace(-h, h, max(2, math.ceil(2 * h / spacing) + 1)) for h in half]
    out = []
    for k in range(3):
        i, j = [a for a in range(3) if a != k]
        gi, gj = np.meshgrid(axes[i], axes[j], indexing="ij")
        for sign in (-1.0, 1.0):
            face = np.empty((gi.size, 3))
            face[:, i], face[:, j], face[:, k] = gi.ravel(), gj.ravel(), sign * half[k]
            out.append(face)
    pts = np.concatenate(out)
    return np.unique(np.round(pts, 12), axis=0)


@dataclass
class RobotSpheres:
    """The robot's collision primitives as spheres attached to links (see the module doc).

    `links` are the frame names the spheres ride on; per link `i`, `centers[i]` (P_i, 3) are
    in that link's frame and `radii[i]` (P_i,) in metres. `hand[i]` marks the links of the
    hand (the palm link and everything below it): the only part of the robot that may
    touch a grasped or pushed object. `base[i]` marks the root link, which stands on the
    table and is therefore exempt from the table check. `bound_center[i]`, `bound_radius[i]`
    are a sphere (in the link frame) that contains all of the link's spheres.
    """

    links: list[str]
    centers: list[np.ndarray]
    radii: list[np.ndarray]
    hand: np.ndarray
    base: np.ndarray
    bound_center: np.ndarray
    bound_radius: np.ndarray
    urdf_sha256: str = ""

    @classmethod
    def from_urdf(
        cls,
        path: str | Path,
        *,
        spacing: float = 0.01,
        capsule_spacing: float = 0.03,
        hand_root: str = "palm_link",
    ) -> RobotSpheres:
        """Parse the `<collision>` elements of a URDF (boxes, capsules, spheres, cylinders).

        Cylinders (not in the bundled robot) are treated like capsules.
        """
        text = Path(path).read_text(encoding="utf-8")
        root = ET.fromstring(text)
        children: dict[str, list[str]] = {}
        for j in root.findall("joint"):
            parent, child = j.find("parent"), j.find("child")
            if parent is not None and child is not None:
                children.setdefault(parent.attrib["link"], []).append(child.attrib["link"])
        hand_links = set()
        stack = [hand_root]
        while stack:
            name = stack.pop()
            hand_links.add(name)
            stack.extend(children.get(name, []))
        all_children = {c for cs in children.values() for c in cs}

        per_link: dict[str, tuple[list[np.ndarray], list[np.ndarray]]] = {}
        for link in root.findall("link"):
            name = link.attrib["name"]
            for col in link.findall("collision"):
                org = col.find("origin")
                attrs = org.attrib if org is not None else {}
                xyz = [float(v) for v in attrs.get("xyz", "0 0 0").split()]
                rot = _rpy_matrix([float(v) for v in attrs.get("rpy", "0 0 0").split()])
                geom = col.find("geometry")
                if geom is None or len(geom) == 0:
                    continue
                g = geom[0]
                if g.tag == "sphere":
                    local = np.zeros((1, 3))
                    rad = np.full(1, float(g.attrib["radius"]))
                elif g.tag in ("capsule", "cylinder"):
                    length = float(g.attrib["length"])
                    n = max(2, math.ceil(length / capsule_spacing) + 1)
                    local = np.zeros((n, 3))
                    local[:, 2] = np.linspace(-0.5 * length, 0.5 * length, n)
                    rad = np.full(n, float(g.attrib["radius"]))
                elif g.tag == "box":
                    local = box_surface_points(
                        [float(v) for v in g.attrib["size"].split()], spacing
                    )
                    rad = np.zeros(len(local))
                else:
                    raise ValueError(
                        f"collision geometry <{g.tag}> of link {name!r} is not supported"
                    )
                pts, rads = per_link.setdefault(name, ([], []))
                pts.append(local @ rot.T + np.asarray(xyz))
                rads.append(rad)
        links = list(per_link)
        centers = [np.concatenate(per_link[n][0]) for n in links]
        radii = [np.concatenate(per_link[n][1]) for n in links]
        bc = np.array([c.mean(axis=0) for c in centers])
        br = np.array(
            [(np.linalg.norm(c - m, axis=1) + r).max() for c, r, m in zip(centers, radii, bc)]
        )
        return cls(
            links=links,
            centers=centers,
            radii=radii,
            hand=np.array([n in hand_links for n in links]),
            base=np.array([n not in all_children for n in links]),
            bound_center=bc,
            bound_radius=br,
            urdf_sha256=hashlib.sha256(text.encode("utf-8")).hexdigest(),
        )

    def clearance(
        self,
        link_poses: np.ndarray,
        shapes: Sequence[Primitive | Table],
        frame: np.ndarray | None = None,
        far: float = 0.01,
        only: np.ndarray | None = None,
    ) -> np.ndarray:
        """Per time step and link, the smallest clearance (m) of its spheres to `shapes`.

        `link_poses` (T, L, 4, 4) in world. `shapes` are in world, or, when `frame`
        (T, 4, 4) is given, in that moving frame (an object carried by the hand). Returns
        (T, L); where a link's bounding sphere is more than `far` from a shape, its spheres
        are not evaluated and the link gets that distance instead (a lower bound, > `far`).
        `only` (L,) bool restricts the check to some links (the others get +inf).
        """
        t_n, l_n = link_poses.shape[:2]
        if frame is not None:
            inv_r = np.swapaxes(frame[:, :3, :3], 1, 2)
            poses = link_poses.copy()
            poses[..., :3, :3] = np.matmul(inv_r[:, None], link_poses[..., :3, :3])
            poses[..., :3, 3] = np.einsum(
                "tij,tlj->tli", inv_r, link_poses[..., :3, 3] - frame[:, None, :3, 3]
            )
        else:
            poses = link_poses
        centres = (
            np.einsum("tlij,lj->tli", poses[..., :3, :3], self.bound_center) + poses[..., :3, 3]
        )
        mask = np.ones(l_n, dtype=bool) if only is None else np.asarray(only, dtype=bool)
        out = np.full((t_n, l_n), np.inf)
        for s in shapes:
            # the shape's distance to a link's bounding-sphere centre, less that sphere's
            # radius, bounds the link's clearance from below
            vals = s.sdf(centres) - self.bound_radius
            vals[:, ~mask] = np.inf
            need = vals <= far
            for i in np.nonzero(need.any(axis=0))[0]:
                rows = np.nonzero(need[:, i])[0]
                rot_t = np.swapaxes(poses[rows, i, :3, :3], 1, 2)
                p = np.matmul(self.centers[i], rot_t) + poses[rows, i, None, :3, 3]
                vals[rows, i] = (s.sdf(p) - self.radii[i]).min(axis=1)
            out = np.minimum(out, vals)
        return out
