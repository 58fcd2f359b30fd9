"""`ngf study --sim`: the study's exported policies in closed loop in MuJoCo (the paper's Fig. 6).

For every run of the study whose policy runs in the Rust runtime (ngf, rmp, nn: a
`.safetensors` file; lstm and ndp are torch-only and have no controller), each test scene is
run through `ngf_rt.sim` with a first and a second attempt. Per run: the success rate after
the first attempt, after the second, and the share of scenes deployed safely. The records go
to `sim.csv` beside `results.csv` (one row per run, written as each run's evaluation finishes,
so an interrupted evaluation resumes), and the summary adds `sim_summary.md` (mean +- std over
seeds per policy and N) and `sim_success.png`.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ngf_rt._atomic import atomic_path, write_text
from ngf_rt.train.study import StudyRow, succeeded

__all__ = ["SimRow", "evaluate_study", "read_sim_rows", "write_sim_summary"]

SIM_FIELDS = (
    "policy",
    "demos",
    "seed",
    "epochs",
    "net_size",
    "scenes",
    "first_attempt",
    "after_second",
    "safe",
    "faults",
)


@dataclass
class SimRow:
    """One run's closed-loop rates (fractions of the test scenes)."""

    policy: str
    demos: int
    seed: int
    epochs: int
    net_size: str
    scenes: int
    first_attempt: float
    after_second: float
    safe: float
    faults: int


def _key(r: StudyRow | SimRow) -> tuple[str, int, int, int, str]:
    return (r.policy, r.demos, r.seed, r.epochs, r.net_size)


def read_sim_rows(path: str | Path) -> list[SimRow]:
    """The rows of `sim.csv` (none if it does not exist)."""
    p = Path(path)
    if not p.exists():
        return []
    out = []
    with p.open(newline="") as fh:
        for r in csv.DictReader(fh):
            out.append(
                SimRow(
                    policy=r["policy"],
                    demos=int(r["demos"]),
                    seed=int(r["seed"]),
                    epochs=int(r["epochs"]),
                    net_size=r["net_size"],
                    scenes=int(r["scenes"]),
                    first_attempt=float(r["first_attempt"]),
                    after_second=float(r["after_second"]),
                    safe=float(r["safe"]),
                    faults=int(r["faults"]),
                )
            )
    return out


def _append(path: Path, row: SimRow) -> None:
    old = path.read_text() if path.exists() else ""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(SIM_FIELDS), lineterminator="\n")
    if not old:
        w.writeheader()
    w.writerow(asdict(row))
    write_text(path, old + buf.getvalue())


def evaluate_study(
    rows: Sequence[StudyRow],
    out: str | Path,
    data: str | Path,
    *,
    attempts: int = 2,
    jobs: int = 1,
    on_row: Callable[[SimRow], None] | None = None,
) -> list[SimRow]:
    """Closed-loop rates of every run in `rows` that has a runtime policy file and no row in
    `out/sim.csv` yet; returns every row of the file."""
    from ngf_rt.sim.evaluate import evaluate_files, summarise

    path = Path(out) / "sim.csv"
    have = {_key(r) for r in read_sim_rows(path)}
    for r in rows:
        if _key(r) in have or not succeeded(r.status) or not r.policy_file.endswith(".safetensors"):
            continue
        if not Path(r.policy_file).exists():
            continue  # the run's folder is gone (rows copied from elsewhere): nothing to run
        s = summarise(evaluate_files(data, r.policy_file, attempts=attempts, jobs=jobs))
        row = SimRow(
            r.policy,
            r.demos,
            r.seed,
            r.epochs,
            r.net_size,
            s.scenes,
            s.first_attempt,
            s.after_second,
            s.safe,
            s.faults,
        )
        _append(path, row)
        have.add(_key(row))
        if on_row is not None:
            on_row(row)
    return read_sim_rows(path)


def write_sim_summary(
    rows: Sequence[SimRow], out: str | Path, *, policies: Sequence[str], sizes: Sequence[int]
) -> dict[str, Path]:
    """`sim_summary.md` (per policy and N: first-attempt and two-attempt success and the
    safe-deploy rate, % mean +- std over seeds) and `sim_success.png` (a Fig. 6-style plot)."""
    out = Path(out)
    cells: dict[tuple[str, int], list[SimRow]] = {}
    for r in rows:
        cells.setdefault((r.policy, r.demos), []).append(r)

    def stat(rs: list[SimRow], field: str) -> tuple[float, float]:
        v = np.array([100.0 * getattr(r, field) for r in rs])
        return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0

    lines = [
        "| policy | N | seeds | success, 1st attempt % | success within 2 % | safe % |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for pol in policies:
        for n in sizes:
            rs = cells.get((pol, n), [])
            if not rs:
                continue
            f1, f2, sf = (stat(rs, k) for k in ("first_attempt", "after_second", "safe"))
            lines.append(
                f"| {pol} | {n} | {len(rs)} | {f1[0]:.0f} +- {f1[1]:.0f} | "
                f"{f2[0]:.0f} +- {f2[1]:.0f} | {sf[0]:.0f} +- {sf[1]:.0f} |"
            )
    md = out / "sim_summary.md"
    write_text(md, "\n".join(lines) + "\n")
    png = out / "sim_success.png"
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [p for p in policies if any(k[0] == p for k in cells)]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    width = 0.8 / max(len(shown), 1)
    for ax, field, label in zip(
        axes, ("after_second", "safe"), ("success within two attempts", "safe deployments")
    ):
        for k, pol in enumerate(shown):
            xs, ys, es = [], [], []
            for i, n in enumerate(sizes):
                rs = cells.get((pol, n), [])
                if rs:
                    m, s = stat(rs, field)
                    xs.append(i + (k - (len(shown) - 1) / 2) * width)
                    ys.append(m)
                    es.append(s)
            ax.bar(xs, ys, width, yerr=es, label=pol, capsize=2)
        ax.set_xticks(range(len(sizes)), [str(n) for n in sizes])
        ax.set_xlabel("demonstrations N")
        ax.set_title(label)
        ax.set_ylim(0, 105)
    axes[0].set_ylabel("% of test scenes (MuJoCo)")
    if shown:
        axes[0].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return {"md": md, "png": png}
