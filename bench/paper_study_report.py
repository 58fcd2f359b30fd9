"""The paper study's report (issue 17), all three tasks at once: test and training Delta per
cell (mean +- std over seeds, n), the references, NGF against each baseline per N (the mean
difference and an exact permutation test over the seeds, `ngf_rt.train.compare`), the
CPU-hours and the calendar time the rows took, and a Fig. 4-style figure with one panel per
task.

    python bench/paper_study_report.py [-o docs/results/paper_study] [--readme README.md]

`--readme FILE` also rewrites the block between the two `paper-study-report` markers in FILE
with each task's tables and the claim per N, so that the README's figures are the rows'.

Reads the committed rows (`docs/results/study_TASK_paper/results.csv`) and the pinned data sets
(`data/TASK.h5`, as `bench/paper_study.sh` unpacks them). Runs while the study is still going
as well: a cell with fewer than 5 seeds shows its n. The noise floor is the expert's, so it is
computed by the expert that made the data set, in a subprocess: the pinned engine's
(`runs/engine-COMMIT`, the commit `bench/paper_study.sh` pins; this checkout's where that is
not built), or, where the expert changed after the data set was made (pick: the grasp's
squeeze, 948de6c), the Python package of the commit before the change (`DATA_EXPERT`, unpacked
once into `runs/expert-COMMIT` with the pinned engine's extension). `metrics.noise_floor`
checks first that the expert reproduces every stored test demonstration bit for bit, so a
wrong expert gives no number, not a wrong one. Writes OUT/report.md and OUT/delta_vs_demos.png
and prints the markdown.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import statistics
import subprocess
import sys
from datetime import datetime
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import ngf_rt  # noqa: E402
from ngf_rt.demos.hdf5 import load_demos  # noqa: E402
from ngf_rt.train.compare import claim_section  # noqa: E402
from ngf_rt.train.metrics import reference_deltas  # noqa: E402
from ngf_rt.train.study import _read_rows, summarise  # noqa: E402
from ngf_rt.train.study_sim import read_sim_rows  # noqa: E402
from ngf_rt.train.trainer import network_size  # noqa: E402

TASKS = ("pick", "push", "tray")
#: The order of the table's rows and of the plot's legend: the paper's policy and its baselines.
POLICIES = ("ngf", "rmp", "nn", "lstm", "ndp", "eef_gf")
#: The commit whose expert made a data set, where the pinned engine's no longer reproduces it:
#: pick.h5 was generated before 948de6c changed the pick grasp (its noise floor, 157.8 mm, was
#: first computed at eaf9489, README).
DATA_EXPERT = {"pick": "eaf9489"}
REFERENCES = ("nearest demo", "mean demo")
_NOISE_FLOOR_CODE = """
import json, sys, ngf_rt
from ngf_rt.demos import load_demos
from ngf_rt.train.metrics import noise_floor
floor, how = noise_floor(ngf_rt.Robot(ngf_rt.default_urdf()), load_demos(sys.argv[1]))
print(json.dumps([floor, how]))
"""


def _pinned_engine() -> Path | None:
    """`runs/engine-COMMIT/python` of the commit `bench/paper_study.sh` pins, if built."""
    script = Path("bench/paper_study.sh")
    m = re.search(r"ENGINE_COMMIT=\$\{ENGINE_COMMIT:-(\w+)\}", script.read_text())
    engine = Path(f"runs/engine-{m.group(1)}/python") if m else None
    return engine if engine is not None and (engine / "ngf_rt").is_dir() else None


def _expert_of(commit: str, engine: Path) -> Path:
    """`runs/expert-COMMIT/python`: the commit's Python package (and URDFs) with `engine`'s
    built extension, unpacked once."""
    root = Path(f"runs/expert-{commit}")
    if not (root / "python" / "ngf_rt" / "_core.abi3.so").exists():
        root.mkdir(parents=True, exist_ok=True)
        tar = subprocess.run(
            ["git", "archive", commit, "python", "urdf"], capture_output=True, check=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(root)], input=tar, check=True)
        so = root / "python" / "ngf_rt" / "_core.abi3.so"
        so.write_bytes((engine / "ngf_rt" / "_core.abi3.so").read_bytes())
    return root / "python"


def _noise_floor_by(package: Path | None, data_file: Path) -> tuple[float | None, str]:
    env = dict(os.environ, OPENBLAS_CORETYPE=os.environ.get("OPENBLAS_CORETYPE", "Haswell"))
    if package is not None:
        env["PYTHONPATH"] = str(package.resolve())
    out = subprocess.run(
        [sys.executable, "-c", _NOISE_FLOOR_CODE, str(data_file.resolve())],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd="/",  # so that this checkout's python/ is not imported instead
    )
    floor, how = json.loads(out.stdout.splitlines()[-1])
    return floor, how


def _noise_floor(task: str, data_file: Path) -> tuple[float | None, str]:
    """`metrics.noise_floor` of the data set by the expert that made it, and where from."""
    engine = _pinned_engine()
    floor, how = _noise_floor_by(engine, data_file)
    where = "the pinned engine's expert" if engine else "this checkout's expert"
    if floor is None and task in DATA_EXPERT and engine is not None:
        commit = DATA_EXPERT[task]
        floor, how = _noise_floor_by(_expert_of(commit, engine), data_file)
        where = f"the expert of {commit}, which made the data set"
    return floor, (f"re-derived now by {where}; {how}" if floor is not None else how)


def _mean_motion_mm(how: str) -> float | None:
    """The Delta of the expert's average motion (the re-draws' time-indexed mean), in mm, as
    `metrics.noise_floor` states it."""
    m = re.search(r"time-indexed mean .* scores ([0-9.]+) mm", how)
    return float(m.group(1)) if m else None


def _calendar(path: Path) -> tuple[datetime, datetime] | None:
    """When the rows file was first and last committed (git), or None outside a checkout."""
    try:
        out = subprocess.run(
            ["git", "log", "--format=%cI", "--", str(path)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        return None
    if not out:
        return None
    times = sorted(datetime.fromisoformat(t) for t in out)
    return times[0], times[-1]


def _cell(c: dict, lowest: bool = False) -> tuple[str, str]:
    """`mean +- std (n=..)` of test and of training Delta in mm, or "-"; the test mean in bold
    where it is its column's `lowest`."""
    if c["seeds"] == 0:
        return ("-" if c["failed"] == 0 else f"{c['failed']} of {c['failed']} failed"), "-"
    n = f"n={c['seeds']}" + (f", {c['failed']} failed" if c["failed"] else "")
    mean = f"{1e3 * c['test_delta_mean']:.1f}"
    test = f"{f'**{mean}**' if lowest else mean} +- {1e3 * c['test_delta_std']:.1f} ({n})"
    train = f"{1e3 * c['train_delta_mean']:.1f} +- {1e3 * c['train_delta_std']:.1f}"
    return test, train


