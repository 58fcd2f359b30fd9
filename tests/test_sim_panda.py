"""MuJoCo evaluation on a second robot, example-robot-data's Panda (7-DOF arm, a gripper whose
second finger mimics the first, collision meshes): the scene's joints and hand come from the
profile, MuJoCo's dynamics equal the Robot's reduced model (the mimic finger included), replays
of imported pick recordings track them, grasp and lift the box (pick success, the hand being
the Panda's), with no fault, and `ngf sim replay | eval | render --robot` run on Panda data
(and refuse it without `--robot`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

mujoco = pytest.importorskip("mujoco", reason="the sim extra (mujoco) is part of the test extras")

import ngf_rt  # noqa: E402
from ngf_rt.cli import main  # noqa: E402
from ngf_rt.demos import import_npz  # noqa: E402
from ngf_rt.demos.scenes import (  # noqa: E402
    PICK_BOX,
    frame_from_axes,
    matrix_from_pose7,
    pose7,
    pose_matrix,
    rot_z,
)
from ngf_rt.profile import RobotProfile, load_profile  # noqa: E402
from ngf_rt.sim.episode import PICK_LIFTED, SETTLE_SECONDS, _reference, run_episode  # noqa: E402
from ngf_rt.sim.scene import OBJECTS, build_scene, hand_root_link  # noqa: E402
from test_profiles import PANDA_HOME, panda_profile  # noqa: E402

#: The gripper's Kp (N/m): the test profile's 20 squeezes the box with 0.3 N; lifting the
#: 0.514 kg sugar box on two friction-1 pads needs > 2.5 N a finger. 800 gives ~7 N.
GRIP_KP = 800.0
#: When the recordings' gripper has closed (s): `_panda_picks`' timeline.
CLOSED_AT = 3.0


def _ik(robot: ngf_rt.Robot, target: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """The arm's joints putting panda_hand_tcp at `target` (damped least squares from q0)."""
    lim = np.asarray(robot.position_limits)
    q = q0.copy()
    for _ in range(200):
        t = robot.frame_pose(q, "panda_hand_tcp")
        dr = target[:3, :3] @ t[:3, :3].T
        ang = 0.5 * np.array([dr[2, 1] - dr[1, 2], dr[0, 2] - dr[2, 0], dr[1, 0] - dr[0, 1]])
        e = np.concatenate([target[:3, 3] - t[:3, 3], ang])
        if np.max(np.abs(e)) < 1e-10:
            return q
        j = robot.frame_jacobian(q, "panda_hand_tcp")[:, :7]
        q[:7] = np.clip(q[:7] + j.T @ np.linalg.solve(j @ j.T + 1e-6 * np.eye(6), e), *lim[:7].T)
    raise AssertionError(f"IK did not converge: {e}")


