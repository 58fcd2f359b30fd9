"""Time ngf_rt.Robot against pinocchio's Python API on the 23-DOF KUKA iiwa7 + Allegro robot.

Both sides compute, in one process and for one state (q, qd), the same outputs for the five
frames `ngf_rt.KUKA_ALLEGRO_FRAMES`:

* the pose (4 x 4 homogeneous, root-link axes),
* the frame Jacobian (6 x n, LOCAL_WORLD_ALIGNED: linear rows first, which are the point
  Jacobian in world axes),
* Jd*qd, the classical linear acceleration of the frame origin at qdd = 0 (world axes),

and, separately, the gravity torques g(q).

ngf_rt does it in one call, `robot.frames(q, frames, qd=qd)`, which hands back stacked arrays.
Pinocchio's fastest sequence we found in Python is

    forwardKinematics(model, data, q, v, 0)     # placements, velocities, accelerations
    computeJointJacobians(model, data)          # reuses the placements (no second FK pass)
    per frame: updateFramePlacement(...).homogeneous, getFrameJacobian(..., LWA),
               getFrameClassicalAcceleration(..., LWA).linear

(`updateFramePlacements` over all 60 frames then `data.oMf[fid].homogeneous` was ~6 us slower,
and `computeJointJacobians(model, data, q)` redoes forward kinematics.) Pinocchio's results are
left as Python lists of per-frame arrays, not stacked: that is in its favour.

Both sides are first checked to agree on the timed state; then each call is timed with
`time.perf_counter_ns`, the sides interleaved in blocks (ABBA order) so drift on a noisy
machine hits both alike, with the garbage collector off while timing.

    python bench/kinematics_vs_pinocchio.py [--calls 20000] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pinocchio as pin

import ngf_rt

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import Stats, rel, time_interleaved, timer_floor_us  # noqa: E402

Array = npt.NDArray[np.float64]
FRAMES: tuple[str, ...] = ngf_rt.KUKA_ALLEGRO_FRAMES
LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# Relative to the largest entry of the reference quantity (as in tests/).
TOL = {"pose": 1e-12, "jacobian": 1e-10, "jdot_qdot": 1e-9, "gravity": 1e-9}


@dataclass(frozen=True)
class Outputs:
    """Poses (m, 4, 4), Jacobians (m, 6, n), Jd*qd (m, 3), all in ngf_rt's joint order."""

    pose: Array
    jacobian: Array
    jdot_qdot: Array


@dataclass(frozen=True)
class Case:
    """One timed quantity: the ngf_rt call and the pinocchio call that give the same output."""

    name: str
    ngf: Callable[[], object]
    pin: Callable[[], object]


def random_state(robot: ngf_rt.Robot, rng: np.random.Generator) -> tuple[Array, Array]:
    """q uniform within the position limits (+-pi where unlimited), qd uniform in [-2, 2]."""
    lim = np.asarray(robot.position_limits, dtype=np.float64)
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
    return rng.uniform(lo, hi), rng.uniform(-2.0, 2.0, robot.dof)


def joint_map(robot: ngf_rt.Robot, model: pin.Model) -> tuple[Array, bool]:
    """For each ngf_rt joint (by name), its pinocchio q/v index; and whether that is the identity.

    This robot has only 1-DOF joints (nq == nv == dof) and no mimic joints; anything else fails.
    """
    names: list[str] = list(robot.joint_names)
    if not (model.nq == model.nv == robot.dof == model.njoints - 1):
        raise SystemExit(f"unexpected model: nq={model.nq} nv={model.nv} dof={robot.dof}")
    idx = []
    for name in names:
        if not model.existJointName(name):
            raise SystemExit(f"pinocchio has no joint {name!r}")
        joint = model.joints[model.getJointId(name)]
        if joint.nq != 1 or joint.nv != 1 or joint.idx_q != joint.idx_v:
            raise SystemExit(f"joint {name!r} is not a 1-DOF joint in pinocchio")
        idx.append(joint.idx_v)
    cols = np.asarray(idx, dtype=np.intp)
    if sorted(idx) != list(range(robot.dof)):
        raise SystemExit("joint name mapping is not a permutation")
    return cols, bool(np.array_equal(cols, np.arange(robot.dof)))


