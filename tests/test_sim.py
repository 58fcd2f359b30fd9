"""MuJoCo evaluation (`ngf_rt.sim`): the scene is the Robot, the controller drives it as on
hardware, the task and safety definitions hold on replays, wild policies are reported unsafe,
and episodes are bitwise reproducible."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is part of the test extras")

import ngf_rt  # noqa: E402
from ngf_rt.cli import main  # noqa: E402
from ngf_rt.demos import generate, save_demos  # noqa: E402
from ngf_rt.demos.scenes import matrix_from_pose7, pose7  # noqa: E402
from ngf_rt.sim.episode import (  # noqa: E402
    PICK_LIFTED,
    SETTLE_SECONDS,
    object_target,
    retarget,
    run_episode,
    task_success,
)
from ngf_rt.sim.evaluate import evaluate_policy, replay_demos, summarise, tray_table  # noqa: E402
from ngf_rt.sim.scene import OBJECTS, build_scene  # noqa: E402
from test_policy_runtime import build, export  # noqa: E402


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def sets(robot: ngf_rt.Robot) -> dict[str, object]:
    """Small generated data sets of each task (the test splits are what replays run)."""
    return {
        "pick": generate("pick", 2, 10, seed=3, robot=robot),
        "push": generate("push", 2, 10, seed=3, robot=robot),
        "tray": generate("tray", 2, 9, seed=3, robot=robot),
    }


# --------------------------------------------------------------------------------------
# The scene is the Robot


def test_scene_dynamics_equal_the_robot(robot: ngf_rt.Robot) -> None:
    scene = build_scene(robot)
    m, d = scene.model, scene.data
    assert [m.joint(int(j)).name for j in m.dof_jntid[scene.dof_adr]] == list(robot.joint_names)
    drive = robot.default_drive()
    np.testing.assert_array_equal(m.dof_armature[scene.dof_adr], drive["armature"])
    np.testing.assert_array_equal(m.dof_damping[scene.dof_adr], drive["damping"])
    tree = robot.kinematic_tree()
    assert math.isclose(m.body_mass.sum(), float(np.sum(tree["mass"])), rel_tol=1e-12)
    lim = np.asarray(robot.position_limits)
    rng = np.random.default_rng(0)
    n = robot.dof
    for _ in range(3):
        q = rng.uniform(lim[:, 0], lim[:, 1])
        scene.set_robot_state(q)
        g = robot.gravity_torques(q)
        np.testing.assert_allclose(d.qfrc_bias[scene.dof_adr], g, rtol=0, atol=1e-12)
        full = np.zeros((m.nv, m.nv))
        mujoco.mj_fullM(m, d, full)
        ours = np.stack(
            [robot.inverse_dynamics(q, np.zeros(n), e) - g for e in np.eye(n)], axis=1
        ) + np.diag(drive["armature"])
        np.testing.assert_allclose(
            full[np.ix_(scene.dof_adr, scene.dof_adr)], ours, rtol=0, atol=1e-12
        )


def test_objects_have_their_stated_masses(robot: ngf_rt.Robot, sets: dict) -> None:
    for task, ds in sets.items():
        scene = build_scene(robot, task, matrix_from_pose7(ds.test[0].features[:7]))
        assert math.isclose(scene.model.body_mass[scene.object_body], OBJECTS[task].mass)
        # the object starts where the features say
        np.testing.assert_allclose(pose7(scene.object_pose()), ds.test[0].features[:7], atol=1e-12)
    tray = build_scene(robot, "tray", matrix_from_pose7(sets["tray"].test[0].features[:7]))
    assert len(tray.obstacle_geoms) == 1  # the toolbox body


def test_bad_scene_arguments_are_refused(robot: ngf_rt.Robot) -> None:
    with pytest.raises(ValueError, match="unknown task"):
        build_scene(robot, "juggle", np.eye(4))
    with pytest.raises(ValueError, match="object_pose"):
        build_scene(robot, "pick")
    with pytest.raises(ValueError, match="drive 'armature'"):
        build_scene(robot, drive={"armature": np.zeros(3)})
    with pytest.raises(ValueError, match="unknown drive keys"):
        build_scene(robot, drive={"stiction": np.zeros(robot.dof)})


# --------------------------------------------------------------------------------------
# The controller drives MuJoCo


def _hold(scene, q: np.ndarray, seconds: float):  # noqa: ANN001, ANN202
    """Track a constant reference; returns the episode result."""
    ref = np.stack([q, q])
    return run_episode(
        scene, features=np.zeros(14), q0=q, seconds=seconds, reference=(ref, seconds)
    )


def test_gravity_compensation_holds_a_posture(robot: ngf_rt.Robot) -> None:
    scene = build_scene(robot)
    lim = np.asarray(robot.position_limits)
    q = 0.5 * (lim[:, 0] + lim[:, 1])
    q[1], q[3] = 0.6, -1.2  # arm out, elbow bent: gravity loads every arm joint
    r = _hold(scene, q, 2.0)
    qm, qd = scene.robot_state()
    # gravity compensation is exact (same model), so the only error is the integrator's
    assert np.max(np.abs(qm - q)) < 1e-4, np.max(np.abs(qm - q))
    assert np.max(np.abs(qd)) < 1e-3
    assert r.safe and not r.fault


def test_controller_tracks_a_demonstration(robot: ngf_rt.Robot, sets: dict) -> None:
    """Free space (no object): the PD + gravity loop tracks the recorded motion as a PD
    without inertial feed-forward can: each arm joint lags by about the torque the motion
    needs beyond gravity, divided by its Kp, `|(M + armature) qdd + C qd + b qd|_i / Kp_i`
    (computed from the demonstration); the bound is twice that plus 2 mrad. Hand joints: the
    fingertips pass 1.2 cm over the table, and the arm's lag lets them brush it, so their
    bound is the contact's, 0.02 rad."""
    ds = sets["pick"]
    d = ds.test[0]
    n, dt = robot.dof, ds.dt
    scene = build_scene(robot)
    m, data = scene.model, scene.data
    ctrl = ngf_rt.Controller(None, robot)
    kp = np.asarray(ctrl.config()["kp"])
    drive = robot.default_drive()
    scene.set_robot_state(d.q[0])
    ctrl.reset(d.q[0], np.zeros(n))
    err = np.zeros(n)
    steps = round(1e-3 / scene.timestep)
    ref_qd = np.vstack([np.diff(d.q, axis=0) / dt, np.zeros((1, n))])
    for k in range(round((d.steps * dt + SETTLE_SECONDS) / 1e-3)):
        t = k * 1e-3
        j = min(int(t / dt), d.steps)
        s = t / dt - j if j < d.steps else 0.0
        q_ref = d.q[j] + s * (d.q[min(j + 1, d.steps)] - d.q[j])
        q, qd = scene.robot_state()
        cmd = ctrl.track(q, qd, q_ref, ref_qd[j])
        err = np.maximum(err, np.abs(cmd.q - q))
        data.qfrc_applied[scene.dof_adr] = cmd.tau
        for _ in range(steps):
            mujoco.mj_step(m, data)
    qdd = np.diff(ref_qd[:-1], axis=0) / dt
    lag = np.zeros(n)
    for k in range(len(qdd)):
        q, v, a = d.q[k + 1], ref_qd[k], qdd[k]
        tau = robot.inverse_dynamics(q, v, a) - robot.gravity_torques(q)
        lag = np.maximum(lag, np.abs(tau + drive["armature"] * a + drive["damping"] * v) / kp)
    assert np.all(err[:7] <= 2.0 * lag[:7] + 2e-3), (err[:7], lag[:7])
    assert np.all(err[7:] <= 0.02), err[7:]
    q, _ = scene.robot_state()
    assert np.max(np.abs(q[:7] - d.q[-1][:7])) < 2e-3  # the arm settles on the final posture


