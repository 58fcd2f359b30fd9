"""Speed-up of `ngf study --ray local` from 1 to 2 Ray workers, on a small study.

The same study (by default 4 NGF runs: seeds 0-3, N = 4 generated pick demonstrations, 150
epochs, one engine thread per run) runs twice in fresh study folders, on a local Ray instance
with 1 CPU and then with 2 (`ray.init(num_cpus=k)`; each run asks for 1 CPU, so k runs go at
once). Timed: the study itself (`run_study`, submission to last row) and, apart, Ray's start.
Printed: both wall times, the CPU-hours the rows add up to, the speed-up ratio, and whether
the two studies wrote the same rows (every column but `seconds` and the file paths).

On a shared machine the ratio says what the machine had to give: with another job holding
one of 2 cores, 2 workers cannot be twice as fast. The load average is printed alongside.

    python bench/ray_speedup.py [--runs 4] [--demos 4] [--epochs 150] [--workers 1 2]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any


def one_study(data: Path, out: Path, workers: int, args: argparse.Namespace) -> dict[str, Any]:
    """The study on a fresh local Ray of `workers` CPUs: wall times and rows."""
    import ray

    from ngf_rt.train.study import run_study

    t0 = time.perf_counter()
    ray.init(num_cpus=workers, include_dashboard=False, logging_level="WARNING")
    started = time.perf_counter() - t0
    try:
        t1 = time.perf_counter()
        rows = run_study(
            data=data, task="pick", policies=[args.policy], sizes=[args.demos], seeds=args.runs,
            epochs=args.epochs, lr=1e-3, out=out, ray="local", threads=1,
        )  # fmt: skip
        wall = time.perf_counter() - t1
    finally:
        ray.shutdown()
    return {"workers": workers, "start_s": started, "study_s": wall, "rows": rows}


def comparable(rows: list[Any]) -> list[dict[str, Any]]:
    """Rows without the columns that must differ (wall time, folder)."""
    out = []
    for r in sorted(rows, key=lambda r: (r.policy, r.demos, r.seed)):
        d = asdict(r)
        d.pop("seconds")
        d["policy_file"] = Path(d["policy_file"]).name
        out.append(d)
    return out


def main() -> None:
    """Generate the data, run the study per worker count, print the ratio."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--runs", type=int, default=4, help="seeds (= runs) of the study")
    ap.add_argument("--demos", type=int, default=4, help="training demonstrations per run")
    ap.add_argument("--epochs", type=int, default=150)
    ap.add_argument("--policy", default="ngf")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = ap.parse_args()

    import ngf_rt
    from ngf_rt.demos import generate, save_demos

    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "pick.h5"
        save_demos(data, generate("pick", args.demos, 2, 0, robot=robot), robot)
        print(
            f"study: {args.runs} {args.policy} runs, N = {args.demos}, {args.epochs} epochs, "
            f"1 engine thread each; {os.cpu_count()} cores, load average "
            f"{os.getloadavg()[0]:.2f} before"
        )
        results = []
        for k in args.workers:
            r = one_study(data, Path(tmp) / f"study_w{k}", k, args)
            cpu_h = sum(row.seconds for row in r["rows"]) / 3600
            print(
                f"  {k} worker(s): study {r['study_s']:.1f} s (+ {r['start_s']:.1f} s Ray start), "
                f"rows add up to {cpu_h * 3600:.1f} CPU-s; load average "
                f"{os.getloadavg()[0]:.2f} after"
            )
            results.append(r)
        base = results[0]
        for r in results[1:]:
            same = comparable(r["rows"]) == comparable(base["rows"])
            print(
                f"speed-up {base['workers']} -> {r['workers']} workers: "
                f"{base['study_s'] / r['study_s']:.2f}x (study wall time; with Ray's start "
                f"{(base['study_s'] + base['start_s']) / (r['study_s'] + r['start_s']):.2f}x); "
                f"same rows: {same}"
            )


if __name__ == "__main__":
    main()
