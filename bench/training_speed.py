"""Training speed of NGF on the pick demonstrations: seconds per epoch, projected to 2000 epochs.

One epoch = roll all training demonstrations out (T about 250..370 steps of 1/60 s), the loss,
full back-propagation through time, one Adam step: `Trainer.step()`. Variants:

    rust       the Rust training engine (`--engine rust`, the default): exact reverse mode of
               Algorithms 1 and 2 in fabric-core; `--threads` = its worker threads
    torch      `--engine torch`: autograd through the readable torch policies (NGFPolicy with
               TorchKinematics, the loss's fk from the Rust kinematics)

(Before the engine the torch side also had restructured evaluators, float32 and
torch.compile variants: 7.15 s / 5.50 s / 3.46 s per epoch at best on an idle machine; they were
retired with the engine, see docs/training.md.)

Each variant runs in its own process (torch state, threads and compile caches stay apart),
for `--epochs` timed epochs after `--warmup` ones; `--threads` is the torch intra-op thread
count of the torch variants and the worker count of the rust one. The machine is shared:
CPU time is reported next to wall time, the median over epochs is what counts, and the ratio
of two variants is only meaningful within one run of this script.

The arithmetic floor (docs/training.md): the dense multiply-adds of one epoch (five MLPs
forward, input-gradient and weight-gradient passes, plus h_task's norm gradient and its
reverse, over every rollout state), at the rate one core sustains on a dense float64 matrix
product measured in the same run. The engine skips the inputs a ReLU zeroed, so it can beat
this "floor"; it says how much arithmetic there is, not what is achievable.

    python bench/training_speed.py --data data/pick.h5 [--demos 80] [--threads 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

VARIANTS = {"rust": {"engine": "rust"}, "torch": {"engine": "torch"}}


def worker(args: argparse.Namespace) -> None:
    import numpy as np
    import torch

    import ngf_rt
    from ngf_rt.demos import load_demos
    from ngf_rt.train.trainer import TrainConfig, Trainer

    v = VARIANTS[args.worker]
    rust = v["engine"] == "rust"
    torch.set_num_threads(1 if rust else args.threads)
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    ds = load_demos(args.data, robot)
    cfg = TrainConfig(policy="ngf", task=ds.task, demos=args.demos, seed=0, **v)
    trainer = Trainer(cfg, robot, ds, threads=args.threads if rust else None)
    first_wall = time.perf_counter()
    for _ in range(args.warmup):
        trainer.step()
    first_wall = time.perf_counter() - first_wall
    walls, cpus = [], []
    for _ in range(args.epochs):
        w, c = time.perf_counter(), time.process_time()
        trainer.step()
        walls.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    steps = trainer.batch.steps
    out = {
        "variant": args.worker,
        "threads": args.threads,
        "demos": len(trainer.demos),
        "horizon": [min(steps), max(steps)],
        "total_steps": int(sum(steps)),
        "warmup_s": first_wall,
        "epoch_wall_s": float(np.median(walls)),
        "epoch_cpu_s": float(np.median(cpus)),
        "epoch_walls": walls,
        "loss": trainer.history[-1].loss,
        "dense_gflop": dense_flops(trainer) / 1e9,
        "gemm_gflops": gemm_rate(),
    }
    print("RESULT " + json.dumps(out))


def dense_flops(trainer: object) -> float:
    """Floating-point operations of one epoch counted densely (see the module docstring)."""
    from ngf_rt.train.policies import Policy

    policy = trainer.policy  # type: ignore[attr-defined]
    assert isinstance(policy, Policy)
    macs = 0
    for name, net in policy.networks().items():
        params = sum(p.numel() for p in net.parameters())
        passes = 3 + (2 if name == "h_task" else 0)  # fwd, W^T d, d x^T; norm grad + reverse
        macs += passes * params
    states = sum(max(s - 1, 0) for s in trainer.batch.steps)  # type: ignore[attr-defined]
    return 2.0 * macs * states * 1.1  # + ~10 % linear algebra (docs/training.md)


def gemm_rate() -> float:
    """GFLOP/s of a dense float64 (256 x 256) @ (256 x 256) product on one thread."""
    import numpy as np
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    a = torch.rand(256, 256, dtype=torch.float64)
    b = torch.rand(256, 256, dtype=torch.float64)
    for _ in range(3):
        a @ b
    times = []
    for _ in range(20):
        t = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t)
    torch.set_num_threads(before)
    return 2 * 256**3 / float(np.median(times)) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--data", type=Path, default=Path("data/pick.h5"))
    ap.add_argument("--demos", type=int, default=80)
    ap.add_argument("--epochs", type=int, default=3, help="timed epochs per variant")
    ap.add_argument("--warmup", type=int, default=1, help="untimed first epochs")
    ap.add_argument("--threads", type=int, nargs="+", default=[1])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        args.threads = args.threads[0]
        worker(args)
        return
    if not args.data.exists():
        sys.exit(
            f"{args.data} not found: ngf demos generate --task pick --n 80 --test 20 -o {args.data}"
        )
    results = []
    for variant in args.variants:
        for threads in args.threads:
            if variant == "torch" and threads != args.threads[0]:
                continue  # torch at these sizes: more threads only spin (docs/training.md)
            cmd = [
                sys.executable,
                __file__,
                "--worker",
                variant,
                "--data",
                str(args.data),
                "--demos",
                str(args.demos),
                "--epochs",
                str(args.epochs),
                "--warmup",
                str(args.warmup),
                "--threads",
                str(threads),
            ]
            proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
            line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
            if proc.returncode != 0 or not line:
                print(f"{variant} x{threads}: failed\n{proc.stderr[-2000:]}")
                continue
            r = json.loads(line[0][7:])
            results.append(r)
            proj = (r["warmup_s"] + (2000 - args.warmup) * r["epoch_wall_s"]) / 60
            print(
                f"{variant:12s} threads {threads}: {r['epoch_wall_s']:.2f} s/epoch wall "
                f"({r['epoch_cpu_s']:.2f} s CPU), first {r['warmup_s']:.1f} s -> 2000 epochs "
                f"{proj:.0f} min   [{r['demos']} demos, T {r['horizon'][0]}..{r['horizon'][1]}]",
                flush=True,
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    if results:
        base = next((r for r in results if r["variant"] == "torch"), results[0])
        print(
            "\n| variant | threads | s / epoch (wall) | s / epoch (CPU) | first epoch (s) | "
            f"2000 epochs (min) | vs {base['variant']} |"
        )
        print("|---|---:|---:|---:|---:|---:|---:|")
        for r in results:
            proj = (r["warmup_s"] + (2000 - args.warmup) * r["epoch_wall_s"]) / 60
            print(
                f"| {r['variant']} | {r['threads']} | {r['epoch_wall_s']:.2f} | "
                f"{r['epoch_cpu_s']:.2f} | {r['warmup_s']:.1f} | {proj:.0f} | "
                f"{base['epoch_wall_s'] / r['epoch_wall_s']:.2f}x |"
            )
        r0 = results[0]
        floor = r0["dense_gflop"] / r0["gemm_gflops"]
        print(
            f"\narithmetic floor: {r0['dense_gflop']:.1f} GFLOP per epoch (dense count) at "
            f"{r0['gemm_gflops']:.1f} GFLOP/s (one core, dense float64 GEMM) = {floor:.2f} s "
            "per epoch on one core"
        )
        for r in results:
            if r["variant"] == "rust":
                cpu = r["epoch_cpu_s"]
                print(
                    f"rust x{r['threads']}: {cpu:.2f} s CPU per epoch = {cpu / floor:.2f}x the "
                    f"one-core floor; wall {r['epoch_wall_s']:.2f} s"
                )


if __name__ == "__main__":
    main()
