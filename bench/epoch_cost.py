"""CPU seconds of one training epoch per study cell, for the cost estimates of cells not yet run.

    python bench/epoch_cost.py [-o docs/results/epoch_cost.csv]

Times (process CPU time, median of 3 epochs after a first one, one torch thread, one engine
thread) the cells of the paper study that have no rows yet and train in torch (lstm and ndp,
float32, as `bench/paper_study.sh` runs them) on pick, push and tray, and one cell that has
rows (eef_gf on pick at N = 80) so that `bench/study_cost.py` can turn a CPU second into a
row's wall-clock `seconds` on this machine as the study runs it. Run it with the pinned
engine first on `PYTHONPATH` (the code that trains the rows) and the data sets that
`bench/paper_study.sh` unpacks under `data/`. CPU time rather than wall time: it does not count
the time the process waits for a core the study's own processes are using.
"""

from __future__ import annotations

import argparse
import csv
import statistics
import time
from pathlib import Path

import torch

from ngf_rt.demos import load_demos
from ngf_rt.profile import resolve_profile
from ngf_rt.train.trainer import TrainConfig, Trainer, network_size

#: (task, policy, dtype, sizes): the torch-only cells, and the calibration cell.
CELLS = [
    *[(t, p, "float32", (10, 30, 60, 80)) for t in ("pick", "push") for p in ("lstm", "ndp")],
    *[("tray", p, "float32", (6,)) for p in ("lstm", "ndp")],
    ("pick", "eef_gf", "float64", (80,)),
]


def epoch_cpu_seconds(task: str, policy: str, dtype: str, demos: int, repeats: int = 3) -> float:
    """Median CPU seconds of one epoch (after a first, untimed one)."""
    profile = resolve_profile(None)
    data = load_demos(f"data/{task}.h5", profile.robot)
    cfg = TrainConfig(
        policy=policy,
        task=task,
        epochs=repeats + 1,
        demos=demos,
        seed=0,
        hidden=network_size(policy, task, "table2"),
        dtype=dtype,
        **profile.train_settings(),
    )
    trainer = Trainer(cfg, profile.robot, data, threads=1)
    trainer.step()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        trainer.step()
        times.append(time.process_time() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/results/epoch_cost.csv"))
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    for task, policy, dtype, sizes in CELLS:
        for n in sizes:
            s = epoch_cpu_seconds(task, policy, dtype, n)
            rows.append({"task": task, "policy": policy, "dtype": dtype, "demos": n,
                         "cpu_seconds_per_epoch": f"{s:.4f}"})  # fmt: skip
            print(f"{task} {policy} N={n} {dtype}: {s:.4f} s", flush=True)
    with args.out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print(f"-> {args.out}")


if __name__ == "__main__":
    main()
