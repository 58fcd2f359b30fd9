"""The hand-designed fabric's step from Python, and the same update in tud-amr `fabrics`.

Times, in one process and interleaved (bench/_timing.py):

* `ngf_rt.Fabric.acceleration` for the bundled 23-DOF robot (palm pose and hand targets,
  joint limits and speed limits, posture, table and 333 self-collision pairs), and the
  controller tick that steps it (`Controller.last_tick_ns`: the Rust tick alone);
* for a 7-DOF arm (example-robot-data's Panda, its fingers removed): `ngf_rt.Fabric` with a
  position and an orientation target, the joint limits, the posture and a table plane, and,
  when tud-amr `fabrics` imports (`pip install fabrics`; it pulls casadi, numba and more, so
  it is not a dependency of ngf_rt: install it in a separate environment and run this script
  there with PYTHONPATH=python and --panda), `ParameterizedFabricPlanner.compute_action` with the
  corresponding terms (a position goal, an orientation sub-goal, the joint limits, a plane
  constraint on five links): the ratio is printed.

    python3 bench/fabric_speed.py [--calls 20000] [--panda panda.urdf]
"""

from __future__ import annotations

import argparse
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

import ngf_rt

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import time_interleaved  # noqa: E402

ERD = "cmeel.prefix/share/example-robot-data/robots/panda_description/urdf/panda.urdf"
PANDA_HOME = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8]


def panda_urdf(given: Path | None) -> str | None:
    """example-robot-data's Panda without its fingers (7 DOF), or None when it is missing."""
    for path in [given] if given else [Path(e) / ERD for e in sys.path]:
        if path.is_file():
            root = ET.fromstring(path.read_text())
            for tag in ("link", "joint"):
                for el in list(root.findall(tag)):
                    if "finger" in el.get("name", ""):
                        root.remove(el)
            return ET.tostring(root, encoding="unicode")
    return None


def palm_pose(robot: ngf_rt.Robot, q: np.ndarray, frame: str) -> np.ndarray:
    t = robot.frame_pose(q, frame)
    r = t[:3, :3]
    w = 0.5 * np.sqrt(max(1e-12, 1.0 + np.trace(r)))
    x, y, z = (
        (r[2, 1] - r[1, 2]) / (4 * w),
        (r[0, 2] - r[2, 0]) / (4 * w),
        (r[1, 0] - r[0, 1]) / (4 * w),
    )
    return np.concatenate([t[:3, 3], [w, x, y, z]])


