"""Crash-safe files (the reliability issue): writes are atomic, and `ngf train` killed with
SIGKILL and resumed ends with the same policy, bit for bit, and each epoch once in its history.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.numpy import load_file

import ngf_rt
from ngf_rt._atomic import atomic_path, write_text
from ngf_rt.demos import save_demos
from test_training import synthetic_set


def test_a_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "f.txt"
    write_text(target, "old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("half of the new")
            raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"]  # no temporary left
    write_text(target, "new")
    assert target.read_text() == "new"


def _train(data: Path, out: Path, *extra: str) -> subprocess.Popen:
    cmd = [
        sys.executable,
        "-m",
        "ngf_rt.cli",
        "train",
        "--data",
        str(data),
        "--policy",
        "nn",
        "--epochs",
        "120",
        "--checkpoint-every",
        "10",
        "--eval-every",
        "0",
        "--threads",
        "1",
        "-o",
        str(out),
        *extra,
    ]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def test_killed_and_resumed_training_equals_an_uninterrupted_run(tmp_path):
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    data = tmp_path / "d.h5"
    save_demos(data, synthetic_set(robot, n_train=3, n_test=1, steps=(20, 15)), robot)
    whole = _train(data, tmp_path / "whole")
    assert whole.wait(timeout=600) == 0, whole.stderr.read()

    run = tmp_path / "killed"
    proc = _train(data, run)
    deadline = time.time() + 300
    while not (run / "checkpoints" / "epoch_00050.pt").exists():
        assert proc.poll() is None, "finished before it could be killed"
        assert time.time() < deadline
        time.sleep(0.01)
    time.sleep(0.05)  # somewhere after epoch 50: maybe mid-epoch, maybe mid-checkpoint
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (run / "policy.safetensors").exists()
    resumed = _train(data, run, "--resume", str(run / "checkpoints"))
    assert resumed.wait(timeout=600) == 0, resumed.stderr.read()

    a = load_file(str(tmp_path / "whole" / "policy.safetensors"))
    b = load_file(str(run / "policy.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k].view(np.uint64), b[k].view(np.uint64)), k
    rows = (run / "history.csv").read_text().splitlines()[1:]
    epochs = [int(r.split(",")[0]) for r in rows]
    assert epochs == list(range(1, 121))  # each epoch once, in order
    whole_rows = (tmp_path / "whole" / "history.csv").read_text().splitlines()[1:]
    loss = [r.split(",")[1] for r in rows]
    assert loss == [r.split(",")[1] for r in whole_rows]


def test_a_damaged_checkpoint_is_named_and_the_previous_one_used(tmp_path):
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    data = tmp_path / "d.h5"
    save_demos(data, synthetic_set(robot, n_train=2, n_test=1, steps=(10,)), robot)
    run = tmp_path / "r"
    first = subprocess.run(
        [
            sys.executable,
            "-m",
            "ngf_rt.cli",
            "train",
            "--data",
            str(data),
            "--policy",
            "nn",
            "--epochs",
            "4",
            "--checkpoint-every",
            "2",
            "--eval-every",
            "0",
            "-o",
            str(run),
        ],
        capture_output=True,
        text=True,
    )
    assert first.returncode == 0, first.stderr
    last = run / "checkpoints" / "epoch_00004.pt"
    last.write_bytes(last.read_bytes()[:100])  # truncated
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "ngf_rt.cli",
            "train",
            "--data",
            str(data),
            "--policy",
            "nn",
            "--epochs",
            "6",
            "--eval-every",
            "0",
            "--resume",
            str(run / "checkpoints"),
            "-o",
            str(run),
        ],
        capture_output=True,
        text=True,
    )
    assert res.returncode == 0, res.stderr
    assert "epoch_00004.pt is damaged" in res.stderr
    ckpt = torch.load(str(run / "checkpoints" / "epoch_00006.pt"), weights_only=True)
    assert ckpt["epoch"] == 6
