"""Medians of the last `cargo bench` run (target/criterion), and their ratios.

    python bench/criterion_summary.py [--floor ngf_floor_weights_sum] [NAME_PREFIX ...]

Prints one row per benchmark: median (us), and its ratio to the floor benchmark where that
ran in the same run. Ratios within one run are what to compare on a shared, noisy machine.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def medians(root: Path) -> dict[str, float]:
    out: dict[str, float] = {}
    for est in sorted(root.glob("**/new/estimates.json")):
        name = str(est.parent.parent.relative_to(root))
        out[name] = json.loads(est.read_text())["median"]["point_estimate"] / 1000.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("prefix", nargs="*", help="only benchmarks whose name starts so")
    ap.add_argument("--floor", default="ngf_floor_weights_sum")
    ap.add_argument("--root", type=Path, default=Path("target/criterion"))
    args = ap.parse_args()
    m = medians(args.root)
    floor = m.get(args.floor)
    print(f"| benchmark | median (us) | / {args.floor} |")
    print("|---|---:|---:|")
    for name, v in m.items():
        if args.prefix and not any(name.startswith(p) for p in args.prefix):
            continue
        ratio = f"{v / floor:.2f}" if floor else ""
        print(f"| {name} | {v:.3f} | {ratio} |")


if __name__ == "__main__":
    main()