def tud_amr_planner(urdf: str, robot: ngf_rt.Robot) -> tuple[object, dict] | None:
    """tud-amr's planner for the 7-DOF arm and its compute_action arguments, or None."""
    try:
        from fabrics.planner.parameterized_planner import ParameterizedFabricPlanner
        from forwardkinematics.urdfFks.generic_urdf_fk import GenericURDFFk
        from mpscenes.goals.goal_composition import GoalComposition
    except ImportError as e:
        print(f"tud-amr fabrics: not importable here ({e}); see the module doc")
        return None
    fk = GenericURDFFk(urdf, root_link="panda_link0", end_links=["panda_hand"])
    planner = ParameterizedFabricPlanner(7, fk)
    goal = GoalComposition(
        name="goal",
        content_dict={
            "subgoal0": {
                "weight": 1.0,
                "is_primary_goal": True,
                "indices": [0, 1, 2],
                "parent_link": "panda_link0",
                "child_link": "panda_hand",
                "desired_position": [0.5, 0.1, 0.4],
                "epsilon": 0.01,
                "type": "staticSubGoal",
            },
            "subgoal1": {
                "weight": 5.0,
                "is_primary_goal": False,
                "indices": [0, 1, 2],
                "parent_link": "panda_link7",
                "child_link": "panda_hand",
                "desired_position": [0.0, 0.0, 0.107],
                "epsilon": 0.01,
                "type": "staticSubGoal",
            },
        },
    )
    links = ["panda_link3", "panda_link4", "panda_link5", "panda_link7", "panda_hand"]
    planner.set_components(
        collision_links=links,
        goal=goal,
        number_obstacles=0,
        number_plane_constraints=1,
        limits=[list(lim) for lim in robot.position_limits],
    )
    planner.concretize()
    args = {
        "x_goal_0": np.array([0.5, 0.1, 0.4]),
        "weight_goal_0": 1.0,
        "x_goal_1": np.array([0.0, 0.0, 0.107]),
        "weight_goal_1": 5.0,
        "constraint_0": np.array([0.0, 0.0, 1.0, 0.0]),
        "radius_body_links": dict.fromkeys(links, 0.08),
    }
    return planner, args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument(
        "--panda",
        type=Path,
        default=None,
        help="the Panda's URDF (default: example-robot-data's, found on sys.path)",
    )
    a = ap.parse_args()
    calls, warm, block = a.calls, 500, 200

    # the bundled 23-DOF robot
    robot = ngf_rt.Robot(ngf_rt.default_urdf())
    fabric = ngf_rt.Fabric(robot)
    q0 = np.asarray(fabric.config()["default_config"])
    target = palm_pose(robot, q0, "palm") + np.array([0.1, -0.15, -0.1, 0, 0, 0, 0])
    qs, qds = fabric.rollout(q0, np.zeros(23), target, 30, 0.01)  # a state mid-reach
    q, qd = qs[-1], qds[-1]
    ctl = ngf_rt.Controller(fabric, robot)
    ctl.reset(q, qd, fabric.features(target))
    ticks: list[int] = []

    def tick() -> None:
        ctl.step(q, qd)
        ticks.append(ctl.last_tick_ns)

    st = time_interleaved(
        [
            ("acceleration", lambda: fabric.acceleration(q, qd, target)),
            ("controller tick", tick),
        ],
        calls,
        warm,
        block,
    )
    core = np.median(ticks[warm:]) / 1e3
    print(f"23-DOF kuka_allegro ({len(fabric.collision_pairs)} collision pairs):")
    for k, s in st.items():
        print(f"  {k:>16}: median {s.median_us:7.2f} us, p99 {s.p99_us:7.2f} us (Python call)")
    print(f"  {'Rust tick':>16}: median {core:7.2f} us (Controller.last_tick_ns)")

    urdf = panda_urdf(a.panda)
    if urdf is None:
        print("7-DOF comparison skipped: example-robot-data's Panda is not installed")
        return
    panda = ngf_rt.Robot.from_string(urdf)
    cfg = {
        "palm_frame": "panda_hand",
        "hand_joints": [],
        "default_config": PANDA_HOME,
        "fingers": {"enabled": False},
    }
    pf = ngf_rt.Fabric(panda, config=cfg)
    pq = np.asarray(PANDA_HOME)
    pt = palm_pose(panda, pq, "panda_hand") + np.array([0.1, 0.1, -0.1, 0, 0, 0, 0])
    pqd = np.full(7, 0.1)
    fns = [("ngf_rt.Fabric", lambda: pf.acceleration(pq, pqd, pt))]
    tud = tud_amr_planner(urdf, panda)
    if tud is not None:
        planner, args = tud
        qa = np.array(PANDA_HOME)
        act = planner.compute_action(q=qa, qdot=pqd, **args)  # type: ignore[attr-defined]
        assert np.all(np.isfinite(act)), act
        fns.append(
            ("tud-amr fabrics", lambda: planner.compute_action(q=qa, qdot=pqd, **args))  # type: ignore[attr-defined]
        )
    st = time_interleaved(fns, calls if tud is None else max(2000, calls // 10), warm, block)
    print("7-DOF Panda arm:")
    for k, s in st.items():
        print(f"  {k:>16}: median {s.median_us:7.2f} us, p99 {s.p99_us:7.2f} us (Python call)")
    if tud is not None:
        r = st["tud-amr fabrics"].median_us / st["ngf_rt.Fabric"].median_us
        print(f"  ratio (tud-amr / ngf_rt): {r:.1f}x")


if __name__ == "__main__":
    main()
