"""The Rust training engine (issue 10): loss and exact gradient by BPTT through Algorithms 1
and 2, against torch autograd on the torch reference policies, against finite differences,
and as the trainer's default engine.

Small networks, a few short demonstrations of unequal lengths, weights drawn at full scale
(last layers not shrunk) so that metrics, geometries and damping are far from trivial.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import ngf_rt
from ngf_rt.demos import save_demos
from ngf_rt.train.export import save_policy
from ngf_rt.train.trainer import TrainConfig, Trainer
from test_training import synthetic_set

KINDS = ("ngf", "rmp", "nn", "ngf_energy")


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def demo_set(robot):
    return synthetic_set(robot, n_train=3, n_test=1, steps=(12, 7, 10), amp=0.5)


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def reference_trainer(kind, robot, demo_set, **kw) -> Trainer:
    """The torch reference: the readable policy modules, autograd."""
    cfg = TrainConfig(policy=kind, hidden=(16, 8), engine="torch", init_scale=1.0, seed=3, **kw)
    return Trainer(cfg, robot, demo_set)


def policy_file(trainer: Trainer, path: Path) -> Path:
    save_policy(
        trainer.policy,
        path,
        dt=trainer.dt,
        feature_names=trainer.feature_names,
        urdf_sha256=trainer.robot.urdf_sha256,
    )
    return path


def demo_arrays(trainer: Trainer):
    return [np.asarray(d.q) for d in trainer.demos], np.stack(
        [np.asarray(d.features) for d in trainer.demos]
    )


def assert_engine_equals_autograd(tr: Trainer, path: Path, initial: str) -> None:
    """The Rust engine's loss and gradient of `tr`'s policy equal torch autograd's."""
    kind = tr.config.policy
    loss_t, _ = tr.evaluate_loss()
    loss_t.backward()
    want = {n: p.grad.numpy().copy() for n, p in tr.policy.named_parameters()}
    qs, ps = demo_arrays(tr)
    loss, grads = ngf_rt.loss_and_gradient(policy_file(tr, path), qs, ps, initial_velocity=initial)
    assert loss == pytest.approx(loss_t.item(), rel=1e-12)
    assert set(grads) == set(want)  # every trainable tensor, nothing else
    for name, g in want.items():
        assert grads[name].shape == g.shape, name
        scale = np.abs(g).max()
        assert scale > 0, f"{name}: no gradient at all (the test would be vacuous)"
        err = np.abs(grads[name] - g).max() / scale
        assert err < 1e-9, f"{kind} {name}: relative error {err:.2e}"


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("initial", ["difference", "zero"])
def test_engine_equals_torch_autograd(kind, initial, robot, demo_set, tmp_path):
    tr = reference_trainer(kind, robot, demo_set, initial_velocity=initial)
    assert_engine_equals_autograd(tr, tmp_path / "p.safetensors", initial)
    qs, ps = demo_arrays(tr)
    if kind == "ngf":
        # the weights are far from trivial: large damping and metric off-diagonals
        terms = tr.policy.terms(qs[0][0], (qs[0][1] - qs[0][0]) / tr.dt, ps[0])
        m2 = terms["M2"].detach().numpy()
        assert np.abs(m2 - np.diag(np.diag(m2))).max() > 1e-2
        assert terms["b"].item() > 0.1


@pytest.mark.parametrize("kind", ["ngf_energy", "nn"])
def test_engine_equals_torch_autograd_semi_implicit_euler(kind, robot, demo_set, tmp_path):
    """`integrator="semi_implicit_euler"` (written to the file, read by the engine): the
    engine's loss and gradient are autograd's through the torch rollout of that integrator,
    and differ from the explicit Euler ones."""
    tr = reference_trainer(kind, robot, demo_set, integrator="semi_implicit_euler")
    assert tr.policy.integrator == "semi_implicit_euler"
    path = tmp_path / "p.safetensors"
    assert_engine_equals_autograd(tr, path, "difference")
    assert ngf_rt.Policy.load(path, robot).metadata["integrator"] == "semi_implicit_euler"
    qs, ps = demo_arrays(tr)
    semi = ngf_rt.loss_and_gradient(path, qs, ps)[0]
    tr.policy.integrator = "explicit_euler"
    explicit = ngf_rt.loss_and_gradient(policy_file(tr, tmp_path / "e.safetensors"), qs, ps)[0]
    assert "integrator" not in ngf_rt.Policy.load(tmp_path / "e.safetensors", robot).metadata
    assert abs(semi - explicit) > 1e-9 * explicit


