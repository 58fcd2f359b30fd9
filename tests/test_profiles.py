"""Robot profiles: validation that names the key, the bundled profile equals the built-in
defaults, data of another robot is refused, and a second robot (example-robot-data's Panda:
7-DOF arm, a gripper with a mimic joint, one hand joint, k = 1) end to end from the CLI."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

import ngf_rt
from conftest import REFERENCE_ROBOTS
from ngf_rt.cli import main
from ngf_rt.demos.scenes import pose7
from ngf_rt.profile import ProfileError, default_profile, load_profile

#: The Panda's "ready" posture (no two arm axes aligned), the gripper 6 cm open.
PANDA_HOME = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.03]


def panda_expert_table(**change: str) -> str:
    """The profile's [expert] table for the Panda: its sphere/capsule collision URDF, the
    gripper's postures, and the TCP in the plan's palm frame (fingers closing across the
    box's thin side, at the height of the plan's finger bases)."""
    keys = {
        "collision_urdf": json.dumps(
            str(REFERENCE_ROBOTS["panda"]().parent / "panda_collision.urdf")
        ),
        "preshape": "[0.034]",
        "closed": "[0.008]",
        "palm_offset": "[0.037, 0.0, 0.0]",
        "palm_rpy": f"[0.0, 0.0, {math.pi / 2!r}]",
    }
    keys.update(change)
    return "[expert]\n" + "\n".join(f"{k} = {v}" for k, v in keys.items() if v) + "\n"


def panda_profile(tmp: Path, **change: str) -> Path:
    """A Panda profile file in `tmp` (keys replaced by `change`, TOML text per key;
    `expert_KEY` replaces a key of the [expert] table, an empty text drops it)."""
    keys = {
        "name": '"panda"',
        "urdf": json.dumps(str(REFERENCE_ROBOTS["panda"]())),
        "palm_frame": '"panda_hand_tcp"',
        "hand_joints": '["panda_finger_joint1"]',
        "fk_frames": '["panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"]',
        "k": "1",
        "home": json.dumps(PANDA_HOME),
    }
    keys.update({k: v for k, v in change.items() if not k.startswith("expert_")})
    text = "\n".join(f"{k} = {v}" for k, v in keys.items() if v)
    text += (
        "\n[drive]\narmature = 0.1\ndamping = 0.5\n[gains]\n"
        "kp = [200.0, 200.0, 200.0, 200.0, 100.0, 100.0, 50.0, 20.0]\nkd = 10.0\n"
    )
    text += panda_expert_table(**{k[7:]: v for k, v in change.items() if k.startswith("expert_")})
    path = tmp / "panda.toml"
    path.write_text(text)
    return path


def test_bundled_profile_is_the_defaults() -> None:
    prof = default_profile()
    assert prof.name == "kuka_allegro" and prof.robot.dof == 23
    assert prof.urdf_sha256 == ngf_rt.Robot(ngf_rt.default_urdf()).urdf_sha256
    assert list(prof.fk_frames) == list(ngf_rt.KUKA_ALLEGRO_FRAMES)
    assert list(prof.hand_joints) == list(prof.robot.joint_names[7:]) and prof.k == 5
    cfg = ngf_rt.Controller(None, prof.robot).config()
    np.testing.assert_array_equal(prof.kp, cfg["kp"])
    np.testing.assert_array_equal(prof.kd, cfg["kd"])
    for key, value in prof.robot.default_drive().items():
        np.testing.assert_array_equal(prof.drive[key], value)
    from ngf_rt.demos.expert import HOME_ARM
    from ngf_rt.demos.scenes import HAND_OPEN

    np.testing.assert_array_equal(prof.home, np.concatenate([HOME_ARM, HAND_OPEN]))
    # the expert: four fingers of four joints, the palm link's subtree is the hand, the
    # scenes' own postures (none in the profile), the plan's palm is the robot's
    from ngf_rt.demos.scenes import TASKS
    from ngf_rt.profile import _TASKS

    assert _TASKS == TASKS  # the [expert.TASK] tables name the scenes' tasks
    assert prof.expert is not None and prof.expert.fingers == (4, 4, 4, 4)
    assert prof.hand_root == "palm_link"
    assert prof.expert.hand_postures("pick") is None
    np.testing.assert_array_equal(prof.expert.palm_offset_for("tray"), np.eye(4))


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"palm_frame": '"no_such_frame"'}, "palm_frame: 'no_such_frame' is not a frame"),
        ({"hand_joints": '["panda_joint9"]'}, "hand_joints: not joints of the URDF"),
        ({"fk_frames": '["panda_hand", "nowhere"]'}, "fk_frames: not frames of the URDF"),
        ({"k": "2"}, "k: must be an integer in 0..1"),
        ({"home": json.dumps([0.0] * 8)}, "home: panda_joint4 = 0 is outside its limits"),
        ({"home": "[0.0, 1.0]"}, "home: must be a list of 8"),
        ({"urdf": '"missing.urdf"'}, "urdf: no such file"),
        ({"name": ""}, "name: missing"),
        ({"colour": '"red"'}, "unknown keys ['colour']"),
    ],
)
def test_bad_profiles_name_the_key(tmp_path: Path, change: dict, message: str) -> None:
    with pytest.raises(ProfileError, match=message.replace("[", r"\[").replace("(", r"\(")):
        load_profile(panda_profile(tmp_path, **change))


def test_an_unstable_brake_is_refused(tmp_path: Path) -> None:
    """The controller's brake is a sampled velocity loop: gain * period / inertia < 2. A
    profile whose gains and drive break it on a joint is refused, naming the joint; the
    brake follows kd (20 kd) unless gains.brake states it, and the controller gets it."""
    base = panda_profile(tmp_path).read_text()
    light = base.replace("armature = 0.1", "armature = 0.01")
    path = tmp_path / "light.toml"
    path.write_text(light)
    with pytest.raises(ProfileError, match=r"gains\.kd: the controller's brake on panda_joint7"):
        load_profile(path)
    path.write_text(light.replace("kd = 10.0", "kd = 10.0\nbrake = 5.0"))
    prof = load_profile(path)
    np.testing.assert_array_equal(prof.controller(None).config()["brake_gain"], np.full(8, 5.0))
    path.write_text(light.replace("kd = 10.0", "kd = 10.0\nbrake = 500.0"))
    with pytest.raises(ProfileError, match=r"gains\.brake: the controller's brake on"):
        load_profile(path)
    ok = load_profile(panda_profile(tmp_path))
    np.testing.assert_array_equal(ok.controller(None).config()["brake_gain"], np.full(8, 200.0))
    # a kd of one's own moves the default brake with it
    ctl = ngf_rt.Controller(None, ok.robot, kd=np.full(8, 2.0))
    np.testing.assert_array_equal(ctl.config()["brake_gain"], np.full(8, 40.0))


def test_bad_gains_and_drive_name_the_key(tmp_path: Path) -> None:
    path = panda_profile(tmp_path)
    text = path.read_text()
    path.write_text(text.replace("kd = 10.0", "kd = -1.0"))
    with pytest.raises(ProfileError, match="gains.kd: value -1.0 of joint 0 must be >= 0"):
        load_profile(path)
    path.write_text(text.replace("kp = [200.0, 200.0,", "kp = [200.0,"))
    with pytest.raises(ProfileError, match="gains.kp: has 7 values for 8 joints"):
        load_profile(path)
    path.write_text(text.replace("damping = 0.5", "damping = 0.5\nstiction = 1.0"))
    with pytest.raises(ProfileError, match="drive.stiction: unknown"):
        load_profile(path)
    path.write_text("name = [")
    with pytest.raises(ProfileError, match="not a TOML file"):
        load_profile(path)


def _panda_recordings(robot: ngf_rt.Robot, path: Path, count: int, seed: int) -> Path:
    """Smooth recordings of a Panda moving from home to random reachable postures (minimum
    jerk, 1.5 s at 60 Hz), with the features a pick would have: an object pose and the
    final TCP pose as the palm target. What a user's recordings look like to the importer."""
    rng = np.random.default_rng(seed)
    lim = np.asarray(robot.position_limits)
    home = np.asarray(PANDA_HOME)
    steps = 90
    s = np.linspace(0.0, 1.0, steps + 1)
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    qs, feats, objs, names, splits = [], [], [], [], []
    for i in range(count):
        goal = np.clip(
            home + rng.uniform(-0.4, 0.4, size=8) * [1, 1, 1, 1, 1, 1, 1, 0.05],
            lim[:, 0] + 0.05,
            lim[:, 1] - 0.005,
        )
        goal[7] = rng.uniform(0.0, 0.04)
        q = home + blend[:, None] * (goal - home)
        tcp = robot.frame_pose(q[-1], "panda_hand_tcp")
        obj = np.eye(4)
        obj[:3, 3] = tcp[:3, 3] + [0.0, 0.0, -0.05]
        obj[2, 3] = max(obj[2, 3], 0.05)
        qs.append(q)
        objs.append(pose7(obj))
        feats.append(np.concatenate([pose7(obj), pose7(tcp)]))
        names.append(f"{'train' if i < count - 3 else 'test'}_{i:03d}")
        splits.append("train" if i < count - 3 else "test")
    np.savez(
        path,
        q=np.stack(qs),
        features=np.stack(feats),
        object_pose=np.stack(objs),
        name=np.array(names),
        split=np.array(splits),
        joint_names=np.array(robot.joint_names),
    )
    return path


