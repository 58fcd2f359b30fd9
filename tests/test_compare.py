"""The seed-level comparison of study cells (`ngf_rt.train.compare`)."""

from __future__ import annotations

import math
from itertools import permutations

import numpy as np
import pytest

from ngf_rt.train.compare import claim_section, compare_cells, permutation_p_value
from ngf_rt.train.study import StudyRow


def _by_label_permutations(a: list[float], b: list[float]) -> float:
    """The same test, counted independently: every ordering of the pooled values, the first
    len(a) taken as group a (each split appears len(a)! len(b)! times)."""
    x = [*a, *b]
    observed = abs(np.mean(a) - np.mean(b))
    hits = total = 0
    for perm in permutations(x):
        d = abs(np.mean(perm[: len(a)]) - np.mean(perm[len(a) :]))
        hits += d >= observed - 1e-12
        total += 1
    return hits / total


def test_fully_separated_groups_get_the_smallest_p_value() -> None:
    # of the 20 splits of six values into 3 + 3, only the observed one and its mirror are as
    # extreme
    assert permutation_p_value([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]) == pytest.approx(2 / 20)
    assert permutation_p_value([0.10, 0.11, 0.12, 0.13, 0.14], [0.2, 0.21, 0.22, 0.23, 0.24]) == (
        pytest.approx(2 / 252)
    )


def test_equal_groups_get_p_one_and_the_test_is_symmetric() -> None:
    assert permutation_p_value([1.0, 2.0], [2.0, 1.0]) == 1.0
    a, b = [0.15, 0.17, 0.16, 0.19], [0.18, 0.2, 0.16]
    assert permutation_p_value(a, b) == permutation_p_value(b, a)


@pytest.mark.parametrize("seed", range(6))
def test_the_p_value_equals_an_independent_count_over_label_orderings(seed: int) -> None:
    rng = np.random.default_rng(seed)
    na, nb = (3, 3) if seed % 2 else (2, 4)
    a = list(rng.normal(0.15, 0.01, na))
    b = list(rng.normal(0.16, 0.01, nb))
    assert permutation_p_value(a, b) == pytest.approx(_by_label_permutations(a, b), abs=1e-12)


def test_bad_groups_are_refused_with_the_reason() -> None:
    with pytest.raises(ValueError, match="at least 2 values"):
        permutation_p_value([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="finite"):
        permutation_p_value([1.0, math.nan], [1.0, 2.0])
    with pytest.raises(ValueError, match="splits"):
        permutation_p_value(list(range(15)), list(range(15)))


def _row(policy: str, demos: int, seed: int, delta: float, status: str = "ok") -> StudyRow:
    return StudyRow(policy, demos, seed, 2000, 1e-3, delta, 0.01, 0.0, 1.0, "", "", status)


def test_compare_cells_compares_seeds_of_one_cell_and_leaves_failed_runs_out() -> None:
    rows = [_row("ngf", 10, s, d) for s, d in enumerate([0.15, 0.16, 0.14])]
    rows += [_row("rmp", 10, s, d) for s, d in enumerate([0.18, 0.19, 0.20])]
    rows.append(_row("rmp", 10, 3, math.nan, status="diverged at epoch 9"))
    rows += [_row("nn", 10, 0, 0.12), _row("ngf", 30, 0, 0.15)]
    out = {(c.demos, c.other): c for c in compare_cells(rows, "ngf", ["rmp", "nn"], [10, 30], 2000)}
    assert set(out) == {(10, "rmp"), (10, "nn")}  # N = 30 has no rmp or nn run
    rmp = out[(10, "rmp")]
    assert (rmp.policy_seeds, rmp.other_seeds) == (3, 3)
    assert rmp.difference == pytest.approx(0.19 - 0.15)  # positive: ngf lower
    assert rmp.p_value == pytest.approx(permutation_p_value([0.15, 0.16, 0.14], [0.18, 0.19, 0.2]))
    nn = out[(10, "nn")]
    assert nn.difference == pytest.approx(0.12 - 0.15) and nn.p_value is None  # one seed


def test_claim_section_gives_a_verdict_per_n() -> None:
    from ngf_rt.train.study import summarise

    lo, hi = [0.140, 0.141, 0.142, 0.143, 0.144], [0.160, 0.161, 0.162, 0.163, 0.164]
    rows = [_row("ngf", 10, s, d) for s, d in enumerate(lo)]  # N = 10: ngf clearly lowest
    rows += [_row("rmp", 10, s, d) for s, d in enumerate(hi)]
    rows += [_row("ngf", 30, s, d) for s, d in enumerate(hi)]  # N = 30: rmp clearly lower
    rows += [_row("rmp", 30, s, d) for s, d in enumerate(lo)]
    rows += [_row("ngf", 60, s, math.nan, "diverged at epoch 7") for s in range(5)]
    rows += [_row("rmp", 60, s, d) for s, d in enumerate(lo)]
    sizes = [10, 30, 60]
    table = summarise(rows, ["ngf", "rmp"], sizes, 2000)
    md = "\n".join(claim_section(rows, table, ["ngf", "rmp"], sizes, 2000))
    assert "| rmp | **+20.0** (p=0.008) | **-20.0** (p=0.008) | - |" in md
    assert "- N = 10: NGF lowest, clearly (p < 0.05) below every other policy" in md
    assert "- N = 30: NGF not lowest: rmp lower (clearly, p < 0.05: rmp)" in md
    assert "- N = 60: NGF has no finished run (5 of 5 failed): the claim does not hold" in md
    assert claim_section(rows, table, ["rmp"], sizes, 2000) == []  # no ngf: nothing to test
