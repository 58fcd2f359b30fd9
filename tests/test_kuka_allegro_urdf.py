"""The bundled robot file: generated, in the spec's joint order, with collision primitives."""

from __future__ import annotations

import importlib.util
import sys
import xml.etree.ElementTree as ET

import numpy as np

import ngf_rt
from conftest import ROOT

URDF = ROOT / "urdf" / "kuka_allegro.urdf"
FINGERS = ("index", "middle", "ring", "thumb")


def test_file_is_what_the_generator_writes() -> None:
    spec = importlib.util.spec_from_file_location("generate", ROOT / "urdf" / "generate.py")
    assert spec is not None and spec.loader is not None
    gen = importlib.util.module_from_spec(spec)
    sys.modules["generate"] = gen  # dataclasses look their module up there
    spec.loader.exec_module(gen)
    assert gen.render() == URDF.read_text(encoding="utf-8")


def test_packaged_copy_is_the_same_file() -> None:
    assert ngf_rt.default_urdf().read_bytes() == URDF.read_bytes()


def test_joint_order_names_and_frames(kuka_allegro: ngf_rt.Robot) -> None:
    expected = [f"iiwa_joint_{i}" for i in range(1, 8)]
    expected += [f"{f}_joint_{k}" for f in FINGERS for k in range(4)]
    assert kuka_allegro.joint_names == expected
    for frame in ngf_rt.KUKA_ALLEGRO_FRAMES:
        assert frame in kuka_allegro.frame_names


def test_limits(kuka_allegro: ngf_rt.Robot) -> None:
    lim = kuka_allegro.position_limits
    np.testing.assert_allclose(
        lim[:7, 1], np.radians([170, 120, 170, 120, 170, 120, 175]), rtol=0, atol=1e-12
    )
    np.testing.assert_array_equal(lim[:7, 0], -lim[:7, 1])
    np.testing.assert_allclose(
        kuka_allegro.velocity_limits[:7],
        np.radians([98, 98, 100, 130, 140, 180, 180]),
        rtol=0,
        atol=1e-12,
    )
    np.testing.assert_array_equal(kuka_allegro.effort_limits[:7], [176, 176, 110, 110, 110, 40, 40])
    # Allegro: 15 N m, 7 rad/s, thumb base 0.263..1.396 (allegro_right_hand.urdf).
    np.testing.assert_array_equal(kuka_allegro.effort_limits[7:], 15.0)
    np.testing.assert_array_equal(kuka_allegro.velocity_limits[7:], 7.0)
    np.testing.assert_array_equal(lim[19], [0.263, 1.396])


def test_every_physical_link_has_collision_primitives() -> None:
    root = ET.parse(URDF).getroot()
    for link in root.iter("link"):
        shapes = [g[0].tag for g in link.iter("geometry")]
        if link.get("name") == "palm":  # a named point, not a body
            assert shapes == []
            continue
        assert shapes, link.get("name")
        assert set(shapes) <= {"box", "capsule", "sphere"}, (link.get("name"), shapes)


def test_palm_mount_and_masses() -> None:
    root = ET.parse(URDF).getroot()
    mount = next(j for j in root.iter("joint") if j.get("name") == "iiwa_palm_mount")
    assert mount.find("parent").get("link") == "iiwa_link_7"
    assert mount.find("child").get("link") == "palm_link"
    assert mount.find("origin").get("xyz").split() == ["0", "0", "0.145"]
    masses = {
        link.get("name"): float(link.find("inertial/mass").get("value"))
        for link in root.iter("link")
        if link.find("inertial") is not None
    }
    arm = sum(m for n, m in masses.items() if n.startswith("iiwa_"))
    hand = sum(m for n, m in masses.items() if not n.startswith("iiwa_"))
    assert abs(arm - 27.11193) < 1e-9  # the reference iiwa7 links
    assert abs(hand - 0.9549) < 1e-9  # allegro_right_hand.urdf


def test_every_inertia_is_physically_valid(kuka_allegro: ngf_rt.Robot) -> None:
    """Positive definite, and the principal moments satisfy A + B >= C (what MuJoCo and any
    rigid body need); the four upstream distal finger tensors that did not are balanced by
    urdf/generate.py."""
    tree = kuka_allegro.kinematic_tree()
    checked = 0
    for name, mass, inertia in zip(tree["link_names"], tree["mass"], tree["inertia"], strict=True):
        if mass == 0.0:  # the named palm frame: no body
            assert name == "palm"
            continue
        np.testing.assert_array_equal(inertia, inertia.T, err_msg=name)
        lo, mid, hi = np.linalg.eigvalsh(inertia)
        assert lo > 0.0, name
        assert lo + mid >= hi * (1.0 - 1e-12), (name, lo, mid, hi)
        checked += 1
    assert checked == 29
    balanced = [
        link.get("name")
        for link in ET.parse(URDF, ET.XMLParser(target=ET.TreeBuilder(insert_comments=True)))
        .getroot()
        .iter("link")
        if any("balanced" in (c.text or "") for c in link.iter(ET.Comment))
    ]
    assert balanced == [f"{f}_link_3" for f in FINGERS]