# --------------------------------------------------------------------------------------
# Task definitions on replays of the generated test demonstrations


def test_replay_tray(robot: ngf_rt.Robot, sets: dict) -> None:
    results = replay_demos(sets["tray"], robot=robot)
    s = summarise(results)
    assert s.first_attempt >= 0.8, [(r.demo, r.success, r.unsafe_reasons) for r in results]
    assert s.safe >= 0.8, [(r.demo, r.unsafe_reasons) for r in results]
    yaws = {
        d.name: math.degrees(math.atan2(*matrix_from_pose7(d.features[:7])[[1, 0], 0]))
        for d in sets["tray"].test
    }
    table = tray_table(results, yaws)
    assert set("".join(table.values())) <= {"S", "F", "U"}
    assert len(table) == 9  # the nine test yaws, -10 ... 130 deg


def test_replay_push(robot: ngf_rt.Robot, sets: dict) -> None:
    results = replay_demos(sets["push"], robot=robot)
    s = summarise(results)
    assert s.first_attempt >= 0.9, [(r.demo, r.success, r.object_final[:2]) for r in results]
    assert s.safe >= 0.9, [(r.demo, r.unsafe_reasons) for r in results]


def test_replay_pick(robot: ngf_rt.Robot, sets: dict) -> None:
    results = replay_demos(sets["pick"], robot=robot)
    s = summarise(results)
    assert s.first_attempt >= 0.9, [(r.demo, r.success, r.object_final[2]) for r in results]
    assert s.safe >= 0.9, [(r.demo, r.unsafe_reasons) for r in results]