def task_report(task: str, results: Path, data_file: Path) -> dict:
    """One task's tables (markdown lines), cells and references."""
    rows = _read_rows(results)
    epochs = max(r.epochs for r in rows)
    policies = [p for p in POLICIES if any(r.policy == p for r in rows)]
    sizes = sorted({r.demos for r in rows})
    table = summarise(rows, policies, sizes, epochs)
    cells = {(c["policy"], c["demos"]): c for c in table}
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    data = load_demos(data_file)
    refs = {n: reference_deltas(robot, data.train[:n], data.test) for n in sizes}
    floor, how = _noise_floor(task, data_file)
    floor_mm = None if floor is None else 1e3 * floor
    mean_motion_mm = None if floor is None else _mean_motion_mm(how)
    floor_note = how.split(";")[0] if floor is not None else f"not available ({how})"
    head = "| policy | " + " | ".join(f"N = {n}" for n in sizes) + " |"
    rule = "|---|" + "---:|" * len(sizes)
    test_lines, train_lines = [head, rule], [head, rule]
    best = {
        n: min((cells[(p, n)]["test_delta_mean"], p) for p in policies if cells[(p, n)]["seeds"])[1]
        for n in sizes
        if any(cells[(p, n)]["seeds"] for p in policies)
    }
    for p in policies:
        pair = [_cell(cells[(p, n)], lowest=best.get(n) == p) for n in sizes]
        test_lines.append(f"| {p} | " + " | ".join(t for t, _ in pair) + " |")
        train_lines.append(f"| {p} | " + " | ".join(t for _, t in pair) + " |")
    for name in REFERENCES:
        vals = " | ".join(f"{1e3 * refs[n][name]:.1f}" for n in sizes)
        test_lines.append(f"| *reference: {name}* | {vals} |")
    if floor_mm is not None:
        test_lines.append(
            "| *reference: noise floor* | " + " | ".join(f"{floor_mm:.1f}" for _ in sizes) + " |"
        )
    if mean_motion_mm is not None:
        test_lines.append(
            "| *reference: the expert's mean motion* | "
            + " | ".join(f"{mean_motion_mm:.1f}" for _ in sizes)
            + " |"
        )
    lowest = []
    for n in sizes:
        done = [(cells[(p, n)]["test_delta_mean"], p) for p in policies if cells[(p, n)]["seeds"]]
        if done:
            lowest.append(f"N = {n}: {min(done)[1]}")
    seconds = sum(r.seconds for r in rows if math.isfinite(r.seconds))
    return {
        "task": task,
        "rows": rows,
        "epochs": epochs,
        "sizes": sizes,
        "policies": policies,
        "cells": cells,
        "refs": refs,
        "floor_mm": floor_mm,
        "mean_motion_mm": mean_motion_mm,
        "floor_note": floor_note,
        "floor_detail": how.split(";", 1)[1].strip() if floor is not None and ";" in how else "",
        "test": test_lines,
        "train": train_lines,
        "lowest": lowest,
        "claim": claim_section(rows, table, policies, sizes, epochs),
        "claim_short": claim_section(rows, table, policies, sizes, epochs, explain=False),
        "cpu_hours": seconds / 3600,
        "calendar": _calendar(results),
    }


