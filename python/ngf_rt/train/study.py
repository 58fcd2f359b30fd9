"""The sample-efficiency study (the paper's Fig. 4a / 13a): test Delta vs. number of demos.

For each policy kind, data-set size N and seed, one training run on the first N training
demonstrations of the file (name order, so the sets are nested: 10 of them are among the 30),
then Delta on the held-out test demonstrations (object poses not trained on) and on the N
training ones. The seed changes the initial parameters only. Results go to `results.csv`
(one row per run, written as each run finishes, so an interrupted study resumes where it
stopped), `summary.csv` and `summary.md` (mean and sample std of test Delta per policy and
size) and `delta_vs_demos.png` (mean +- 1 std band per policy).
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ngf_rt._atomic import atomic_path, write_text

__all__ = ["RunSpec", "StudyRow", "run_one", "run_study", "summarise", "write_summary"]

RESULT_FIELDS = (
    "policy",
    "demos",
    "seed",
    "epochs",
    "lr",
    "test_delta",
    "train_delta",
    "final_loss",
    "seconds",
    "policy_file",
    "source",
    "status",
)


@dataclass
class RunSpec:
    """One training run of the study."""

    data: str
    policy: str
    demos: int
    seed: int
    epochs: int
    lr: float
    out_dir: str
    task: str
    threads: int = 1
    dtype: str = "float64"
    engine: str | None = None  # None: rust for ngf/rmp/nn (TrainConfig's rule)
    engine_threads: int | None = None  # rust engine workers (None: every core)


@dataclass
class StudyRow:
    policy: str
    demos: int
    seed: int
    epochs: int
    lr: float
    test_delta: float
    train_delta: float
    final_loss: float
    seconds: float
    policy_file: str
    source: str
    status: str = "ok"  # or why the run failed (e.g. the rollouts diverged)


def run_one(spec: RunSpec) -> StudyRow:
    """Train one (policy, N, seed), export it, and evaluate it; safe in a worker process."""
    import torch

    import ngf_rt
    from ngf_rt.demos import load_demos
    from ngf_rt.train.metrics import evaluate
    from ngf_rt.train.trainer import EXPORTABLE, TrainConfig, Trainer

    torch.set_num_threads(max(1, int(spec.threads)))
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    ds = load_demos(spec.data, robot)
    cfg = TrainConfig(
        policy=spec.policy,
        task=spec.task,
        epochs=spec.epochs,
        lr=spec.lr,
        seed=spec.seed,
        demos=spec.demos,
        dtype="float64" if spec.policy in EXPORTABLE else spec.dtype,
        engine=spec.engine if spec.policy in EXPORTABLE else None,
    )
    t0 = time.perf_counter()
    trainer = Trainer(cfg, robot, ds, threads=spec.engine_threads)
    try:
        trainer.run()
    except (FloatingPointError, RuntimeError) as e:  # a diverged run is a result, not a crash
        nan = float("nan")
        row = StudyRow(
            policy=spec.policy,
            demos=spec.demos,
            seed=spec.seed,
            epochs=spec.epochs,
            lr=spec.lr,
            test_delta=nan,
            train_delta=nan,
            final_loss=nan,
            seconds=time.perf_counter() - t0,
            policy_file="",
            source="",
            status=f"failed at epoch {trainer.epoch + 1}: {e}".replace("\n", " ")[:200],
        )
        Path(spec.out_dir).mkdir(parents=True, exist_ok=True)
        write_text(Path(spec.out_dir) / "result.json", json.dumps(asdict(row), indent=1))
        return row
    seconds = time.perf_counter() - t0
    out = Path(spec.out_dir)
    suffix = ".safetensors" if spec.policy in EXPORTABLE else ".pt"
    path = trainer.export(out / f"policy{suffix}", data=str(spec.data))
    test = evaluate(path, ds.test, dt=ds.dt, robot=robot, initial=cfg.initial_velocity)
    train = evaluate(path, trainer.demos, dt=ds.dt, robot=robot, initial=cfg.initial_velocity)
    row = StudyRow(
        policy=spec.policy,
        demos=spec.demos,
        seed=spec.seed,
        epochs=spec.epochs,
        lr=spec.lr,
        test_delta=test.delta,
        train_delta=train.delta,
        final_loss=trainer.history[-1].loss if trainer.history else float("nan"),
        seconds=seconds,
        policy_file=str(path),
        source=test.source,
    )
    write_text(out / "result.json", json.dumps(asdict(row), indent=1))
    return row


def _key(r: StudyRow | RunSpec) -> tuple[str, int, int, int]:
    """What identifies a run in `results.csv`: (policy, demos, seed, epochs)."""
    return (r.policy, r.demos, r.seed, r.epochs)


def _read_rows(path: Path) -> list[StudyRow]:
    """The rows of `results.csv`, the first one of each (policy, demos, seed, epochs)."""
    if not path.exists():
        return []
    rows: list[StudyRow] = []
    seen: set[tuple[str, int, int, int]] = set()
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            key = (r["policy"], int(r["demos"]), int(r["seed"]), int(r["epochs"]))
            if key in seen:
                continue  # a duplicate (two study processes ran it): the first one counts
            seen.add(key)
            rows.append(
                StudyRow(
                    policy=r["policy"],
                    demos=int(r["demos"]),
                    seed=int(r["seed"]),
                    epochs=int(r["epochs"]),
                    lr=float(r["lr"]),
                    test_delta=float(r["test_delta"]),
                    train_delta=float(r["train_delta"]),
                    final_loss=float(r["final_loss"]),
                    seconds=float(r["seconds"]),
                    policy_file=r["policy_file"],
                    source=r["source"],
                    status=r.get("status") or "ok",
                )
            )
    return rows


def _append_row(path: Path, row: StudyRow) -> None:
    """Add a row: the file is rewritten whole and renamed into place, so a kill leaves every
    earlier row intact (an append could leave a half-written last line)."""
    import io

    old = path.read_text() if path.exists() else ""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=RESULT_FIELDS)
    if not old:
        w.writeheader()
    w.writerow(asdict(row))
    write_text(path, old + buf.getvalue())


def run_study(
    *,
    data: str | Path,
    task: str,
    policies: Sequence[str],
    sizes: Sequence[int],
    seeds: int,
    epochs: int,
    lr: float,
    out: str | Path,
    jobs: int = 1,
    dtype: str = "float64",
    engine: str | None = None,
    threads: int | None = None,
    on_row: Callable[[StudyRow], None] | None = None,
) -> list[StudyRow]:
    """Run every (policy, size, seed) not already in `out/results.csv`; return all rows."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.csv"
    done = _read_rows(results)
    have = {_key(r) for r in done}
    specs = [
        RunSpec(
            data=str(data),
            policy=pol,
            demos=int(n),
            seed=s,
            epochs=int(epochs),
            lr=float(lr),
            out_dir=str(out / "runs" / f"{pol}_n{int(n):03d}_s{s}"),
            task=task,
            dtype=dtype,
            engine=engine,
            engine_threads=threads if threads is not None else (None if jobs <= 1 else 1),
        )
        for n in sizes
        for pol in policies
        for s in range(int(seeds))
        if (pol, int(n), s, int(epochs)) not in have
    ]
    if jobs <= 1:
        for spec in specs:
            # another study process on the same folder may have finished this run meanwhile
            if _key(spec) in {_key(r) for r in _read_rows(results)}:
                continue
            row = run_one(spec)
            _append_row(results, row)
            if on_row is not None:
                on_row(row)
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            for row in pool.map(run_one, specs):
                _append_row(results, row)
                if on_row is not None:
                    on_row(row)
    return _read_rows(results)  # with what other processes on this folder added


