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
from conftest import claimed_by_a_live_process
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


def _small_set(tmp_path: Path) -> Path:
    """Three training demonstrations and one test one, in a file."""
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    data = tmp_path / "d.h5"
    save_demos(data, synthetic_set(robot, n_train=3, n_test=1, steps=(20, 15)), robot)
    return data


def _kill_after(proc: subprocess.Popen, checkpoint: Path) -> None:
    """SIGKILL `proc` soon after `checkpoint` appears: maybe mid-epoch, maybe mid-checkpoint."""
    deadline = time.time() + 300
    while not checkpoint.exists():
        assert proc.poll() is None, "finished before it could be killed"
        assert time.time() < deadline
        time.sleep(0.01)
    time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


def test_killed_and_resumed_training_equals_an_uninterrupted_run(tmp_path):
    data = _small_set(tmp_path)
    whole = _train(data, tmp_path / "whole")
    assert whole.wait(timeout=600) == 0, whole.stderr.read()

    run = tmp_path / "killed"
    _kill_after(_train(data, run), run / "checkpoints" / "epoch_00050.pt")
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


# -- readers that do not trust declared sizes --------------------------------------------------


def test_forged_hdf5_dataset_size_is_refused_before_reading(tmp_path):
    import h5py

    from ngf_rt.demos import load_demos

    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    path = tmp_path / "d.h5"
    save_demos(path, synthetic_set(robot, n_train=1, n_test=1, steps=(5,)), robot)
    with h5py.File(path, "a") as f:
        g = f["demos"]["demo_000"]
        del g["q"]
        # declares (2^28, 23) float64 = 46 GiB, stores nothing (HDF5 allocates lazily)
        g.create_dataset("q", shape=(2**28, 23), dtype="f8", chunks=(1024, 23))
    assert path.stat().st_size < 10**6
    with pytest.raises(ValueError, match=r"declares shape \(268435456, 23\).*damaged or forged"):
        load_demos(path, robot)


def test_forged_npz_header_is_refused(tmp_path):
    import io
    import zipfile

    from ngf_rt.demos.importers import import_npz

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": (2**28, 101, 23)}
    )
    path = tmp_path / "x.npz"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("q.npy", buf.getvalue() + b"\0" * 64)
    with pytest.raises(ValueError, match="declares shape .* damaged or forged"):
        import_npz(path, task="pick", dt=1 / 60)


def test_csv_index_refuses_device_files(tmp_path):
    from ngf_rt.demos.importers import import_csv
    from ngf_rt.demos.scenes import FEATURE_NAMES

    cols = ["name", "file"] + [f"object_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    cols += [f for f in FEATURE_NAMES if f not in cols]
    row = ["d0", "/dev/zero"] + ["0"] * (len(cols) - 2)
    (tmp_path / "index.csv").write_text(",".join(cols) + "\n" + ",".join(row) + "\n")
    with pytest.raises(ValueError, match="/dev/zero is not a regular file"):
        import_csv(tmp_path / "index.csv", task="pick", dt=1 / 60)


def test_checkpoint_asking_for_huge_networks_is_refused_before_building(tmp_path):
    from ngf_rt.train.trainer import TrainConfig, Trainer

    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    ds = synthetic_set(robot, n_train=2, n_test=1, steps=(6,))
    tr = Trainer(TrainConfig(policy="nn", hidden=(8,), epochs=1), robot, ds)
    tr.run()
    path = tr.save_checkpoint(tmp_path / "c.pt")
    ckpt = torch.load(str(path), weights_only=True)
    ckpt["config"]["hidden"] = [2**20, 2**20]  # ~1.1e12 parameters if built
    torch.save(ckpt, path)
    with pytest.raises(ValueError, match=r"hidden sizes \[1048576, 1048576\].*damaged or forged"):
        Trainer.resume(path, robot, ds)


def _study(data: Path, out: Path) -> subprocess.Popen:
    cmd = [
        sys.executable, "-m", "ngf_rt.cli", "study", "--data", str(data), "--demos", "3",
        "--seeds", "1", "--policies", "nn", "--epochs", "120", "--checkpoint-every", "10",
        "--threads", "1", "-o", str(out),
    ]  # fmt: skip
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _row(out: Path) -> dict[str, str]:
    import csv

    with (out / "results.csv").open(newline="") as fh:
        (row,) = list(csv.DictReader(fh))
    return row


def test_a_killed_study_resumes_its_run_from_the_checkpoint_to_the_same_row(tmp_path):
    data = _small_set(tmp_path)
    whole = _study(data, tmp_path / "whole")
    assert whole.wait(timeout=600) == 0, whole.stderr.read()

    out = tmp_path / "killed"
    run = out / "runs" / "nn_n003_s0"
    _kill_after(_study(data, out), run / "checkpoint.pt")
    assert not (out / "results.csv").exists()
    assert (run / "claim.txt").exists()  # the dead process's claim, taken over below
    resumed = _study(data, out)
    assert resumed.wait(timeout=600) == 0
    said = resumed.stderr.read()
    assert "nn N=3 seed 0 resumes from its checkpoint at epoch" in said, said

    a, b = _row(tmp_path / "whole"), _row(out)
    for k in ("seconds", "policy_file"):
        a.pop(k), b.pop(k)
    assert a == b  # test and training Delta, final loss, status: to the last digit written
    pa = load_file(str(tmp_path / "whole" / "runs" / "nn_n003_s0" / "policy.safetensors"))
    pb = load_file(str(run / "policy.safetensors"))
    for k in pa:
        assert np.array_equal(pa[k].view(np.uint64), pb[k].view(np.uint64)), k
    assert not (run / "checkpoint.pt").exists() and not (run / "claim.txt").exists()


def test_a_study_leaves_a_run_claimed_by_a_live_process_to_it(tmp_path):
    from ngf_rt.train import study

    def fake(spec: study.RunSpec) -> study.StudyRow:
        ran.append(spec.seed)
        return study.StudyRow("nn", 3, spec.seed, 2, 1e-3, 0.1, 0.1, 0.0, 1.0, "", "fake")

    args = dict(
        data="unused.h5", task="pick", policies=["nn"], sizes=[3], seeds=2, epochs=2, lr=1e-3,
        out=tmp_path, runner=fake,
    )  # fmt: skip
    with claimed_by_a_live_process(tmp_path / "runs" / "nn_n003_s1") as holder:
        said: list[str] = []
        ran: list[int] = []
        rows = study.run_study(**args, progress=said.append)
        assert ran == [0] and [r.seed for r in rows] == [0]
        assert any(f"seed 1 is running in another process ({holder})" in s for s in said), said
        assert not (tmp_path / "runs" / "nn_n003_s0" / "claim.txt").exists()  # released
    ran = []
    rows = study.run_study(**args)  # its holder is gone: the claim is stale, the run is ours
    assert ran == [1] and sorted(r.seed for r in rows) == [0, 1]