#: Appendix J's ablation: the policies, their sizes (Table 4) and the one N it runs at (pick).
ABLATION_POLICIES, ABLATION_SIZES, ABLATION_N = (
    ("ngf", "rmp", "nn"),
    ("small", "median", "large"),
    30,
)


def sizes_report(main_rows: Path, ablation_rows: Path) -> dict:
    """Test Delta per policy and Table 4 size on pick at N = 30 (Fig. 12's cells): the
    ablation study's rows, and for the size that is a policy's Table 2 network (ngf and rmp
    "median", nn "large") the main study's N = 30 rows, which are those runs."""
    rows = [r for r in _read_rows(ablation_rows) if r.demos == ABLATION_N]
    for r in _read_rows(main_rows):
        if r.demos != ABLATION_N or r.policy not in ABLATION_POLICIES:
            continue
        same = [
            z
            for z in ABLATION_SIZES
            if network_size(r.policy, "pick", z) == network_size(r.policy, "pick", "table2")
        ]
        rows += [dataclasses.replace(r, net_size=z) for z in same]
    epochs = max((r.epochs for r in rows), default=2000)
    table = summarise(rows, ABLATION_POLICIES, [ABLATION_N], epochs, ABLATION_SIZES)
    cells = {(c["policy"], c["net_size"]): c for c in table}
    lines = [
        "| policy | " + " | ".join(ABLATION_SIZES) + " |",
        "|---|" + "---:|" * len(ABLATION_SIZES),
    ]
    for p in ABLATION_POLICIES:
        nets = " / ".join(str(tuple(network_size(p, "pick", z))) for z in ABLATION_SIZES)
        out = [_cell(cells[(p, z)])[0] for z in ABLATION_SIZES]
        lines.append(f"| {p} {nets} | " + " | ".join(out) + " |")
    return {"rows": rows, "cells": cells, "table": lines}


