"""Robot descriptions nobody on the project wrote (the reliability issue): every URDF that
example-robot-data ships and pinocchio accepts loads in `ngf_rt.Robot` and agrees with
pinocchio. The list is enumerated from the installed package, not picked by hand.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pinocchio as pin
import pytest

import ngf_rt
from conftest import erd_robots_dir
from test_kinematics_vs_pinocchio import TOL, make_pair, worst_errors


def _pinocchio_accepts(path: Path) -> bool:
    try:
        pin.buildModelFromUrdf(str(path))
    except Exception:  # noqa: BLE001 - pinocchio raises plain RuntimeErrors / ValueErrors
        return False
    return True


ERD = sorted(erd_robots_dir().rglob("*.urdf"))
ACCEPTED = [p for p in ERD if _pinocchio_accepts(p)]


def test_the_package_ships_robots():
    assert len(ERD) > 50 and len(ACCEPTED) > 50  # the enumeration found the package


@pytest.mark.parametrize(
    "path", ACCEPTED, ids=[str(p.relative_to(erd_robots_dir())) for p in ACCEPTED]
)
def test_every_pinocchio_urdf_loads_and_agrees(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # e.g. a mimic of an undefined joint
        pair = make_pair(path)
    worst = worst_errors(pair, 3, check_calls=False)
    for key, tol in TOL.items():
        assert worst[key] <= tol, f"{path.name} {key}: {worst[key]:.3e} > {tol:.0e}"


def test_visuals_materials_and_textures_are_ignored(tmp_path):
    """The humanoid case of the issue: `<material>` with an empty `<texture />`."""
    text = (ngf_rt.default_urdf()).read_text()
    text = text.replace(
        "<link ", '<material name="skin"><texture /></material>\n  <link ', 1
    ).replace("</robot>", '<gazebo><plugin name="p"/></gazebo></robot>')
    path = tmp_path / "odd.urdf"
    path.write_text(text)
    robot = ngf_rt.Robot(path)
    assert robot.dof == 23 and robot.warnings == []


def test_mimic_of_an_undefined_joint_warns():
    urdf = """<robot name="r"><link name="a"/><link name="b"/>
      <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/>
      <mimic joint="nobody"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      </robot>"""
    with pytest.warns(UserWarning, match='mimics joint "nobody", which is not defined'):
        robot = ngf_rt.Robot.from_string(urdf)
    assert robot.joint_names == ["j"] and len(robot.warnings) == 1


def test_deeply_nested_document_is_refused_not_a_crash():
    urdf = '<robot name="r">' + "<a>" * 100_000 + "</a>" * 100_000 + "</robot>"
    with pytest.raises(ngf_rt.UrdfError, match="nested more than 64 levels"):
        ngf_rt.Robot.from_string(urdf)


def test_memory_is_linear_in_the_number_of_links():
    """A 10 000-link chain (the fuzzing find: construction memory grew quadratically, GBs)."""
    import subprocess
    import sys
    import textwrap

    script = textwrap.dedent(
        """
        import resource, time
        import ngf_rt
        n = 10_000
        links = "".join(f'<link name="l{i}"/>' for i in range(n + 1))
        joints = "".join(
            f'<joint name="j{i}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
            f'<origin xyz="0 0 0.01"/><axis xyz="0 0 1"/>'
            f'<limit lower="-1" upper="1" effort="1" velocity="1"/></joint>'
            for i in range(n)
        )
        before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        r = ngf_rt.Robot.from_string(f'<robot name="long">{links}{joints}</robot>')
        grown = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before
        assert r.dof == n
        print(grown)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert int(out.stdout) < 300_000, f"{out.stdout} KiB for 10 000 links"
