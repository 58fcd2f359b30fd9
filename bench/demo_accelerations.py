"""How hard each task's demonstrations are to follow: their accelerations (issue 17, tray).

Second differences of the demonstrated joint positions (`qdd_t = (q_{t+1} - 2 q_t + q_{t-1}) /
dt^2`, what a policy's rollout has to reproduce), per task's training set: the rms over every
step and joint, the largest, the rms of the arm (the first 7 joints) and of the hand (the
rest), and `sum |qdd|^2 / (2 S)`, the acceleration penalty's term at `accel_weight = 1` (what
a policy that follows the demonstrations pays). `python bench/demo_accelerations.py`
(data/TASK.h5, as `bash bench/paper_study.sh` restores them).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import ngf_rt
from ngf_rt.demos import load_demos

ARM = 7


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data"))
    ap.add_argument("--tasks", nargs="+", default=["pick", "push", "tray"])
    args = ap.parse_args()
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    print("| task | demos | rms qdd | max qdd | rms arm | rms hand | sum qdd^2 / 2S |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for task in args.tasks:
        ds = load_demos(args.data / f"{task}.h5", robot)
        acc = [np.diff(np.asarray(d.q), 2, axis=0) / ds.dt**2 for d in ds.train]
        steps = sum(len(d.q) - 1 for d in ds.train)
        sq = sum(float((a * a).sum()) for a in acc)
        every = np.concatenate(acc)
        arm = np.sqrt((every[:, :ARM] ** 2).mean())
        hand = np.sqrt((every[:, ARM:] ** 2).mean())
        print(
            f"| {task} | {len(ds.train)} | {np.sqrt((every**2).mean()):.2f} | "
            f"{np.abs(every).max():.1f} | {arm:.2f} | {hand:.2f} | {sq / (2 * steps):.3g} |"
        )


if __name__ == "__main__":
    main()