@pytest.mark.parametrize(
    ("kind", "integrator"),
    [("ngf", "explicit_euler"), ("nn", "explicit_euler"), ("ngf_energy", "semi_implicit_euler")],
)
def test_acceleration_penalty_engine_equals_torch_autograd(kind, integrator, robot, demo_set):
    """`accel_weight` (the loss gains mu / (2 S) sum |qdd|^2): the Rust engine's loss and
    gradient equal autograd's through the torch rollout, and the penalty is not negligible."""
    import dataclasses

    torch_tr = reference_trainer(kind, robot, demo_set, integrator=integrator, accel_weight=1e-3)
    rust_tr = Trainer(dataclasses.replace(torch_tr.config, engine="rust"), robot, demo_set)
    plain_tr = Trainer(
        dataclasses.replace(torch_tr.config, engine="rust", accel_weight=0.0), robot, demo_set
    )
    grads = []
    losses = []
    for tr in (torch_tr, rust_tr, plain_tr):
        loss, _ = tr.evaluate_loss()
        loss.backward()
        losses.append(loss.item())
        grads.append({n: p.grad.numpy().copy() for n, p in tr.policy.named_parameters()})
    assert losses[1] == pytest.approx(losses[0], rel=1e-12)
    assert losses[1] > losses[2] * (1 + 1e-3), "the penalty adds (almost) nothing"
    moved = 0.0
    for name, g in grads[0].items():
        scale = np.abs(g).max()
        assert scale > 0, name
        err = np.abs(grads[1][name] - g).max() / scale
        assert err < 1e-9, f"{kind} {name}: relative error {err:.2e}"
        moved = max(moved, np.abs(grads[2][name] - g).max() / scale)
    assert moved > 1e-3, "the penalty does not change the gradient"


def test_acceleration_penalty_is_checked(tmp_path):
    with pytest.raises(ValueError, match="accel_weight must be"):
        TrainConfig(policy="ngf", accel_weight=-1.0)
    with pytest.raises(ValueError, match="accel_weight is for the acceleration policies"):
        TrainConfig(policy="lstm", accel_weight=1e-4)
    from ngf_rt.train.study import run_study

    with pytest.raises(ValueError, match="ndp"):
        run_study(
            data=tmp_path / "none.h5",
            task="pick",
            policies=["ngf", "ndp"],
            sizes=[1],
            seeds=1,
            epochs=1,
            lr=1e-3,
            out=tmp_path / "s",
            accel_weight=1e-4,
        )


def test_integrator_is_checked():
    with pytest.raises(ValueError, match="integrator must be"):
        TrainConfig(policy="ngf", integrator="rk4")
    with pytest.raises(ValueError, match="lstm rolls out its own way"):
        TrainConfig(policy="lstm", integrator="semi_implicit_euler")


@pytest.mark.parametrize("kind", ["ngf", "rmp"])
def test_engine_equals_torch_autograd_without_hand_joints(kind, robot, demo_set, tmp_path):
    """No hand joints (k = 0: the task space is the palm alone, an empty hand PCA)."""
    tr = reference_trainer(kind, robot, demo_set, hand_joints=[], k=0)
    assert tr.policy.task_dim == 3 and tuple(tr.policy.hand_pca.basis.shape) == (0, 0)
    assert_engine_equals_autograd(tr, tmp_path / "p.safetensors", "difference")


