"""ngf_rt.Robot against pinocchio, the trusted reference, on four robots.

Joints are mapped by name (pinocchio orders them depth-first, we use URDF document order).
Pinocchio is loaded without mimic support, so a mimic joint is an ordinary joint there: we set
its value from its master and add its Jacobian column (scaled) into the master's, which is
exactly the definition of a mimic joint. Errors are relative to the largest entry of the
reference quantity over all frames of one state.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import ngf_rt
from conftest import REFERENCE_ROBOTS

N_STATES = 100
TOL = {"pose": 1e-12, "jacobian": 1e-10, "jdot_qdot": 1e-9, "gravity": 1e-9, "rnea": 1e-9}


@dataclass
class Pair:
    ours: ngf_rt.Robot
    model: pin.Model
    data: pin.Data
    # pinocchio joint -> (our coordinate, multiplier, offset)
    drive: dict[str, tuple[int, float, float]]

    def pin_q(self, q: np.ndarray) -> np.ndarray:
        out = pin.neutral(self.model)
        for name, (c, mul, off) in self.drive.items():
            j = self.model.joints[self.model.getJointId(name)]
            val = mul * q[c] + off
            if j.nq == 2:  # continuous joint: (cos, sin)
                out[j.idx_q : j.idx_q + 2] = [np.cos(val), np.sin(val)]
            else:
                out[j.idx_q] = val
        return out

    def pin_v(self, v: np.ndarray) -> np.ndarray:
        out = np.zeros(self.model.nv)
        for name, (c, mul, _) in self.drive.items():
            out[self.model.joints[self.model.getJointId(name)].idx_v] = mul * v[c]
        return out

    def to_ours(self, m: np.ndarray) -> np.ndarray:
        """Columns (last axis) in pinocchio's v order -> ours, merging mimic columns."""
        out = np.zeros(m.shape[:-1] + (self.ours.dof,))
        for name, (c, mul, _) in self.drive.items():
            out[..., c] += mul * m[..., self.model.joints[self.model.getJointId(name)].idx_v]
        return out


def make_pair(path: Path) -> Pair:
    ours = ngf_rt.Robot(path)
    model = pin.buildModelFromUrdf(str(path))
    root = ET.parse(path).getroot()
    drive: dict[str, tuple[int, float, float]] = {}
    for j in root.iter("joint"):
        if j.get("type") in (None, "fixed") or j.find("parent") is None:
            continue
        m = j.find("mimic")
        if m is None or m.get("joint") not in ours.joint_names:  # no (defined) master
            drive[j.get("name")] = (ours.joint_names.index(j.get("name")), 1.0, 0.0)
        else:
            drive[j.get("name")] = (
                ours.joint_names.index(m.get("joint")),
                float(m.get("multiplier", 1.0)),
                float(m.get("offset", 0.0)),
            )
    assert len(drive) == model.njoints - 1
    return Pair(ours, model, model.createData(), drive)


def random_state(robot: ngf_rt.Robot, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    lim = robot.position_limits
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -np.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], np.pi)
    q = rng.uniform(lo, hi)
    qd = rng.uniform(-2.0, 2.0, robot.dof)
    qdd = rng.uniform(-5.0, 5.0, robot.dof)
    return q, qd, qdd


def rel(a: np.ndarray, b: np.ndarray) -> float:
    if b.size == 0:  # a robot without joints has no Jacobian columns
        assert a.size == 0
        return 0.0
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300))


@pytest.fixture(scope="module", params=sorted(REFERENCE_ROBOTS))
def pair(request: pytest.FixtureRequest) -> Pair:
    return make_pair(REFERENCE_ROBOTS[request.param]())


def test_same_joints_and_frames(pair: Pair) -> None:
    assert sorted(pair.ours.joint_names) == sorted(
        n for n, (c, mul, off) in pair.drive.items() if pair.ours.joint_names[c] == n
    )
    for f in pair.ours.frame_names:
        assert pair.model.existFrame(f), f


def worst_errors(pair: Pair, n_states: int, seed: int = 7, *, check_calls: bool = True) -> dict:
    """Worst relative error of each quantity over `n_states` random states, every frame."""
    rng = np.random.default_rng(seed)
    ours, model, data = pair.ours, pair.model, pair.data
    frames = ours.frame_names
    fids = [model.getFrameId(f, pin.FrameType.BODY) for f in frames]  # links, not joints
    worst = dict.fromkeys(TOL, 0.0)
    for _ in range(n_states):
        q, qd, qdd = random_state(ours, rng)
        pq, pv, pa = pair.pin_q(q), pair.pin_v(qd), pair.pin_v(qdd)

        pin.forwardKinematics(model, data, pq, pv, np.zeros(model.nv))
        pin.updateFramePlacements(model, data)
        ref_pose = np.stack([data.oMf[i].homogeneous for i in fids])
        ref_acc = np.stack(
            [
                pin.getFrameClassicalAcceleration(
                    model, data, i, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
                ).linear
                for i in fids
            ]
        )
        ref_jac = np.stack(
            [
                pair.to_ours(
                    pin.computeFrameJacobian(
                        model, data, pq, i, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
                    )
                )
                for i in fids
            ]
        )
        ref_g = pair.to_ours(pin.computeGeneralizedGravity(model, data, pq))
        ref_tau = pair.to_ours(pin.rnea(model, data, pq, pv, pa))

        got = ours.frames(q, frames, qd=qd)
        errs = {
            "pose": rel(got["pose"], ref_pose),
            "jacobian": rel(got["jacobian"], ref_jac),
            "jdot_qdot": rel(got["jdot_qdot"], ref_acc),
            "gravity": rel(ours.gravity_torques(q), ref_g),
            "rnea": rel(ours.inverse_dynamics(q, qd, qdd), ref_tau),
        }
        if not check_calls:
            for key, e in errs.items():
                worst[key] = max(worst[key], e)
            continue
        # The single-frame calls give the same numbers as the batched one.
        k = len(frames) - 1
        np.testing.assert_array_equal(ours.frame_pose(q, frames[k]), got["pose"][k])
        np.testing.assert_array_equal(ours.frame_jacobian(q, frames[k]), got["jacobian"][k])
        np.testing.assert_array_equal(ours.point_jacobian(q, frames[k]), got["jacobian"][k][:3])
        np.testing.assert_array_equal(ours.point_jdot_qdot(q, qd, frames[k]), got["jdot_qdot"][k])
        for key, e in errs.items():
            worst[key] = max(worst[key], e)
    return worst


def test_agrees_with_pinocchio(pair: Pair) -> None:
    worst = worst_errors(pair, N_STATES)
    for key, tol in TOL.items():
        assert worst[key] <= tol, f"{key}: worst relative error {worst[key]:.3e} > {tol:.0e}"


def test_jdot_qdot_matches_finite_difference(pair: Pair) -> None:
    """Jd*qd = d/dt (J(q(t))) qd, by central differences of J along qd."""
    rng = np.random.default_rng(3)
    ours = pair.ours
    frames = ours.frame_names
    h = 1e-6
    for _ in range(10):
        q, qd, _ = random_state(ours, rng)
        jp = ours.frames(q + h * qd, frames)["jacobian"][:, :3]
        jm = ours.frames(q - h * qd, frames)["jacobian"][:, :3]
        fd = (jp - jm) / (2 * h) @ qd
        got = ours.frames(q, frames, qd=qd)["jdot_qdot"]
        assert rel(got, fd) <= 1e-6
