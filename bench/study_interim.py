"""An interim summary of a study still running (issue 17): the table and the Fig. 4-style plot
from the rows committed so far, with the references (stand still, mean demo, nearest demo,
the expert's noise floor) on the same test set.

    python bench/study_interim.py [--rows docs/results/study_pick_paper/results.csv]
        [--data data/pick.h5] [-o docs/results/study_pick_paper/interim]

Cells with fewer than 5 seeds are marked by their n in the table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import ngf_rt
from ngf_rt.demos.hdf5 import load_demos
from ngf_rt.train.metrics import NOISE_FLOOR, noise_floor, reference_deltas
from ngf_rt.train.study import _read_rows, summarise, write_summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=Path, default=Path("docs/results/study_pick_paper/results.csv"))
    ap.add_argument("--data", type=Path, default=Path("data/pick.h5"))
    ap.add_argument("-o", "--out", type=Path, default=Path("docs/results/study_pick_paper/interim"))
    args = ap.parse_args()
    rows = _read_rows(args.rows)
    policies = list(dict.fromkeys(r.policy for r in rows))
    sizes = sorted({r.demos for r in rows})
    epochs = max(r.epochs for r in rows)
    table = summarise(rows, policies, sizes, epochs)
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    data = load_demos(args.data)
    refs = {n: reference_deltas(robot, data.train[:n], data.test) for n in sizes}
    floor, how = noise_floor(robot, data)  # as `ngf study` does
    if floor is not None:
        for n in sizes:
            refs[n][NOISE_FLOOR] = floor
    hours = sum(r.seconds for r in rows) / 3600
    args.out.mkdir(parents=True, exist_ok=True)
    paths = write_summary(
        table,
        args.out,
        policies=policies,
        sizes=sizes,
        title=f"{data.task}, {epochs} epochs, interim: {len(rows)} runs done "
        f"({hours:.1f} CPU-hours, one engine thread each)",
        references=refs,
        task=data.task,
        notes=[f"*reference: {NOISE_FLOOR}*: {how}."],
        rows=rows,
    )
    print(paths["md"].read_text())


if __name__ == "__main__":
    main()
