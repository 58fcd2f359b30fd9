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
  * lstm, ndp (torch): 20x the reduced study's 100-epoch rows (`study_pick_e100`, float64),
    times the one measured ratio of a 2000-epoch run to that (lstm N = 10: 1666 s vs 20 x 143
    s, the float64 row kept in `study_pick_paper/lstm_float64.csv`); the lstm's then times
    FLOAT32_LSTM, the measured float32 / float64 epoch time (the study trains lstm and ndp in
    float32; ndp's estimate is left at float64's: it is small either way);
  * tray cells without rows: the pick N = 10 estimate times 6 / 10;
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
#: LSTM epoch time float32 / float64, pick N = 80, one thread (2.0 s / 3.64 s, 2026-12-24)
FLOAT32_LSTM = 2.0 / 3.64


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
    sizes_rows, e100 = rows_of("pick_sizes"), rows_of("pick_e100")
    mean = lambda v: sum(v) / len(v)  # noqa: E731
    lstm64 = rows_of("pick_paper", "lstm_float64.csv")
    lstm_ratio = mean(lstm64[("lstm", 10, "")]) / (20 * mean(e100[("lstm", 10, "")]))

    def pick_est(pol: str, n: int) -> float:
        if pick.get((pol, n, "")):
            return mean(pick[(pol, n, "")])
        if pol in ENGINE and n == 80:
            return pick_est(pol, 60) * 80 / 60
        if pol == "eef_gf":
            return 1.2 * pick_est("ngf", n)
        est = 20 * mean(e100[(pol, n, "")]) * lstm_ratio
        return est * FLOAT32_LSTM if pol == "lstm" else est

    cells: list[tuple[str, str, int, str, list[float], float]] = []
    for pol in ALL:
        for n in SIZES:
            cells.append(("pick", pol, n, "", pick.get((pol, n, ""), []), pick_est(pol, n)))
    for pol in ALL:
        for n in SIZES:
            got = push.get((pol, n, ""), [])
            cells.append(("push", pol, n, "", got, mean(got) if got else pick_est(pol, n)))
    for pol in ALL:
        got = tray.get((pol, 6, ""), [])
        cells.append(("tray", pol, 6, "", got, mean(got) if got else pick_est(pol, 10) * 0.6))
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
    print("Wall-clock for the runs still to do on K cores (one run per core, longest first):")
    for k in args.cores:
        finish = [0.0] * k
        for s in sorted(todo_runs, reverse=True):
            heapq.heapreplace(finish, finish[0] + s)
        print(f"  K = {k:>4}: {max(finish) / 3600:6.1f} h")
    print(f"  (the longest single run: {max(todo_runs) / 3600:.1f} h)")


if __name__ == "__main__":
    main()
