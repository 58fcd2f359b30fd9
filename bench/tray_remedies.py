"""Two training-side remedies for NGF's divergence on tray that do not work (issue 17;
docs/training.md, "Tested: an acceleration penalty cures it"), reproducible here.

* `--remedy windows`: truncated BPTT. Each training demonstration is cut into windows of
  `--window` steps (default 60, 1 s), each rolled out from its own demonstrated state (q and
  the forward-difference velocity there), so no rollout is longer than the window; the
  normalisation and the hand PCA are still fitted on the whole demonstrations.
* `--remedy damped`: a more strongly damped start. The damping network's last bias is set to
  `--bias` (default 4.993: b = softplus(4.993) = 5 at every state, against 0.69 untouched).

Both train the tray study's NGF (seed `--seed`, the paper's settings: 2000 epochs, lr 1e-3, 6
demonstrations) and print the loss every 200 epochs and how the run ends. Measured
(2026-12-24, seed 0, AMD EPYC): windows of 60 steps first diverge at epoch 187 and fail
at 191 (step 58 of a window), the damped start fails at epoch 326 (first at 325), against
770 for the plain run on the same code and none of 5 seeds with `--accel-weight 1e-3`.
`python bench/tray_remedies.py --remedy windows` (data/tray.h5: `bash bench/paper_study.sh`
restores it); a few minutes on one core.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch

from ngf_rt.demos.dataset import Demo
from ngf_rt.train.data import make_batch
from ngf_rt.train.loss import make_targets
from ngf_rt.train.trainer import Trainer
from tray_run import tray_trainer


def windows(demo: Demo, steps: int) -> list[Demo]:
    """`demo` cut into consecutive windows of `steps` steps (the last may be shorter, >= 2)."""
    q = demo.q
    out = []
    for s in range(0, len(q) - 1, steps):
        e = min(s + steps, len(q) - 1)
        if e - s >= 2:
            out.append(dataclasses.replace(demo, q=q[s : e + 1], name=f"{demo.name}@{s}"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--remedy", choices=["windows", "damped"], required=True)
    ap.add_argument("--data", type=Path, default=Path("data/tray.h5"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=int, default=60)
    ap.add_argument("--bias", type=float, default=4.993)
    args = ap.parse_args()
    robot, ds, tr = tray_trainer(args.data)
    if args.seed != 0:
        tr = Trainer(dataclasses.replace(tr.config, seed=args.seed), robot, ds, threads=1)
    if args.remedy == "windows":
        tr.demos = [w for d in tr.demos for w in windows(d, args.window)]
        tr.batch = make_batch(
            tr.demos, tr.dt, initial=tr.config.initial_velocity, dtype=tr.config.torch_dtype
        )
        tr.targets = make_targets(tr.batch, tr.fk)
        print(f"{len(tr.demos)} windows of <= {args.window} steps")
    else:
        with torch.no_grad():
            tr.policy.damping.layers[-1].bias.fill_(args.bias)  # type: ignore[union-attr,index,operator]
        print(f"damping network's last bias = {args.bias}")
    try:
        while tr.epoch < tr.config.epochs:
            log = tr.step()
            if log.epoch % 200 == 0:
                delta = log.delta * 1e3
                print(f"epoch {log.epoch}: loss {log.loss:.3e}, training Delta {delta:.1f} mm")
        print(f"trained 2000 epochs (learning rate halved at {tr.lr_backoffs})")
    except FloatingPointError as e:
        print(f"diverged: {e}")


if __name__ == "__main__":
    main()