@pytest.mark.parametrize("kind", KINDS)
def test_engine_gradient_matches_finite_differences(kind, robot, demo_set, tmp_path):
    tr = reference_trainer(kind, robot, demo_set)
    qs, ps = demo_arrays(tr)
    batch = ngf_rt.engine.make_batch(policy_file(tr, tmp_path / "p.safetensors"), qs, ps)
    theta = batch.parameters()
    _, _, grad = batch.evaluate(theta)
    rng = np.random.default_rng(0)
    picks = rng.choice(theta.size, size=12, replace=False)
    for i in picks:
        h = 1e-6 * max(1.0, abs(theta[i]))
        up, down = theta.copy(), theta.copy()
        up[i] += h
        down[i] -= h
        fd = (batch.evaluate(up)[0] - batch.evaluate(down)[0]) / (2 * h)
        assert fd == pytest.approx(grad[i], rel=1e-5, abs=1e-10), f"parameter {i}"


def test_gradient_is_bitwise_equal_for_one_and_two_threads(robot, demo_set, tmp_path):
    tr = reference_trainer("ngf", robot, demo_set)
    qs, ps = demo_arrays(tr)
    path = policy_file(tr, tmp_path / "p.safetensors")
    one = ngf_rt.engine.make_batch(path, qs, ps, threads=1)
    two = ngf_rt.engine.make_batch(path, qs, ps, threads=2)
    theta = one.parameters()
    a, b = one.evaluate(theta), two.evaluate(theta)
    assert a[0] == b[0] and a[1] == b[1]
    assert np.array_equal(a[2].view(np.uint64), b[2].view(np.uint64))
    again = one.evaluate(theta)  # and the same bits on a second call
    assert np.array_equal(a[2].view(np.uint64), again[2].view(np.uint64))


@pytest.mark.parametrize("kind", KINDS)
def test_adam_steps_agree_between_engines(kind, robot, demo_set):
    runs = {}
    for engine in ("rust", "torch"):
        cfg = TrainConfig(policy=kind, hidden=(16, 8), engine=engine, seed=1, epochs=4)
        tr = Trainer(cfg, robot, demo_set)
        tr.run()
        runs[engine] = (tr, {n: p.detach().numpy().copy() for n, p in tr.policy.named_parameters()})
    (rt, rust), (tt, ref) = runs["rust"], runs["torch"]
    for name, v in ref.items():
        assert np.abs(rust[name] - v).max() < 1e-8, name
    assert [h.loss for h in rt.history] == pytest.approx([h.loss for h in tt.history], rel=1e-9)
    assert rt.history[-1].loss < rt.history[0].loss  # and it trains


def test_engine_is_the_default_where_it_applies():
    assert TrainConfig(policy="ngf").engine == "rust"
    assert TrainConfig(policy="nn").engine == "rust"
    assert TrainConfig(policy="lstm", hidden={"hidden": 8, "head": ()}).engine == "torch"
    assert TrainConfig(policy="ngf", engine="torch").engine == "torch"
    with pytest.raises(ValueError, match="rust engine trains"):
        TrainConfig(policy="ndp", engine="rust")
    with pytest.raises(ValueError, match="float64"):
        TrainConfig(policy="ngf", dtype="float32")


