"""float32 networks against float64 on trained policies (issue 15 part 3): the largest
acceleration error along the float64 rollouts of the test demonstrations, the rollouts' drift
apart, and the test Delta both ways.

    python bench/float32_delta.py [POLICY.safetensors ...] [--data data/pick.h5]

Defaults: the study's exported ngf / rmp / nn runs at N = 30 (runs/study_pick_paper/runs).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import ngf_rt
from ngf_rt.demos.hdf5 import load_demos
from ngf_rt.train.data import initial_velocity
from ngf_rt.train.metrics import evaluate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="*", type=Path)
    ap.add_argument("--data", type=Path, default=Path("data/pick.h5"))
    args = ap.parse_args()
    runs = Path("runs/study_pick_paper/runs")
    files = args.policies or [
        runs / r / "policy.safetensors" for r in ("ngf_n030_s0", "rmp_n030_s0", "nn_n010_s0")
    ]
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    data = load_demos(args.data)
    print(
        "| policy | max accel. error / max |accel.| | rollout drift (rad) "
        "| test Delta f64 (mm) | f32 (mm) | change (mm) |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for f in files:
        # the study's data set predates the bundled URDF's inertia balancing (issue 11): the
        # kinematics, which is all a rollout uses, are the same, the file's digest is not
        p64 = ngf_rt.Policy.load(f, robot, check_urdf=False)
        p32 = ngf_rt.Policy.load(f, robot, check_urdf=False, precision="float32")
        worst, scale, drift = 0.0, 0.0, 0.0
        for d in data.test:
            q = np.asarray(d.q)
            qd0 = initial_velocity(q, data.dt, "difference")
            rq, rqd = p64.rollout(q[0], qd0, d.features, q.shape[0] - 1, dt=data.dt)
            a64 = p64.acceleration_batch(rq, rqd, d.features, threads=1)
            a32 = p32.acceleration_batch(rq, rqd, d.features, threads=1)
            worst = max(worst, float(np.abs(a32 - a64).max()))
            scale = max(scale, float(np.abs(a64).max()))
            r32, _ = p32.rollout(q[0], qd0, d.features, q.shape[0] - 1, dt=data.dt)
            drift = max(drift, float(np.abs(r32 - rq).max()))
        e64 = evaluate(p64, data.test, dt=data.dt, robot=robot).delta * 1e3
        e32 = evaluate(p32, data.test, dt=data.dt, robot=robot).delta * 1e3
        name = f"{p64.kind} ({f.parent.name})"
        cells = [f"{worst / scale:.2e}", f"{drift:.2e}", f"{e64:.3f}", f"{e32:.3f}"]
        print(f"| {name} | " + " | ".join(cells) + f" | {e32 - e64:+.2e} |")


if __name__ == "__main__":
    main()
