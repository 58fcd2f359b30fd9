"""Training (issue 5): the multi-step loss, BPTT training, export parity, Delta, resume, refusals.

Everything runs on tiny synthetic demonstration sets (smooth minimum-jerk motions whose
amplitude depends linearly on the features), small networks and short horizons, so the whole
file takes well under a minute; the expert generator is not needed.
"""

from __future__ import annotations

import copy
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import ngf_rt
from conftest import claimed_by_a_live_process
from ngf_rt.demos import Demo, DemoSet, save_demos
from ngf_rt.train import NNPolicy, TorchKinematics
from ngf_rt.train.data import TrainingDataError, make_batch
from ngf_rt.train.metrics import delta_from_rollouts, evaluate, fk_positions
from ngf_rt.train.rollouts import rollout_demos, unflatten
from ngf_rt.train.trainer import FK, LAMBDA, TrainConfig, Trainer, load_trained

DT = 1.0 / 60.0
FRAMES = list(ngf_rt.KUKA_ALLEGRO_FRAMES)
SMALL = {
    "ngf": (32, 16),
    "rmp": (32, 16),
    "nn": (32, 16),
    "lstm": {"hidden": 16, "head": (16,)},
    "ndp": (32, 16),
}


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Small tensors: one thread is faster, and immune to a busy machine's oversubscription."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def synthetic_set(robot, n_train=4, n_test=2, steps=(20,), seed=0, amp=0.3) -> DemoSet:
    """Minimum-jerk motions from a home pose, amplitude a linear function of the features."""
    rng = np.random.default_rng(seed)
    lim = robot.position_limits
    home = 0.5 * (lim[:, 0] + lim[:, 1])
    half = 0.5 * (lim[:, 1] - lim[:, 0])
    w = rng.normal(size=(robot.dof, 14)) / np.sqrt(14)
    demos = []
    for i in range(n_train + n_test):
        p = rng.uniform(-1.0, 1.0, 14)
        a = np.clip(amp * (w @ p), -0.4 * half, 0.4 * half)
        t_i = steps[i % len(steps)]
        s = np.linspace(0.0, 1.0, t_i + 1)
        q = home + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, a)
        split = "train" if i < n_train else "test"
        pose = np.array([0.5, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0])
        demos.append(Demo(f"demo_{i:03d}", q, p, pose, split, i))
    names = [f"f{i}" for i in range(14)]
    return DemoSet("synthetic", DT, list(robot.joint_names), names, robot.urdf_sha256, demos)


def config(kind, **kw) -> TrainConfig:
    return TrainConfig(policy=kind, hidden=SMALL[kind], **kw)


def rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


# -- building blocks: the loss's fk ------------------------------------------------------------


def test_fk_is_the_runtime_kinematics_and_differentiable(robot):
    """The torch engine's fk comes from the Rust kinematics; its gradient is the point
    Jacobians' (checked against autograd through the torch reference kinematics)."""
    fk = FK(robot, FRAMES)
    rng = np.random.default_rng(1)
    lim = np.clip(robot.position_limits, -3, 3)
    qs = rng.uniform(lim[:, 0], lim[:, 1], size=(8, robot.dof))
    q = torch.from_numpy(qs).requires_grad_(True)
    got = fk(q)
    for row, qi in zip(got.detach().numpy(), qs):
        ref = np.concatenate([robot.frame_pose(qi, f)[:3, 3] for f in FRAMES])
        assert np.abs(row - ref).max() <= 1e-12
    w = torch.from_numpy(rng.normal(size=got.shape))
    (g_rust,) = torch.autograd.grad((got * w).sum(), q)
    q2 = torch.from_numpy(qs).requires_grad_(True)
    x, _, _ = TorchKinematics(robot, FRAMES).with_jacobians(q2, torch.zeros_like(q2))
    (g_ref,) = torch.autograd.grad((x.reshape(8, -1) * w).sum(), q2)
    assert rel(g_rust, g_ref) <= 1e-10
    assert fk(torch.from_numpy(qs).float()).dtype == torch.float32
    with pytest.raises(ValueError, match="unknown frames"):
        FK(robot, ["palm", "nose"])


# -- the loss and Delta against hand-computed values -------------------------------------------


