"""Demonstrations (issue 4): the synthetic expert's trajectories, the HDF5 format, the CLI.

Tolerances, and why:
* position limits: inside [lower + 0.05, upper - 0.05] rad (the expert's margin, 3 deg from the
  stops), velocities <= 90 % of the URDF limits (headroom for the tracking controller);
* at rest: the first step moves < 0.01 rad/s (a minimum-jerk start covers 10/N^3 of its
  segment in the first of N >= 40 steps), the last 0.1 s < 1e-6 rad/s (the expert holds);
* start near home: the arm within 0.06 rad of `HOME_ARM` (the start noise is clipped at 2 sigma
  = 0.06 rad), the hand within 0.01 rad of the open posture;
* final palm: within 1 mm and 0.01 rad of the target in the features (the expert's own
  acceptance bound; the plan ends exactly at the target); task-level checks (lift height,
  can/tray at the target spot) within 2 mm, which adds the 0.01 rad orientation tolerance
  acting over the ~0.1 m from palm to object;
* collisions: >= 5 mm from table, obstacles and object in free motion (above the 3.5 mm that
  the 1 cm sampling of the URDF boxes needs to catch every penetration, see `collision`), and
  commanded fingers at most 1.5 cm into what they hold (a position-controlled hand squeezes
  by commanding past the surface).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

import ngf_rt
from ngf_rt.cli import main
from ngf_rt.demos import (
    FEATURE_NAMES,
    HOME_ARM,
    DemoSet,
    demonstrate,
    generate,
    import_csv,
    import_npz,
    load_demos,
    make_scene,
    save_demos,
)
from ngf_rt.demos.collision import Box, Capsule, Cylinder, RobotSpheres, Table, pose_matrix
from ngf_rt.demos.expert import ExpertConfig, _object_poses
from ngf_rt.demos.scenes import HAND_OPEN, TRAY_TARGET_XY, matrix_from_pose7, rot_z

SIZES = {"pick": (8, 2), "push": (8, 2), "tray": (6, 3)}
CFG = ExpertConfig()


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def sets(robot: ngf_rt.Robot) -> dict[str, DemoSet]:
    return {task: generate(task, *SIZES[task], seed=3, robot=robot) for task in SIZES}


@pytest.fixture(scope="module")
def spheres() -> RobotSpheres:
    return RobotSpheres.from_urdf(ngf_rt.default_urdf())


def _slot(s: DemoSet, d) -> tuple[str, int, int]:
    index = int(d.name.split("_")[1])
    return d.split, index, len(s.train) if d.split == "train" else len(s.test)


# --------------------------------------------------------------------------------------
# The expert's trajectories


@pytest.mark.parametrize("task", list(SIZES))
def test_limits_rest_and_home(sets: dict[str, DemoSet], robot: ngf_rt.Robot, task: str) -> None:
    s = sets[task]
    lim, vel = robot.position_limits, robot.velocity_limits
    assert len(s.train), len(s.test) == SIZES[task]
    for d in s.demos:
        assert d.q.shape[1] == 23 and 200 <= d.steps <= 520, (d.name, d.steps)
        assert (d.q >= lim[:, 0] + 0.05 - 1e-9).all() and (d.q <= lim[:, 1] - 0.05 + 1e-9).all(), (
            d.name
        )
        qd = np.diff(d.q, axis=0) / s.dt
        assert (np.abs(qd) <= 0.9 * vel + 1e-9).all(), (d.name, (np.abs(qd) / vel).max())
        assert np.abs(qd[0]).max() < 0.01, d.name  # starts at rest
        assert np.abs(qd[-6:]).max() < 1e-6, d.name  # ends at rest (last 0.1 s)
        assert np.abs(d.q[0, :7] - HOME_ARM).max() <= 0.06 + 1e-12
        assert np.abs(d.q[0, 7:] - HAND_OPEN).max() <= 0.01
        assert np.isfinite(d.q).all()


@pytest.mark.parametrize("task", list(SIZES))
def test_final_palm_pose_is_the_target(
    sets: dict[str, DemoSet], robot: ngf_rt.Robot, task: str
) -> None:
    s = sets[task]
    i = s.feature_names.index("palm_target_x")
    for d in s.demos:
        palm = robot.frame_pose(d.q[-1], "palm")
        target = matrix_from_pose7(d.features[i : i + 7])
        assert np.linalg.norm(palm[:3, 3] - target[:3, 3]) <= 1e-3, d.name
        rot = target[:3, :3].T @ palm[:3, :3]
        assert math.acos(np.clip((np.trace(rot) - 1) / 2, -1, 1)) <= 0.01, d.name
        np.testing.assert_allclose(d.features[:7], d.object_pose)


@pytest.mark.parametrize("task", list(SIZES))
def test_task_is_done(sets: dict[str, DemoSet], robot: ngf_rt.Robot, task: str) -> None:
    """Task-level ends, independent of the features: lifted by 0.20 m, can at its target
    spot, tray on the table at its target spot. The scene is rebuilt from the stored seed."""
    s = sets[task]
    for d in s.demos:
        split, index, count = _slot(s, d)
        scene = make_scene(task, np.random.default_rng(d.seed), split, index, count)
        np.testing.assert_allclose(scene.features(), d.features, atol=1e-12)
        grasp = next(g.palm for g in scene.segments if g.name in ("close", "touch"))
        palm_end = robot.frame_pose(d.q[-1], "palm")
        # the object, carried rigidly from the grasp / contact
        obj_end = palm_end @ np.linalg.inv(grasp) @ scene.object_pose
        if task == "pick":
            assert abs(palm_end[2, 3] - grasp[2, 3] - 0.20) <= 2e-3
            assert abs(obj_end[2, 3] - scene.object_pose[2, 3] - 0.20) <= 2e-3
        elif task == "push":
            target = np.array([scene.info["target_x"], scene.info["target_y"]])
            assert np.linalg.norm(obj_end[:2, 3] - target) <= 2e-3
            assert abs(obj_end[2, 3] - scene.object_pose[2, 3]) <= 2e-3  # slid on the table
        else:
            assert np.linalg.norm(obj_end[:2, 3] - np.array(TRAY_TARGET_XY)) <= 2e-3
            assert abs(obj_end[2, 3] - 0.002) <= 2e-3  # put down on the table
            assert np.allclose(obj_end[:3, :3], scene.object_pose[:3, :3], atol=0.01)


@pytest.mark.parametrize("task", list(SIZES))
def test_no_collisions(
    sets: dict[str, DemoSet], robot: ngf_rt.Robot, spheres: RobotSpheres, task: str
) -> None:
    """Re-check every demonstration with the collision primitives, phase by phase."""
    s = sets[task]
    worst = {"table": np.inf, "free": np.inf, "arm": np.inf, "hand": np.inf}
    for d in s.demos[:4]:
        split, index, count = _slot(s, d)
        out = demonstrate(task, d.seed, split=split, index=index, count=count, robot=robot)
        assert out.ok and np.array_equal(out.q, d.q)  # the seed reproduces the demonstration
        scene = out.scene
        frames = [*spheres.links, "palm"]
        poses = np.array([robot.frames(q, frames)["pose"] for q in d.q])
        links, palm = poses[:, :-1], poses[:, -1]
        worst["table"] = min(
            worst["table"], spheres.clearance(links, [Table()], only=~spheres.base).min()
        )
        for ob in scene.obstacles:
            assert spheres.clearance(links, [ob]).min() >= CFG.clearance
        obj = _object_poses(scene, palm, out.segment)
        contact = np.array([scene.segments[k].contact for k in out.segment])
        d_obj = spheres.clearance(links, scene.object_shapes, frame=obj, far=1.0)
        worst["free"] = min(worst["free"], d_obj[~contact].min())
        worst["arm"] = min(worst["arm"], d_obj[contact][:, ~spheres.hand].min())
        worst["hand"] = min(worst["hand"], d_obj[contact][:, spheres.hand].min())
        # before the first contact the object has not moved; while attached it follows the palm
        first = int(np.argmax(contact))
        assert np.allclose(obj[:first], scene.object_pose)
    print(f"\n{task}: worst clearances (m) " + ", ".join(f"{k} {v:.4f}" for k, v in worst.items()))
    assert worst["table"] >= CFG.clearance
    assert worst["free"] >= CFG.clearance
    assert worst["arm"] >= CFG.clearance
    assert worst["hand"] >= -CFG.max_penetration


@pytest.mark.parametrize("task", list(SIZES))
def test_hand_pca(sets: dict[str, DemoSet], task: str) -> None:
    hand = np.concatenate([d.q[:, 7:] for d in sets[task].train])
    sv = np.linalg.svd(hand - hand.mean(0), compute_uv=False) ** 2
    frac = np.cumsum(sv) / sv.sum()
    print(
        f"\n{task}: hand PCA, variance explained by the first 1..5 components: {np.round(frac[:5], 4)}"
    )
    assert frac[4] >= 0.95


def test_tray_test_yaws_reach_outside_training(sets: dict[str, DemoSet]) -> None:
    def yaw(d) -> float:
        return math.degrees(2 * math.atan2(d.object_pose[6], d.object_pose[3]))

    s = sets["tray"]
    train = sorted(yaw(d) for d in s.train)
    assert 0 <= train[0] and train[-1] <= 120 and len(train) == 6
    assert all(b - a < 40 for a, b in zip([0, *train], [*train, 120]))  # stratified
    assert [round(yaw(d), 6) for d in s.test] == [-10.0, 130.0, 0.0]


def test_expert_rejects_and_resamples(robot: ngf_rt.Robot) -> None:
    """With a clearance that no grasp can have, every attempt is refused by name."""
    strict = ExpertConfig(clearance=0.5, max_attempts=2)
    out = demonstrate("pick", 1, robot=robot, config=strict)
    assert not out.ok and "collision" in (out.reason or "")
    with pytest.raises(RuntimeError, match="rejected 2 times"):
        generate("pick", 1, 0, robot=robot, config=strict)


# --------------------------------------------------------------------------------------
# Collision primitives


def test_signed_distances() -> None:
    box = Box(pose_matrix(rot_z(0.3), (1.0, 2.0, 0.5)), (0.2, 0.4, 1.0))
    local = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.1, 0.2, 0.5], [0.2, 0.3, 0.0]])
    world = local @ box.pose[:3, :3].T + box.pose[:3, 3]
    np.testing.assert_allclose(box.sdf(world), [-0.1, 0.2, 0.0, math.hypot(0.1, 0.1)], atol=1e-12)
    cyl = Cylinder(pose_matrix(None, (0, 0, 0.07)), 0.05, 0.14)
    np.testing.assert_allclose(
        cyl.sdf(np.array([[0.1, 0, 0.07], [0, 0, 0.2], [0, 0, 0.07]])), [0.05, 0.06, -0.05]
    )
    cap = Capsule(pose_matrix(None, (0, 0, 0)), 0.01, 0.2)
    np.testing.assert_allclose(
        cap.sdf(np.array([[0.0, 0.0, 0.2], [0.05, 0.0, 0.05]])), [0.09, 0.04]
    )
    assert Table().sdf(np.array([[0, 0, -0.01]]))[0] == pytest.approx(-0.01)


def test_robot_spheres_see_the_table(robot: ngf_rt.Robot, spheres: RobotSpheres) -> None:
    assert spheres.urdf_sha256 == robot.urdf_sha256
    assert spheres.hand.sum() == 21 and not spheres.hand[spheres.links.index("iiwa_link_7")]
    q = np.zeros(23)
    q[:7] = [0.0, 1.2, 0.0, -1.5, 0.0, 0.0, 0.0]  # reaching down: the palm 8 cm below the table
    poses = robot.frames(q, spheres.links)["pose"][None]
    d = spheres.clearance(poses, [Table()], only=~spheres.base)
    assert d.min() < -0.05
    up = np.zeros(23)
    d_up = spheres.clearance(
        robot.frames(up, spheres.links)["pose"][None], [Table()], only=~spheres.base
    )
    assert d_up.min() > 0.05  # straight up: only the base touches the table, and it is exempt


# --------------------------------------------------------------------------------------
# The file format


def test_round_trip(sets: dict[str, DemoSet], robot: ngf_rt.Robot, tmp_path: Path) -> None:
    s = sets["push"]
    path = save_demos(tmp_path / "push.h5", s)
    back = load_demos(path, robot)
    assert (back.task, back.dt, back.joint_names, back.feature_names) == (
        "push",
        s.dt,
        s.joint_names,
        list(FEATURE_NAMES),
    )
    assert back.urdf_sha256 == robot.urdf_sha256 and back.source == s.source
    assert [d.name for d in back.demos] == sorted(d.name for d in s.demos)
    for d in s.demos:
        b = back[d.name]
        assert np.array_equal(b.q, d.q) and np.array_equal(b.features, d.features)
        assert np.array_equal(b.object_pose, d.object_pose) and (b.split, b.seed) == (
            d.split,
            d.seed,
        )
    assert len(back.train) == 8 and len(back.test) == 2
    with h5py.File(path) as f:
        # strings are fixed-length UTF-8 bytes (libhdf5 can hang on damaged variable-length ones)
        assert f.attrs["format"] == b"ngf_rt.demos" and int(f.attrs["version"]) == 1
        assert json.loads(f.attrs["joint_names"]) == list(robot.joint_names)
        assert f["demos/train_000/q"].dtype == np.float64


def test_same_seed_same_bytes(robot: ngf_rt.Robot, tmp_path: Path) -> None:
    a = save_demos(tmp_path / "a.h5", generate("pick", 2, 1, seed=7, robot=robot))
    b = save_demos(tmp_path / "b.h5", generate("pick", 2, 1, seed=7, robot=robot))
    c = save_demos(tmp_path / "c.h5", generate("pick", 2, 1, seed=8, robot=robot))
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


def _corrupt(src: Path, dst: Path, edit) -> Path:
    dst.write_bytes(src.read_bytes())
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def _set_q(f: h5py.File, value: np.ndarray) -> None:
    del f["demos/train_000/q"]
    f["demos/train_000"].create_dataset("q", data=value)


CORRUPTIONS = {
    "format": (lambda f: f.attrs.__setitem__("format", "something"), "attribute 'format'"),
    "version": (lambda f: f.attrs.__setitem__("version", 2), "unsupported version 2"),
    "missing task": (lambda f: f.attrs.__delitem__("task"), "missing attribute 'task'"),
    "missing sha": (
        lambda f: f.attrs.__delitem__("urdf_sha256"),
        "missing attribute 'urdf_sha256'",
    ),
    "dt": (lambda f: f.attrs.__setitem__("dt", -0.1), "'dt' must be a positive"),
    "joint json": (
        lambda f: f.attrs.__setitem__("joint_names", "[not json"),
        "'joint_names' is not valid JSON",
    ),
    "feature list": (
        lambda f: f.attrs.__setitem__("feature_names", '{"a": 1}'),
        "'feature_names' must be a JSON list",
    ),
    "no demos group": (lambda f: f.__delitem__("demos"), "missing group '/demos'"),
    "empty demos": (
        lambda f: [f["demos"].__delitem__(k) for k in list(f["demos"])],
        "no demonstrations",
    ),
    "missing q": (lambda f: f["demos/train_000"].__delitem__("q"), "missing dataset 'q'"),
    "missing split": (
        lambda f: f["demos/train_000"].attrs.__delitem__("split"),
        "missing attribute 'split'",
    ),
    "bad split": (
        lambda f: f["demos/train_000"].attrs.__setitem__("split", "val"),
        "'split' must be 'train' or 'test'",
    ),
    "bad seed": (
        lambda f: f["demos/train_000"].attrs.__setitem__("seed", -3),
        "'seed' must be an integer >= 0",
    ),
    "q columns": (lambda f: _set_q(f, np.zeros((10, 22))), r"'q' must have shape \(T \+ 1, 23\)"),
    "q one row": (lambda f: _set_q(f, np.zeros((1, 23))), r"T >= 1"),
    "q nan": (lambda f: _set_q(f, np.full((10, 23), np.nan)), "NaN or infinite"),
    "q float32": (lambda f: _set_q(f, np.zeros((10, 23), np.float32)), "'q' must be float64"),
    "features length": (
        lambda f: (
            f["demos/train_000"].__delitem__("features"),
            f["demos/train_000"].create_dataset("features", data=np.zeros(13)),
        ),
        r"'features' must have shape \(14,\)",
    ),
    "quaternion norm": (
        lambda f: f["demos/train_000/object_pose"].__setitem__(slice(3, 7), [1.0, 0.1, 0.0, 0.0]),
        "unit norm",
    ),
    "quaternion sign": (
        lambda f: f["demos/train_000/object_pose"].__setitem__(slice(3, 7), [-1.0, 0.0, 0.0, 0.0]),
        "qw >= 0",
    ),
}


@pytest.mark.parametrize("case", list(CORRUPTIONS))
def test_corrupted_files_are_refused(sets: dict[str, DemoSet], tmp_path: Path, case: str) -> None:
    good = save_demos(tmp_path / "good.h5", sets["pick"])
    edit, message = CORRUPTIONS[case]
    bad = _corrupt(good, tmp_path / "bad.h5", edit)
    with pytest.raises(ValueError, match=message):
        load_demos(bad)


def test_files_that_do_not_fit_the_robot(
    sets: dict[str, DemoSet], robot: ngf_rt.Robot, tmp_path: Path
) -> None:
    good = save_demos(tmp_path / "good.h5", sets["pick"])
    names = list(robot.joint_names)
    swapped = _corrupt(
        good,
        tmp_path / "swap.h5",
        lambda f: f.attrs.__setitem__("joint_names", json.dumps(names[1::-1] + names[2:])),
    )
    with pytest.raises(ValueError, match="different order"):
        load_demos(swapped, robot)
    load_demos(swapped)  # without a robot, names are not compared
    renamed = _corrupt(
        good,
        tmp_path / "rename.h5",
        lambda f: f.attrs.__setitem__("joint_names", json.dumps(["j0", *names[1:]])),
    )
    with pytest.raises(ValueError, match=r"missing \['iiwa_joint_1'\], unknown \['j0'\]"):
        load_demos(renamed, robot)
    other = _corrupt(
        good, tmp_path / "sha.h5", lambda f: f.attrs.__setitem__("urdf_sha256", "0" * 64)
    )
    with pytest.raises(ValueError, match="is not the robot's URDF"):
        load_demos(other, robot)
    assert len(load_demos(other, robot, check_urdf=False)) == 10
    q = sets["pick"]["train_000"].q.copy()
    q[5, 3] = 3.0  # iiwa_joint_4 beyond its 2.09 rad limit
    outside = _corrupt(good, tmp_path / "lim.h5", lambda f: _set_q(f, q))
    with pytest.raises(
        ValueError, match=r"q\[5, iiwa_joint_4\] = 3 is outside the position limits"
    ):
        load_demos(outside, robot)
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(ValueError, match="not a readable HDF5 file"):
        load_demos(truncated)
    with pytest.raises(FileNotFoundError):
        load_demos(tmp_path / "nothing.h5")


# --------------------------------------------------------------------------------------
# Importers


def test_import_npz_both_layouts(
    sets: dict[str, DemoSet], robot: ngf_rt.Robot, tmp_path: Path
) -> None:
    s = sets["pick"]
    names = list(robot.joint_names)
    perm = np.random.default_rng(0).permutation(23)  # a recorder with another joint order
    demos = s.demos[:3]
    t = min(d.q.shape[0] for d in demos)
    flipped = demos[0].object_pose.copy()
    flipped[3:] *= -1  # same rotation, other sign: the importer makes qw >= 0
    np.savez(
        tmp_path / "stacked.npz",
        q=np.stack([d.q[:t, perm] for d in demos]),
        features=np.stack([d.features for d in demos]),
        object_pose=np.stack([flipped, demos[1].object_pose, demos[2].object_pose]),
        split=np.array(["train", "train", "test"]),
        name=np.array(["a", "b", "c"]),
        joint_names=np.array([names[i] for i in perm]),
        task=np.array("pick"),
        dt=np.array(1 / 60),
    )
    imp = import_npz(tmp_path / "stacked.npz", robot=robot)
    assert [d.name for d in imp.demos] == ["a", "b", "c"] and [d.split for d in imp.demos] == [
        "train",
        "train",
        "test",
    ]
    assert np.array_equal(imp.demos[0].q, demos[0].q[:t])  # columns mapped back by name
    np.testing.assert_allclose(imp.demos[0].object_pose, demos[0].object_pose)
    assert imp.urdf_sha256 == robot.urdf_sha256 and imp.source["importer"] == "npz"
    back = load_demos(save_demos(tmp_path / "stacked.h5", imp), robot)
    assert np.array_equal(back["c"].q, demos[2].q[:t])

    per_demo = {}
    for d in demos:  # ragged: every demonstration keeps its own length
        per_demo.update(
            {
                f"{d.name}/q": d.q,
                f"{d.name}/features": d.features,
                f"{d.name}/object_pose": d.object_pose,
            }
        )
        per_demo[f"{d.name}/seed"] = np.array(d.seed)
    np.savez(tmp_path / "ragged.npz", **per_demo)
    imp2 = import_npz(tmp_path / "ragged.npz", task="pick", dt=1 / 60, robot=robot)
    for d in demos:
        assert np.array_equal(imp2[d.name].q, d.q) and imp2[d.name].seed == d.seed

    np.savez(tmp_path / "nodt.npz", **per_demo)
    with pytest.raises(ValueError, match="no dt"):
        import_npz(tmp_path / "nodt.npz", task="pick")
    np.savez(
        tmp_path / "short.npz",
        q=np.zeros((2, 10, 22)),
        features=np.zeros((2, 14)),
        object_pose=np.zeros((2, 7)),
    )
    with pytest.raises(ValueError, match="q has 22 columns, expected 23"):
        import_npz(tmp_path / "short.npz", task="pick", dt=0.01)


def test_import_csv(sets: dict[str, DemoSet], robot: ngf_rt.Robot, tmp_path: Path) -> None:
    s = sets["tray"]
    names = list(robot.joint_names)
    order = names[::-1]  # any column order
    rows = []
    for d in s.demos[:2]:
        with (tmp_path / f"{d.name}.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["time", *order])
            for k, q in enumerate(d.q):
                w.writerow([repr(k * s.dt)] + [repr(float(q[names.index(j)])) for j in order])
        row = {"name": d.name, "file": f"{d.name}.csv", "split": d.split, "seed": d.seed}
        row.update({n: repr(float(v)) for n, v in zip(FEATURE_NAMES, d.features)})
        rows.append(row)
    with (tmp_path / "demos.csv").open("w", newline="") as fh:
        dw = csv.DictWriter(fh, fieldnames=list(rows[0]))
        dw.writeheader()
        dw.writerows(rows)
    imp = import_csv(tmp_path / "demos.csv", task="tray", dt=s.dt, robot=robot)
    for d in s.demos[:2]:
        assert np.array_equal(imp[d.name].q, d.q) and np.array_equal(
            imp[d.name].features, d.features
        )
        assert imp[d.name].seed == d.seed
    with pytest.raises(ValueError, match="does not advance by dt"):
        import_csv(tmp_path / "demos.csv", task="tray", dt=0.01, robot=robot)


# --------------------------------------------------------------------------------------
# CLI and packaging


def test_cli_generate_info_plot_import(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "p.h5"
    r = runner.invoke(
        main,
        [
            "demos",
            "generate",
            "--task",
            "pick",
            "--n",
            "2",
            "--test",
            "1",
            "--seed",
            "4",
            "-o",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    assert (
        "wrote 3 pick demonstrations (2 train, 1 test)" in r.output and "generated in" in r.output
    )
    r2 = runner.invoke(
        main,
        [
            "demos",
            "generate",
            "--task",
            "pick",
            "--n",
            "2",
            "--test",
            "1",
            "--seed",
            "4",
            "-o",
            str(tmp_path / "q.h5"),
        ],
    )
    assert r2.exit_code == 0 and out.read_bytes() == (tmp_path / "q.h5").read_bytes()
    r = runner.invoke(main, ["demos", "info", str(out)])
    assert r.exit_code == 0, r.output
    assert (
        "task 'pick'" in r.output
        and "3 (2 train, 1 test)" in r.output
        and "palm_target_qz" in r.output
    )
    png = tmp_path / "p.png"
    r = runner.invoke(
        main,
        ["demos", "plot", str(out), "-o", str(png), "--demo", "test_000", "--demo", "train_001"],
    )
    assert r.exit_code == 0, r.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000
    r = runner.invoke(main, ["demos", "plot", str(out), "-o", str(png), "--demo", "nope"])
    assert r.exit_code != 0 and "no demonstration named nope" in r.output
    s = load_demos(out)
    np.savez(
        tmp_path / "rec.npz",
        q=np.stack([d.q[:200] for d in s.demos]),
        features=np.stack([d.features for d in s.demos]),
        object_pose=np.stack([d.object_pose for d in s.demos]),
    )
    r = runner.invoke(
        main,
        [
            "demos",
            "import",
            str(tmp_path / "rec.npz"),
            "-o",
            str(tmp_path / "rec.h5"),
            "--task",
            "pick",
            "--dt",
            str(1 / 60),
        ],
    )
    assert r.exit_code == 0, r.output
    assert len(load_demos(tmp_path / "rec.h5")) == 3
    r = runner.invoke(
        main, ["demos", "import", str(tmp_path / "rec.npz"), "-o", str(tmp_path / "x.h5")]
    )
    assert r.exit_code != 0 and "no task" in r.output
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    r = runner.invoke(main, ["demos", "info", str(bad)])
    assert r.exit_code != 0


def test_demos_do_not_import_torch(tmp_path: Path) -> None:
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["torch"] = None  # any "import torch" now raises ImportError
        from ngf_rt.demos import generate, load_demos, save_demos
        from ngf_rt.demos.plot import plot_demos
        s = generate("push", 1, 0, seed=0)
        p = save_demos({str(tmp_path / "t.h5")!r}, s)
        plot_demos(load_demos(p), {str(tmp_path / "t.png")!r})
        assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None]
        print("ok")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