def time_cases(cases: Sequence[Case], calls: int, warmup: int, block: int) -> dict[str, Stats]:
    """Per-call times, the two sides of every case interleaved in blocks of `block` calls."""
    fns: list[tuple[str, Callable[[], object]]] = []
    for c in cases:
        fns += [(f"{c.name}/ngf_rt", c.ngf), (f"{c.name}/pinocchio", c.pin)]
    return time_interleaved(fns, calls, warmup, block)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000, help="timed calls per side (20000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the random state (0)")
    ap.add_argument("--warmup", type=int, default=2000, help="untimed calls per side (2000)")
    ap.add_argument("--block", type=int, default=1000, help="calls per interleaved block (1000)")
    args = ap.parse_args(argv)
    if args.calls < 1 or args.warmup < 0 or args.block < 1:
        ap.error("--calls and --block must be >= 1, --warmup >= 0")

    urdf = ngf_rt.default_urdf()
    robot = ngf_rt.Robot(urdf)
    model = pin.buildModelFromUrdf(str(urdf))
    data = model.createData()
    n = robot.dof

    cols, identity = joint_map(robot, model)
    same_order = list(model.names)[1:] == list(robot.joint_names)

    rng = np.random.default_rng(args.seed)
    q, qd = random_state(robot, rng)
    # Pinocchio's state, built by joint name: pq[cols[i]] is our q[i].
    pq = np.zeros(model.nq)
    pv = np.zeros(model.nv)
    pq[cols] = q
    pv[cols] = qd
    a0 = np.zeros(model.nv)

    frames = list(FRAMES)
    for f in frames:
        if not model.existFrame(f):
            raise SystemExit(f"pinocchio has no frame {f!r}")
    fids = [model.getFrameId(f) for f in frames]

    # --- the timed calls -----------------------------------------------------------------
    def ngf_frames() -> dict[str, Array]:
        out: dict[str, Array] = robot.frames(q, frames, qd=qd)
        return out

    def pin_frames() -> tuple[list[Array], list[Array], list[Array]]:
        pin.forwardKinematics(model, data, pq, pv, a0)
        pin.computeJointJacobians(model, data)
        poses = [pin.updateFramePlacement(model, data, i).homogeneous for i in fids]
        if identity:
            jacs = [pin.getFrameJacobian(model, data, i, LWA) for i in fids]
        else:  # columns back to ngf_rt's joint order (not taken for this robot)
            jacs = [pin.getFrameJacobian(model, data, i, LWA)[:, cols] for i in fids]
        accs = [pin.getFrameClassicalAcceleration(model, data, i, LWA).linear for i in fids]
        return poses, jacs, accs

    def ngf_gravity() -> Array:
        g: Array = robot.gravity_torques(q)
        return g

    def pin_gravity() -> Array:
        g: Array = pin.computeGeneralizedGravity(model, data, pq)
        return g if identity else g[cols]

    # --- agreement on the timed state ------------------------------------------------------
    got = ngf_frames()
    ours = Outputs(got["pose"], got["jacobian"], got["jdot_qdot"])
    p_pose, p_jac, p_acc = pin_frames()
    ref = Outputs(np.stack(p_pose), np.stack(p_jac), np.stack(p_acc))
    m = len(frames)
    shapes = {"pose": (m, 4, 4), "jacobian": (m, 6, n), "jdot_qdot": (m, 3)}
    errs: dict[str, float] = {}
    for key, shape in shapes.items():
        a, b = getattr(ours, key), getattr(ref, key)
        if a.shape != shape or b.shape != shape:
            raise SystemExit(f"{key}: shapes {a.shape} / {b.shape}, expected {shape}")
        errs[key] = rel(a, b)
    errs["point jacobian"] = rel(ours.jacobian[:, :3], ref.jacobian[:, :3])
    errs["gravity"] = rel(ngf_gravity(), np.array(pin_gravity()))
    tol = dict(TOL, **{"point jacobian": TOL["jacobian"]})
    bad = {k: e for k, e in errs.items() if not e <= tol[k]}
    if bad:
        for k, e in bad.items():
            print(f"MISMATCH {k}: relative error {e:.3e} > {tol[k]:.0e}", file=sys.stderr)
        raise SystemExit("ngf_rt and pinocchio disagree on the timed state: not timing")

    # --- timing --------------------------------------------------------------------------
    cases = [
        Case(f"{m} frames: pose + J + Jd*qd", ngf_frames, pin_frames),
        Case("gravity torques g(q)", ngf_gravity, pin_gravity),
    ]
    stats = time_cases(cases, args.calls, args.warmup, args.block)
    floor = timer_floor_us(args.calls)

    cmd = shlex.join([os.path.basename(sys.executable), *sys.argv])
    print(f"command: {cmd}")
    print(
        f"robot: {robot.name}, {n} DOF; frames: {', '.join(frames)}; "
        f"pinocchio joint order == robot.joint_names: {same_order}"
    )
    print("agreement (max relative error): " + ", ".join(f"{k} {e:.1e}" for k, e in errs.items()))
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, pinocchio "
        f"{pin.__version__}, ngf_rt {ngf_rt.__version__}; {platform.machine()}, "
        f"{os.cpu_count()} CPUs"
    )
    print(
        f"{args.calls} timed calls per side after {args.warmup} warm-up, "
        f"interleaved in blocks of {args.block}, seed {args.seed}; "
        f"timer + empty-call floor {floor:.2f} us (included below)"
    )
    print()
    print(
        "| per call (us) | ngf_rt median | ngf_rt p99 | pinocchio median | pinocchio p99 "
        "| pinocchio / ngf_rt |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for c in cases:
        a, b = stats[f"{c.name}/ngf_rt"], stats[f"{c.name}/pinocchio"]
        print(
            f"| {c.name} | {a.median_us:.2f} | {a.p99_us:.2f} | {b.median_us:.2f} "
            f"| {b.p99_us:.2f} | {b.median_us / a.median_us:.2f}x |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
