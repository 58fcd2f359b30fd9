"""Is one policy's imitation error lower than another's? Seed-level comparisons of study cells.

A study cell holds a few seeds (the paper: 5), too few for a test that assumes normal errors to
be trusted, so the comparison is an exact permutation test: under "the two policies' test Delta
come from one distribution", every split of the pooled seeds into two groups of the cells'
sizes is equally likely, and the p-value is the share of splits whose difference of means is at
least as large (in magnitude) as the observed one. Exact (every split is enumerated: 252 for
5 + 5 seeds), assumption-light, and with 5 + 5 seeds its smallest p-value is 2 / 252 = 0.008.

`compare_cells` applies it to a study's rows: one policy (the paper's, NGF) against each other
policy at each number of demonstrations, which is what the paper's Fig. 4 claim is about
("NGF has the lowest imitation error at every N").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations

import numpy as np

from ngf_rt.train.study import DEFAULT_NET_SIZE, StudyRow, succeeded

__all__ = ["CellComparison", "compare_cells", "permutation_p_value"]

#: The most splits `permutation_p_value` enumerates (C(20, 10) = 184 756 is allowed).
MAX_SPLITS = 200_000


def permutation_p_value(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided exact permutation test of equal means: the share of the splits of `a + b`
    into groups of len(a) and len(b) whose |mean difference| >= the observed one.

    Raises ValueError for a group of fewer than 2 values, a non-finite value, or more than
    `MAX_SPLITS` splits.
    """
    x = np.asarray([*a, *b], dtype=np.float64)
    na, nb = len(a), len(b)
    if na < 2 or nb < 2:
        raise ValueError(f"each group needs at least 2 values, got {na} and {nb}")
    if not np.all(np.isfinite(x)):
        raise ValueError("the values must be finite")
    splits = math.comb(na + nb, na)
    if splits > MAX_SPLITS:
        raise ValueError(f"{splits} splits of {na} + {nb} values; at most {MAX_SPLITS}")
    total = float(x.sum())
    observed = abs(x[:na].mean() - x[na:].mean())
    # ties (equal differences reached by another summation order) count as "as large"
    tol = 1e-12 * max(1.0, float(np.abs(x).max()))
    hits = 0
    for idx in combinations(range(na + nb), na):
        s = float(x[list(idx)].sum())
        if abs(s / na - (total - s) / nb) >= observed - tol:
            hits += 1
    return hits / splits


@dataclass(frozen=True)
class CellComparison:
    """`policy` against `other` at `demos` demonstrations: test Delta over their seeds.

    `difference` is other's mean minus policy's (positive: `policy` lower), in the rows'
    units (m); `p_value` is None where either cell has fewer than 2 seeds.
    """

    demos: int
    policy: str
    other: str
    policy_seeds: int
    other_seeds: int
    difference: float
    p_value: float | None


def _test_deltas(
    rows: Sequence[StudyRow], policy: str, demos: int, epochs: int, net_size: str
) -> list[float]:
    return [
        r.test_delta
        for r in rows
        if (r.policy, r.demos, r.epochs, r.net_size) == (policy, demos, epochs, net_size)
        and succeeded(r.status)
        and math.isfinite(r.test_delta)
    ]


def compare_cells(
    rows: Sequence[StudyRow],
    policy: str,
    others: Sequence[str],
    sizes: Sequence[int],
    epochs: int,
    net_size: str = DEFAULT_NET_SIZE,
) -> list[CellComparison]:
    """`policy` against each of `others` at each N of `sizes` (failed runs left out, as in
    `study.summarise`); a pair where either cell has no seed is left out."""
    out = []
    for n in sizes:
        mine = _test_deltas(rows, policy, int(n), epochs, net_size)
        for other in others:
            theirs = _test_deltas(rows, other, int(n), epochs, net_size)
            if not mine or not theirs:
                continue
            p = permutation_p_value(mine, theirs) if min(len(mine), len(theirs)) >= 2 else None
            out.append(
                CellComparison(
                    demos=int(n),
                    policy=policy,
                    other=other,
                    policy_seeds=len(mine),
                    other_seeds=len(theirs),
                    difference=float(np.mean(theirs) - np.mean(mine)),
                    p_value=p,
                )
            )
    return out
