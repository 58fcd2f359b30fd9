"""Training speed of EEF-GF (the rust engine through the fabric's reverse mode) next to NGF's,
on the same demonstrations, in one run: seconds per epoch (median over the timed epochs).

One epoch = every training demonstration rolled out (T about 250..370 steps of 1/60 s), the
loss, BPTT, one Adam step: `Trainer.step()`, Table 2's sizes ((512, 256) for eef_gf, (128, 64)
for ngf). The machine may be shared: the ratio of the two is the figure to compare.

    python bench/eef_gf_training.py --data data/pick.h5 [--demos 80] [--threads 2] [--epochs 3]
"""

from __future__ import annotations

import argparse
import statistics

import torch

import ngf_rt
from ngf_rt.demos import load_demos
from ngf_rt.train import TrainConfig
from ngf_rt.train.trainer import Trainer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--demos", type=int, default=80)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--kinds", nargs="+", default=["eef_gf", "ngf"])
    args = ap.parse_args()
    torch.set_num_threads(1)
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    data = load_demos(args.data, robot)
    for kind in args.kinds:
        tr = Trainer(TrainConfig(policy=kind, demos=args.demos), robot, data, threads=args.threads)
        steps = sum(d.q.shape[0] - 1 for d in tr.demos)
        tr.step()  # warm-up (builds the engine's batch)
        secs = [tr.step().seconds for _ in range(args.epochs)]
        print(
            f"{kind:<7} {len(tr.demos)} demos ({steps} steps), {args.threads} engine threads: "
            f"{statistics.median(secs):.2f} s per epoch (median of {len(secs)}), "
            f"loss {tr.history[-1].loss:.4f}"
        )


if __name__ == "__main__":
    main()