def plot_sizes(rep: dict, path: Path) -> None:
    """Fig. 12's form: test Delta at N = 30 against the network size, one line per policy."""
    fig, ax = plt.subplots(figsize=(5, 3.8))
    x = list(range(len(ABLATION_SIZES)))
    for i, p in enumerate(ABLATION_POLICIES):
        cs = [rep["cells"][(p, z)] for z in ABLATION_SIZES]
        xs = [xi + 0.06 * (i - 1) for xi, c in zip(x, cs) if c["seeds"]]  # side by side
        m = [1e3 * c["test_delta_mean"] for c in cs if c["seeds"]]
        sd = [1e3 * c["test_delta_std"] for c in cs if c["seeds"]]
        if xs:
            ax.errorbar(xs, m, yerr=sd, marker="o", capsize=3, color=f"C{i}", label=p.upper())
    ax.set_xticks(x, list(ABLATION_SIZES))
    ax.set_xlabel("network size (Appendix J, Table 4)")
    ax.set_ylabel("test imitation error Delta (mm)")
    ax.set_title(f"pick, N = {ABLATION_N}: network-size ablation ({len(rep['rows'])} runs)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot(reports: list[dict], path: Path) -> None:
    """Test Delta against N, one panel per task, mean +- std over seeds (Fig. 4a's form)."""
    fig, axes = plt.subplots(1, len(reports), figsize=(4.2 * len(reports), 3.8), squeeze=False)
    colours = {p: f"C{i}" for i, p in enumerate(POLICIES)}
    for ax, rep in zip(axes[0], reports):
        failed = []
        for p in rep["policies"]:
            xs = [n for n in rep["sizes"] if rep["cells"][(p, n)]["seeds"]]
            if not xs:
                failed.append(p.upper())
                continue
            m = [1e3 * rep["cells"][(p, n)]["test_delta_mean"] for n in xs]
            sd = [1e3 * rep["cells"][(p, n)]["test_delta_std"] for n in xs]
            ax.errorbar(xs, m, yerr=sd, marker="o", capsize=3, color=colours[p], label=p.upper())
        for name, ls in (("nearest demo", "--"), ("mean demo", ":")):
            ys = [1e3 * rep["refs"][n][name] for n in rep["sizes"]]
            ax.plot(rep["sizes"], ys, color="grey", ls=ls, marker="_", ms=14, label=f"ref: {name}")
        if rep["floor_mm"] is not None:
            ax.axhline(rep["floor_mm"], color="black", lw=0.8, ls="-.", label="ref: noise floor")
        if rep["mean_motion_mm"] is not None:
            ax.axhline(rep["mean_motion_mm"], color="black", lw=0.8, ls=":",
                       label="ref: expert's mean motion")  # fmt: skip
        if failed:  # a policy with no finished run has no point: say so where it would be
            ax.text(0.03, 0.97, "no run finished: " + ", ".join(failed), transform=ax.transAxes,
                    va="top", fontsize=8)  # fmt: skip
        ax.set_title(f"{rep['task']} ({len(rep['rows'])} runs)", fontsize=10)
        ax.set_xlabel("number of training demonstrations")
        ax.set_xticks(rep["sizes"])
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("test imitation error Delta (mm)")
    # one legend for the figure: every policy and reference of any panel, once
    seen: dict[str, object] = {}
    for ax in axes[0]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(label, handle)
    fig.legend(seen.values(), seen.keys(), loc="lower center", ncol=len(seen), fontsize=8)
    fig.suptitle("ngf_rt: the sample-efficiency study at the paper's settings", fontsize=11)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=120)
    plt.close(fig)


README_BEGIN = (
    "<!-- paper-study-report:begin (python bench/paper_study_report.py --readme README.md) -->"
)
README_END = "<!-- paper-study-report:end -->"


def _sizes_lines(sizes: dict) -> list[str]:
    """The ablation's heading and table."""
    return [
        f"**Network sizes** (Appendix J: pick, N = {ABLATION_N}, {len(sizes['rows'])} runs; "
        "a policy's Table 2 size is its main-study N = 30 cell), test Delta, mm, mean +- std "
        "(after each policy its hidden widths, small / median / large):",
        "",
        *sizes["table"],
    ]


def _claims(reports: list[dict]) -> list[list[str]]:
    """Each report's claim section, the first one that has any explained, the rest short."""
    out, explained = [], False
    for rep in reports:
        out.append(rep["claim_short"] if explained else rep["claim"])
        explained = explained or bool(rep["claim"])
    return out


def sim_lines(task: str, sizes: list[int]) -> list[str]:
    """The task's closed-loop rates (`bench/paper_study_sim.py`'s `sim.csv`): success within
    two attempts / safe deployments, % mean +- std over the seeds evaluated; none without it."""
    folder = Path(f"docs/results/study_{task}_paper")
    rows = read_sim_rows(folder / "sim.csv")
    if not rows:
        return []
    head = "| policy | " + " | ".join(f"N = {n}" for n in sizes) + " |"
    lines = [head, "|---|" + "---:|" * len(sizes)]
    for p in POLICIES:
        cells = []
        for n in sizes:
            rs = [r for r in rows if (r.policy, r.demos) == (p, n)]
            if not rs:
                cells.append("-")
                continue

            def pct(field: str, rs: list = rs) -> str:
                v = [100.0 * getattr(r, field) for r in rs]
                sd = statistics.stdev(v) if len(v) > 1 else 0.0
                return f"{statistics.mean(v):.0f} +- {sd:.0f}"

            cells.append(f"{pct('after_second')} / {pct('safe')} (n={len(rs)})")
        if any(c != "-" for c in cells):
            lines.append(f"| {p} | " + " | ".join(cells) + " |")
    note = ""
    if (folder / "sim_replay.json").exists():  # bench/paper_study_sim.py's replay reference
        rep = json.loads((folder / "sim_replay.json").read_text())
        note = (
            f" Reference: the {rep['scenes']} test demonstrations replayed by the controller "
            f"succeed in {100 * rep['success']:.0f} %, safe {100 * rep['safe']:.0f} %."
        )
    return [
        f"Closed loop in MuJoCo (`python bench/paper_study_sim.py --task {task}`): success "
        f"within two attempts / safe deployments, % of the test scenes, mean +- std over "
        f"seeds.{note}",
        "",
        *lines,
    ]


