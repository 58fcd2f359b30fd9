"""Is one policy's imitation error lower than another's? Seed-level comparisons of study cells.

A study cell holds a few seeds (the paper: 5), too few for a test that assumes normal errors to
be trusted, so the comparison is an exact permutation test: under "the two policies' test Delta
come from one distribution", every split of the pooled seeds into two groups of the cells'
sizes is equally likely, and the p-value is the share of splits whose difference of means is at
least as large (in magnitude) as the observed one. Exact (every split is enumerated: 252 for
5 + 5 seeds), assumption-light, and with 5 + 5 seeds its smallest p-value is 2 / 252 = 0.008.

`compare_cells` applies it to a study's rows: one policy (the paper's, NGF) against each other
policy at each number of demonstrations, which is what the paper's Fig. 4 claim is about
("NGF has the lowest imitation error, with the smallest variance, at every N");
`claim_section` writes that as markdown (a table of the differences and p-values, and a
verdict per N), for `ngf study`'s summary and the paper study's report.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import Any

import numpy as np

from ngf_rt.train.study import DEFAULT_NET_SIZE, StudyRow, cell_key, finished

__all__ = ["ALPHA", "CellComparison", "claim_section", "compare_cells", "permutation_p_value"]

#: The p-value below which a difference is called clear.
ALPHA = 0.05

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
    cell = [r for r in rows if cell_key(r) == (policy, demos, epochs, net_size)]
    return [r.test_delta for r in finished(cell)]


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


def claim_section(
    rows: Sequence[StudyRow],
    table: Sequence[dict[str, Any]],
    policies: Sequence[str],
    sizes: Sequence[int],
    epochs: int,
    *,
    claimant: str = "ngf",
    net_size: str = DEFAULT_NET_SIZE,
    alpha: float = ALPHA,
    explain: bool = True,
) -> list[str]:
    """Markdown: `claimant` against each other policy per N (the mean difference of test
    Delta in mm, and p), then a verdict per N on "lowest, with the smallest variance" (the
    spreads compared are those of cells with at least the claimant's number of seeds).

    `table` is `study.summarise`'s (for the cells' spreads and failures); `explain`: open
    with what the numbers are (else a short lead, for a document that has explained them
    once). Empty where `claimant` or every other policy is missing.
    """
    others = [p for p in policies if p != claimant]
    if claimant not in policies or not others:
        return []
    cells = {(c["policy"], c["demos"]): c for c in table if c.get("net_size", net_size) == net_size}
    pairs = {
        (c.demos, c.other): c
        for c in compare_cells(rows, claimant, others, sizes, epochs, net_size)
    }
    name = claimant.upper()
    lead = (
        f"{name} against each other policy: its mean test Delta minus {name}'s, mm (positive: "
        f"{name} lower), and p, an exact two-sided permutation test over the seeds "
        f"(`ngf_rt.train.compare`; bold: p < {alpha}; n/a: a cell of one seed; not corrected "
        "for the table's several comparisons, among twenty of which one p < 0.05 is expected "
        "by chance alone):"
        if explain
        else f"{name} against each other policy (mean test Delta difference, mm, and p):"
    )
    lines = [
        lead,
        "",
        "| policy | " + " | ".join(f"N = {n}" for n in sizes) + " |",
        "|---|" + "---:|" * len(sizes),
    ]
    if not pairs:
        lines = []
    for other in others if pairs else ():
        out = []
        for n in sizes:
            c = pairs.get((n, other))
            if c is None:
                out.append("-")
                continue
            d = f"{1e3 * c.difference:+.1f}"
            p = "n/a" if c.p_value is None else f"{c.p_value:.{2 if c.p_value >= 0.01 else 3}f}"
            clear = c.p_value is not None and c.p_value < alpha
            out.append(f"**{d}** (p={p})" if clear else f"{d} (p={p})")
        lines.append(f"| {other} | " + " | ".join(out) + " |")
    verdicts = []
    for n in sizes:
        mine = cells.get((claimant, n))
        if mine is None:
            continue
        if not mine["seeds"]:
            if mine["failed"]:
                verdicts.append(
                    f"- N = {n}: {name} has no finished run ({mine['failed']} of "
                    f"{mine['failed']} failed): the claim does not hold"
                )
            continue
        here = [pairs[(n, o)] for o in others if (n, o) in pairs]
        if not here:
            continue
        p_of = {c.other: (1.0 if c.p_value is None else c.p_value) for c in here}
        below = [c.other for c in here if c.difference < 0]
        clearly_below = [o for o in below if p_of[o] < alpha]
        unclear = [c.other for c in here if c.difference > 0 and p_of[c.other] >= alpha]
        if below:
            v = f"{name} not lowest: {', '.join(below)} lower (" + (
                f"clearly, p < {alpha}: {', '.join(clearly_below)})"
                if clearly_below
                else f"none clearly: p >= {alpha})"
            )
        elif unclear:
            v = f"{name} lowest, but not clearly (p >= {alpha}) below {', '.join(unclear)}"
        else:
            v = f"{name} lowest, clearly (p < {alpha}) below every other policy"
        spreads = [
            (cells[(p, n)]["test_delta_std"], p)
            for p in policies
            if cells[(p, n)]["seeds"] >= max(2, mine["seeds"])
        ]

        if spreads:
            v += f"; smallest spread: {min(spreads)[1]}"
        missing = [o for o in others if (n, o) not in pairs]
        if missing:
            v += f"; no run yet: {', '.join(missing)}"
        verdicts.append(f"- N = {n}: {v}")
    if verdicts:
        head = f"The claim ({name} lowest, with the smallest variance) per N:"
        lines += [*([""] if lines else []), head, "", *verdicts]
    return lines