def constant_acceleration_policy(robot, accel):
    """An NN policy whose output is exactly `accel` (all weights zero, last bias = accel)."""
    pol = NNPolicy(robot, 14, hidden=(4,), seed=0)
    with torch.no_grad():
        for layer in pol.accel.layers:
            layer.weight.zero_()
            layer.bias.zero_()
        pol.accel.layers[-1].bias.copy_(torch.as_tensor(accel))
    return pol


def test_loss_and_delta_match_hand_computation(robot, tmp_path):
    """Two demos of unequal length (T = 2 and 3) under qdd = c: closed-form rollouts."""
    ds = synthetic_set(robot, n_train=2, n_test=0, steps=(3, 2), amp=0.5)
    rng = np.random.default_rng(3)
    c = rng.normal(scale=2.0, size=robot.dof)
    pol = constant_acceleration_policy(robot, c)
    tr = Trainer(config("nn", init_scale=1.0), robot, ds)
    tr.policy = pol
    loss, delta = tr.evaluate_loss()

    sq_q = sq_fk = 0.0
    total = 0
    expected_rollouts = []
    for d in ds.train:
        qh = d.q
        q0, qd0 = qh[0], (qh[1] - qh[0]) / DT
        t = np.arange(qh.shape[0])[:, None]
        q = q0 + qd0 * t * DT + c * DT**2 * t * (t - 1) / 2  # Euler with constant qdd
        expected_rollouts.append(q)
        fk_h = np.stack([robot.frames(x, FRAMES)["pose"][:, :3, 3].ravel() for x in qh])
        fk_r = np.stack([robot.frames(x, FRAMES)["pose"][:, :3, 3].ravel() for x in q])
        sq_q += ((q - qh) ** 2).sum()
        sq_fk += ((fk_r - fk_h) ** 2).sum()
        total += qh.shape[0] - 1
    hand_loss = (LAMBDA * sq_q + sq_fk) / (2 * total)
    hand_delta = np.sqrt(sq_fk / total)
    assert total == 5
    assert abs(loss.item() - hand_loss) <= 1e-12 * hand_loss
    assert abs(delta.item() - hand_delta) <= 1e-12 * hand_delta
    # the same Delta from the exported policy, rolled out by the Rust runtime
    ev = evaluate(pol, ds.train, dt=DT, robot=robot)
    assert ev.source == "rust runtime"
    assert abs(ev.delta - hand_delta) <= 1e-10 * hand_delta
    for got, want in zip(ev.rollouts, expected_rollouts):
        assert rel(got, want) <= 1e-12
    # and with a zero initial velocity, from the torch rollouts
    zero = rollout_demos(pol, ds.train, DT, initial="zero")
    for got, d in zip(zero, ds.train):
        t = np.arange(d.q.shape[0])[:, None]
        assert rel(got, d.q[0] + c * DT**2 * t * (t - 1) / 2) <= 1e-12


def test_batch_masks_unequal_lengths(robot):
    ds = synthetic_set(robot, n_train=3, n_test=0, steps=(4, 7, 2))
    batch = make_batch(ds.train, DT)
    assert batch.steps == [7, 4, 2] and batch.order == [1, 0, 2]
    assert batch.active == [3, 3, 3, 2, 2, 1, 1, 1]
    assert batch.total_steps == 13 and batch.targets().shape == (13, robot.dof)
    flat = batch.targets()
    back = unflatten(flat, batch)
    for got, d in zip(back, ds.train):
        np.testing.assert_array_equal(got, d.q)


# -- training ------------------------------------------------------------------------------------


def test_ngf_training_reduces_loss_and_training_delta(robot):
    """Training fits the training set: the loss and the training Delta (the exported policy
    rolled out by the Rust runtime) fall by far. Measured over seeds 0-3 of this set: loss
    0.014-0.12x, training Delta 0.07-0.12x. The test Delta is not asserted to fall: on this
    set a few demonstrations do not determine the map from 14 features to the motion (over
    the same seeds it moved 0.25-1.17x, and seed 0's 0.62-0.68x hung on the direction the
    hand PCA picks among zero-variance ones: 4 demonstrations span 4 of its 5); the
    generalisation claim is the study's, on the real tasks."""
    ds = synthetic_set(robot, n_train=4, n_test=2, steps=(20, 24))
    tr = Trainer(config("ngf", lr=1e-2, epochs=40), robot, ds)
    untrained = copy.deepcopy(tr.policy)
    logs = tr.run()
    assert logs[-1].loss < 0.2 * logs[0].loss, [round(g.loss, 5) for g in logs[::5]]
    before = evaluate(untrained, ds.train, dt=DT, robot=robot)
    after = evaluate(tr.policy, ds.train, dt=DT, robot=robot)
    assert before.source == after.source == "rust runtime"
    assert after.delta < 0.3 * before.delta, (before.delta, after.delta)
    test = evaluate(tr.policy, ds.test, dt=DT, robot=robot)
    assert test.source == "rust runtime" and np.isfinite(test.delta) and test.delta > 0


