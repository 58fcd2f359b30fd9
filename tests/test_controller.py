"""`ngf_rt.Controller` from Python: defaults, both integration modes, faults, bad settings."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

import ngf_rt
from test_policy_runtime import build, export


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def policy(robot: ngf_rt.Robot, tmp_path_factory: pytest.TempPathFactory) -> ngf_rt.Policy:
    path = export(build(robot, "ngf", seed=5), tmp_path_factory.mktemp("c") / "ngf.safetensors")
    return ngf_rt.Policy.load(path, robot)


def home(robot: ngf_rt.Robot) -> np.ndarray:
    lim = robot.position_limits
    return 0.5 * (lim[:, 0] + lim[:, 1])


@pytest.mark.parametrize("integration", ["control_period", "policy_dt"])
def test_defaults_and_a_short_run(
    robot: ngf_rt.Robot, policy: ngf_rt.Policy, integration: str
) -> None:
    ctl = ngf_rt.Controller(policy, robot, integration=integration)
    cfg = ctl.config()
    assert ctl.period == 1e-3 and cfg["integration"] == integration
    assert cfg["kp"].shape == (23,) and np.all(cfg["kp"] > 0)
    np.testing.assert_allclose(cfg["upper"], robot.position_limits[:, 1] - 0.02)
    q, qd = home(robot), np.zeros(23)
    p = np.zeros(14)
    ctl.reset(q, qd, p)
    for _ in range(100):
        cmd = ctl.step(q, qd)
        assert not cmd.fault and cmd.fault_reasons == []
        for a in (cmd.q, cmd.qd, cmd.qdd, cmd.tau):
            assert a.shape == (23,) and np.all(np.isfinite(a))
        assert np.all(np.abs(cmd.tau) <= robot.effort_limits)
        q, qd = cmd.q, cmd.qd  # perfect tracking
    assert ctl.last_tick_ns > 0


def test_tau_is_pd_plus_gravity(robot: ngf_rt.Robot, policy: ngf_rt.Policy) -> None:
    ctl = ngf_rt.Controller(policy)
    q = home(robot)
    ctl.reset(q, np.zeros(23), np.zeros(14))
    qm = q + 0.001
    qdm = np.full(23, 0.01)
    cmd = ctl.step(qm, qdm)
    cfg = ctl.config()
    expected = cfg["kp"] * (cmd.q - qm) + cfg["kd"] * (cmd.qd - qdm) + robot.gravity_torques(qm)
    expected = np.clip(expected, -robot.effort_limits, robot.effort_limits)
    np.testing.assert_allclose(cmd.tau, expected, rtol=1e-12, atol=1e-12)


def test_bad_measurements_fault_and_hold(robot: ngf_rt.Robot, policy: ngf_rt.Policy) -> None:
    ctl = ngf_rt.Controller(policy)
    q = home(robot)
    ctl.reset(q, np.zeros(23), np.zeros(14))
    good = ctl.step(q, np.zeros(23))
    bad = q.copy()
    bad[2] = np.nan
    for meas in (bad, q[:5]):
        cmd = ctl.step(meas, np.zeros(23))
        assert cmd.fault and "input" in cmd.fault_reasons
        assert np.all(np.isfinite(cmd.tau)) and np.all(cmd.qd == 0)
        np.testing.assert_array_equal(cmd.q, good.q)  # holds the last valid position
    ctl.reset(q, np.zeros(23), np.zeros(14))
    assert not ctl.step(q, np.zeros(23)).fault


def test_bad_settings_are_refused(
    robot: ngf_rt.Robot, policy: ngf_rt.Policy, tmp_path: Path
) -> None:
    with pytest.raises(ValueError, match="integration"):
        ngf_rt.Controller(policy, integration="rk4")
    with pytest.raises(ValueError, match="kp has length 3, expected 23"):
        ngf_rt.Controller(policy, kp=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="period"):
        ngf_rt.Controller(policy, period=-1.0)
    with pytest.raises(ValueError, match="max_acceleration"):
        ngf_rt.Controller(policy, max_acceleration=float("nan"))
    edited = tmp_path / "edited.urdf"
    edited.write_text(ngf_rt.default_urdf().read_text() + "\n")
    with pytest.raises(ValueError, match="different URDF"):
        ngf_rt.Controller(policy, ngf_rt.Robot(edited))
    ctl = ngf_rt.Controller(policy)
    with pytest.raises(ValueError, match="p has length 2, expected 14"):
        ctl.reset(home(robot), np.zeros(23), np.zeros(2))


def test_run_loop_real_time_measures_end_with_the_loop(policy: ngf_rt.Policy) -> None:
    """run_loop(realtime=True) pins, raises and locks its own thread, not the caller's."""
    before = (os.sched_getscheduler(0), os.sched_getaffinity(0))
    stats = ngf_rt.run_loop(policy, 0.05, realtime=True)
    assert stats["ticks"] == 50
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == before
    for what in ("pinned to CPU", "SCHED_FIFO", "mlockall", "stack pre-faulted"):
        assert what in stats["report"], stats["report"]


def test_run_loop_unthrottled(policy: ngf_rt.Policy) -> None:
    stats = ngf_rt.run_loop(policy, 0.2, realtime=False)
    assert stats["ticks"] == 200 and stats["fault_ticks"] == 0
    assert len(stats["compute_us_p50_p99_p999_max"]) == 4
    assert "controller compute" in stats["report"]