def test_bad_input_raises_clear_errors(robot, demo_set, tmp_path):
    tr = reference_trainer("ngf", robot, demo_set)
    qs, ps = demo_arrays(tr)
    path = policy_file(tr, tmp_path / "p.safetensors")
    lg = ngf_rt.loss_and_gradient
    with pytest.raises(ValueError, match="no demonstrations"):
        lg(path, [], np.zeros((0, ps.shape[1])))
    bad = [q.copy() for q in qs]
    bad[1][3, 5] = np.nan
    with pytest.raises(ValueError, match=r"demonstration 1: q\[3, .*not finite"):
        lg(path, bad, ps)
    bad[1][3, 5] = np.inf
    with pytest.raises(ValueError, match="not finite"):
        lg(path, bad, ps)
    with pytest.raises(ValueError, match=r"demonstration 0: q has shape \(13, 22\)"):
        lg(path, [qs[0][:, :22]] + qs[1:], ps)
    with pytest.raises(ValueError, match="T >= 1"):
        lg(path, [qs[0][:1]] + qs[1:], ps)
    with pytest.raises(ValueError, match="features has shape"):
        lg(path, qs, ps[:2])
    with pytest.raises(ValueError, match="features has shape"):
        lg(path, qs, ps[:, :5])
    with pytest.raises(ValueError, match="initial_velocity"):
        lg(path, qs, ps, initial_velocity="guess")
    with pytest.raises(ValueError, match="nose"):
        lg(path, qs, ps, frames=["palm", "nose"])
    with pytest.raises(ValueError, match="numeric"):
        lg(path, [np.array([["a"] * 23] * 3)], ps[:1])
    with pytest.raises(ValueError, match="lam"):
        lg(path, qs, ps, lam=float("nan"))
    # a policy file of another robot
    panda = Path(__file__).parent / "conftest.py"  # any non-policy file is refused too
    with pytest.raises(ngf_rt.PolicyFileError):
        lg(panda, qs, ps)
    from conftest import REFERENCE_ROBOTS

    with pytest.raises(ngf_rt.PolicyFileError, match="robot"):
        lg(path, qs, ps, urdf=str(REFERENCE_ROBOTS["panda"]()), check_urdf=False)
    batch = ngf_rt.engine.make_batch(path, qs, ps)
    theta = batch.parameters()
    with pytest.raises(ValueError, match="params has length"):
        batch.evaluate(theta[:-1])
    with pytest.raises(ValueError, match="not finite"):
        batch.evaluate(np.where(np.arange(theta.size) == 7, np.nan, theta))
    with pytest.raises(FloatingPointError, match="demonstration .* step .*diverged"):
        batch.evaluate(theta * 1e100)
    assert np.isfinite(batch.evaluate(theta)[0])  # nothing was lost


def test_loss_and_gradient_works_with_torch_blocked(robot, demo_set, tmp_path):
    tr = reference_trainer("rmp", robot, demo_set)
    qs, ps = demo_arrays(tr)
    path = policy_file(tr, tmp_path / "p.safetensors")
    np.savez(tmp_path / "d.npz", *qs, features=ps)
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["torch"] = None  # any "import torch" now raises ImportError
        import numpy as np
        import ngf_rt
        d = np.load({str(tmp_path / "d.npz")!r})
        qs = [d[f"arr_{{i}}"] for i in range(3)]
        loss, grads = ngf_rt.loss_and_gradient({str(path)!r}, qs, d["features"])
        assert np.isfinite(loss) and grads["a_task.layers.0.weight"].shape == (16, 30)
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_train_cli_engine_option(robot, demo_set, tmp_path):
    from ngf_rt.cli import main

    data = tmp_path / "d.h5"
    save_demos(data, demo_set, robot)
    finals = {}
    for engine in ("rust", "torch"):
        out = tmp_path / engine
        res = CliRunner().invoke(
            main,
            [
                "train",
                "--data",
                str(data),
                "--policy",
                "nn",
                "--epochs",
                "3",
                "--engine",
                engine,
                "--eval-every",
                "0",
                "-o",
                str(out),
            ],
        )
        assert res.exit_code == 0, res.output
        finals[engine] = ngf_rt.Policy.load(out / "policy.safetensors").metadata["training"]
    assert finals["rust"]["config"]["engine"] == "rust"
    assert finals["rust"]["final_loss"] == pytest.approx(finals["torch"]["final_loss"], rel=1e-9)
    res = CliRunner().invoke(
        main,
        [
            "train",
            "--data",
            str(data),
            "--policy",
            "lstm",
            "--engine",
            "rust",
            "-o",
            str(tmp_path / "x"),
        ],
    )
    assert res.exit_code != 0 and "rust engine trains" in res.output
