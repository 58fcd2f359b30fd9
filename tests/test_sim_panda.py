"""MuJoCo evaluation on a second robot, example-robot-data's Panda (7-DOF arm, a gripper whose
second finger mimics the first, collision meshes): the scene's joints and hand come from the
profile, MuJoCo's dynamics equal the Robot's reduced model (the mimic finger included), replays
of imported recordings track them with no fault, and `ngf sim replay | eval | render --robot`
run on Panda data (and refuse it without `--robot`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

os.environ.setdefault("MUJOCO_GL", "egl")
mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is part of the test extras")

import ngf_rt  # noqa: E402
from ngf_rt.cli import main  # noqa: E402
from ngf_rt.demos import import_npz  # noqa: E402
from ngf_rt.demos.scenes import matrix_from_pose7  # noqa: E402
from ngf_rt.profile import RobotProfile, load_profile  # noqa: E402
from ngf_rt.sim.episode import SETTLE_SECONDS, _reference, run_episode  # noqa: E402
from ngf_rt.sim.scene import build_scene, hand_root_link  # noqa: E402
from test_profiles import _panda_recordings, panda_profile  # noqa: E402


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A Panda profile, recordings (5: 2 train, 3 test) and their pick data set (CLI import)."""
    tmp = tmp_path_factory.mktemp("panda")
    prof = panda_profile(tmp)
    npz = _panda_recordings(load_profile(prof).robot, tmp / "rec.npz", 5, seed=4)
    data = tmp / "panda.h5"
    args = ["demos", "import", str(npz), "-o", str(data), "--task", "pick", "--dt", str(1 / 60)]
    res = CliRunner().invoke(main, [*args, "--robot", str(prof)])
    assert res.exit_code == 0, res.output
    return {"dir": tmp, "profile": prof, "npz": npz, "data": data}


@pytest.fixture(scope="module")
def prof(files: dict[str, Path]) -> RobotProfile:
    return load_profile(files["profile"])


def _lag(prof: RobotProfile, q: np.ndarray, dt: float) -> np.ndarray:
    """Per joint, the largest PD lag the recorded motion implies: the torque it needs beyond
    gravity, `|(M + armature) qdd + C qd + damping qd|_i`, over Kp_i (a PD with gravity
    compensation and no inertial feed-forward lags by about that)."""
    robot, drv = prof.robot, prof.drive
    assert prof.kp is not None
    qd = np.diff(q, axis=0) / dt
    qdd = np.diff(qd, axis=0) / dt
    lag = np.zeros(robot.dof)
    for k in range(len(qdd)):
        tau = robot.inverse_dynamics(q[k + 1], qd[k], qdd[k]) - robot.gravity_torques(q[k + 1])
        tau += drv["armature"] * qdd[k] + drv["damping"] * qd[k]
        lag = np.maximum(lag, np.abs(tau) / prof.kp)
    return lag


# --------------------------------------------------------------------------------------
# The scene is the Robot


def test_panda_scene_joints_drive_and_hand(prof: RobotProfile) -> None:
    """MuJoCo's joints: the Robot's eight coordinates in its order, then the mimic finger
    (panda_finger_joint2) coupled to panda_finger_joint1 by a joint equality with the Robot's
    coefficients; the profile's drive on the coordinates and none on the follower; the URDF's
    masses and inertias as they are (they satisfy MuJoCo's triangle inequality: no
    balancing); the hand is panda_hand with its fingers."""
    robot = prof.robot
    scene = build_scene(prof)
    m = scene.model
    assert m.njnt == 9 and m.nv == 9 and m.neq == 1
    assert [m.joint(int(j)).name for j in m.dof_jntid[scene.dof_adr]] == list(robot.joint_names)
    follower = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "panda_finger_joint2")
    leader = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "panda_finger_joint1")
    assert m.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT
    assert (m.eq_obj1id[0], m.eq_obj2id[0]) == (follower, leader)
    np.testing.assert_array_equal(m.eq_data[0, :5], [0.0, 1.0, 0.0, 0.0, 0.0])
    assert scene.mimic == ((int(m.jnt_qposadr[follower]), 7, 1.0, 0.0),)
    for key, arr in (("armature", m.dof_armature), ("damping", m.dof_damping)):
        np.testing.assert_array_equal(arr[scene.dof_adr], prof.drive[key])
    np.testing.assert_array_equal(m.dof_frictionloss[scene.dof_adr], prof.drive["friction"])
    fdof = m.jnt_dofadr[follower]
    assert m.dof_armature[fdof] == m.dof_damping[fdof] == m.dof_frictionloss[fdof] == 0.0
    tree = robot.kinematic_tree()
    for name, mass, inertia in zip(tree["link_names"], tree["mass"], tree["inertia"], strict=True):
        b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
        assert m.body_mass[b] == pytest.approx(mass, rel=1e-12, abs=0.0), name
        principal = np.sort(np.linalg.eigvalsh(inertia))
        np.testing.assert_allclose(np.sort(m.body_inertia[b]), principal, rtol=1e-9, atol=1e-15)
        lo, mid, hi = principal
        assert lo + mid >= hi - 1e-12, name  # no balancing needed
    assert scene.hand_root == "panda_hand" == hand_root_link(robot, prof.hand_joints)
    hand = {m.body(m.geom_bodyid[g]).name for g in scene.hand_geoms}
    assert hand == {"panda_hand", "panda_leftfinger", "panda_rightfinger"}
    # the fingers touch each other when closed, by design: not a self-contact
    assert ("panda_leftfinger", "panda_rightfinger") in scene.excluded_pairs
    # the controller keeps the finger's travel: margin 5 % of its 4 cm, not 0.02 m
    cfg = prof.controller(None).config()
    np.testing.assert_allclose([cfg["lower"][7], cfg["upper"][7]], [0.002, 0.038], atol=1e-15)
    np.testing.assert_allclose(cfg["lower"][:7] - robot.position_limits[:7, 0], 0.02, atol=1e-12)


