"""Time ngf_rt.Policy (the Rust runtime) against the torch modules it was exported from.

On the 23-DOF KUKA iiwa7 + Allegro robot, one process builds three random-weight policies
(scaled like `build()` in tests/test_policy_runtime.py, so every term is of order one):

* `ngf`: `ngf_rt.train.NGFPolicy`, hidden (128, 64), k = 5, 14 features, hand joints
  `robot.joint_names[7:]`, a random orthonormal hand PCA basis and mean;
* `rmp`: `ngf_rt.train.RMPPolicy`, the same sizes;
* `nn`: `ngf_rt.train.NNPolicy`, hidden (512, 256).

Each is exported with `save_policy` to a temporary file and loaded back with
`ngf_rt.Policy.load(path, robot)`. For one state (q, qd, p) the two sides are

    torch:  pol(q_t, qd_t, p_t)            # float64, eager, batch 1: (1, n), (1, n), (1, 14)
    ngf_rt: policy.acceleration(q, qd, p)  # 1-D float64 numpy arrays

with the torch inputs made once, before timing, and the whole timing run inside one
`torch.no_grad()` (not entered per call: that is in torch's favour). torch runs on
`--torch-threads` intra-op threads (1 by default; 0 keeps torch's default).

Both sides are first checked to agree on the timed state (max relative error <= 1e-10);
then each call is timed with `time.perf_counter_ns`, the sides interleaved in blocks (ABBA
order) so drift on a noisy machine hits both alike, with the garbage collector off.

    python bench/policy_vs_torch.py [--calls 5000] [--seed 0] [--torch-threads 1]
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

import ngf_rt

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import Stats, rel, time_interleaved, timer_floor_us  # noqa: E402
from ngf_rt.train import save_policy

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_policy_runtime import build as _test_build  # noqa: E402

Array = npt.NDArray[np.float64]
N_FEATURES = 14
HIDDEN = (128, 64)  # NGF and RMP networks
NN_HIDDEN = (512, 256)
K = 5
KINDS: tuple[str, ...] = ("ngf", "rmp", "nn")
TOL = 1e-10  # relative to the largest entry of torch's acceleration (as in tests/)


@dataclass(frozen=True)
class Case:
    """One policy: the ngf_rt call and the torch call that give the same acceleration."""

    name: str
    ngf: Callable[[], object]
    torch: Callable[[], object]


def build(robot: ngf_rt.Robot, kind: str, seed: int) -> torch.nn.Module:
    """The test suite's random-weight policy (terms of order one), in eval mode."""
    return _test_build(robot, kind, seed=seed).eval()


def random_state(robot: ngf_rt.Robot, rng: np.random.Generator) -> tuple[Array, Array, Array]:
    """q uniform within the position limits (+-pi where unlimited), qd ~ N(0, 0.5), p ~ N(0, 1)."""
    lim = np.asarray(robot.position_limits, dtype=np.float64)
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
    q = rng.uniform(lo, hi)
    qd = rng.normal(scale=0.5, size=robot.dof)
    p = rng.normal(size=N_FEATURES)
    return q, qd, p


def time_cases(cases: Sequence[Case], calls: int, warmup: int, block: int) -> dict[str, Stats]:
    """Per-call times, the two sides of every case interleaved in blocks of `block` calls."""
    fns: list[tuple[str, Callable[[], object]]] = []
    for c in cases:
        fns += [(f"{c.name}/ngf_rt", c.ngf), (f"{c.name}/torch", c.torch)]
    return time_interleaved(fns, calls, warmup, block)


