"""EEF-GF (issue 14 part 3): a network over the hand-designed fabric, trained through the
fabric's reverse mode by the Rust engine (torch as the optimiser), exported to the policy
file's version 2 and run by `ngf_rt.Policy.load` / `ngf_rt.Controller` without torch.

Tiny synthetic demonstration sets and small networks: the file takes a few seconds."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from safetensors import safe_open
from safetensors.numpy import save_file

import ngf_rt
from ngf_rt.demos import Demo, DemoSet, save_demos
from ngf_rt.train.config import default_hidden, network_size
from ngf_rt.train.metrics import evaluate
from ngf_rt.train.trainer import TrainConfig, Trainer, load_trained

DT = 1.0 / 60.0


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def synthetic_set(robot, n_train=3, n_test=1, steps=(20,), seed=0) -> DemoSet:
    """Minimum-jerk motions from the fabric's home posture, amplitude a function of p."""
    rng = np.random.default_rng(seed)
    home = np.asarray(ngf_rt.Fabric(robot).config()["default_config"])
    lim = robot.position_limits
    w = rng.normal(size=(robot.dof, 14)) / np.sqrt(14)
    demos = []
    for i in range(n_train + n_test):
        p = rng.uniform(-1.0, 1.0, 14)
        a = 0.3 * (w @ p)
        t_i = steps[i % len(steps)]
        s = np.linspace(0.0, 1.0, t_i + 1)
        q = home + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, a)
        q = np.clip(q, lim[:, 0] + 0.05, lim[:, 1] - 0.05)
        split = "train" if i < n_train else "test"
        pose = np.array([0.5, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0])
        demos.append(Demo(f"demo_{i:03d}", q, p, pose, split, i))
    names = [f"f{i}" for i in range(14)]
    return DemoSet("synthetic", DT, list(robot.joint_names), names, robot.urdf_sha256, demos)


def config(**kw) -> TrainConfig:
    return TrainConfig(policy="eef_gf", hidden=(32, 16), **kw)


@pytest.fixture(scope="module")
def trained(robot, tmp_path_factory):
    ds = synthetic_set(robot, steps=(24, 20))
    tr = Trainer(config(lr=1e-2, epochs=6), robot, ds, threads=1)
    tr.run()
    path = tr.export(tmp_path_factory.mktemp("eef") / "policy.safetensors")
    return tr, ds, path


def test_sizes_and_engine():
    assert default_hidden("eef_gf", "pick") == (512, 256)
    assert default_hidden("eef_gf", "tray") == (256, 128)
    assert network_size("eef_gf", "pick", "median") == (256, 128)
    assert TrainConfig(policy="eef_gf").engine == "rust"
    with pytest.raises(ValueError, match="rust engine only"):
        TrainConfig(policy="eef_gf", engine="torch")


def test_training_lowers_the_loss(trained):
    tr, _, _ = trained
    losses = [h.loss for h in tr.history]
    assert losses[-1] < losses[0], losses
    assert all(np.isfinite(losses))


def test_engine_and_runtime_roll_out_the_same_trajectory(trained, robot):
    tr, ds, path = trained
    rt = ngf_rt.Policy.load(path, urdf=robot)
    assert isinstance(rt, ngf_rt.EefGfPolicy) and rt.kind == "eef_gf"
    assert rt.metadata["version"] == 2 and rt.metadata["training"]["epochs_done"] == 6
    batch = tr.engine_batch()
    # the trained parameters (the engine's last evaluation was before the last Adam step)
    named = dict(tr.policy.named_parameters())
    params = np.concatenate([named[n].detach().numpy().ravel() for n in batch.parameter_names])
    engine = batch.rollouts(params)
    for d, e in zip(tr.demos, engine):
        q0, qd0 = d.q[0], (d.q[1] - d.q[0]) / DT
        rq, _ = rt.rollout(q0, qd0, d.features, d.q.shape[0] - 1)
        assert np.abs(rq - d.q[0]).max() > 1e-3  # it moved
        assert np.abs(rq - e).max() <= 1e-8
    # Delta of the runtime's rollouts is the engine's training Delta
    _, delta, _ = batch.evaluate(params)
    ev = evaluate(path, tr.demos, dt=DT, robot=robot)
    assert ev.source == "rust runtime" and ev.kind == "eef_gf"
    assert abs(ev.delta - delta) <= 1e-8 * delta


def test_acceleration_penalty_reaches_the_eef_gf_engine(trained, robot):
    """`accel_weight` in an eef_gf run's config reaches its engine: the same parameters cost
    more with it, by an amount linear in the weight, and the training Delta is unchanged."""
    import dataclasses

    tr, ds, _ = trained
    named = dict(tr.policy.named_parameters())
    out = {}
    for mu in (0.0, 1e-3, 2e-3):
        t = Trainer(dataclasses.replace(tr.config, accel_weight=mu), robot, ds, threads=1)
        t.policy.load_state_dict(tr.policy.state_dict())
        batch = t.engine_batch()
        params = np.concatenate([named[n].detach().numpy().ravel() for n in batch.parameter_names])
        out[mu] = batch.evaluate(params)[:2]
    (l0, d0), (l1, d1), (l2, d2) = out[0.0], out[1e-3], out[2e-3]
    assert d1 == d0 == d2
    assert l1 > l0 and (l2 - l0) == pytest.approx(2 * (l1 - l0), rel=1e-9)


