"""What the paper-settings studies cost, per cell and per study, and what a cluster would take.

Reads the committed rows (`docs/results/study_*_paper/results.csv`, `study_pick_sizes`) and
prints, per study and cell (policy x N): runs done, CPU-hours done (the rows' `seconds`; one
engine thread per run) and an estimate for the runs still to do; then the whole study's total
and the wall-clock time on K cores (longest-first scheduling of whole runs: a run is one task,
so no cluster finishes before its longest run).

    python bench/study_cost.py [--cores 2 16 64 256]

Estimates for cells without rows, each stated where it is used:
  * a cell with rows: their mean;
  * the engine's policies (ngf, rmp, nn) at N = 80: the N = 60 mean times 80 / 60 (an epoch
    is one rollout of every demonstration, so the cost grows with N);
  * push cells without rows: the pick cell (same robot, demonstrations of similar length;
    the push rows so far are 0.7-1.3x pick's);
  * eef_gf: 1.2x the same cell's ngf (its fabric pass is ~1.2x the NGF's; the tray rows
    give 1.9x, but there NGF diverged early and stopped);
  * lstm, ndp (torch, float32) without rows: 2000 epochs at the CPU seconds per epoch that
    `bench/epoch_cost.py` measured for the cell (`docs/results/epoch_cost.csv`), times the
    ratio of a row's `seconds` to 2000 of its cell's measured epochs (what a CPU second of an
    epoch costs a row as the study runs on this machine: two runs on two cores, and whatever
    else the machine does), averaged over the torch cells that have rows, or, before any has,
    taken from the eef_gf pick N = 80 rows;
  * tray's engine cells without rows: the pick N = 10 estimate times 6 / 10;
  * the size ablation (pick, N = 30): the median cell times 0.5 (small) or 2.5 (large), about
    the ratio of their multiply-adds (Table 4).
"""

from __future__ import annotations

import argparse
import csv
import heapq
from collections import defaultdict
from pathlib import Path

RESULTS = Path("docs/results")
SEEDS = 5
SIZES = (10, 30, 60, 80)
ENGINE = ("ngf", "rmp", "nn")
ALL = ("ngf", "rmp", "nn", "eef_gf", "lstm", "ndp")
EPOCHS = 2000
TORCH = ("lstm", "ndp")
#: The cell whose rows calibrate a measured epoch's CPU seconds to a row's `seconds`.
CALIBRATION = ("pick", "eef_gf", 80)


def epoch_costs() -> dict[tuple[str, str, int], float]:
    """(task, policy, N) -> CPU seconds per epoch, from `bench/epoch_cost.py`'s file."""
    with (RESULTS / "epoch_cost.csv").open() as f:
        return {
            (r["task"], r["policy"], int(r["demos"])): float(r["cpu_seconds_per_epoch"])
            for r in csv.DictReader(f)
        }