def make_case(
    kind: str, pol: torch.nn.Module, rust: ngf_rt.Policy, q: Array, qd: Array, p: Array
) -> Case:
    q_t, qd_t, p_t = (torch.from_numpy(a.copy()).unsqueeze(0) for a in (q, qd, p))

    def ngf_call() -> Array:
        out: Array = rust.acceleration(q, qd, p)
        return out

    def torch_call() -> torch.Tensor:
        out: torch.Tensor = pol(q_t, qd_t, p_t)
        return out

    return Case(kind, ngf_call, torch_call)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calls", type=int, default=5000, help="timed calls per side (5000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the weights and state (0)")
    ap.add_argument("--warmup", type=int, default=200, help="untimed calls per side (200)")
    ap.add_argument("--block", type=int, default=250, help="calls per interleaved block (250)")
    ap.add_argument(
        "--torch-threads",
        type=int,
        default=1,
        help="torch intra-op threads (1); 0 keeps torch's default",
    )
    args = ap.parse_args(argv)
    if args.calls < 1 or args.warmup < 0 or args.block < 1 or args.torch_threads < 0:
        ap.error("--calls and --block must be >= 1, --warmup and --torch-threads >= 0")

    default_threads = torch.get_num_threads()
    if args.torch_threads > 0:
        torch.set_num_threads(args.torch_threads)
    threads = torch.get_num_threads()

    urdf = ngf_rt.default_urdf()
    robot = ngf_rt.Robot(urdf)
    n = robot.dof
    q, qd, p = random_state(robot, np.random.default_rng([args.seed, 1]))

    cases: list[Case] = []
    errs: dict[str, float] = {}
    scale: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in KINDS:
            pol = build(robot, kind, args.seed)
            path = Path(tmp) / f"{kind}.safetensors"
            save_policy(
                pol,
                path,
                dt=1.0 / 60.0,
                feature_names=[f"p{i}" for i in range(N_FEATURES)],
                urdf_path=urdf,
            )
            rust = ngf_rt.Policy.load(path, robot)
            if rust.kind != kind or rust.dof != n:
                raise SystemExit(f"{kind}: loaded kind {rust.kind!r}, dof {rust.dof}")
            case = make_case(kind, pol, rust, q, qd, p)

            # --- agreement on the timed state ----------------------------------------------
            with torch.no_grad():
                ref_t = case.torch()
            assert isinstance(ref_t, torch.Tensor)
            ref = ref_t.numpy()
            got = np.asarray(case.ngf())
            if ref.shape != (1, n) or got.shape != (n,):
                raise SystemExit(f"{kind}: shapes torch {ref.shape} / ngf_rt {got.shape}")
            if not np.all(np.isfinite(ref)):
                raise SystemExit(f"{kind}: torch's acceleration is not finite")
            errs[kind] = rel(got, ref[0])
            scale[kind] = float(np.max(np.abs(ref)))
            cases.append(case)
    bad = {k: e for k, e in errs.items() if not e <= TOL}
    if bad:
        for k, e in bad.items():
            print(f"MISMATCH {k}: relative error {e:.3e} > {TOL:.0e}", file=sys.stderr)
        raise SystemExit("ngf_rt and torch disagree on the timed state: not timing")

    # --- timing ------------------------------------------------------------------------------
    with torch.no_grad():
        stats = time_cases(cases, args.calls, args.warmup, args.block)
    floor = timer_floor_us(args.calls)

    cmd = shlex.join([os.path.basename(sys.executable), *sys.argv])
    print(f"command: {cmd}")
    print(
        f"robot: {robot.name}, {n} DOF; {N_FEATURES} features; ngf/rmp hidden {HIDDEN}, "
        f"k = {K}, {n - 7} hand joints; nn hidden {NN_HIDDEN}"
    )
    print(
        "agreement (max relative error; max |qdd|): "
        + ", ".join(f"{k} {errs[k]:.1e} ({scale[k]:.2g})" for k in KINDS)
    )
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, torch "
        f"{torch.__version__}, ngf_rt {ngf_rt.__version__}; {platform.machine()}, "
        f"{os.cpu_count()} CPUs"
    )
    how = f"--torch-threads {args.torch_threads}; torch's default here: {default_threads}"
    if args.torch_threads == 0:
        how = "torch's default, --torch-threads 0"
    print(f"torch: float64, eager, batch 1, no_grad, {threads} intra-op thread(s) ({how})")
    print(
        f"{args.calls} timed calls per side after {args.warmup} warm-up, "
        f"interleaved in blocks of {args.block}, seed {args.seed}; "
        f"timer + empty-call floor {floor:.2f} us (included below)"
    )
    print()
    print(
        "| per call (us) | ngf_rt median | ngf_rt p99 | torch median | torch p99 | torch / ngf_rt |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for c in cases:
        a, b = stats[f"{c.name}/ngf_rt"], stats[f"{c.name}/torch"]
        print(
            f"| {c.name} | {a.median_us:.2f} | {a.p99_us:.2f} | {b.median_us:.1f} "
            f"| {b.p99_us:.1f} | {b.median_us / a.median_us:.0f}x |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
