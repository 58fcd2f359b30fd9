"""Fingerprints of the bits each layer of training produces, to compare machines.

The same engine and data gave different tray NGF runs on the Intel and the AMD machine (seed 0
diverged at epoch 729 there, 874 here; `docs/results/study_provenance.txt`). Which layer
differs? This prints a sha256 (and the first value in full) of, layer by layer:

1. `init`: the torch NGF's initial parameters for seed 0 (torch's CPU generator);
2. `fit`: the trainer's input normalisation and hand PCA on the tray data (torch / MKL);
3. `runtime`: a 300-step Rust runtime rollout of the exported initial policy (our kernels,
   the system's libm);
4. `engine`: the Rust engine's loss and gradient at the initial parameters;
5. `training`: loss, Delta and gradient norm of the first 30 epochs (Adam and the clip in
   torch, the engine in Rust).

    python bench/bits_fingerprint.py [--data data/tray.h5] [-o docs/results/fingerprint/NAME.txt]

Run it on two machines and diff the outputs: the first line that differs names the layer.
"""

from __future__ import annotations

import argparse
import hashlib
import platform
import tempfile
from pathlib import Path

import numpy as np
import torch

import ngf_rt
from tray_run import tray_trainer


def digest(values: np.ndarray | list[float]) -> str:
    a = np.ascontiguousarray(np.asarray(values, dtype=np.float64))
    return f"{hashlib.sha256(a.tobytes()).hexdigest()[:16]} (first {a.ravel()[0]!r}, n {a.size})"


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/tray.h5"))
    ap.add_argument("-o", "--out", type=Path, default=None)
    args = ap.parse_args()
    robot, ds, tr = tray_trainer(args.data)
    lines = [
        f"machine: {cpu_model()}; torch {torch.__version__} "
        f"({torch.backends.cpu.get_cpu_capability()}); numpy {np.__version__}",
    ]
    params = [p.detach().numpy().ravel() for p in tr.policy.parameters()]
    lines.append(f"init      {digest(np.concatenate(params))}")
    buffers = [b.detach().numpy().ravel() for b in tr.policy.buffers()]
    lines.append(f"fit       {digest(np.concatenate(buffers))}")
    with tempfile.TemporaryDirectory() as tmp:
        path = tr.export(Path(tmp) / "policy.safetensors")
        pol = ngf_rt.Policy.load(path)
        demo = ds.train[0]
        q0 = demo.q[0]
        qd0 = (demo.q[1] - demo.q[0]) / ds.dt
        q_traj, qd_traj = pol.rollout(q0, qd0, demo.features, steps=300)
        lines.append(f"runtime   {digest(np.concatenate([q_traj.ravel(), qd_traj.ravel()]))}")
    loss, _ = tr.evaluate_loss()
    loss.backward()
    grads = [p.grad.detach().numpy().ravel() for p in tr.policy.parameters() if p.grad is not None]
    lines.append(f"engine    {digest(np.concatenate([[float(loss.detach())], *grads]))}")
    tr.optimizer.zero_grad(set_to_none=True)
    logs = [tr.step() for _ in range(30)]
    lines.append(f"training  {digest([v for g in logs for v in (g.loss, g.delta, g.grad_norm)])}")
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
