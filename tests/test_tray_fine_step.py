"""The finer-step tray data set (bench/tray_fine_step.py): the spline keeps every recorded
sample, reproduces straight lines, and is smooth where linear interpolation is not."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location(
    "tray_fine_step", Path(__file__).parents[1] / "bench" / "tray_fine_step.py"
)
assert _spec is not None and _spec.loader is not None
tray_fine_step = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tray_fine_step)


def test_knots_kept_and_lines_reproduced() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=(9, 3))
    out = tray_fine_step.natural_spline(y, 4)
    assert out.shape == (33, 3)
    assert np.array_equal(out[::4], y)
    line = np.outer(np.arange(9.0), [1.0, -2.0]) + 0.5
    fine = tray_fine_step.natural_spline(line, 3)
    want = np.outer(np.arange(25) / 3, [1.0, -2.0]) + 0.5
    np.testing.assert_allclose(fine, want, atol=1e-12)


def test_first_derivative_continuous_at_knots() -> None:
    y = np.sin(np.linspace(0, 3, 12))[:, None]
    k = 50
    out = tray_fine_step.natural_spline(y, k)[:, 0]
    slopes = np.diff(out) * k  # per unit knot spacing
    # at each interior knot the slope just before and just after agree to O(1/k)
    for i in range(1, 11):
        assert abs(slopes[i * k] - slopes[i * k - 1]) < 0.05
    # and the spline follows the smooth function between the knots
    x = np.linspace(0, 3, 12)
    fine_x = np.linspace(0, 3, 11 * k + 1)
    assert np.abs(out - np.sin(fine_x)).max() < 2e-3 * max(1.0, np.ptp(x))