def test_float32_is_for_the_torch_only_kinds(robot):
    """ngf / rmp / nn train in float64 (the rust engine); lstm / ndp may train in float32."""
    with pytest.raises(ValueError, match="float64"):
        config("ngf", dtype="float32")
    ds = synthetic_set(robot, n_train=2, n_test=1, steps=(8,))
    tr = Trainer(config("lstm", dtype="float32", epochs=2), robot, ds)
    tr.run()
    assert next(tr.policy.parameters()).dtype == torch.float32
    assert np.isfinite(tr.history[-1].loss)


@pytest.mark.parametrize("kind", ["lstm", "ndp", "rmp"])
def test_other_policies_train(robot, kind):
    # six demonstrations: with three (rank 3) two of the five hand PCA directions are ones of
    # zero variance, whichever the fit picks, and rmp's loss ratio moved 0.09-0.65x over seeds
    # 0-3; with six it is 0.13-0.46x
    ds = synthetic_set(robot, n_train=6, n_test=1, steps=(15,))
    tr = Trainer(config(kind, lr=1e-2, epochs=15), robot, ds)
    logs = tr.run()
    assert logs[-1].loss < 0.6 * logs[0].loss, [round(g.loss, 5) for g in logs]


@pytest.mark.parametrize("kind", ["ngf", "rmp", "nn"])
def test_exported_policy_reproduces_torch_rollout(robot, tmp_path, kind):
    ds = synthetic_set(robot, n_train=3, n_test=1, steps=(30, 25))
    tr = Trainer(config(kind, lr=1e-2, epochs=3), robot, ds)
    tr.run()
    path = tr.export(tmp_path / "policy.safetensors")
    rt = ngf_rt.Policy.load(str(path), urdf=robot)
    assert rt.kind == kind and rt.metadata["training"]["epochs_done"] == 3
    torch_ref = rollout_demos(tr.policy, ds.demos, DT)
    for d, b in zip(ds.demos, torch_ref):
        q0, qd0 = d.q[0], (d.q[1] - d.q[0]) / DT
        rq, _ = rt.rollout(q0, qd0, d.features, d.q.shape[0] - 1)
        assert np.abs(rq - d.q[0]).max() > 1e-3  # it moved
        assert rel(rq, b) <= 1e-8
    # Delta from the runtime's rollouts equals the trainer's torch value
    with torch.no_grad():
        _, delta_torch = tr.evaluate_loss()
    ev = evaluate(path, tr.demos, dt=DT, robot=robot)
    assert ev.source == "rust runtime"
    assert abs(ev.delta - delta_torch.item()) <= 1e-8 * ev.delta


@pytest.mark.parametrize("kind", ["lstm", "ndp"])
def test_torch_only_policies_save_and_load(robot, tmp_path, kind):
    ds = synthetic_set(robot, n_train=2, n_test=1, steps=(12,))
    tr = Trainer(config(kind, epochs=2), robot, ds)
    tr.run()
    path = tr.export(tmp_path / "policy.pt")
    model, info = load_trained(path, robot)
    assert info["kind"] == kind and info["dt"] == DT
    for a, b in zip(rollout_demos(model, ds.demos, DT), rollout_demos(tr.policy, ds.demos, DT)):
        np.testing.assert_array_equal(a, b)
    ev = evaluate(path, ds.test, dt=DT, robot=robot)
    assert ev.source == "torch" and np.isfinite(ev.delta)


def test_resume_equals_uninterrupted(robot, tmp_path):
    ds = synthetic_set(robot, n_train=3, n_test=0, steps=(12, 10))
    straight = Trainer(config("ngf", epochs=4, lr=1e-2), robot, ds)
    straight.run()
    first = Trainer(config("ngf", epochs=4, lr=1e-2), robot, ds)
    first.run(2, checkpoint_dir=tmp_path, checkpoint_every=2)
    ckpt = tmp_path / "epoch_00002.pt"
    assert ckpt.exists()
    resumed = Trainer.resume(ckpt, robot, ds)
    assert resumed.epoch == 2
    resumed.run()
    assert [h.loss for h in resumed.history] == [h.loss for h in straight.history]
    for (name, a), (_, b) in zip(
        resumed.policy.state_dict().items(), straight.policy.state_dict().items()
    ):
        assert torch.equal(a, b), name


