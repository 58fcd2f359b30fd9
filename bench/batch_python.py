"""Batched evaluation from Python against a Python loop of single calls, both in this process
(issue 15 part 4): `Policy.acceleration_batch` on 1 and 2 worker threads, and B calls of
`Policy.acceleration`, for B states of the bundled 23-DOF robot, one feature row per state.

    python bench/batch_python.py [--rows 64] [--repeats 300] [--kind ngf]

Prints per-call medians (interleaved, so a shared machine's drift hits every side alike) and
the per-state throughput of each against the loop. The policy has Table 2's sizes with random
weights (ngf / rmp (128, 64), nn (512, 256)); timing does not depend on training.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

import ngf_rt
from ngf_rt.train import NGFPolicy, NNPolicy, RMPPolicy, save_policy

N_FEATURES = 14


def random_policy(robot: ngf_rt.Robot, kind: str, path: Path) -> ngf_rt.Policy:
    """A Table-2-sized policy with its initial weights, exported and loaded."""
    rng = np.random.default_rng(0)
    hand = robot.joint_names[7:]
    if kind == "nn":
        pol = NNPolicy(robot, N_FEATURES, hidden=(512, 256), seed=0)
    else:
        cls = NGFPolicy if kind == "ngf" else RMPPolicy
        basis, _ = np.linalg.qr(rng.normal(size=(len(hand), 5)))
        pol = cls(
            robot,
            n_features=N_FEATURES,
            hand_joints=hand,
            palm_frame="palm",
            k=5,
            hidden=(128, 64),
            pca_basis=basis,
            pca_mean=np.zeros(len(hand)),
            seed=0,
        )
    save_policy(
        pol,
        path,
        dt=1.0 / 60.0,
        feature_names=[f"p{i}" for i in range(N_FEATURES)],
        urdf_path=ngf_rt.default_urdf(),
        task="bench",
    )
    return ngf_rt.Policy.load(path, robot)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=300)
    ap.add_argument("--kind", choices=["ngf", "rmp", "nn"], default="ngf")
    args = ap.parse_args()
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    with tempfile.TemporaryDirectory() as tmp:
        pol = random_policy(robot, args.kind, Path(tmp) / "policy.safetensors")
    rng = np.random.default_rng(1)
    lim = robot.position_limits
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(args.rows, robot.dof)) * 0.5
    qd = rng.normal(scale=0.3, size=(args.rows, robot.dof))
    p = rng.normal(size=(args.rows, N_FEATURES))

    def loop() -> np.ndarray:
        return np.stack([pol.acceleration(q[i], qd[i], p[i]) for i in range(args.rows)])

    sides = {
        "loop of single calls": loop,
        "acceleration_batch, threads=1": lambda: pol.acceleration_batch(q, qd, p, threads=1),
        "acceleration_batch, threads=2": lambda: pol.acceleration_batch(q, qd, p, threads=2),
    }
    want = loop()
    for f in sides.values():
        assert f().tobytes() == want.tobytes(), "a batch differs from the single calls"
    times: dict[str, list[float]] = {k: [] for k in sides}
    for _ in range(args.repeats):
        for name, f in sides.items():
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    base = float(np.median(times["loop of single calls"]))
    print(f"{args.kind}, B = {args.rows} states, one feature row per state, medians:")
    print("| side | per call (us) | per state (us) | throughput / loop |")
    print("|---|---:|---:|---:|")
    for name, ts in times.items():
        med = float(np.median(ts))
        print(f"| {name} | {med * 1e6:.1f} | {med * 1e6 / args.rows:.2f} | {base / med:.2f}x |")


if __name__ == "__main__":
    main()