def test_stateful_api_and_controller(trained, robot):
    _, ds, path = trained
    rt = ngf_rt.Policy.load(path, urdf=robot)
    d = ds.demos[0]
    q0, qd0 = d.q[0], np.zeros(robot.dof)
    with pytest.raises(ValueError, match="state"):
        rt.acceleration(q0, qd0, d.features)
    rq, rqd = rt.rollout(q0, qd0, d.features, 3)
    rt.reset(q0, qd0)
    q, qd = q0.copy(), qd0.copy()
    for t in range(3):
        qdd = rt.step(q, qd, d.features)
        q, qd = q + qd * DT, qd + qdd * DT
        np.testing.assert_array_equal(q, rq[t + 1])
        np.testing.assert_array_equal(qd, rqd[t + 1])
    assert rt.targets.shape == (23,)
    # the controller steps it at its training dt (its default for this kind)
    ctl = ngf_rt.Controller(rt, robot)
    ctl.reset(q0, qd0, d.features)
    for _ in range(100):
        cmd = ctl.step(q0, qd0)
        assert not cmd.fault, cmd.fault_reasons
    assert np.all(np.isfinite(cmd.tau))
    with pytest.raises(ValueError, match="training dt"):
        ngf_rt.Controller(rt, robot, integration="control_period")


def test_round_trip_into_torch(trained, robot):
    tr, _, path = trained
    module, info = load_trained(path, robot)
    assert info["kind"] == "eef_gf" and info["dt"] == DT
    for (na, a), (nb, b) in zip(module.state_dict().items(), tr.policy.state_dict().items()):
        assert na == nb
        assert torch.equal(a, b)


def _rewrite(path, out, edit_meta=None, edit_tensors=None):
    with safe_open(str(path), framework="numpy") as f:
        meta = json.loads(f.metadata()["ngf_rt"])
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    if edit_meta:
        edit_meta(meta)
    if edit_tensors:
        edit_tensors(tensors)
    save_file(tensors, str(out), metadata={"ngf_rt": json.dumps(meta)})
    return out


def test_bad_and_mismatched_files_are_refused(trained, robot, tmp_path):
    _, _, path = trained
    # another robot (a joint renamed): refused naming the joints
    other = ngf_rt.Robot.from_string(
        robot.urdf.replace('name="index_joint_0"', 'name="renamed_joint"')
    )
    with pytest.raises(ngf_rt.PolicyFileError, match="does not fit the robot"):
        ngf_rt.Policy.load(path, urdf=other, check_urdf=False)
    # the same joints from another URDF text: the digest differs
    edited = ngf_rt.Robot.from_string(robot.urdf.replace("<robot ", "<!-- x --><robot ", 1))
    with pytest.raises(ngf_rt.PolicyFileError, match="urdf_sha256"):
        ngf_rt.Policy.load(path, urdf=edited)
    ngf_rt.Policy.load(path, urdf=edited, check_urdf=False)
    cases = [
        ("version", lambda m: m.update(version=3), None),
        ("fabric", lambda m: m.pop("fabric"), None),
        ("palm_frame", lambda m: m["fabric"].update(palm_frame="nowhere"), None),
        ("inputs", lambda m: m["networks"]["offsets"].update(inputs=5), None),
        ("out_scale", None, lambda t: t["offsets.out_scale"].__setitem__(0, -1.0)),
        ("missing", None, lambda t: t.pop("offsets.layers.0.bias")),
    ]
    for i, (needle, em, et) in enumerate(cases):
        bad = _rewrite(path, tmp_path / f"bad{i}.safetensors", em, et)
        with pytest.raises(ngf_rt.PolicyFileError, match=needle):
            ngf_rt.Policy.load(bad, urdf=robot)
    with pytest.raises(ValueError, match="float64"):
        ngf_rt.Policy.load(path, urdf=robot, precision="float32")


@pytest.fixture(scope="module")
def demo_file(robot, tmp_path_factory):
    ds = synthetic_set(robot, n_train=2, n_test=1, steps=(10, 12))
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


def test_train_and_study_commands(demo_file, tmp_path):
    out = tmp_path / "run"
    args = ["train", "--data", str(demo_file), "--policy", "eef_gf", "--epochs", "2"]
    res = CliRunner().invoke(cli(), [*args, "-o", str(out)])
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert isinstance(ngf_rt.Policy.load(out / "policy.safetensors"), ngf_rt.EefGfPolicy)
    res = CliRunner().invoke(
        cli(), ["eval", str(out / "policy.safetensors"), "--data", str(demo_file), "--json"]
    )
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert '"kind": "eef_gf"' in res.output
    study = tmp_path / "study"
    res = CliRunner().invoke(
        cli(),
        ["study", "--data", str(demo_file), "--demos", "2", "--seeds", "1", "--policies",
         "eef_gf", "--epochs", "2", "-o", str(study)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert "| eef_gf |" in (study / "summary.md").read_text()
