"""Bad input to ngf_rt.Robot: every case raises the right exception with a message that names
the problem, and a robot that refused a call still works afterwards ("bad input loses nothing").
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import ngf_rt

N = 23  # dof of the bundled kuka_allegro robot
FRAME = "index_tip"

# ---------------------------------------------------------------------------------------------
# URDF loading
# ---------------------------------------------------------------------------------------------


def link(name: str) -> str:
    return f'<link name="{name}"/>'


def joint(
    name: str,
    parent: str,
    child: str,
    kind: str = "revolute",
    axis: str = "0 0 1",
    extra: str = "",
) -> str:
    return (
        f'<joint name="{name}" type="{kind}">'
        f'<parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="{axis}"/>'
        f'<limit lower="-1" upper="1" velocity="1" effort="1"/>{extra}'
        "</joint>"
    )


def robot(*parts: str) -> str:
    return '<?xml version="1.0"?>\n<robot name="bad">' + "".join(parts) + "</robot>"


def test_good_inline_urdf_loads() -> None:
    # Sanity check that the templates above make a valid robot; the bad cases change one thing.
    r = ngf_rt.Robot.from_string(
        robot(link("base"), link("a"), link("b"), joint("j1", "base", "a"), joint("j2", "a", "b"))
    )
    assert r.dof == 2
    assert r.joint_names == ["j1", "j2"]
    assert np.isfinite(r.frame_pose([0.1, 0.2], "b")).all()


def test_urdf_error_is_value_error() -> None:
    assert issubclass(ngf_rt.UrdfError, ValueError)


def test_not_xml() -> None:
    with pytest.raises(ngf_rt.UrdfError, match=r"(?i)invalid URDF.*xml|xml.*invalid URDF"):
        ngf_rt.Robot.from_string("this is not xml at all {[(")


def test_not_xml_truncated() -> None:
    with pytest.raises(ngf_rt.UrdfError, match=r"invalid URDF"):
        ngf_rt.Robot.from_string('<robot name="r"><link name="a"></robot')


def test_empty_robot() -> None:
    with pytest.raises(ngf_rt.UrdfError, match=r"no links"):
        ngf_rt.Robot.from_string(robot())


def test_missing_child_link() -> None:
    text = robot(link("base"), joint("j_child", "base", "ghost_child"))
    with pytest.raises(ngf_rt.UrdfError, match=r'"j_child".*child.*"ghost_child"'):
        ngf_rt.Robot.from_string(text)


def test_missing_parent_link() -> None:
    text = robot(link("a"), joint("j_parent", "ghost_parent", "a"))
    with pytest.raises(ngf_rt.UrdfError, match=r'"j_parent".*parent.*"ghost_parent"'):
        ngf_rt.Robot.from_string(text)


def test_cycle() -> None:
    text = robot(link("a"), link("b"), joint("ab", "a", "b"), joint("ba", "b", "a"))
    with pytest.raises(ngf_rt.UrdfError, match=r"cycle"):
        ngf_rt.Robot.from_string(text)


def test_cycle_below_a_root() -> None:
    # A root exists, but two further links point at each other and are unreachable from it.
    text = robot(
        link("base"),
        link("a"),
        link("b"),
        link("c"),
        joint("base_a", "base", "a"),
        joint("bc", "b", "c"),
        joint("cb", "c", "b"),
    )
    with pytest.raises(ngf_rt.UrdfError, match=r"cycle.*\"b\".*\"c\"|cycle.*\"c\".*\"b\""):
        ngf_rt.Robot.from_string(text)


def test_several_roots() -> None:
    text = robot(link("island_one"), link("island_two"))
    with pytest.raises(ngf_rt.UrdfError, match=r"root.*\"island_one\".*\"island_two\""):
        ngf_rt.Robot.from_string(text)


def test_link_with_two_parents() -> None:
    text = robot(
        link("p1"),
        link("p2"),
        link("kid"),
        joint("j_p1", "p1", "kid"),
        joint("j_p2", "p2", "kid"),
    )
    with pytest.raises(ngf_rt.UrdfError, match=r'"kid" has two parents.*"j_p1".*"j_p2"'):
        ngf_rt.Robot.from_string(text)


def test_revolute_zero_axis() -> None:
    text = robot(link("a"), link("b"), joint("j_zero", "a", "b", axis="0 0 0"))
    with pytest.raises(ngf_rt.UrdfError, match=r'"j_zero".*zero axis'):
        ngf_rt.Robot.from_string(text)


def test_mimic_of_missing_joint() -> None:
    """Read as pinocchio reads it: an ordinary joint, with a warning that names it."""
    text = robot(
        link("a"),
        link("b"),
        link("c"),
        joint("j1", "a", "b"),
        joint("j_copy", "b", "c", extra='<mimic joint="j_nowhere" multiplier="1"/>'),
    )
    with pytest.warns(UserWarning, match=r'"j_copy".*mimics.*"j_nowhere".*not defined'):
        r = ngf_rt.Robot.from_string(text)
    assert r.joint_names == ["j1", "j_copy"]


def test_mimic_of_fixed_joint() -> None:
    text = robot(
        link("a"),
        link("b"),
        link("c"),
        joint("j_fixed", "a", "b", kind="fixed"),
        joint("j_copy", "b", "c", extra='<mimic joint="j_fixed" multiplier="1"/>'),
    )
    with pytest.raises(ngf_rt.UrdfError, match=r'"j_copy".*mimics.*"j_fixed".*(fixed|actuated)'):
        ngf_rt.Robot.from_string(text)


@pytest.mark.parametrize("kind", ["floating", "planar"])
def test_unsupported_joint_type(kind: str) -> None:
    text = robot(link("a"), link("b"), joint(f"j_{kind}", "a", "b", kind=kind))
    with pytest.raises(ngf_rt.UrdfError, match=rf'"j_{kind}".*unsupported type "{kind}"'):
        ngf_rt.Robot.from_string(text)


def test_bad_urdf_file_from_path(tmp_path: Path) -> None:
    path = tmp_path / "cycle.urdf"
    path.write_text(robot(link("a"), link("b"), joint("ab", "a", "b"), joint("ba", "b", "a")))
    with pytest.raises(ngf_rt.UrdfError, match=r"cycle"):
        ngf_rt.Robot(path)
    with pytest.raises(ngf_rt.UrdfError, match=r"cycle"):
        ngf_rt.Robot(str(path))


def test_unsupported_joint_from_path(tmp_path: Path) -> None:
    path = tmp_path / "floating.urdf"
    path.write_text(robot(link("a"), link("b"), joint("j_float", "a", "b", kind="floating")))
    with pytest.raises(ngf_rt.UrdfError, match=r'"j_float".*unsupported type "floating"'):
        ngf_rt.Robot(path)


def test_good_urdf_file_from_path(tmp_path: Path) -> None:
    path = tmp_path / "good.urdf"
    path.write_text(robot(link("a"), link("b"), joint("j", "a", "b")))
    assert ngf_rt.Robot(path).dof == 1


def test_missing_file(tmp_path: Path) -> None:
    path = tmp_path / "does_not_exist.urdf"
    with pytest.raises(FileNotFoundError, match=re.escape(str(path))):
        ngf_rt.Robot(path)
    with pytest.raises(FileNotFoundError, match=re.escape(str(path))):
        ngf_rt.Robot(str(path))


# ---------------------------------------------------------------------------------------------
# Evaluation on kuka_allegro
# ---------------------------------------------------------------------------------------------

Q0 = np.linspace(-0.3, 0.3, N)
QD0 = np.linspace(0.5, -0.5, N)
QDD0 = np.linspace(-0.2, 0.4, N)

# Every evaluating method, called with q = the given value (other arguments good).
METHODS: dict[str, Callable[[ngf_rt.Robot, Any], Any]] = {
    "frame_pose": lambda r, q: r.frame_pose(q, FRAME),
    "frame_jacobian": lambda r, q: r.frame_jacobian(q, FRAME),
    "point_jacobian": lambda r, q: r.point_jacobian(q, FRAME),
    "point_jdot_qdot": lambda r, q: r.point_jdot_qdot(q, QD0, FRAME),
    "gravity_torques": lambda r, q: r.gravity_torques(q),
    "inverse_dynamics": lambda r, q: r.inverse_dynamics(q, QD0, QDD0),
    "frames": lambda r, q: r.frames(q, [FRAME, "palm"], qd=QD0),
}


def reference(r: ngf_rt.Robot) -> dict[str, np.ndarray]:
    """Results of a good call of every method at (Q0, QD0, QDD0)."""
    out: dict[str, np.ndarray] = {}
    for name, call in METHODS.items():
        res = call(r, Q0)
        if isinstance(res, dict):
            for k, v in res.items():
                out[f"{name}.{k}"] = np.asarray(v)
        else:
            out[name] = np.asarray(res)
    return out


@pytest.fixture
def kuka(kuka_allegro: ngf_rt.Robot) -> ngf_rt.Robot:
    assert kuka_allegro.dof == N
    return kuka_allegro


@pytest.fixture
def still_works(kuka: ngf_rt.Robot) -> Callable[[], None]:
    """Checks, after a failed call, that the robot gives the same finite results as before."""
    before = reference(kuka)
    for k, v in before.items():
        assert np.isfinite(v).all(), k

    def check() -> None:
        after = reference(kuka)
        assert after.keys() == before.keys()
        for k in before:
            assert np.isfinite(after[k]).all(), k
            np.testing.assert_array_equal(after[k], before[k], err_msg=k)
        assert kuka.dof == N
        assert len(kuka.joint_names) == N
        assert kuka.position_limits.shape == (N, 2)
        assert kuka.velocity_limits.shape == (N,)
        assert kuka.effort_limits.shape == (N,)

    return check


def test_attribute_shapes(kuka: ngf_rt.Robot) -> None:
    assert kuka.dof == N
    assert len(kuka.joint_names) == N
    assert FRAME in kuka.frame_names
    assert kuka.position_limits.shape == (N, 2)
    assert kuka.velocity_limits.shape == (N,)
    assert kuka.effort_limits.shape == (N,)


# --- unknown frame ---------------------------------------------------------------------------

UNKNOWN = "no_such_frame_xyz"

FRAME_METHODS: dict[str, Callable[[ngf_rt.Robot, str], Any]] = {
    "frame_pose": lambda r, f: r.frame_pose(Q0, f),
    "frame_jacobian": lambda r, f: r.frame_jacobian(Q0, f),
    "point_jacobian": lambda r, f: r.point_jacobian(Q0, f),
    "point_jdot_qdot": lambda r, f: r.point_jdot_qdot(Q0, QD0, f),
    "frames": lambda r, f: r.frames(Q0, ["palm", f]),
    "frames_qd": lambda r, f: r.frames(Q0, [f], qd=QD0),
}


@pytest.mark.parametrize("method", list(FRAME_METHODS))
def test_unknown_frame(kuka: ngf_rt.Robot, still_works: Callable[[], None], method: str) -> None:
    with pytest.raises(ValueError, match=rf'unknown frame "{UNKNOWN}"'):
        FRAME_METHODS[method](kuka, UNKNOWN)
    still_works()


def test_unknown_frame_lists_the_frames(
    kuka: ngf_rt.Robot, still_works: Callable[[], None]
) -> None:
    with pytest.raises(ValueError, match=r'unknown frame "palmm".*"palm"'):
        kuka.frame_pose(Q0, "palmm")
    still_works()


# --- q of the wrong length -------------------------------------------------------------------


@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("length", [0, 22, 24])
def test_q_wrong_length(
    kuka: ngf_rt.Robot, still_works: Callable[[], None], method: str, length: int
) -> None:
    with pytest.raises(ValueError, match=rf"\bq\b.*\blength {length}\b.*\b{N}\b"):
        METHODS[method](kuka, np.zeros(length))
    still_works()


# --- q with nan / inf ------------------------------------------------------------------------


@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf], ids=["nan", "inf", "-inf"])
def test_q_not_finite(
    kuka: ngf_rt.Robot, still_works: Callable[[], None], method: str, bad: float
) -> None:
    q = Q0.copy()
    q[7] = bad
    with pytest.raises(ValueError, match=r"\bq\[7\].*not finite"):
        METHODS[method](kuka, q)
    still_works()


# --- qd / qdd --------------------------------------------------------------------------------


def test_point_jdot_qdot_qd_wrong_length(
    kuka: ngf_rt.Robot, still_works: Callable[[], None]
) -> None:
    with pytest.raises(ValueError, match=rf"\bqd\b.*\blength 5\b.*\b{N}\b"):
        kuka.point_jdot_qdot(Q0, np.zeros(5), FRAME)
    still_works()


def test_point_jdot_qdot_qd_not_finite(kuka: ngf_rt.Robot, still_works: Callable[[], None]) -> None:
    qd = QD0.copy()
    qd[3] = np.nan
    with pytest.raises(ValueError, match=r"\bqd\[3\].*not finite"):
        kuka.point_jdot_qdot(Q0, qd, FRAME)
    still_works()


def test_frames_qd_wrong_length(kuka: ngf_rt.Robot, still_works: Callable[[], None]) -> None:
    with pytest.raises(ValueError, match=rf"\bqd\b.*\blength 24\b.*\b{N}\b"):
        kuka.frames(Q0, [FRAME], qd=np.zeros(24))
    still_works()


def test_inverse_dynamics_qd_wrong_length(
    kuka: ngf_rt.Robot, still_works: Callable[[], None]
) -> None:
    with pytest.raises(ValueError, match=rf"\bqd\b.*\blength 2\b.*\b{N}\b"):
        kuka.inverse_dynamics(Q0, np.zeros(2), QDD0)
    still_works()


def test_inverse_dynamics_qdd_wrong_length(
    kuka: ngf_rt.Robot, still_works: Callable[[], None]
) -> None:
    with pytest.raises(ValueError, match=rf"\bqdd\b.*\blength 30\b.*\b{N}\b"):
        kuka.inverse_dynamics(Q0, QD0, np.zeros(30))
    still_works()


def test_inverse_dynamics_qdd_not_finite(
    kuka: ngf_rt.Robot, still_works: Callable[[], None]
) -> None:
    qdd = QDD0.copy()
    qdd[22] = np.inf
    with pytest.raises(ValueError, match=r"\bqdd\[22\].*not finite"):
        kuka.inverse_dynamics(Q0, QD0, qdd)
    still_works()


# --- q of the wrong kind ---------------------------------------------------------------------


@pytest.mark.parametrize("method", list(METHODS))
def test_q_two_dimensional(
    kuka: ngf_rt.Robot, still_works: Callable[[], None], method: str
) -> None:
    with pytest.raises(ValueError, match=r"\bq\b.*1-D"):
        METHODS[method](kuka, np.zeros((1, N)))
    still_works()


def test_q_two_dimensional_column(kuka: ngf_rt.Robot, still_works: Callable[[], None]) -> None:
    with pytest.raises(ValueError, match=r"\bq\b.*1-D"):
        kuka.gravity_torques(np.zeros((N, 1)))
    still_works()


@pytest.mark.parametrize("method", list(METHODS))
def test_q_list_of_strings(
    kuka: ngf_rt.Robot, still_works: Callable[[], None], method: str
) -> None:
    with pytest.raises(ValueError, match=r"\bq\b.*float"):
        METHODS[method](kuka, ["zero"] * N)
    still_works()


def test_q_list_of_numeric_strings(kuka: ngf_rt.Robot, still_works: Callable[[], None]) -> None:
    # Strings are not floats, even when numpy could parse them.
    with pytest.raises(ValueError, match=r"\bq\b.*float"):
        kuka.gravity_torques(["0.1"] * N)
    still_works()


def test_q_none(kuka: ngf_rt.Robot, still_works: Callable[[], None]) -> None:
    with pytest.raises((ValueError, TypeError), match=r"\bq\b"):
        kuka.gravity_torques(None)
    still_works()


# --- good inputs of other kinds are accepted -------------------------------------------------


@pytest.mark.parametrize("method", list(METHODS))
def test_q_python_list_of_floats_works(kuka: ngf_rt.Robot, method: str) -> None:
    from_array = METHODS[method](kuka, Q0)
    from_list = METHODS[method](kuka, [float(v) for v in Q0])
    if isinstance(from_array, dict):
        assert from_list.keys() == from_array.keys()
        for k in from_array:
            assert np.isfinite(from_list[k]).all()
            np.testing.assert_array_equal(from_list[k], from_array[k])
    else:
        assert np.isfinite(from_list).all()
        np.testing.assert_array_equal(from_list, from_array)


@pytest.mark.parametrize("method", list(METHODS))
@pytest.mark.parametrize("dtype", [np.int64, np.int32])
def test_q_int_array_works(kuka: ngf_rt.Robot, method: str, dtype: type) -> None:
    q_int = np.array([(i % 3) - 1 for i in range(N)], dtype=dtype)
    from_int = METHODS[method](kuka, q_int)
    from_float = METHODS[method](kuka, q_int.astype(np.float64))
    if isinstance(from_float, dict):
        for k in from_float:
            assert np.isfinite(from_int[k]).all()
            np.testing.assert_array_equal(from_int[k], from_float[k])
    else:
        assert np.isfinite(from_int).all()
        np.testing.assert_array_equal(from_int, from_float)


def test_all_vectors_as_lists_work(kuka: ngf_rt.Robot) -> None:
    q, qd, qdd = list(Q0), list(QD0), list(QDD0)
    np.testing.assert_array_equal(
        kuka.inverse_dynamics(q, qd, qdd), kuka.inverse_dynamics(Q0, QD0, QDD0)
    )
    np.testing.assert_array_equal(
        kuka.point_jdot_qdot(q, qd, FRAME), kuka.point_jdot_qdot(Q0, QD0, FRAME)
    )
    res = kuka.frames(q, [FRAME], qd=qd)
    assert np.isfinite(res["jdot_qdot"]).all()


def test_non_contiguous_q_works(kuka: ngf_rt.Robot) -> None:
    # A strided view is a valid 1-D array; it must be accepted (copied) like any other.
    big = np.zeros(2 * N)
    big[::2] = Q0
    np.testing.assert_array_equal(kuka.gravity_torques(big[::2]), kuka.gravity_torques(Q0))


# --- many failures in a row ------------------------------------------------------------------


def test_bad_input_loses_nothing(kuka: ngf_rt.Robot, still_works: Callable[[], None]) -> None:
    q_nan = Q0.copy()
    q_nan[0] = np.nan
    bad: list[Any] = [np.zeros(3), q_nan, np.zeros((2, N)), ["x"] * N]
    for method, call in METHODS.items():
        for q in bad:
            with pytest.raises(ValueError):
                call(kuka, q)
            still_works()
        # A failed call between two good ones changes nothing for the good ones.
        first = call(kuka, Q0)
        with pytest.raises(ValueError):
            call(kuka, q_nan)
        second = call(kuka, Q0)
        if isinstance(first, dict):
            for k in first:
                np.testing.assert_array_equal(first[k], second[k], err_msg=f"{method}.{k}")
        else:
            np.testing.assert_array_equal(first, second, err_msg=method)
