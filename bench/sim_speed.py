"""Cost of closed-loop evaluation in MuJoCo: simulated seconds per wall-clock second of one
episode (controller + MuJoCo, one process), and test episodes per minute of `ngf sim eval` with
1 and 2 worker processes (the same scenes, the same records).

    python bench/sim_speed.py --data runs/sim_pick/pick.h5 \
        --policy runs/sim_pick/ngf/policy.safetensors

Without --policy the episodes are replays of the demonstrations.
"""

from __future__ import annotations

import argparse
import os
import time

from ngf_rt.sim.evaluate import evaluate_files


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--policy", default=None)
    ap.add_argument("--limit", type=int, default=10)
    ap.add_argument("--jobs", type=int, nargs="+", default=[1, 2])
    a = ap.parse_args()
    print(f"{os.cpu_count()} CPUs; {'policy ' + a.policy if a.policy else 'replays'}; {a.data}")
    for jobs in a.jobs:
        t0 = time.perf_counter()
        rs = evaluate_files(a.data, a.policy, limit=a.limit, attempts=1, jobs=jobs)
        wall = time.perf_counter() - t0
        rates = sorted(r.seconds / r.wall_seconds for r in rs)
        print(
            f"jobs {jobs}: {len(rs)} episodes in {wall:.1f} s = {60 * len(rs) / wall:.1f} "
            f"episodes/min; per episode median {rates[len(rates) // 2]:.2f} simulated s per "
            f"wall s (range {rates[0]:.2f}-{rates[-1]:.2f})"
        )


if __name__ == "__main__":
    main()