def _failing_at(trainer: Trainer, calls: set[int]) -> None:
    """Make the trainer's loss evaluations number `calls` (1-based) raise as a diverged
    rollout does."""
    real = trainer.evaluate_loss
    count = {"n": 0}

    def evaluate_loss():
        count["n"] += 1
        if count["n"] in calls:
            raise FloatingPointError("demonstration 0, step 3: the acceleration is not finite")
        return real()

    trainer.evaluate_loss = evaluate_loss  # type: ignore[method-assign]


def test_diverged_rollouts_rewind_one_epoch_with_half_the_learning_rate(robot):
    ds = synthetic_set(robot, n_train=3, n_test=0, steps=(12, 10))
    hit = Trainer(config("ngf", epochs=5, lr=1e-2), robot, ds)
    _failing_at(hit, {4})  # epoch 4's rollouts diverge
    hit.run()
    assert hit.epoch == 5 and [h.epoch for h in hit.history] == [1, 2, 3, 4, 5]
    assert hit.lr_backoffs == [4]
    assert hit.optimizer.param_groups[0]["lr"] == 5e-3
    assert hit.training_metadata()["lr_backoffs"] == [4]
    # the same as two epochs at 1e-2 and three at 5e-3: epoch 3's update was redone
    ref = Trainer(config("ngf", epochs=5, lr=1e-2), robot, ds)
    ref.run(2)
    for group in ref.optimizer.param_groups:
        group["lr"] = 5e-3
    ref.run()
    assert [h.loss for h in hit.history] == [h.loss for h in ref.history]
    for (name, a), (_, b) in zip(hit.policy.state_dict().items(), ref.policy.state_dict().items()):
        assert torch.equal(a, b), name
    # a run that never diverges is untouched: no backoffs, the configured learning rate
    assert ref.lr_backoffs == []


def test_divergence_with_nothing_to_rewind_or_too_often_fails_with_the_reason(robot, monkeypatch):
    import ngf_rt.train.trainer as trainer_module

    ds = synthetic_set(robot, n_train=2, n_test=0, steps=(10,))
    first = Trainer(config("ngf", epochs=3, lr=1e-2), robot, ds)
    _failing_at(first, {1})
    with pytest.raises(FloatingPointError, match="epoch 1: .*not finite.*smaller learning rate"):
        first.run()
    assert first.lr_backoffs == [] and first.epoch == 0
    monkeypatch.setattr(trainer_module, "LR_BACKOFFS", 1)
    often = Trainer(config("ngf", epochs=6, lr=1e-2), robot, ds)
    _failing_at(often, {3, 5})  # the second divergence is one too many
    with pytest.raises(
        FloatingPointError, match="halving the learning rate 1 times.*--accel-weight 1e-3"
    ):
        often.run()
    assert often.lr_backoffs == [3]


def test_a_checkpoint_keeps_the_backoffs(robot, tmp_path):
    ds = synthetic_set(robot, n_train=2, n_test=0, steps=(10,))
    tr = Trainer(config("ngf", epochs=4, lr=1e-2), robot, ds)
    _failing_at(tr, {3})
    tr.run(checkpoint_dir=tmp_path, checkpoint_every=4)
    resumed = Trainer.resume(tmp_path / "epoch_00004.pt", robot, ds)
    assert resumed.lr_backoffs == [3]
    assert resumed.optimizer.param_groups[0]["lr"] == 5e-3


def test_a_study_counts_a_run_that_backed_off_and_leaves_out_a_failed_one():
    from ngf_rt.train.study import StudyRow, ok_status, succeeded, summarise

    assert ok_status([]) == "ok" and succeeded("ok")
    status = ok_status([726, 1010])
    assert status.startswith("ok;") and "726, 1010" in status and succeeded(status)
    assert not succeeded("failed at epoch 726: the rollouts diverged")

    def row(seed: int, test: float, status: str) -> StudyRow:
        return StudyRow("ngf", 6, seed, 10, 1e-3, test, test, 0.0, 1.0, "", "", status)

    rows = [row(0, 0.1, "ok"), row(1, 0.2, ok_status([5])), row(2, float("nan"), "failed: x")]
    (cell,) = summarise(rows, ["ngf"], [6], 10)
    assert cell["seeds"] == 2 and cell["failed"] == 1
    assert abs(cell["test_delta_mean"] - 0.15) < 1e-12