def test_panda_end_to_end(tmp_path: Path) -> None:
    prof_path = panda_profile(tmp_path)
    prof = load_profile(prof_path)
    robot = prof.robot
    assert robot.dof == 8 and prof.k == 1
    run = CliRunner()
    res = run.invoke(main, ["robot", "info", "--robot", str(prof_path)])
    assert res.exit_code == 0 and "profile panda" in res.output, res.output
    npz = _panda_recordings(robot, tmp_path / "rec.npz", 9, seed=0)
    data = tmp_path / "panda.h5"
    res = run.invoke(
        main,
        [
            "demos",
            "import",
            str(npz),
            "-o",
            str(data),
            "--task",
            "pick",
            "--dt",
            str(1 / 60),
            "--robot",
            str(prof_path),
        ],
    )
    assert res.exit_code == 0, res.output
    res = run.invoke(main, ["demos", "info", str(data), "--robot", str(prof_path)])
    assert res.exit_code == 0 and "robot: panda" in res.output, res.output
    res = run.invoke(
        main, ["demos", "plot", str(data), "-o", str(tmp_path / "d.png"), "--robot", str(prof_path)]
    )
    assert res.exit_code == 0, res.output
    # data of robot A with (the default) robot B: refused, saying which robot it needs
    for cmd in (
        ["train", "--data", str(data), "--epochs", "1", "-o", str(tmp_path / "x")],
        ["eval", str(tmp_path / "none.safetensors"), "--data", str(data)],
        ["study", "--data", str(data), "--demos", "2", "--epochs", "1", "-o", str(tmp_path / "s")],
        ["demos", "plot", str(data), "-o", str(tmp_path / "p.png")],
        ["demos", "info", str(data)],
        ["sim", "replay", "--data", str(data)],
    ):
        if cmd[0] == "eval":
            (tmp_path / "none.safetensors").write_bytes(b"")
        res = run.invoke(main, cmd)
        assert res.exit_code != 0, cmd
        assert "robot 'panda'" in res.output and "--robot" in res.output, (cmd, res.output)
    # a short training on the Panda, export, runtime, Delta
    out = tmp_path / "run"
    res = run.invoke(
        main,
        [
            "train",
            "--data",
            str(data),
            "--robot",
            str(prof_path),
            "--policy",
            "ngf",
            "--epochs",
            "3",
            "--eval-every",
            "0",
            "--threads",
            "1",
            "-o",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    policy = ngf_rt.Policy.load(out / "policy.safetensors", urdf=robot)
    assert policy.hand_joints == ["panda_finger_joint1"] and policy.palm_frame == "panda_hand_tcp"
    metrics = json.loads((out / "metrics.json").read_text())
    assert math.isfinite(metrics["test_delta"]) and metrics["test_delta"] > 0
    res = run.invoke(
        main,
        [
            "eval",
            str(out / "policy.safetensors"),
            "--data",
            str(data),
            "--robot",
            str(prof_path),
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    delta = json.loads(res.output.strip().splitlines()[-1])["delta"]
    assert delta == pytest.approx(metrics["test_delta"], rel=1e-12)
    # the controller with the profile's gains on the Panda's URDF
    ctl = prof.controller(policy)
    np.testing.assert_array_equal(ctl.config()["kp"], prof.kp)
    # the Controller takes the profile itself: its robot and its gains (kp given wins)
    direct = ngf_rt.Controller(policy, prof)
    np.testing.assert_array_equal(direct.config()["kp"], prof.kp)
    np.testing.assert_array_equal(direct.config()["kd"], prof.kd)
    own = ngf_rt.Controller(policy, prof, kp=np.full(8, 7.0))
    np.testing.assert_array_equal(own.config()["kp"], np.full(8, 7.0))
    np.testing.assert_array_equal(own.config()["kd"], prof.kd)
    with pytest.raises(TypeError, match="robot profile"):
        ngf_rt.Controller(policy, "panda.toml")  # type: ignore[arg-type]
    from ngf_rt.demos import load_demos

    d = load_demos(data, robot).test[0]
    ctl.reset(d.q[0], np.zeros(8), d.features)
    for _ in range(10):
        cmd = ctl.step(d.q[0], np.zeros(8))
        assert not cmd.fault and np.all(np.isfinite(cmd.tau))
    res = run.invoke(
        main,
        [
            "loop",
            str(out / "policy.safetensors"),
            "--robot",
            str(prof_path),
            "--seconds",
            "0.2",
            "--unthrottled",
        ],
    )
    assert res.exit_code == 0 and "on panda" in res.output, res.output
    # the study on the Panda's data (one tiny run of each fast kind)
    res = run.invoke(
        main,
        ["study", "--data", str(data), "--robot", str(prof_path), "--demos", "3", "--seeds", "1",
         "--epochs", "1", "--policies", "ngf", "nn", "--threads", "1", "-o", str(tmp_path / "st")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    rows = (tmp_path / "st" / "results.csv").read_text().splitlines()
    assert len(rows) == 3, rows  # header + ngf + nn


def test_panda_generated_demonstrations(tmp_path: Path) -> None:
    """`ngf demos generate --robot`: the expert's arm part on the Panda's 7 joints, the
    gripper along the profile's postures; every demonstration starts at home, stays within
    the limits less the margin, ends at its palm target, and trains."""
    from ngf_rt.demos import load_demos

    prof_path = panda_profile(tmp_path)
    prof = load_profile(prof_path)
    robot = prof.robot
    run = CliRunner()
    for task in ("pick", "push"):
        data = tmp_path / f"{task}.h5"
        args = ["demos", "generate", "--task", task, "--n", "3", "--test", "1", "-o", str(data)]
        res = run.invoke(main, [*args, "--robot", str(prof_path)])
        assert res.exit_code == 0, res.output
        ds = load_demos(data, robot)
        assert ds.urdf_sha256 == prof.urdf_sha256 and ds.source["robot"] == "panda"
        assert len(ds.train) == 3 and len(ds.test) == 1
        lim = np.asarray(robot.position_limits)
        margin = np.minimum(0.05, 0.1 * (lim[:, 1] - lim[:, 0]))
        for d in ds.demos:
            assert np.abs(d.q[0, :7] - prof.home[:7]).max() <= 0.06 + 1e-12
            assert np.all(d.q >= lim[:, 0] + margin - 1e-9)
            assert np.all(d.q <= lim[:, 1] - margin + 1e-9)
            tcp = robot.frame_pose(d.q[-1], "panda_hand_tcp")
            np.testing.assert_allclose(tcp[:3, 3], d.features[7:10], atol=1e-3)
            # the gripper follows the profile's postures: home (0.03) -> preshape (0.034)
            # -> closed (0.016; the push's plan never closes the hand)
            f = d.q[:, 7]
            assert f.max() > 0.032 and (f.min() < 0.02) == (task == "pick"), (task, f.min())
        # without --robot: refused, saying which robot the data needs
        for cmd in (["demos", "info", str(data)], ["demos", "plot", str(data), "-o", "p.png"]):
            res = run.invoke(main, cmd)
            assert res.exit_code != 0 and "robot 'panda'" in res.output, res.output
    res = run.invoke(
        main,
        [
            "train", "--data", str(tmp_path / "pick.h5"), "--robot", str(prof_path),
            "--epochs", "2", "--eval-every", "0", "--threads", "1", "-o", str(tmp_path / "run"),
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run" / "policy.safetensors").is_file()
    # the main job end to end on the Panda
    res = run.invoke(
        main,
        ["quickstart", "--robot", str(prof_path), "--demos", "2", "--test", "1",
         "--epochs", "2", "--threads", "1", "-o", str(tmp_path / "qs")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "test panda pick demos" in res.output and "controller tick median" in res.output


def test_generation_refusals_say_why(tmp_path: Path) -> None:
    """A robot the expert cannot plan for is refused at once, with the reason."""
    run = CliRunner()

    def generate(profile: Path) -> str:
        out = tmp_path / "g.h5"
        res = run.invoke(
            main, ["demos", "generate", "--task", "pick", "--n", "2", "--test", "0",
                   "-o", str(out), "--robot", str(profile)],
        )  # fmt: skip
        assert res.exit_code != 0 and not out.exists(), res.output
        return res.output

    # out of reach: the palm target 0.8 m below the plan's palm (under the table)
    d = tmp_path / "far"
    d.mkdir()
    msg = generate(panda_profile(d, expert_palm_offset="[0.037, 0.0, 0.8]"))
    assert "panda cannot reach the pick task's object range" in msg, msg
    # a gripper without postures
    d = tmp_path / "bare"
    d.mkdir()
    msg = generate(panda_profile(d, expert_preshape="", expert_closed=""))
    assert "gives no hand postures for 'pick'" in msg and "preshape" in msg, msg
    # mesh collision geometry (the Panda's own URDF) and no collision_urdf
    d = tmp_path / "mesh"
    d.mkdir()
    msg = generate(panda_profile(d, expert_collision_urdf=""))
    assert "collision_urdf" in msg and "mesh" in msg, msg
    # the profile's [expert] table is validated like the rest, naming the key
    with pytest.raises(ProfileError, match=r"expert\.closed: must be a list of 1"):
        load_profile(panda_profile(tmp_path, expert_closed="[0.01, 0.02]"))
    with pytest.raises(ProfileError, match=r"expert\.preshape: hand joint 0 = 0.5 is outside"):
        load_profile(panda_profile(tmp_path, expert_preshape="[0.5]"))
    with pytest.raises(ProfileError, match=r"expert\.fingers: must be positive joint counts"):
        load_profile(panda_profile(tmp_path, expert_fingers="[2]"))
    with pytest.raises(ProfileError, match=r"hand_root: 'nope' is not a link"):
        load_profile(panda_profile(tmp_path, hand_root='"nope"'))
    assert load_profile(panda_profile(tmp_path)).hand_root == "panda_hand"
    with pytest.raises(ProfileError, match=r"expert\.palm_rpy: must be a list of 3 numbers"):
        load_profile(panda_profile(tmp_path, expert_palm_rpy="[0.0]"))


def test_an_arm_without_a_hand(tmp_path: Path) -> None:
    """UR5 (hand_joints = [], k = 0: the task space is the palm alone, x1 = x_palm): nn, ngf
    and rmp train (the rust engine; ngf also with the torch engine), the runtime agrees with
    the torch policy read back from the file, `ngf eval` gives a finite Delta, `ngf loop` runs."""
    from ngf_rt.train import load_policy

    prof_path = tmp_path / "ur5.toml"
    prof_path.write_text(
        'name = "ur5"\n'
        f"urdf = {json.dumps(str(REFERENCE_ROBOTS['ur5_robot']()))}\n"
        'palm_frame = "tool0"\nhand_joints = []\nfk_frames = ["tool0"]\n'
        "home = [0.0, -1.2, 1.5, -1.9, -1.57, 0.0]\n"
        # the reflected rotor inertia: with the generic 0.01 the wrist's brake is unstable
        "[drive]\narmature = 0.1\n"
    )
    prof = load_profile(prof_path)
    assert prof.k == 0 and prof.hand_joints == ()
    robot = prof.robot
    rng = np.random.default_rng(1)
    s = np.linspace(0.0, 1.0, 61)
    blend = 10 * s**3 - 15 * s**4 + 6 * s**5
    qs, feats = [], []
    for _ in range(6):
        q = prof.home + blend[:, None] * rng.uniform(-0.3, 0.3, 6)
        tcp = robot.frame_pose(q[-1], "tool0")
        qs.append(q)
        feats.append(np.concatenate([pose7(tcp), pose7(tcp)]))
    npz = tmp_path / "rec.npz"
    np.savez(
        npz,
        q=np.stack(qs),
        features=np.stack(feats),
        object_pose=np.stack([f[:7] for f in feats]),
        split=np.array(["train"] * 4 + ["test"] * 2),
        joint_names=np.array(robot.joint_names),
    )
    data = tmp_path / "ur5.h5"
    run = CliRunner()
    args = ["--robot", str(prof_path)]
    res = run.invoke(
        main,
        ["demos", "import", str(npz), "-o", str(data), "--task", "reach", "--dt", "0.02", *args],
    )
    assert res.exit_code == 0, res.output
    states = [
        (prof.home + rng.uniform(-0.3, 0.3, 6), rng.uniform(-0.5, 0.5, 6), feats[i])
        for i in range(6)
    ]
    train = ["train", "--data", str(data), "--eval-every", "0", "--threads", "1", *args]
    for kind in ("nn", "ngf", "rmp"):
        out = tmp_path / kind
        res = run.invoke(main, [*train, "--epochs", "2", "--policy", kind, "-o", str(out)])
        assert res.exit_code == 0, (kind, res.output)
        path = out / "policy.safetensors"
        pol = ngf_rt.Policy.load(path, urdf=robot)
        assert pol.kind == kind and pol.hand_joints == []
        ref = load_policy(path, robot)  # the torch module the file describes
        if kind != "nn":
            assert pol.palm_frame == "tool0"
            assert ref.task_dim == 3 and tuple(ref.hand_pca.basis.shape) == (0, 0)
        for q, qd, p in states:
            got = pol.acceleration(q, qd, p)
            with torch.no_grad():
                want = ref(q, qd, p).numpy()
            assert np.all(np.isfinite(got)) and np.abs(want).max() > 1e-3, (kind, want)
            assert np.abs(got - want).max() <= 1e-10 * np.abs(want).max(), (kind, got, want)
        res = run.invoke(main, ["eval", str(path), "--data", str(data), *args])
        assert res.exit_code == 0, (kind, res.output)
        found = re.search(r"^Delta = (\S+) m", res.output, re.M)
        assert found and math.isfinite(float(found.group(1))), (kind, res.output)
        res = run.invoke(main, ["loop", str(path), *args, "--seconds", "0.2", "--unthrottled"])
        assert res.exit_code == 0 and "on ur5" in res.output, (kind, res.output)
    # the torch engine (autograd through the torch policy) trains ngf on it too
    out = tmp_path / "ngf_torch"
    res = run.invoke(
        main, [*train, "--epochs", "1", "--policy", "ngf", "--engine", "torch", "-o", str(out)]
    )
    assert res.exit_code == 0, res.output
    pol = ngf_rt.Policy.load(out / "policy.safetensors", urdf=robot)
    assert all(np.all(np.isfinite(pol.acceleration(q, qd, p))) for q, qd, p in states)


def test_trainer_takes_a_profile(tmp_path: Path) -> None:
    """`Trainer(config, profile, data)`: the profile's hand joints, palm frame, loss frames and
    k fill the config's defaults; the policy it builds is the Panda's."""
    from ngf_rt.demos import import_npz
    from ngf_rt.train import TrainConfig, Trainer

    prof = load_profile(panda_profile(tmp_path))
    ds = import_npz(
        _panda_recordings(prof.robot, tmp_path / "r.npz", 5, seed=2),
        task="pick",
        dt=1 / 60,
        robot=prof.robot,
    )
    trainer = Trainer(TrainConfig(policy="ngf", epochs=1), prof, ds, threads=1)
    assert trainer.robot.urdf_sha256 == prof.urdf_sha256
    assert trainer.config.hand_joints == ["panda_finger_joint1"]
    assert trainer.config.palm_frame == "panda_hand_tcp" and trainer.config.k == 1
    assert trainer.config.fk_frames == list(prof.fk_frames)
    assert math.isfinite(trainer.step().loss)


def test_robot_init_writes_a_valid_starter_profile(tmp_path: Path) -> None:
    """`ngf robot init URDF -o P`: a profile that validates, the lines to check marked; an
    arm's palm is its flange, a hand's leaf links join the loss frames."""
    run = CliRunner()
    out = tmp_path / "ur5.toml"
    res = run.invoke(main, ["robot", "init", str(REFERENCE_ROBOTS["ur5_robot"]()), "-o", str(out)])
    assert res.exit_code == 0, res.output
    prof = load_profile(out)
    assert prof.hand_joints == () and prof.k == 0 and prof.palm_frame in ("ee_link", "tool0")
    assert "CHECK" in out.read_text()
    res = run.invoke(main, ["robot", "init", str(REFERENCE_ROBOTS["ur5_robot"]()), "-o", str(out)])
    assert res.exit_code != 0 and "exists" in res.output
    panda = REFERENCE_ROBOTS["panda"]()
    out = tmp_path / "sub" / "panda.toml"
    out.parent.mkdir()
    res = run.invoke(
        main,
        ["robot", "init", str(panda), "-o", str(out), "--hand-joint", "panda_finger_joint1"],
    )
    assert res.exit_code == 0, res.output
    prof = load_profile(out)
    assert prof.palm_frame == "panda_hand_tcp" and prof.k == 1
    assert set(prof.fk_frames) == {"panda_hand_tcp", "panda_leftfinger", "panda_rightfinger"}
    assert prof.hand_root == "panda_hand"
    res = run.invoke(
        main, ["robot", "init", str(panda), "-o", str(tmp_path / "x.toml"), "--hand-joint", "nope"]
    )
    assert res.exit_code != 0 and "hand joints ['nope'] are not joints" in res.output
    assert not (tmp_path / "x.toml").exists()