def _panda_picks(robot: ngf_rt.Robot, path: Path, count: int, seed: int) -> Path:
    """Recorded Panda picks of the sugar box (60 Hz): from home to 12 cm over the grasp with
    the gripper opening to 0.039 m (past the controller's margined 0.038: the case of a fully
    open gripper) in 1.5 s, down to the grasp (TCP 3 cm below the box's top, fingers across
    its 3.8 cm side) in 1 s, closed to 0 in 0.5 s, lifted 15 cm in 1 s. The box stands on the
    table at a random place and yaw; features: its pose and the lifted TCP pose."""
    rng = np.random.default_rng(seed)
    home = np.asarray(PANDA_HOME)
    r_home = robot.frame_pose(home, "panda_hand_tcp")[:3, :3]

    def blend(k: int) -> np.ndarray:
        s = np.linspace(0.0, 1.0, k + 1)
        return 10 * s**3 - 15 * s**4 + 6 * s**5

    qs, feats, objs, names, splits = [], [], [], [], []
    for i in range(count):
        x, y, yaw = rng.uniform(0.45, 0.6), rng.uniform(-0.15, 0.15), rng.uniform(-0.5, 0.5)
        box = pose_matrix(rot_z(yaw), (x, y, 0.5 * PICK_BOX[2]))
        across = box[:3, 1] if box[:3, 1] @ r_home[:, 1] >= 0 else -box[:3, 1]
        r = frame_from_axes(np.cross(across, (0.0, 0.0, -1.0)), (0.0, 0.0, -1.0))

        def tcp(h: float, r: np.ndarray = r, x: float = x, y: float = y) -> np.ndarray:
            return pose_matrix(r, (x, y, PICK_BOX[2] - 0.03 + h))

        q_pre = _ik(robot, tcp(0.12), home)
        rows = [np.r_[(home + b * (q_pre - home))[:7], 0.02 + 0.019 * b] for b in blend(90)]
        q = rows[-1].copy()
        for b in blend(60)[1:]:  # down
            q = _ik(robot, tcp(0.12 * (1.0 - b)), q)
            rows.append(q.copy())
        for b in blend(30)[1:]:  # close
            q = q.copy()
            q[7] = 0.039 * (1.0 - b)
            rows.append(q)
        for b in blend(60)[1:]:  # lift
            q = _ik(robot, tcp(0.15 * b), q)
            rows.append(q.copy())
        qs.append(np.array(rows))
        objs.append(pose7(box))
        feats.append(np.concatenate([pose7(box), pose7(tcp(0.15))]))
        split = "train" if i < count - 3 else "test"
        names.append(f"{split}_{i:03d}")
        splits.append(split)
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


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A Panda profile (the gripper's Kp `GRIP_KP`), pick recordings (5: 2 train, 3 test) and
    their data set (imported from the CLI)."""
    tmp = tmp_path_factory.mktemp("panda")
    prof = panda_profile(tmp)
    prof.write_text(prof.read_text().replace("50.0, 20.0]", f"50.0, {GRIP_KP}]"))
    npz = _panda_picks(load_profile(prof).robot, tmp / "rec.npz", 5, seed=4)
    data = tmp / "panda.h5"
    args = ["demos", "import", str(npz), "-o", str(data), "--task", "pick", "--dt", str(1 / 60)]
    res = CliRunner().invoke(main, [*args, "--robot", str(prof)])
    assert res.exit_code == 0, res.output
    return {"dir": tmp, "profile": prof, "npz": npz, "data": data}


@pytest.fixture(scope="module")
def prof(files: dict[str, Path]) -> RobotProfile:
    return load_profile(files["profile"])


def _bound(prof: RobotProfile, q: np.ndarray, dt: float) -> np.ndarray:
    """Per joint, how far the replay of `q` may be off it: for the arm, twice the PD lag the
    motion and the box's weight imply, `(|(M + armature) qdd + C qd + damping qd| +
    |J_tcp^T m_box g|)_i / Kp_i` (a PD with gravity compensation of the robot only and no
    inertial feed-forward lags by about that), plus 2 mrad; for the gripper, what the box
    holds it off a closed reference (half the box's thickness) plus 2 mm."""
    robot, drv = prof.robot, prof.drive
    assert prof.kp is not None
    qd = np.diff(q, axis=0) / dt
    qdd = np.diff(qd, axis=0) / dt
    lag = np.zeros(robot.dof)
    weight = np.array([0.0, 0.0, OBJECTS["pick"].mass * 9.81])
    for k in range(len(qdd)):
        tau = robot.inverse_dynamics(q[k + 1], qd[k], qdd[k]) - robot.gravity_torques(q[k + 1])
        tau = np.abs(tau + drv["armature"] * qdd[k] + drv["damping"] * qd[k])
        tau += np.abs(robot.frame_jacobian(q[k + 1], "panda_hand_tcp")[:3].T @ weight)
        lag = np.maximum(lag, tau / prof.kp)
    bound = 2.0 * lag + 2e-3
    bound[7] = 0.5 * PICK_BOX[1] + 2e-3
    return bound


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
    `(M + A)^-1 (tau - h - b qd)` to 1e-4 (MuJoCo's equality is soft: measured 1.5e-5 of the
    largest), the follower's acceleration its leader's to 1e-3 (measured 4e-4)."""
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
            [
                robot.inverse_dynamics(q, np.zeros(n), e) - robot.gravity_torques(q)
                for e in np.eye(n)
            ],
            axis=1,
        ) + np.diag(drv["armature"])
        h = robot.inverse_dynamics(q, qd, np.zeros(n)) + drv["damping"] * qd
        want = np.linalg.solve(mass, tau - h)
        np.testing.assert_allclose(d.qacc[scene.dof_adr], want, rtol=1e-4, atol=1e-4)
        ((fdof, lead, mult),) = scene.mimic_dof
        lead_acc = mult * d.qacc[scene.dof_adr[lead]]
        assert abs(d.qacc[fdof] - lead_acc) <= 1e-3 * abs(lead_acc) + 1e-6
        m.opt.disableflags = 0


def test_panda_replays_pick_the_box(prof: RobotProfile, files: dict[str, Path]) -> None:
    """Replays through the controller with the profile's gains and drive: every joint within
    `_bound` of the recording; the open gripper closes when the recording closes it (on the
    box by `CLOSED_AT`: a gripper resting at its margined limit once braked there until its
    noise velocity changed sign, 0.5 s late) and the mimic finger stays on its leader
    (1e-6 m); the box lifted >= PICK_LIFTED and in the Panda's hand: pick success; safe, no
    fault."""
    ds = import_npz(files["npz"], task="pick", dt=1 / 60, robot=prof.robot)
    for d in ds.test[:2]:
        scene = build_scene(prof, ds.task, matrix_from_pose7(d.features[:7]))
        err, follower, closed = np.zeros(8), 0.0, np.nan
        ((fadr, lead, mult, off),) = scene.mimic

        def watch(tick: int, s, d=d, fadr=fadr, lead=lead, mult=mult, off=off) -> None:  # noqa: ANN001
            nonlocal err, follower, closed
            q_ref, _ = _reference(d.q, ds.dt, (tick + 1) * 1e-3)
            q, _ = s.robot_state()
            err = np.maximum(err, np.abs(q_ref - q))
            follower = max(follower, abs(s.data.qpos[fadr] - off - mult * q[lead]))
            if tick + 1 == round(CLOSED_AT * 1e3):
                closed = q[7]

        start = scene.object_pose()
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
        bound = _bound(prof, d.q, ds.dt)
        assert np.all(err <= bound), (d.name, err, bound)
        assert abs(closed - 0.5 * PICK_BOX[1]) < 2e-3, closed  # on the box's faces
        assert follower < 1e-6, follower
        assert r.success, (d.name, r.object_final)
        assert scene.object_pose()[2, 3] - start[2, 3] >= PICK_LIFTED


def test_a_task_needs_the_hand() -> None:
    """Without a profile another robot's hand is unknown: a task scene says so. The hand link
    of other hands: the bundled Allegro's palm_link, a UR5's flange (no hand joints)."""
    from conftest import REFERENCE_ROBOTS

    bundled = ngf_rt.Robot(ngf_rt.default_urdf())
    assert hand_root_link(bundled, bundled.joint_names[7:]) == "palm_link"
    assert build_scene(bundled).hand_root == "palm_link"  # its profile's, found by its URDF
    ur5 = ngf_rt.Robot(REFERENCE_ROBOTS["ur5_robot"]())
    assert hand_root_link(ur5, [], "tool0") == "wrist_3_link"
    with pytest.raises(ValueError, match=r"hand joints \['x'\] are not joints"):
        hand_root_link(ur5, ["x"])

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
    """`ngf sim replay --robot` exits 0, each episode a success, safe, no fault, within `_bound`;
    the data without `--robot` is refused naming robot 'panda'; push runs where the profile
    maps the plan's palm onto the Panda's and is refused with why where it does not; a
    briefly trained NGF runs in `ngf sim eval --robot`; `ngf sim render --robot` draws it."""
    run = CliRunner()
    data, profile, tmp = str(files["data"]), str(files["profile"]), files["dir"]
    out = tmp / "replay.json"
    res = run.invoke(
        main, ["sim", "replay", "--data", data, "--robot", profile, "--json", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "replay pick: 3 scenes: success 100 % first attempt" in res.output, res.output
    assert "safe 100 %; 0 faulted episodes" in res.output
    eps = json.loads(out.read_text())["episodes"]
    ds = import_npz(files["npz"], task="pick", dt=1 / 60, robot=prof.robot)
    assert [e["demo"] for e in eps] == [d.name for d in ds.test]
    for e, d in zip(eps, ds.test, strict=True):
        assert not e["fault"] and e["safe"], e
        assert e["max_tracking_error"] <= float(np.max(_bound(prof, d.q, ds.dt))), e
        assert e["success"], e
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
    # push: its success target is the plan's push face, mapped onto the Panda's palm by the
    # profile's [expert] palm offset; a profile that states none is refused with why
    bare = tmp / "bare"
    bare.mkdir(exist_ok=True)
    bare_profile = panda_profile(bare, expert_palm_offset="", expert_palm_rpy="")
    res = run.invoke(main, ["sim", "replay", "--data", str(push), "--robot", str(bare_profile)])
    assert res.exit_code != 0 and "push success is the plan's push face" in res.output
    assert "'panda'" in res.output and "palm_offset" in res.output
    res = run.invoke(
        main, ["sim", "replay", "--data", str(push), "--robot", profile, "--limit", "1"]
    )
    assert res.exit_code == 0 and "safe 100 %" in res.output, res.output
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


def test_generated_panda_picks_lift_the_box(files: dict[str, Path]) -> None:
    """The synthetic expert's Panda picks (the profile's [expert] table), replayed in MuJoCo
    through the controller with the gripper's Kp `GRIP_KP`: every one grasps and lifts the
    box, safely (the expert checks kinematics only; this is the physics)."""
    data = files["dir"] / "generated.h5"
    run = CliRunner()
    prof = str(files["profile"])
    args = ["demos", "generate", "--task", "pick", "--n", "3", "--test", "0", "-o", str(data)]
    res = run.invoke(main, [*args, "--robot", prof])
    assert res.exit_code == 0, res.output
    out = files["dir"] / "generated.json"
    res = run.invoke(
        main,
        ["sim", "replay", "--data", str(data), "--robot", prof, "--split", "train",
         "--json", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    episodes = json.loads(out.read_text())["episodes"]
    assert len(episodes) == 3
    assert all(e["success"] and e["safe"] and not e["fault"] for e in episodes), episodes


def test_the_render_camera_frames_any_robot(prof: RobotProfile) -> None:
    """`camera_distance`: the least distance where everything fits (the bundled robot's view
    unchanged), farther exactly as far as a tall reach needs: the farthest-out body then sits
    on the edge of `fill` of the field of view."""
    from ngf_rt.sim.evaluate import CAMERA, _body_points, camera_distance

    lookat = np.array([0.4, 0.0, 0.4])
    near = np.array([[0.5, 0.0, 0.3], [0.3, 0.1, 0.5]])
    assert camera_distance(near, lookat, CAMERA[1], CAMERA[2], 45.0, 4 / 3) == CAMERA[0]
    tall = np.array([[0.4, 0.0, 2.4]])
    d = camera_distance(tall, lookat, CAMERA[1], CAMERA[2], 45.0, 4 / 3)
    az, el = np.radians(CAMERA[1]), np.radians(CAMERA[2])
    fwd = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    cam = lookat - d * fwd
    v = tall[0] - cam
    right = np.cross(fwd, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, fwd)
    assert abs(v @ up / (v @ fwd) - 0.9 * np.tan(np.radians(22.5))) < 1e-12
    # the Panda stretched up: its bodies need more than the least distance, and get it
    scene = build_scene(prof)
    q = np.zeros(scene.model.nq)
    q[:8] = [0.0, 0.0, 0.0, -0.07, 0.0, 0.0, 0.0, 0.04]  # the arm straight up
    pts = _body_points(scene, [q])
    assert camera_distance(pts, lookat, CAMERA[1], CAMERA[2], 45.0, 4 / 3) > CAMERA[0]