def test_panda_dynamics_equal_the_robot(prof: RobotProfile) -> None:
    """At random states: MuJoCo's inverse dynamics (constraints off), as generalised forces of
    the Robot's coordinates (`T^T qfrc_inverse`, T the coordinate map: the follower's dof
    counts with its multiplier), equal `Robot.inverse_dynamics` plus the drive (armature qdd
    + damping qd) to 1e-11 N m (measured ~4e-14); gravity alike. Forward dynamics of the
    coupled model (the mimic equality on, contacts off) equal the reduced model's
    `(M + A)^-1 (tau - h - b qd)` to 1e-4 relative (MuJoCo's equality is soft) with the
    follower's acceleration its leader's."""
    robot, drv = prof.robot, prof.drive
    scene = build_scene(prof)
    m, d = scene.model, scene.data
    t = scene.coordinate_map()
    n = robot.dof
    lim = np.asarray(robot.position_limits)
    rng = np.random.default_rng(5)
    inv = mujoco.MjData(m)
    for _ in range(6):
        q = rng.uniform(lim[:, 0] + 1e-3, lim[:, 1] - 1e-3)
        qd, qdd = rng.uniform(-1.0, 1.0, n), rng.uniform(-3.0, 3.0, n)
        scene.set_robot_state(q, qd)
        inv.qpos[:], inv.qvel[:], inv.qacc[:] = d.qpos, t @ qd, t @ qdd
        m.opt.disableflags = int(mujoco.mjtDisableBit.mjDSBL_CONSTRAINT)
        mujoco.mj_inverse(m, inv)
        ours = robot.inverse_dynamics(q, qd, qdd) + drv["armature"] * qdd + drv["damping"] * qd
        np.testing.assert_allclose(t.T @ inv.qfrc_inverse, ours, rtol=0, atol=1e-11)
        inv.qvel[:], inv.qacc[:] = 0.0, 0.0
        mujoco.mj_inverse(m, inv)
        np.testing.assert_allclose(
            t.T @ inv.qfrc_inverse, robot.gravity_torques(q), rtol=0, atol=1e-11
        )
        m.opt.disableflags = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        tau = rng.uniform(-5.0, 5.0, n)
        d.qfrc_applied[:] = 0.0
        d.qfrc_applied[scene.dof_adr] = tau
        mujoco.mj_forward(m, d)
        mass = np.stack(
            [robot.inverse_dynamics(q, np.zeros(n), e) - robot.gravity_torques(q) for e in np.eye(n)],
            axis=1,
        ) + np.diag(drv["armature"])
        h = robot.inverse_dynamics(q, qd, np.zeros(n)) + drv["damping"] * qd
        want = np.linalg.solve(mass, tau - h)
        np.testing.assert_allclose(d.qacc[scene.dof_adr], want, rtol=1e-4, atol=1e-4)
        (fdof, lead, mult), = scene.mimic_dof
        print(d.qacc[fdof], mult * d.qacc[scene.dof_adr[lead]])
        assert abs(d.qacc[fdof] - mult * d.qacc[scene.dof_adr[lead]]) < 1e-2
        m.opt.disableflags = 0


def test_panda_replay_tracks_the_recording(prof: RobotProfile, files: dict[str, Path]) -> None:
    """A replay through the controller with the profile's gains and drive: every joint stays
    within twice its PD lag (`_lag`) plus 2 mm / mrad of the recording, less what the
    controller's margined limits clamp off it; the gripper ends where the recording closes it
    (within 1 mm) and the mimic finger stays on its leader (1e-6 m); safe, no fault."""
    ds = import_npz(files["npz"], task="pick", dt=1 / 60, robot=prof.robot)
    cfg = prof.controller(None).config()
    lower, upper = np.asarray(cfg["lower"]), np.asarray(cfg["upper"])
    for d in ds.test[:2]:
        scene = build_scene(prof, ds.task, matrix_from_pose7(d.features[:7]))
        err, follower = np.zeros(8), 0.0
        (fadr, lead, mult, off), = scene.mimic

        def watch(tick: int, s, d=d) -> None:  # noqa: ANN001
            nonlocal err, follower
            q_ref, _ = _reference(d.q, ds.dt, (tick + 1) * 1e-3)
            q, _ = s.robot_state()
            err = np.maximum(err, np.abs(q_ref - q))
            follower = max(follower, abs(s.data.qpos[fadr] - off - mult * q[lead]))

        r = run_episode(
            scene,
            features=d.features,
            q0=d.q[0],
            seconds=d.steps * ds.dt + SETTLE_SECONDS,
            reference=(d.q, ds.dt),
            kp=prof.kp,
            kd=prof.kd,
            observer=watch,
        )
        assert r.safe and not r.fault, (r.unsafe_reasons, r.fault_reasons)
        clamp = np.max(np.abs(d.q - np.clip(d.q, lower, upper)), axis=0)
        bound = 2.0 * _lag(prof, d.q, ds.dt) + 2e-3 + clamp
        assert np.all(err <= bound), (d.name, err, bound)
        q, _ = scene.robot_state()
        assert abs(q[7] - np.clip(d.q[-1, 7], lower[7], upper[7])) < 1e-3, (q[7], d.q[-1, 7])
        assert follower < 1e-6, follower