def summarise(
    rows: Sequence[StudyRow], policies: Sequence[str], sizes: Sequence[int], epochs: int
) -> list[dict[str, Any]]:
    """Mean and sample std (ddof = 1; 0 for one seed) of test and train Delta per cell.

    Failed runs (diverged rollouts) are left out of the statistics and counted in `failed`.
    """
    table = []
    for pol in policies:
        for n in sizes:
            runs = [r for r in rows if r.policy == pol and r.demos == n and r.epochs == epochs]
            cell = [r for r in runs if r.status == "ok" and math.isfinite(r.test_delta)]
            test = np.array([r.test_delta for r in cell])
            train = np.array([r.train_delta for r in cell])

            def sd(x: np.ndarray) -> float:
                return float(x.std(ddof=1)) if x.size > 1 else 0.0

            table.append(
                {
                    "policy": pol,
                    "demos": int(n),
                    "seeds": int(test.size),
                    "failed": len(runs) - len(cell),
                    "test_delta_mean": float(test.mean()) if test.size else math.nan,
                    "test_delta_std": sd(test),
                    "train_delta_mean": float(train.mean()) if train.size else math.nan,
                    "train_delta_std": sd(train),
                }
            )
    return table


def write_summary(
    table: Sequence[dict[str, Any]],
    out: str | Path,
    *,
    policies: Sequence[str],
    sizes: Sequence[int],
    title: str,
    references: dict[int, dict[str, float]] | None = None,
) -> dict[str, Path]:
    """`summary.csv`, `summary.md` (test Delta in mm, mean +- std) and `delta_vs_demos.png`.

    `references`: per size N, Delta of policy-free references (`metrics.reference_deltas`),
    shown as extra table rows and dashed grey lines.
    """
    out = Path(out)
    paths = {
        "csv": out / "summary.csv",
        "md": out / "summary.md",
        "png": out / "delta_vs_demos.png",
    }
    with atomic_path(paths["csv"]) as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0].keys()))
        w.writeheader()
        w.writerows(table)
    cell = {(r["policy"], r["demos"]): r for r in table}
    lines = [
        f"{title}",
        "",
        "Test imitation error Delta (eq. 12), mm, mean +- std over seeds (n = seeds per cell)",
        "",
        "| policy | " + " | ".join(f"N = {n}" for n in sizes) + " |",
        "|---|" + "---:|" * len(sizes),
    ]
    for pol in policies:
        vals = []
        for n in sizes:
            r = cell[(pol, n)]
            failed = f", {r['failed']} failed" if r.get("failed") else ""
            if r["seeds"] == 0:
                vals.append("-" + (f" ({r['failed']} failed)" if r.get("failed") else ""))
            else:
                m, s = 1e3 * r["test_delta_mean"], 1e3 * r["test_delta_std"]
                vals.append(f"{m:.1f} +- {s:.1f} (n={r['seeds']}{failed})")
        lines.append(f"| {pol} | " + " | ".join(vals) + " |")
    ref_names = sorted({k for v in (references or {}).values() for k in v})
    for name in ref_names:
        vals = [
            f"{1e3 * references[n][name]:.1f}" if references and n in references else "-"
            for n in sizes
        ]
        lines.append(f"| *reference: {name}* | " + " | ".join(vals) + " |")
    best = []
    for n in sizes:
        cands = [(cell[(p, n)]["test_delta_mean"], p) for p in policies if cell[(p, n)]["seeds"]]
        if cands:
            best.append(f"N = {n}: {min(cands)[1]}")
    lines += ["", "Lowest mean test Delta: " + ", ".join(best)]
    if ref_names:
        lines += [
            "",
            "References (no learning, same test set): *stand still* holds q_0; *mean demo* "
            "replays the mean training displacement; *nearest demo* replays the training "
            "demonstration with the nearest features.",
        ]
    lines.append("")
    write_text(paths["md"], "\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for pol in policies:
        rows = [cell[(pol, n)] for n in sizes if cell[(pol, n)]["seeds"]]
        if not rows:
            continue
        x = np.array([r["demos"] for r in rows])
        m = 1e3 * np.array([r["test_delta_mean"] for r in rows])
        s = 1e3 * np.array([r["test_delta_std"] for r in rows])
        ax.plot(x, m, marker="o", label=pol.upper())
        ax.fill_between(x, m - s, m + s, alpha=0.2)
    styles = {"mean demo": ":", "nearest demo": "--"}
    for name in ref_names:
        if name not in styles or not references:
            continue  # "stand still" is far above the policies: it would squash the plot
        xs = [n for n in sizes if n in references]
        ys = [1e3 * references[n][name] for n in xs]
        ax.plot(xs, ys, color="grey", ls=styles[name], lw=1.2, label=f"ref: {name}")
    ax.set_xlabel("number of training demonstrations")
    ax.set_ylabel("test imitation error Delta (mm)")
    ax.set_xticks(list(sizes))
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    with atomic_path(paths["png"]) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return paths
