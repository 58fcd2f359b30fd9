"""The tray data set at a finer step, for training NGF within the spec's Algorithm 2.

NGF diverges in training on `tray` at the recorded step (1/60 s; `bench/tray_divergence.py`):
explicit Euler adds `dt^2 |a_e|^2 / 2` of energy per step to the energised geometry, more than
the damper takes once `|a_e| / |qd| > sqrt(2 b / dt)`. That threshold grows as `1 / sqrt(dt)`,
so training with a step `k` times finer (Algorithm 2 unchanged, the policy file's `dt` the new
step) moves it up by `sqrt(k)`. This script writes that data set: every demonstration's joint
positions through a natural cubic spline (per joint, knots at the recorded samples), sampled
`k` times as often; features, object poses, names, splits and seeds unchanged.

    python bench/tray_fine_step.py [--data data/tray.h5] [--factor 4] [-o data/tray_k4.h5]

then, for instance,
`ngf study --task tray --data data/tray_k4.h5 --demos 6 --policies ngf --seeds 5 --epochs 2000`.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from ngf_rt.demos.hdf5 import load_demos, save_demos


def natural_spline(y: np.ndarray, factor: int) -> np.ndarray:
    """Values of the natural cubic spline through the rows of `y` (T + 1, n), knots at
    0, 1, ..., T, at the points i / factor for i = 0 .. T factor (the knots' rows exactly)."""
    t = y.shape[0] - 1
    if t < 2:
        raise ValueError("a demonstration needs at least 3 samples")
    # second derivatives m at the knots: m_0 = m_T = 0, m_{i-1} + 4 m_i + m_{i+1} = 6 d2y_i
    a = np.zeros((t - 1, t - 1))
    idx = np.arange(t - 1)
    a[idx, idx] = 4.0
    a[idx[1:], idx[:-1]] = 1.0
    a[idx[:-1], idx[1:]] = 1.0
    rhs = 6.0 * (y[2:] - 2.0 * y[1:-1] + y[:-2])
    m = np.zeros_like(y)
    m[1:-1] = np.linalg.solve(a, rhs)
    s = np.arange(t * factor + 1) / factor
    i = np.minimum(np.floor(s).astype(int), t - 1)
    u = (s - i)[:, None]
    y0, y1, m0, m1 = y[i], y[i + 1], m[i], m[i + 1]
    out = (1 - u) * y0 + u * y1 + ((1 - u) ** 3 - (1 - u)) * m0 / 6 + (u**3 - u) * m1 / 6
    out[::factor] = y  # the knots exactly
    return np.asarray(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/tray.h5"))
    ap.add_argument("--factor", type=int, default=4)
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()
    if args.factor < 1:
        raise SystemExit("--factor must be >= 1")
    out = args.out or args.data.with_name(f"{args.data.stem}_k{args.factor}.h5")
    src = load_demos(args.data)
    demos = [dataclasses.replace(d, q=natural_spline(d.q, args.factor)) for d in src.demos]
    source = dict(src.source)
    source["resampled"] = {
        "from": str(args.data),
        "sha256": hashlib.sha256(args.data.read_bytes()).hexdigest(),
        "factor": args.factor,
        "method": "natural cubic spline per joint, knots at the recorded samples",
    }
    fine = dataclasses.replace(src, dt=src.dt / args.factor, demos=demos, source=source)
    fine.validate()
    save_demos(out, fine)
    steps = [d.steps for d in fine.demos]
    span = f"{min(steps)}-{max(steps)} steps"
    print(f"{out}: {len(demos)} demonstrations, dt {fine.dt:.6g} s, {span}")


if __name__ == "__main__":
    main()
