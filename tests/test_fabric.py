"""`ngf_rt.Fabric` from Python: the hand-designed geometric fabric (docs/fabric.md).

The terms' formulas, the 50-target convergence study and the allocation check live in Rust
(crates/fabric-core/tests/fabric.rs); these tests cover the binding: arguments, errors, the
config, a rollout that converges within the limits, and `Controller(fabric)`.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

import ngf_rt
from conftest import REFERENCE_ROBOTS

CONFIG = Path(ngf_rt.__file__).parent / "data" / "fabric_kuka_allegro.json"


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def fabric(robot: ngf_rt.Robot) -> ngf_rt.Fabric:
    return ngf_rt.Fabric(robot)


def home(fabric: ngf_rt.Fabric) -> np.ndarray:
    return np.asarray(fabric.config()["default_config"], dtype=np.float64)


def pose(robot: ngf_rt.Robot, q: np.ndarray, frame: str = "palm") -> np.ndarray:
    """(x, y, z, qw, qx, qy, qz) of `frame` (the palm by default)."""
    t = robot.frame_pose(q, frame)
    r = t[:3, :3]
    w = 0.5 * np.sqrt(max(1e-12, 1.0 + np.trace(r)))
    x, y, z = (
        (r[2, 1] - r[1, 2]) / (4 * w),
        (r[0, 2] - r[2, 0]) / (4 * w),
        (r[1, 0] - r[0, 1]) / (4 * w),
    )
    return np.concatenate([t[:3, 3], [w, x, y, z]])


def test_properties_and_the_config(fabric: ngf_rt.Fabric, robot: ngf_rt.Robot) -> None:
    assert fabric.dof == 23 and fabric.joint_names == robot.joint_names
    assert fabric.palm_frame == "palm" and len(fabric.hand_joints) == 16
    assert fabric.n_features == 23 and fabric.dt == 0.01
    cfg = fabric.config()
    on_disk = json.loads(CONFIG.read_text())
    assert cfg["position"]["gain"] == on_disk["position"]["gain"]
    assert not any(k.startswith("_") for k in cfg)
    pairs = fabric.collision_pairs
    assert ("iiwa_link_2", "index_tip") in pairs and len(pairs) > 100
    assert "Fabric(dof=23" in repr(fabric)
    # a dict is laid over the defaults; a path is a complete file
    f2 = ngf_rt.Fabric(robot, config={"position": {"gain": 5.0}, "dt": 0.02})
    assert f2.config()["position"]["gain"] == 5.0 and f2.dt == 0.02
    assert ngf_rt.Fabric(robot, config=CONFIG).config() == cfg
    assert ngf_rt.Fabric().dof == 23  # None: the bundled robot


@pytest.mark.parametrize(
    ("config", "needle"),
    [
        ({"position": {"gian": 5.0}}, 'unknown key "position.gian"'),
        ({"limits": {"engage": -1.0}}, '"limits.engage" must be > 0'),
        ({"palm_frame": "hand"}, 'no frame "hand"'),
        ({"default_config": [0.0] * 3}, "has 3 values, the robot 23"),
        ({"hand_joints": ["pinky"]}, 'no joint "pinky"'),
    ],
)
def test_bad_configs_are_refused_naming_the_key(
    robot: ngf_rt.Robot, config: dict, needle: str
) -> None:
    with pytest.raises(ValueError, match="fabric config") as e:
        ngf_rt.Fabric(robot, config=config)
    assert needle in str(e.value)


def test_a_missing_file_and_a_bad_type(robot: ngf_rt.Robot, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read"):
        ngf_rt.Fabric(robot, config=tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ValueError, match="not valid JSON"):
        ngf_rt.Fabric(robot, config=bad)
    with pytest.raises(ValueError, match="None, a dict, or the path"):
        ngf_rt.Fabric(robot, config=3)


def test_another_robot_needs_its_own_config() -> None:
    panda = ngf_rt.Robot(REFERENCE_ROBOTS["panda"]())
    with pytest.raises(ValueError, match="give config= for another robot"):
        ngf_rt.Fabric(panda)
    home = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8, 0.02]
    cfg = {
        "palm_frame": "panda_hand_tcp",
        "hand_joints": ["panda_finger_joint1"],
        "default_config": home,
    }
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        f = ngf_rt.Fabric(panda, config=cfg)
    assert any("mesh" in str(x.message) for x in w)  # its collisions are meshes
    target = pose(panda, np.asarray(home), "panda_hand_tcp") + np.array(
        [0.1, 0.1, -0.1, 0, 0, 0, 0]
    )
    qs, _ = f.rollout(home, np.zeros(8), target, 400, 0.01)
    f.acceleration(qs[-1], np.zeros(8), target)
    assert f.info()["position_error"] < 0.005


def test_acceleration_and_rollout(fabric: ngf_rt.Fabric, robot: ngf_rt.Robot) -> None:
    q0 = home(fabric)
    rng = np.random.default_rng(3)
    q = q0.copy()
    q[:7] += rng.uniform(-0.4, 0.4, 7)
    target = pose(robot, q)
    a = fabric.acceleration(q0, np.zeros(23), target)
    assert a.shape == (23,) and a.dtype == np.float64 and np.all(np.isfinite(a))
    # lists work, the same inputs give the same bits, and the first rollout step is a
    np.testing.assert_array_equal(fabric.acceleration(list(q0), [0.0] * 23, list(target)), a)
    qs, qds = fabric.rollout(q0, np.zeros(23), target, 400, 0.01)
    assert qs.shape == qds.shape == (401, 23)
    np.testing.assert_array_equal(qds[1], 0.01 * a)
    lim = robot.position_limits
    assert np.all(qs > lim[:, 0]) and np.all(qs < lim[:, 1])
    assert np.all(np.abs(qds) < robot.velocity_limits)
    fabric.acceleration(qs[-1], qds[-1], target)
    info = fabric.info()
    assert info["position_error"] < 0.005 and info["orientation_error"] < 0.05, info
    c = fabric.clearances(qs[-1])
    assert c["table"] > 0 and c["pair"] > 0 and len(c["pair_links"]) == 2
    # a hand target moves the hand there
    hand = home(fabric)[7:] + 0.3
    qs, _ = fabric.rollout(q0, np.zeros(23), target, 300, hand_target=hand)
    np.testing.assert_allclose(qs[-1][7:], hand, atol=0.02)


def test_bad_inputs_are_value_errors(fabric: ngf_rt.Fabric) -> None:
    q0, z = home(fabric), np.zeros(23)
    t = np.array([0.5, 0.0, 0.3, 0.0, 1.0, 0.0, 0.0])
    for args, needle in [
        ((q0, z, t[:6]), "palm_target has 6 values, expected 7"),
        ((q0, z, np.r_[t[:3], 0, 0, 0, 0]), "quaternion"),
        ((q0, z, np.r_[t[:6], np.nan]), "palm_target[6] is not finite"),
        ((q0[:5], z, t), "q has length 5"),
        ((np.r_[q0[:-1], np.inf], z, t), "is not finite"),
        ((q0, z, "xyz"), "palm_target must be a 1-D array"),
    ]:
        with pytest.raises(ValueError) as e:
            fabric.acceleration(*args)
        assert needle in str(e.value), (needle, str(e.value))
    with pytest.raises(ValueError, match="hand_target has 3 values, expected 16"):
        fabric.acceleration(q0, z, t, [0.0] * 3)
    with pytest.raises(ValueError, match="steps must be >= 0"):
        fabric.rollout(q0, z, t, -1)
    with pytest.raises(ValueError, match="dt must be a positive"):
        fabric.rollout(q0, z, t, 3, 0.0)


def test_a_target_outside_the_workspace(fabric: ngf_rt.Fabric, robot: ngf_rt.Robot) -> None:
    q0 = home(fabric)
    far = np.array([3.0, -2.0, -1.0, 0.3, 0.1, 0.9, 0.2])
    qs, qds = fabric.rollout(q0, np.zeros(23), far, 600, 0.01)
    assert np.all(np.isfinite(qs)) and np.all(np.isfinite(qds))
    lim = robot.position_limits
    assert np.all(qs > lim[:, 0]) and np.all(qs < lim[:, 1])
    assert np.all(np.abs(qds) < robot.velocity_limits)
    assert min(fabric.clearances(q)["table"] for q in qs[::20]) > 0


def test_the_controller_steps_the_fabric(fabric: ngf_rt.Fabric, robot: ngf_rt.Robot) -> None:
    q0 = home(fabric)
    target = pose(robot, q0) + np.array([0.1, -0.1, -0.05, 0, 0, 0, 0])
    p = fabric.features(target)
    assert p.shape == (23,)
    np.testing.assert_array_equal(p[7:], q0[7:])
    ctl = ngf_rt.Controller(fabric, robot, integration="policy_dt")
    with pytest.raises(ValueError, match="length"):
        ctl.reset(q0, np.zeros(23), p[:7])
    ctl.reset(q0, np.zeros(23), p)
    q, qd = q0.copy(), np.zeros(23)
    for _ in range(2500):  # an ideal plant: the measurement is the command
        cmd = ctl.step(q, qd)
        assert not cmd.fault
        q, qd = cmd.q, cmd.qd
    err = np.linalg.norm(robot.frame_pose(q, "palm")[:3, 3] - target[:3])
    assert err < 0.005
    other = ngf_rt.Robot.from_string(robot.urdf.replace("kuka_allegro", "other", 1))
    with pytest.raises(ValueError, match="different URDF"):
        ngf_rt.Controller(fabric, other)
    with pytest.raises(TypeError, match="Policy, an ngf_rt.Fabric or None"):
        ngf_rt.Controller("policy.safetensors", robot)  # type: ignore[arg-type]