# -- refusals -------------------------------------------------------------------------------------


def test_bad_training_input_is_refused(robot):
    def edit(change):
        ds = synthetic_set(robot, n_train=2, n_test=1, steps=(8,))
        change(ds)
        return ds

    cases = [
        (lambda ds: setattr(ds, "demos", [d for d in ds.demos if d.split == "test"]), "empty"),
        (
            lambda ds: setattr(ds, "joint_names", ds.joint_names[1:] + ds.joint_names[:1]),
            "joint_names do not match",
        ),
        (lambda ds: setattr(ds, "joint_names", ds.joint_names[:-1] + ["nope"]), "unknown"),
        (lambda ds: setattr(ds.demos[1], "features", ds.demos[1].features[:13]), "14 values"),
        (lambda ds: ds.demos[0].q.__setitem__((3, 2), np.nan), "not finite"),
        (lambda ds: ds.demos[1].features.__setitem__(0, np.inf), "not finite"),
        (lambda ds: setattr(ds.demos[0], "q", ds.demos[0].q[:1]), "T >= 1"),
    ]
    for change, message in cases:
        with pytest.raises(TrainingDataError, match=message):
            Trainer(config("ngf"), robot, edit(change))
    with pytest.raises(ValueError, match="unknown policy kind"):
        TrainConfig(policy="eef-gf")
    with pytest.raises(TrainingDataError, match="asked for"):
        Trainer(config("ngf", demos=5), robot, synthetic_set(robot, n_train=2))


# -- the commands -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def demo_file(robot, tmp_path_factory) -> Path:
    ds = synthetic_set(robot, n_train=3, n_test=2, steps=(10, 12))
    path = tmp_path_factory.mktemp("demos") / "synthetic.h5"
    save_demos(path, ds, robot)
    return path


def cli():
    import click

    from ngf_rt.train.commands import register

    @click.group()
    def main() -> None:
        pass

    register(main)
    return main


def test_train_and_eval_commands(demo_file, tmp_path):
    out = tmp_path / "run"
    args = [
        "train",
        "--data",
        str(demo_file),
        "--policy",
        "ngf",
        "--epochs",
        "4",
        "--eval-every",
        "2",
        "--checkpoint-every",
        "2",
        "-o",
        str(out),
    ]
    res = CliRunner().invoke(cli(), args)
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert (out / "policy.safetensors").exists() and (out / "train.log").exists()
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [
        "epoch_00002.pt",
        "epoch_00004.pt",
    ]
    hist = (out / "history.csv").read_text().splitlines()
    assert len(hist) == 5 and hist[0].startswith("epoch,loss")
    # resume to 6 epochs from the folder's latest checkpoint
    res = CliRunner().invoke(
        cli(), args[:5] + ["--epochs", "6", "--resume", str(out / "checkpoints"), "-o", str(out)]
    )
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert (out / "checkpoints" / "epoch_00006.pt").exists()
    res = CliRunner().invoke(
        cli(), ["eval", str(out / "policy.safetensors"), "--data", str(demo_file), "--json"]
    )
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert '"source": "rust runtime"' in res.output
    assert (out / "eval_test.png").stat().st_size > 1000


def test_curves_command(tmp_path):
    run = tmp_path / "run_a"
    run.mkdir()
    (run / "history.csv").write_text(
        "epoch,loss,train_delta,test_delta,grad_norm,seconds\n"
        "1,0.5,0.4,,1.0,0.1\n2,0.25,0.3,0.35,1.0,0.1\n3,0.125,0.2,,1.0,0.1\n"
    )
    out = tmp_path / "curves.png"
    res = CliRunner().invoke(cli(), ["curves", str(run), "-o", str(out)])
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert "3 epochs" in res.output and "test Delta 350.00 mm at epoch 2" in res.output
    assert out.stat().st_size > 10_000
    (tmp_path / "empty").mkdir()
    res = CliRunner().invoke(cli(), ["curves", str(tmp_path / "empty")])
    assert res.exit_code != 0 and "history.csv not found" in res.output