def test_success_definitions(robot: ngf_rt.Robot, sets: dict) -> None:
    """Each task's test against hand-placed object states."""
    d = sets["pick"].test[0]
    start = matrix_from_pose7(d.features[:7])
    scene = build_scene(robot, "pick", start)
    assert not task_success(scene, d.features, start)  # on the table
    lifted = start.copy()
    lifted[2, 3] += PICK_LIFTED + 0.01
    scene.set_object_pose(lifted)
    assert not task_success(scene, d.features, start)  # lifted but not in the hand: falling
    p = sets["push"].test[0].features
    target = object_target("push", p)
    scene = build_scene(robot, "push", target)
    assert task_success(scene, p, matrix_from_pose7(p[:7]))
    off = target.copy()
    off[0, 3] += 0.035
    scene.set_object_pose(off)
    assert not task_success(scene, p, matrix_from_pose7(p[:7]))
    p = sets["tray"].test[0].features
    place = object_target("tray", p)
    scene = build_scene(robot, "tray", place)
    assert task_success(scene, p, matrix_from_pose7(p[:7]))
    turned = place.copy()
    c, s = math.cos(math.radians(20)), math.sin(math.radians(20))
    turned[:3, :3] = place[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    scene.set_object_pose(turned)
    assert not task_success(scene, p, matrix_from_pose7(p[:7]))


def test_retarget_moves_the_pick_target_with_the_box(sets: dict) -> None:
    p = sets["pick"].test[0].features
    moved = matrix_from_pose7(p[:7])
    moved[:3, 3] += (0.05, -0.02, 0.0)
    q = retarget("pick", p, moved)
    np.testing.assert_allclose(q[7:10] - p[7:10], (0.05, -0.02, 0.0), atol=1e-12)
    np.testing.assert_allclose(retarget("push", p, moved)[7:], p[7:])


# --------------------------------------------------------------------------------------
# Policies in closed loop


@pytest.fixture(scope="module")
def wild_policy(robot: ngf_rt.Robot, tmp_path_factory: pytest.TempPathFactory) -> ngf_rt.Policy:
    """An nn policy whose weights are scaled 300x: accelerations far beyond any limit."""
    pol = build(robot, "nn", seed=2)
    with torch.no_grad():
        for net in pol.networks().values():
            for layer in net.layers:
                layer.weight.mul_(300.0)
    path = export(pol, tmp_path_factory.mktemp("wild") / "wild.safetensors")
    return ngf_rt.Policy.load(path, robot)


def test_a_wild_policy_is_stopped_and_reported_unsafe(
    robot: ngf_rt.Robot, sets: dict, wild_policy: ngf_rt.Policy
) -> None:
    results = evaluate_policy(wild_policy, sets["pick"], robot=robot, limit=2, attempts=2)
    assert [r.attempt for r in results] == [1, 2, 1, 2]
    for r in results:
        assert r.fault and not r.safe and not r.success
        assert "fault" in r.unsafe_reasons
        assert r.fault_reasons  # e.g. ["acceleration"]
        assert np.all(np.isfinite(r.object_final))
    lim = np.asarray(robot.position_limits)
    scene = build_scene(robot, "pick", matrix_from_pose7(sets["pick"].test[0].features[:7]))
    d = sets["pick"].test[0]
    run_episode(scene, features=d.features, q0=d.q[0], seconds=1.0, policy=wild_policy)
    q, _ = scene.robot_state()
    assert np.all(q >= lim[:, 0]) and np.all(q <= lim[:, 1])  # held inside its limits


def test_same_episode_same_bits(robot: ngf_rt.Robot, sets: dict, tmp_path: Path) -> None:
    pol = build(robot, "ngf", seed=1)
    policy = ngf_rt.Policy.load(export(pol, tmp_path / "ngf.safetensors"), robot)
    d = sets["push"].test[1]
    runs = []
    for _ in range(2):
        scene = build_scene(robot, "push", matrix_from_pose7(d.features[:7]))
        r = run_episode(scene, features=d.features, q0=d.q[0], seconds=1.5, policy=policy)
        runs.append((r, scene.data.qpos.copy(), scene.data.qvel.copy()))
    (a, qa, va), (b, qb, vb) = runs
    assert qa.tobytes() == qb.tobytes() and va.tobytes() == vb.tobytes()
    ja, jb = a.to_json(), b.to_json()
    ja.pop("wall_seconds"), jb.pop("wall_seconds")
    assert ja == jb


# --------------------------------------------------------------------------------------
# Commands


def test_sim_commands(robot: ngf_rt.Robot, sets: dict, tmp_path: Path) -> None:
    data = save_demos(tmp_path / "tray.h5", sets["tray"])
    runner = CliRunner()
    out = tmp_path / "replay.json"
    res = runner.invoke(
        main, ["sim", "replay", "--data", str(data), "--limit", "2", "--json", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "replay tray: 2 scenes" in res.output
    doc = json.loads(out.read_text())
    rec = doc["episodes"][0]
    for key in (
        "demo",
        "attempt",
        "success",
        "safe",
        "fault",
        "max_tracking_error",
        "min_table_clearance",
        "seconds",
    ):
        assert key in rec
    policy = export(build(robot, "ngf", seed=4), tmp_path / "ngf.safetensors")
    out = tmp_path / "eval.json"
    res = runner.invoke(
        main,
        [
            "sim",
            "eval",
            str(policy),
            "--data",
            str(data),
            "--limit",
            "1",
            "--attempts",
            "2",
            "--json",
            str(out),
        ],
    )
    assert res.exit_code == 0, res.output
    eps = json.loads(out.read_text())["episodes"]
    assert eps[0]["attempt"] == 1 and len(eps) in (1, 2)
    # rendered as a user's shell would: without MUJOCO_GL set (the child process gets EGL,
    # the caller's environment stays as it was)
    png = tmp_path / "strip.png"
    gl = os.environ.pop("MUJOCO_GL", None)
    try:
        res = runner.invoke(main, ["sim", "render", "--data", str(data), "-o", str(png)])
        assert "MUJOCO_GL" not in os.environ
    finally:
        if gl is not None:
            os.environ["MUJOCO_GL"] = gl
    assert res.exit_code == 0, res.output
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[1] == 6 * 480 and img.std() > 0.01  # six frames, not a blank image
    mp4 = tmp_path / "episode.mp4"
    res = runner.invoke(main, ["sim", "render", "--data", str(data), "-o", str(mp4)])
    assert res.exit_code == 0, res.output
    import imageio.v2 as imageio

    reader = imageio.get_reader(mp4)
    assert reader.count_frames() > 100 and reader.get_meta_data()["fps"] == 30  # 30 per sim s
    res = runner.invoke(main, ["sim", "render", "--data", str(data), "-o", str(tmp_path / "x.gif")])
    assert res.exit_code != 0 and ".png or .mp4" in res.output


def test_parallel_evaluation_equals_one_process(
    robot: ngf_rt.Robot, sets: dict, tmp_path: Path
) -> None:
    from ngf_rt.sim.evaluate import evaluate_files

    data = save_demos(tmp_path / "push.h5", sets["push"])
    policy = export(build(robot, "ngf", seed=6), tmp_path / "ngf.safetensors")
    one = evaluate_files(data, policy, limit=3, attempts=2, jobs=1)
    two = evaluate_files(data, policy, limit=3, attempts=2, jobs=2)

    def strip(rs):  # noqa: ANN001, ANN202
        return [{k: v for k, v in r.to_json().items() if k != "wall_seconds"} for r in rs]

    assert strip(one) == strip(two)
    assert [r.demo for r in one if r.attempt == 1] == [d.name for d in sets["push"].test[:3]]


def test_reactivity_moves_the_object_and_the_features(
    robot: ngf_rt.Robot, sets: dict, tmp_path: Path
) -> None:
    """The perturbation moves the object at its time and the controller gets the new
    features (the pick target moves with the box), in the first attempt only."""
    from ngf_rt.sim.episode import Perturbation

    policy = ngf_rt.Policy.load(
        export(build(robot, "ngf", seed=7), tmp_path / "p.safetensors"), robot
    )
    d = sets["push"].test[0]
    start = matrix_from_pose7(d.features[:7])
    seen = {}

    def watch(tick, s):  # noqa: ANN001, ANN202
        if tick in (499, 500):
            seen[tick] = s.object_pose()[:3, 3].copy()

    scene = build_scene(robot, "push", start)
    run_episode(
        scene,
        features=d.features,
        q0=d.q[0],
        seconds=0.6,
        policy=policy,
        perturbation=Perturbation(0.5, (0.06, -0.02, 0.0)),
        observer=watch,
    )
    np.testing.assert_allclose(seen[499][:2], start[:2, 3], atol=2e-3)
    np.testing.assert_allclose(seen[500][:2] - start[:2, 3], (0.06, -0.02), atol=2e-3)


def test_study_sim_adds_closed_loop_rates(robot: ngf_rt.Robot, sets: dict, tmp_path: Path) -> None:
    data = save_demos(tmp_path / "push.h5", sets["push"])
    out = tmp_path / "study"
    args = ["study", "--data", str(data), "--demos", "2", "--seeds", "1", "--epochs", "2",
            "--policies", "ngf", "lstm", "--sim", "-o", str(out)]  # fmt: skip
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    from ngf_rt.train.study_sim import read_sim_rows

    rows = read_sim_rows(out / "sim.csv")
    assert [(r.policy, r.demos, r.scenes) for r in rows] == [("ngf", 2, 10)]  # lstm: torch-only
    assert 0.0 <= rows[0].first_attempt <= rows[0].after_second <= 1.0
    assert (out / "sim_success.png").stat().st_size > 1000
    assert "| ngf | 2 | 1 |" in (out / "sim_summary.md").read_text()
    res = CliRunner().invoke(main, args)  # a second call resumes: nothing to evaluate again
    assert res.exit_code == 0 and "sim ngf" not in res.output


def test_a_urdf_with_meshes_and_a_mimic_joint() -> None:
    """example-robot-data's Panda from its URDF alone (no profile: the default drive, no hand):
    collision meshes found through package:// and its mimic finger joint coupled by an
    equality constraint; arm and gripper hold a posture to 1e-3, safely (the Panda with its
    profile: tests/test_sim_panda.py)."""
    from conftest import REFERENCE_ROBOTS

    q = np.array([0.1, -0.3, 0.2, -2.0, 0.1, 1.8, 0.5, 0.02])
    scene = build_scene(REFERENCE_ROBOTS["panda"](), q_home=q)
    m = scene.model
    assert any(m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH for g in scene.robot_geoms)
    assert m.neq == 1 and len(scene.mimic) == 1 and scene.hand_root is None
    scene.set_robot_state(q)
    follower = scene.mimic[0][0]
    assert scene.data.qpos[follower] == q[7]  # the mimic follows its leader
    r = run_episode(
        scene, features=np.zeros(14), q0=q, seconds=1.0, reference=(np.stack([q, q]), 1.0)
    )
    qm, _ = scene.robot_state()
    assert np.max(np.abs(qm - q)) < 1e-3, qm - q
    assert abs(scene.data.qpos[follower] - qm[7]) < 1e-6
    assert r.safe and not r.fault, (r.unsafe_reasons, r.fault_reasons)