def rows_of(study: str, name: str = "results.csv") -> dict[tuple[str, int, str], list[float]]:
    """(policy, N, net_size) -> seconds of the committed rows."""
    path = RESULTS / f"study_{study}" / name
    out: dict[tuple[str, int, str], list[float]] = defaultdict(list)
    if path.exists():
        for r in csv.DictReader(path.open()):
            size = r.get("net_size") or ""
            size = "" if size == "table2" else size  # the main study's cells: Table 2's sizes
            out[(r["policy"], int(r["demos"]), size)].append(float(r["seconds"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cores", type=int, nargs="+", default=[2, 16, 64, 256])
    args = ap.parse_args()
    pick, push, tray = rows_of("pick_paper"), rows_of("push_paper"), rows_of("tray_paper")
    sizes_rows = rows_of("pick_sizes")
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    cost = epoch_costs()
    # a row's seconds per measured CPU second: from the torch cells that have rows where there
    # are any (the same code as the cells estimated), else from the calibration cell
    by_task = {"pick": pick, "push": push, "tray": tray}
    torch_cells = [(t, p, n) for (t, p, n) in cost if p in TORCH and by_task[t].get((p, n, ""))]
    calibration = torch_cells or [CALIBRATION]
    calibrated = mean(
        [mean(by_task[t][(p, n, "")]) / (EPOCHS * cost[(t, p, n)]) for t, p, n in calibration]
    )

    def torch_est(task: str, pol: str, n: int) -> float:
        return EPOCHS * cost[(task, pol, n)] * calibrated

    def pick_est(pol: str, n: int) -> float:
        if pick.get((pol, n, "")):
            return mean(pick[(pol, n, "")])
        if pol in ENGINE and n == 80:
            return pick_est(pol, 60) * 80 / 60
        if pol == "eef_gf":
            return 1.2 * pick_est("ngf", n)
        return torch_est("pick", pol, n)

    cells: list[tuple[str, str, int, str, list[float], float]] = []
    for pol in ALL:
        for n in SIZES:
            cells.append(("pick", pol, n, "", pick.get((pol, n, ""), []), pick_est(pol, n)))
    for pol in ALL:
        for n in SIZES:
            got = push.get((pol, n, ""), [])
            est = torch_est("push", pol, n) if pol in TORCH else pick_est(pol, n)
            cells.append(("push", pol, n, "", got, mean(got) if got else est))
    for pol in ALL:
        got = tray.get((pol, 6, ""), [])
        est = torch_est("tray", pol, 6) if pol in TORCH else pick_est(pol, 10) * 0.6
        cells.append(("tray", pol, 6, "", got, mean(got) if got else est))
    for pol, net_sizes in (
        ("ngf", ("small", "large")),
        ("rmp", ("small", "large")),
        ("nn", ("small", "median")),
    ):
        for size in net_sizes:
            got = sizes_rows.get((pol, 30, size), [])
            factor = 0.5 if size == "small" else 2.5 if size == "large" else 1.0
            if pol == "nn":  # nn's Table 2 size is "large": small / median are below it
                factor = {"small": 0.2, "median": 0.5}[size]
            cells.append(
                ("sizes", pol, 30, size, got, mean(got) if got else factor * pick_est(pol, 30))
            )

    print("| study | policy | N | size | runs done | CPU-h done | CPU-h to do (est.) | per run |")
    print("|---|---|---:|---|---:|---:|---:|---:|")
    totals: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
    todo_runs: list[float] = []
    for study, pol, n, size, got, est in cells:
        done_h = sum(got) / 3600
        left = max(SEEDS - len(got), 0)
        left_h = left * est / 3600
        totals[study][0] += done_h
        totals[study][1] += left_h
        todo_runs += [est] * left
        per = f"{est / 60:.0f} min" + ("" if got else " (est.)")
        cell = f"| {study} | {pol} | {n} | {size or '-'} | {len(got)}"
        print(f"{cell} | {done_h:.1f} | {left_h:.1f} | {per} |")
    print()
    print("| study | CPU-h done | CPU-h to do (est.) | total |")
    print("|---|---:|---:|---:|")
    for study, (d, t) in totals.items():
        print(f"| {study} | {d:.1f} | {t:.1f} | {d + t:.1f} |")
    d_all = sum(v[0] for v in totals.values())
    t_all = sum(v[1] for v in totals.values())
    print(f"| all | {d_all:.1f} | {t_all:.1f} | {d_all + t_all:.1f} |")
    print()
    print(
        f"(lstm / ndp estimates: measured CPU seconds per epoch x {EPOCHS} x {calibrated:.2f}, "
        "the rows' seconds per measured CPU second of "
        + ", ".join(" ".join(map(str, c)) for c in calibration)
        + ")"
    )
    print()
    print("Wall-clock for the runs still to do on K cores (one run per core, longest first):")
    for k in args.cores:
        finish = [0.0] * k
        for s in sorted(todo_runs, reverse=True):
            heapq.heapreplace(finish, finish[0] + s)
        print(f"  K = {k:>4}: {max(finish) / 3600:6.1f} h")
    print(f"  (the longest single run: {max(todo_runs) / 3600:.1f} h)")


if __name__ == "__main__":
    main()
