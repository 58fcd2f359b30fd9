"""`ngf_rt.Controller.step` from Python: the overhead above the Rust tick (target <= 5 us).

Each call is timed with `time.perf_counter_ns`; the controller reports how long its Rust tick
took inside that call (`last_tick_ns`), so the difference is the binding's own cost (argument
conversion, releasing the GIL, four result arrays and the Command object).

    python bench/controller_overhead.py [--calls 20000]
"""

from __future__ import annotations

import argparse
import gc
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import ngf_rt

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_policy_runtime import build, export  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=20000)
    args = ap.parse_args()
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    rows = []
    for kind in ("ngf", "nn"):
        with tempfile.TemporaryDirectory() as tmp:
            path = export(build(robot, kind, seed=0), Path(tmp) / f"{kind}.safetensors")
            policy = ngf_rt.Policy.load(path, robot)
        ctl = ngf_rt.Controller(policy)
        lim = robot.position_limits
        q, qd, p = 0.5 * (lim[:, 0] + lim[:, 1]), np.zeros(23), np.zeros(14)
        ctl.reset(q, qd, p)
        call = np.empty(args.calls)
        tick = np.empty(args.calls)
        for _ in range(1000):
            ctl.step(q, qd)
        gc.disable()
        for i in range(args.calls):
            t0 = time.perf_counter_ns()
            cmd = ctl.step(q, qd)
            call[i] = time.perf_counter_ns() - t0
            tick[i] = ctl.last_tick_ns
            q, qd = cmd.q, cmd.qd
        gc.enable()
        over = call - tick
        rows.append(
            (kind, np.median(call), np.median(tick), np.median(over), np.percentile(over, 99))
        )
    print(f"command: python bench/controller_overhead.py --calls {args.calls}")
    print("| policy | Python step median | Rust tick median | overhead median | overhead p99 |")
    print("|---|---:|---:|---:|---:|")
    for kind, c, t, o, o99 in rows:
        cells = " | ".join(f"{v / 1e3:.2f} us" for v in (c, t, o, o99))
        print(f"| {kind} | {cells} |")


if __name__ == "__main__":
    main()