def readme_block(reports: list[dict], sizes: dict | None = None) -> list[str]:
    """Each task's test and training tables and the claim per N, for the README."""
    lines = [README_BEGIN]
    for rep, claim in zip(reports, _claims(reports)):
        lines += [
            "",
            f"**{rep['task']}** ({rep['epochs']} epochs, {len(rep['rows'])} runs, "
            f"{rep['cpu_hours']:.1f} CPU-hours; noise floor {rep['floor_note']}), test Delta, mm, "
            "mean +- std over seeds:",
            "",
            *rep["test"],
            "",
            *([*claim, ""] if claim else []),
            "Training Delta (the final policy on its own training demonstrations), mm:",
            "",
            *rep["train"],
        ]
        sim = sim_lines(rep["task"], rep["sizes"])
        lines += ["", *sim] if sim else []
    if sizes is not None:
        lines += ["", *_sizes_lines(sizes)]
    return [*lines, "", README_END]


def rewrite_readme(path: Path, block: list[str]) -> None:
    """Replace the text between the markers (inclusive) in `path` by `block`."""
    text = path.read_text()
    begin, end = text.find(README_BEGIN), text.find(README_END)
    if begin < 0 or end < begin:
        raise SystemExit(f"{path}: no {README_BEGIN!r} ... {README_END!r} block to rewrite")
    path.write_text(text[:begin] + "\n".join(block) + text[end + len(README_END) :])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/results/paper_study"))
    ap.add_argument("--readme", type=Path, help="also rewrite this file's report block")
    args = ap.parse_args()
    reports = [
        task_report(t, Path(f"docs/results/study_{t}_paper/results.csv"), Path(f"data/{t}.h5"))
        for t in TASKS
        if Path(f"docs/results/study_{t}_paper/results.csv").exists()
    ]
    args.out.mkdir(parents=True, exist_ok=True)
    lines = ["# The sample-efficiency study at the paper's settings", ""]
    total = sum(r["cpu_hours"] for r in reports)
    lines.append(
        f"{sum(len(r['rows']) for r in reports)} runs so far, {total:.1f} CPU-hours (the rows' "
        "`seconds`, one engine thread each). Test and training Delta (eq. 12), mm, mean +- "
        "sample std over seeds; a failed run (diverged) is counted apart."
    )
    for rep, claim in zip(reports, _claims(reports)):
        cal = rep["calendar"]
        span = (
            f"; rows committed {cal[0]:%Y-%m-%d %H:%M} ... {cal[1]:%Y-%m-%d %H:%M} UTC"
            if cal
            else ""
        )
        lines += [
            "",
            f"## {rep['task']}: {rep['epochs']} epochs, {len(rep['rows'])} runs, "
            f"{rep['cpu_hours']:.1f} CPU-hours{span}",
            "",
            "Test Delta:",
            "",
            *rep["test"],
            "",
            "Lowest mean test Delta: " + ", ".join(rep["lowest"]),
            "",
            *([*claim, ""] if claim else []),
            "Training Delta (the final policy on its own training demonstrations):",
            "",
            *rep["train"],
            "",
            f"Noise floor: {rep['floor_note']}"
            + (f" ({rep['floor_detail']})." if rep["floor_detail"] else "."),
        ]
        sim = sim_lines(rep["task"], rep["sizes"])
        lines += ["", *sim] if sim else []
    sizes = sizes_report(
        Path("docs/results/study_pick_paper/results.csv"),
        Path("docs/results/study_pick_sizes/results.csv"),
    )
    plot_sizes(sizes, args.out / "sizes.png")
    lines += ["", *_sizes_lines(sizes), "", "![the network-size ablation](sizes.png)"]
    fig = args.out / "delta_vs_demos.png"
    plot(reports, fig)
    lines += ["", f"![test Delta against the number of demonstrations]({fig.name})", ""]
    (args.out / "report.md").write_text("\n".join(lines))
    print("\n".join(lines))
    if args.readme is not None:
        rewrite_readme(args.readme, readme_block(reports, sizes))
        print(f"-> {args.readme} (its report block)")


if __name__ == "__main__":
    main()
