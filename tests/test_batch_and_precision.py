"""Batched evaluation (`Policy.acceleration_batch`, `Policy.rollout_batch`) and float32
networks (`Policy.load(..., precision="float32")`) from Python (issue 15)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import ngf_rt
from test_policy_runtime import N_FEATURES, build, export, rel, states


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def files(robot: ngf_rt.Robot, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("batch_policies")
    return {
        k: export(build(robot, k, seed=7), root / f"{k}.safetensors") for k in ("ngf", "rmp", "nn")
    }


@pytest.mark.parametrize("precision", ["float64", "float32"])
@pytest.mark.parametrize("kind", ["ngf", "rmp", "nn"])
def test_acceleration_batch_is_the_single_calls(
    robot: ngf_rt.Robot, files: dict[str, Path], kind: str, precision: str
) -> None:
    pol = ngf_rt.Policy.load(files[kind], robot, precision=precision)
    q, qd, p = states(robot, 11, seed=2)  # two whole groups of four and a partial one
    for feats in (p, p[0]):
        want = np.stack(
            [
                pol.acceleration(q[i], qd[i], feats if feats.ndim == 1 else feats[i])
                for i in range(11)
            ]
        )
        for threads in (1, 2, 0):
            got = pol.acceleration_batch(q, qd, feats, threads=threads)
            assert got.shape == (11, 23)
            assert got.tobytes() == want.tobytes(), (kind, precision, threads)


def test_batch_workspaces_kept_across_calls_and_threads(
    robot: ngf_rt.Robot, files: dict[str, Path]
) -> None:
    """The batch workspaces (and worker threads) a policy keeps between calls give the single
    calls' bits for any sequence of batch sizes and thread counts, and from several Python
    threads at once (one of them gets the kept set, the others a temporary one)."""
    from concurrent.futures import ThreadPoolExecutor

    pol = ngf_rt.Policy.load(files["ngf"], robot)
    q, qd, p = states(robot, 21, seed=5)
    want = np.stack([pol.acceleration(q[i], qd[i], p[i]) for i in range(21)])
    for rows, threads in [(21, 2), (5, 2), (21, 2), (9, 3), (1, 1), (21, 0), (13, 2)]:
        got = pol.acceleration_batch(q[:rows], qd[:rows], p[:rows], threads=threads)
        assert got.tobytes() == want[:rows].tobytes(), (rows, threads)

    def call(i: int) -> bytes:
        rows = 4 + i % 17
        return pol.acceleration_batch(q[:rows], qd[:rows], p[:rows], threads=2).tobytes()

    with ThreadPoolExecutor(4) as ex:
        for i, got_bytes in enumerate(ex.map(call, range(40))):
            assert got_bytes == want[: 4 + i % 17].tobytes(), i


@pytest.mark.parametrize("kind", ["ngf", "nn"])
def test_rollout_batch_is_the_single_rollouts(
    robot: ngf_rt.Robot, files: dict[str, Path], kind: str
) -> None:
    pol = ngf_rt.Policy.load(files[kind], robot)
    q, qd, p = states(robot, 6, seed=3)
    qs, qds = pol.rollout_batch(q, qd * 0.1, p, steps=25, dt=0.01, threads=2)
    assert qs.shape == qds.shape == (6, 26, 23)
    assert np.abs(qs[:, -1] - qs[:, 0]).max() > 1e-3  # they moved
    for i in range(6):
        a, b = pol.rollout(q[i], qd[i] * 0.1, p[i], steps=25, dt=0.01)
        assert np.array_equal(qs[i], a) and np.array_equal(qds[i], b)
    # dt defaults to the policy's, as for rollout
    d, _ = pol.rollout_batch(q[:1], qd[:1], p[0], steps=3)
    assert np.array_equal(d[0], pol.rollout(q[0], qd[0], p[0], steps=3)[0])


def test_batch_arguments_are_checked(robot: ngf_rt.Robot, files: dict[str, Path]) -> None:
    pol = ngf_rt.Policy.load(files["ngf"], robot)
    q, qd, p = states(robot, 3, seed=4)
    with pytest.raises(ValueError, match=r"q must be a \(rows, 23\) array"):
        pol.acceleration_batch(q[:, :5], qd, p)
    with pytest.raises(ValueError, match="q has 3 rows but qd has 2"):
        pol.acceleration_batch(q, qd[:2], p)
    with pytest.raises(ValueError, match="p has 2 rows; expected 3"):
        pol.acceleration_batch(q, qd, p[:2])
    bad = q.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match=r"q\[2, 4\] is not finite"):
        pol.acceleration_batch(bad, qd, p)
    with pytest.raises(ValueError, match="dtype"):
        pol.acceleration_batch(q.astype(str), qd, p)
    with pytest.raises(ValueError, match="steps must be >= 0"):
        pol.rollout_batch(q, qd, p, steps=-1)
    assert pol.acceleration_batch(q[:0], qd[:0], p[0]).shape == (0, 23)


def test_float32_tracks_float64(robot: ngf_rt.Robot, files: dict[str, Path]) -> None:
    """The float32 networks' error against float64, over states and a rollout: within the
    bound the Rust tests hold (1e-5 of the largest entry; 1e-5 rad over a rollout)."""
    p64 = ngf_rt.Policy.load(files["ngf"], robot)
    p32 = ngf_rt.Policy.load(files["ngf"], robot, precision="float32")
    assert (p64.precision, p32.precision) == ("float64", "float32")
    assert "precision='float32'" in repr(p32).replace('"', "'")
    q, qd, p = states(robot, 16, seed=5)
    a64 = p64.acceleration_batch(q, qd, p)
    a32 = p32.acceleration_batch(q, qd, p)
    assert not np.array_equal(a64, a32)  # it is another arithmetic
    assert rel(a32, a64) < 1e-5
    r64, _ = p64.rollout(q[0], qd[0] * 0.1, p[0], steps=200, dt=0.01)
    r32, _ = p32.rollout(q[0], qd[0] * 0.1, p[0], steps=200, dt=0.01)
    assert np.abs(r64 - r32).max() < 1e-5
    with pytest.raises(ValueError, match='precision must be "float64" or "float32"'):
        ngf_rt.Policy.load(files["ngf"], robot, precision="float16")
    assert N_FEATURES == p.shape[1]


@pytest.mark.skipif(not hasattr(os, "fork"), reason="os.fork is POSIX-only")
def test_batch_after_fork(robot: ngf_rt.Robot, files: dict[str, Path]) -> None:
    """A process forked after a batch call (multiprocessing's default on Linux) has none of the
    parent's worker threads: its batch calls start their own and finish, with the same bits."""
    pol = ngf_rt.Policy.load(files["ngf"], robot)
    q, qd, p = states(robot, 16, seed=6)
    want = pol.acceleration_batch(q, qd, p, threads=2)
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: one batch call, its bytes to the parent
        os.close(r)
        try:
            os.write(w, pol.acceleration_batch(q, qd, p, threads=2).tobytes())
        finally:
            os._exit(0)
    os.close(w)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        time.sleep(0.05)
    else:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        pytest.fail("the forked child's batch call did not finish in 60 s")
    with os.fdopen(r, "rb") as f:
        got = f.read()
    assert os.waitstatus_to_exitcode(status) == 0
    assert got == want.tobytes()