def test_a_task_needs_the_hand() -> None:
    """Without a profile another robot's hand is unknown: a task scene says so."""
    from conftest import REFERENCE_ROBOTS

    urdf = REFERENCE_ROBOTS["panda"]()
    with pytest.raises(ValueError, match="needs the robot's hand"):
        build_scene(urdf, "pick", np.eye(4))
    with pytest.raises(ValueError, match="hand_root 'palm_link' is not a link"):
        build_scene(urdf, hand_root="palm_link")
    box = np.eye(4)
    box[:3, 3] = (0.5, 0.0, 0.0875)
    scene = build_scene(urdf, "pick", box, hand_root="panda_hand")
    assert len(scene.hand_geoms) == 9  # the hand's mesh and the fingers' four boxes each


# --------------------------------------------------------------------------------------
# The commands on Panda data


def test_panda_sim_commands(prof: RobotProfile, files: dict[str, Path]) -> None:
    """`ngf sim replay --robot` exits 0, no fault, safe, each episode within the lag bound;
    the data without `--robot` is refused naming robot 'panda'; push is refused with why; a
    briefly trained NGF runs in `ngf sim eval --robot`; `ngf sim render --robot` draws it."""
    run = CliRunner()
    data, profile, tmp = str(files["data"]), str(files["profile"]), files["dir"]
    out = tmp / "replay.json"
    res = run.invoke(
        main, ["sim", "replay", "--data", data, "--robot", profile, "--json", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "replay pick: 3 scenes" in res.output and "0 faulted episodes" in res.output
    eps = json.loads(out.read_text())["episodes"]
    ds = import_npz(files["npz"], task="pick", dt=1 / 60, robot=prof.robot)
    assert [e["demo"] for e in eps] == [d.name for d in ds.test]
    for e, d in zip(eps, ds.test, strict=True):
        assert not e["fault"] and e["safe"], e
        assert e["max_tracking_error"] <= float(np.max(2.0 * _lag(prof, d.q, ds.dt) + 2e-3)), e
    for cmd in (
        ["sim", "replay", "--data", data],
        ["sim", "eval", profile, "--data", data],
        ["sim", "render", "--data", data, "-o", str(tmp / "x.png")],
    ):
        res = run.invoke(main, cmd)
        assert res.exit_code != 0, cmd
        assert "robot 'panda'" in res.output and "--robot" in res.output, (cmd, res.output)
    push = tmp / "push.h5"
    args = ["demos", "import", str(files["npz"]), "-o", str(push), "--task", "push"]
    res = run.invoke(main, [*args, "--dt", str(1 / 60), "--robot", profile])
    assert res.exit_code == 0, res.output
    res = run.invoke(main, ["sim", "replay", "--data", str(push), "--robot", profile])
    assert res.exit_code != 0 and "push success is defined by the bundled" in res.output
    assert "'panda'" in res.output
    # a briefly trained NGF in closed loop
    train = ["train", "--data", data, "--robot", profile, "--policy", "ngf", "--epochs", "2"]
    res = run.invoke(main, [*train, "--eval-every", "0", "--threads", "1", "-o", str(tmp / "r")])
    assert res.exit_code == 0, res.output
    policy = str(tmp / "r" / "policy.safetensors")
    out = tmp / "eval.json"
    res = run.invoke(
        main,
        ["sim", "eval", policy, "--data", data, "--robot", profile, "--limit", "1",
         "--attempts", "1", "--json", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    (ep,) = json.loads(out.read_text())["episodes"]
    assert not ep["fault"] and np.isfinite(ep["max_tracking_error"]), ep
    assert ep["seconds"] == pytest.approx(ds.test[0].steps * ds.dt + SETTLE_SECONDS)
    png = tmp / "panda.png"
    res = run.invoke(main, ["sim", "render", "--data", data, "--robot", profile, "-o", str(png)])
    assert res.exit_code == 0, res.output
    import matplotlib.image

    img = matplotlib.image.imread(png)
    assert img.shape[1] == 6 * 480 and img.std() > 0.01  # six frames, not a blank image