def test_study_command(demo_file, tmp_path):
    out = tmp_path / "study"
    args = [
        "study",
        "--data",
        str(demo_file),
        "--demos",
        "1",
        "3",
        "--seeds",
        "2",
        "--policies",
        "ngf",
        "nn",
        "ndp",
        "--epochs",
        "2",
        "-o",
        str(out),
    ]
    res = CliRunner().invoke(cli(), args)
    assert res.exit_code == 0, res.output + repr(res.exception)
    rows = (out / "results.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 2 * 2
    md = (out / "summary.md").read_text()
    assert "| ngf |" in md and "N = 3" in md and "Lowest mean test Delta" in md
    assert "| *reference: nearest demo* |" in md and "| *reference: stand still* |" in md
    # the paper's claim, tested per N over the seeds: ngf against nn and ndp, with the p-value
    # of the rows' own test Delta
    from ngf_rt.train.compare import permutation_p_value
    from ngf_rt.train.study import _read_rows

    got = _read_rows(out / "results.csv")
    delta = {p: [r.test_delta for r in got if (r.policy, r.demos) == (p, 3)] for p in ("ngf", "nn")}
    p = permutation_p_value(delta["ngf"], delta["nn"])
    diff = 1e3 * (np.mean(delta["nn"]) - np.mean(delta["ngf"]))
    assert "NGF against each other policy" in md and "The claim (NGF lowest" in md
    nn_line = next(line for line in md.splitlines() if line.startswith("| nn |") and "(p=" in line)
    assert f"{diff:+.1f}" in nn_line.split("|")[3] and f"(p={p:.2f})" in nn_line.split("|")[3]
    assert "- N = 1: NGF" in md and "- N = 3: NGF" in md
    assert (out / "delta_vs_demos.png").stat().st_size > 1000
    # a second call finds every run done and only rewrites the summary
    res = CliRunner().invoke(cli(), args)
    assert res.exit_code == 0 and len((out / "results.csv").read_text().splitlines()) == 13


def test_commands_import_without_torch():
    code = textwrap.dedent(
        """
        import sys
        sys.modules["torch"] = None  # any import of torch now fails
        import ngf_rt.train.commands as c
        assert {"train", "eval", "study"} <= {cmd.name for cmd in
            (c.train_command, c.eval_command, c.study_command)}
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_delta_formula(robot):
    """Delta of eq. (12) on a rollout shifted by a known joint offset, checked by hand."""
    ds = synthetic_set(robot, n_train=2, n_test=0, steps=(5, 3))
    qs = [d.q for d in ds.train]
    shifted = [q.copy() for q in qs]
    for s in shifted:
        s[1:, 0] += 0.01
    delta, per = delta_from_rollouts(robot, shifted, qs)
    num = sum(
        ((fk_positions(robot, s) - fk_positions(robot, q)) ** 2).sum() for s, q in zip(shifted, qs)
    )
    assert abs(delta - np.sqrt(num / 8)) <= 1e-14 and len(per) == 2


def test_quickstart_runs_the_main_job_end_to_end(tmp_path):
    """`ngf quickstart` (README command 1), shrunk: every stage runs and prints its figure."""
    import re

    from ngf_rt.cli import main

    out = tmp_path / "qs"
    res = CliRunner().invoke(
        main, ["quickstart", "--demos", "2", "--test", "1", "--epochs", "2", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output + repr(res.exception)
    for name in ("pick.h5", "untrained.safetensors", "policy.safetensors"):
        assert (out / name).exists(), name
    rows = re.findall(r"(untrained|trained)\s+train\s+([\d.]+)\s+test\s+([\d.]+)", res.output)
    assert [r[0] for r in rows] == ["untrained", "trained"]
    assert all(0 < float(v) < 5000 for r in rows for v in r[1:])  # finite Delta, in mm
    lat = re.search(r"policy step median ([\d.]+) us", res.output)
    assert lat and float(lat.group(1)) > 0
    # the exported file is what the runtime loads
    ngf_rt.Policy.load(out / "policy.safetensors")


def test_study_processes_can_share_a_folder(tmp_path, monkeypatch):
    """A run that another study process finished meanwhile is skipped; duplicates count once."""
    from ngf_rt.train import study

    def row(policy: str, seed: int, delta: float) -> study.StudyRow:
        return study.StudyRow(policy, 10, seed, 5, 1e-3, delta, delta, 0.1, 1.0, "x", "torch")

    ran = []

    def fake_run_one(spec):
        ran.append((spec.policy, spec.seed))
        if spec.seed == 0:  # meanwhile, "another process" finishes seed 1 and repeats seed 0
            study._append_row(tmp_path / "results.csv", row(spec.policy, 1, 0.2))
            study._append_row(tmp_path / "results.csv", row(spec.policy, 0, 0.9))
        return row(spec.policy, spec.seed, 0.1)

    monkeypatch.setattr(study, "run_one", fake_run_one)
    rows = study.run_study(
        data="unused.h5", task="pick", policies=["ngf"], sizes=[10], seeds=2, epochs=5,
        lr=1e-3, out=tmp_path,
    )  # fmt: skip
    assert ran == [("ngf", 0)]
    assert sorted((r.seed, r.test_delta) for r in rows) == [(0, 0.9), (1, 0.2)]  # first row wins


@pytest.mark.parametrize(
    ("name", "value", "recorded", "default"),
    [
        ("integrator", "semi_implicit_euler", "semi_implicit_euler", "explicit_euler"),
        ("accel_weight", 1e-4, "0.0001", "0.0"),
    ],
)
def test_a_study_folder_holds_one_value_of_each_unrecorded_setting(
    tmp_path, name, value, recorded, default
):
    """Rows name neither the integrator nor the acceleration penalty, so a folder holds one
    value of each: a non-default one is recorded in `NAME.txt` and handed to every run; a
    study asking for another value (or the default) is refused there, and a folder of
    default rows refuses a non-default one."""
    from ngf_rt.train import study

    seen = []

    def fake(spec):
        seen.append(getattr(spec, name))
        return study.StudyRow(spec.policy, 10, spec.seed, 5, 1e-3, 0.1, 0.1, 0.1, 1.0, "x", "t")

    args = dict(data="u.h5", task="pick", policies=["ngf"], sizes=[10], epochs=5, lr=1e-3)
    setting = {name: value}
    marked = tmp_path / "marked"
    study.run_study(**args, seeds=1, out=marked, runner=fake, **setting)
    assert seen == [value]
    assert (marked / f"{name}.txt").read_text().strip() == recorded
    with pytest.raises(ValueError, match=f"holds a study with {name} '{recorded}'"):
        study.run_study(**args, seeds=2, out=marked, runner=fake)
    study.run_study(**args, seeds=2, out=marked, runner=fake, **setting)
    assert seen == [value, value]  # resumed: seed 1 only
    plain = tmp_path / "plain"
    study.run_study(**args, seeds=1, out=plain, runner=fake)
    assert not (plain / f"{name}.txt").exists()
    with pytest.raises(ValueError, match=f"holds a study with {name} '{default}'"):
        study.run_study(**args, seeds=1, out=plain, runner=fake, **setting)


def test_reference_deltas(robot):
    from ngf_rt.train.metrics import delta_from_rollouts, reference_deltas

    ds = synthetic_set(robot, n_train=3, n_test=1, steps=(12, 9, 15))
    train, test = ds.train, ds.test
    # a test demonstration that is a training one: nearest demo replays it exactly
    refs = reference_deltas(robot, train, [train[1]])
    assert refs["nearest demo"] == 0.0
    still = delta_from_rollouts(robot, [np.repeat(train[1].q[:1], 10, 0)], [train[1].q])[0]
    assert refs["stand still"] == pytest.approx(still, rel=1e-12) and still > 0
    # mean demo: the mean displacement, each demo held at its last state, from q_0
    refs = reference_deltas(robot, train, test)
    t = test[0].q
    disp = []
    for d in train:
        x = d.q - d.q[0]
        disp.append(np.vstack([x, np.repeat(x[-1:], 16 - len(x), 0)]))
    mean = t[0] + np.mean(disp, axis=0)[: len(t)]
    assert refs["mean demo"] == pytest.approx(delta_from_rollouts(robot, [mean], [t])[0], rel=1e-12)
    with pytest.raises(ValueError, match="needs training and test"):
        reference_deltas(robot, [], test)


def test_cli_options_are_the_config_fields() -> None:
    """`ngf train` and `ngf study` options named like a TrainConfig field have the field's
    default and help text: a default stated twice would show here."""
    import dataclasses

    from ngf_rt.train.commands import study_command, train_command
    from ngf_rt.train.config import TrainConfig

    fields = {f.name: f for f in dataclasses.fields(TrainConfig)}
    checked = set()
    for cmd in (train_command, study_command):
        for opt in cmd.params:
            f = fields.get(opt.name)
            if f is None or "help" not in f.metadata:
                continue
            want = f.default if f.default is not dataclasses.MISSING else None
            assert opt.default == want, (cmd.name, opt.name, opt.default, want)
            assert opt.help == f.metadata["help"], (cmd.name, opt.name)
            checked.add((cmd.name, opt.name))
    assert {n for c, n in checked if c == "train"} == {
        "policy",
        "demos",
        "epochs",
        "seed",
        "lr",
        "dtype",
        "initial_velocity",
        "integrator",
        "accel_weight",
        "engine",
    }
    assert {n for c, n in checked if c == "study"} >= {
        "epochs",
        "lr",
        "dtype",
        "engine",
        "integrator",
        "accel_weight",
    }


def test_a_rewind_right_after_a_resume_equals_the_uninterrupted_run(robot, tmp_path):
    """The checkpoint keeps what a rewind restores: a run resumed at epoch 2 whose epoch 3
    diverges rewinds as the uninterrupted run does (without it, it could not rewind)."""
    ds = synthetic_set(robot, n_train=3, n_test=0, steps=(12, 10))
    straight = Trainer(config("ngf", epochs=5, lr=1e-2), robot, ds)
    _failing_at(straight, {3})
    straight.run()
    first = Trainer(config("ngf", epochs=5, lr=1e-2), robot, ds)
    first.run(2, checkpoint_dir=tmp_path, checkpoint_every=2)
    resumed = Trainer.resume(tmp_path / "epoch_00002.pt", robot, ds)
    _failing_at(resumed, {1})  # its first evaluation is epoch 3's
    resumed.run()
    assert resumed.lr_backoffs == straight.lr_backoffs == [3]
    assert [h.loss for h in resumed.history] == [h.loss for h in straight.history]
    for (name, a), (_, b) in zip(
        resumed.policy.state_dict().items(), straight.policy.state_dict().items()
    ):
        assert torch.equal(a, b), name


def test_study_status_says_where_each_run_stands(demo_file, tmp_path):
    """`ngf study --status`: done (a row), running (a live claim), interrupted (a checkpoint
    and no live claim) and to do, without running anything."""
    from ngf_rt.train import study

    out = tmp_path / "s"
    study._append_row(
        out / "results.csv",
        study.StudyRow("nn", 3, 0, 2, 1e-3, 0.1, 0.1, 0.0, 1.0, "", "fake"),
    )
    ckpt = out / "runs" / "nn_n003_s1" / study.RUN_CHECKPOINT
    ckpt.parent.mkdir(parents=True)
    torch.save({"epoch": 1}, ckpt)
    with claimed_by_a_live_process(out / "runs" / "nn_n003_s2") as holder:
        runs = study.study_status(out, policies=["nn"], sizes=[3], seeds=4, epochs=2)
        assert [(r.seed, r.state, r.epoch) for r in runs] == [
            (0, "done", None),
            (1, "interrupted", 1),
            (2, "running", None),
            (3, "to do", None),
        ]
        assert runs[2].holder == holder
        # the cost so far and to come: the row's 1 s; half a run (a checkpoint at epoch 1 of
        # 2) and two whole ones at the cell's mean
        est = study.estimate_left(out, runs, epochs=2)
        assert (est.done_seconds, est.left_seconds, est.unestimated) == (1.0, 2.5, 0)
        assert study.estimate_left(out, runs, epochs=3).unestimated == 3  # no 3-epoch row
        # only the planned runs' rows count as done
        assert study.estimate_left(out, runs[1:], epochs=2).done_seconds == 0.0
        args = ["study", "--data", str(demo_file), "--demos", "3", "--seeds", "4",
                "--policies", "nn", "--epochs", "2", "-o", str(out), "--status"]  # fmt: skip
        res = CliRunner().invoke(cli(), args)
        assert res.exit_code == 0, res.output + repr(res.exception)
        assert "4 runs of 2 epochs: 1 done, 1 running, 1 interrupted, 1 to do" in res.output
        assert "seed 1: interrupted, checkpoint at epoch 1" in res.output
        assert "CPU-hours: 0.00 done (the rows' seconds), about 0.00 to do" in res.output
    assert len((out / "results.csv").read_text().splitlines()) == 2  # nothing was run
    runs = study.study_status(out, policies=["nn"], sizes=[3], seeds=4, epochs=2)
    assert runs[2].state == "to do"  # its claim's process is gone
