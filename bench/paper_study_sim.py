"""The paper study's policies in closed loop in MuJoCo: Fig. 4's success and safe-deploy rates.

    python bench/paper_study_sim.py --task pick [--jobs 1]

For every committed row of `docs/results/study_TASK_paper/results.csv` whose policy runs in the
Rust runtime (ngf, rmp, nn, eef_gf: a `.safetensors` file under `runs/`; lstm and ndp are
torch-only), each of the task's 20 test scenes is run through `ngf_rt.sim` with a first and a
second attempt, as the paper's real-robot evaluation (Appendix G.2: 20 object poses, two
attempts). One row per run is appended to `docs/results/study_TASK_paper/sim.csv` as its
evaluation finishes (`study_sim.evaluate_study`), so an interrupted evaluation resumes where
it stopped; then `sim_summary.md` and `sim_success.png` are rewritten beside it (and the
replays' rates in `sim_replay.json`), the summary
with a reference row: the test demonstrations themselves replayed by the controller (what a
policy that imitated them perfectly would reach; pick's pinned data set predates the grasp's
squeeze, 948de6c, and its replays lift the box in none of the scenes). The policies
are the study's own files (the pinned engine's training); the simulation and the runtime that
drives it are this checkout's (`sim_provenance.txt` says which commit evaluated which rows).
"""

from __future__ import annotations

import argparse
import json
import subprocess
from datetime import datetime, timezone
from pathlib import Path

from ngf_rt.sim.evaluate import evaluate_files, summarise
from ngf_rt.train.study import _read_rows
from ngf_rt.train.study_sim import SimRow, evaluate_study, write_sim_summary

POLICIES = ("ngf", "rmp", "nn", "eef_gf")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True, choices=["pick", "push", "tray"])
    ap.add_argument("--jobs", type=int, default=1, help="worker processes (scenes in parallel)")
    args = ap.parse_args()
    folder = Path(f"docs/results/study_{args.task}_paper")
    rows = [r for r in _read_rows(folder / "results.csv") if r.policy in POLICIES]
    rows.sort(key=lambda r: (-r.demos, POLICIES.index(r.policy), r.seed))  # N = 80 first
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    with (folder / "sim_provenance.txt").open("a") as fh:
        fh.write(f"{datetime.now(timezone.utc):%Y-%m-%dT%H:%M:%SZ} evaluated by {commit}\n")

    def said(r: SimRow) -> None:
        print(
            f"sim {r.policy:<6} N={r.demos:>3} seed {r.seed}: success {100 * r.first_attempt:.0f}"
            f" % / {100 * r.after_second:.0f} %, safe {100 * r.safe:.0f} %",
            flush=True,
        )

    sim_rows = evaluate_study(rows, folder, f"data/{args.task}.h5", jobs=args.jobs, on_row=said)
    if not sim_rows:
        raise SystemExit(
            f"paper_study_sim: no runtime policy file of {folder / 'results.csv'} is on this "
            "machine (the runs' folders under runs/ are not committed): nothing to evaluate"
        )
    sizes = sorted({r.demos for r in rows})
    paths = write_sim_summary(sim_rows, folder, policies=list(POLICIES), sizes=sizes)
    replay = summarise(evaluate_files(f"data/{args.task}.h5", None, attempts=1))
    (folder / "sim_replay.json").write_text(
        json.dumps({"scenes": replay.scenes, "success": replay.first_attempt, "safe": replay.safe})
        + "\n"
    )
    with paths["md"].open("a") as fh:
        fh.write(
            f"\n*Reference: the {replay.scenes} test demonstrations replayed by the controller*: "
            f"success {100 * replay.first_attempt:.0f} %, safe {100 * replay.safe:.0f} % "
            "(`ngf sim replay`).\n"
        )
    print(paths["md"].read_text())


if __name__ == "__main__":
    main()
