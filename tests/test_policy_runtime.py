"""`ngf_rt.Policy`, the Rust runtime of Algorithms 1 and 2, against the torch models (the
reference for the policy math), and its refusal of every malformed file the spec lists."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

import ngf_rt
from ngf_rt.train import NNPolicy, save_policy
from ngf_rt.train.policies import POLICY_KINDS, rollout
from policy_files import mutate, read, write

N_FEATURES = 14
HIDDEN = (128, 64)  # the benchmark size


def rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(a) - b)) / max(np.max(np.abs(b)), 1e-300))


def build(
    robot: ngf_rt.Robot,
    kind: str,
    seed: int = 0,
    hand: list[str] | None = None,
    palm_frame: str = "palm",
) -> torch.nn.Module:
    """A random-weight policy whose terms are all of order one (the default init is tiny).
    `hand`: the hand joints (default: the bundled robot's 16, k = 5; empty: k = 0)."""
    rng = np.random.default_rng(seed)
    hand = robot.joint_names[7:] if hand is None else hand
    if kind == "nn":
        pol = NNPolicy(robot, N_FEATURES, hidden=(512, 256), seed=seed)
    else:
        cls = POLICY_KINDS[kind]
        k = min(5, len(hand))
        basis, _ = np.linalg.qr(rng.normal(size=(len(hand), k)))
        pol = cls(
            robot,
            n_features=N_FEATURES,
            hand_joints=hand,
            palm_frame=palm_frame,
            k=k,
            hidden=HIDDEN,
            pca_basis=basis,
            pca_mean=rng.normal(scale=0.1, size=len(hand)),
            seed=seed,
        )
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for net in pol.networks().values():
            for layer in net.layers:
                layer.weight.mul_(1.5)
                layer.bias.uniform_(-0.3, 0.3, generator=gen)
            net.set_normalization(
                torch.empty(net.inputs, dtype=torch.float64).uniform_(-0.2, 0.2, generator=gen),
                torch.empty(net.inputs, dtype=torch.float64).uniform_(0.5, 2.0, generator=gen),
            )
    return pol


def export(pol: torch.nn.Module, path: Path, urdf: Path | None = None) -> Path:
    save_policy(
        pol,
        path,
        dt=1.0 / 60.0,
        feature_names=[f"p{i}" for i in range(N_FEATURES)],
        urdf_path=ngf_rt.default_urdf() if urdf is None else urdf,
        task="test",
    )
    return path


def states(robot: ngf_rt.Robot, count: int, seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    lim = robot.position_limits
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(count, robot.dof))
    qd = rng.normal(scale=0.5, size=(count, robot.dof))
    p = rng.normal(size=(count, N_FEATURES))
    return q, qd, p


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def files(robot: ngf_rt.Robot, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("policies")
    return {
        k: export(build(robot, k, seed=3), root / f"{k}.safetensors")
        for k in ("ngf", "rmp", "nn", "ngf_energy")
    }


@pytest.mark.parametrize("kind", ["ngf", "rmp", "nn", "ngf_energy"])
def test_accelerations_match_torch(robot: ngf_rt.Robot, files: dict[str, Path], kind: str) -> None:
    pol = build(robot, kind, seed=3)
    rust = ngf_rt.Policy.load(files[kind], robot)
    assert (rust.kind, rust.dof, rust.joint_names) == (kind, 23, robot.joint_names)
    q, qd, p = states(robot, 64, seed=1)
    with torch.no_grad():
        ref = pol(*(torch.from_numpy(a) for a in (q, qd, p))).numpy()
    worst = max(rel(rust.acceleration(q[i], qd[i], p[i]), ref[i]) for i in range(len(q)))
    assert np.abs(ref).max() > 1e-3  # the comparison is not between two near-zero vectors
    assert worst <= 1e-10, worst


def test_ngf_energy_is_stable_by_construction_and_ngf_is_not(robot: ngf_rt.Robot) -> None:
    """`E = qd.qd / 2 + |h_task(x1, p)|_e`: along `ngf_energy`'s flow `dE/dt = qd.qdd + g.xd1`
    equals `-b qd.qd` to rounding at any state (the energised geometry does no work and
    `-J1^T g` cancels the potential's rate). The spec's complete form (`ngf`) misses it by
    terms of either sign (the metric-weighted potential and the curvature in `ft_f`): the
    reason tray's NGF runs gain energy and diverge (`docs/policy.md`, "Energy")."""
    q, qd, p = states(robot, 32, seed=9)
    worst = {}
    for kind in ("ngf_energy", "ngf"):
        pol = build(robot, kind, seed=5)
        rel_err = []
        for i in range(len(q)):
            with torch.no_grad():
                t = pol.terms(*(torch.from_numpy(a[i]) for a in (q, qd, p)))
            qd_i = torch.from_numpy(qd[i])
            xd1 = t["J1"] @ qd_i
            rate = qd_i @ t["qdd"] + t["g"] @ xd1
            damping = -t["b"] * (qd_i @ qd_i)
            scale = (qd_i.abs() @ t["qdd"].abs() + t["g"].abs() @ xd1.abs()).item()
            rel_err.append(abs((rate - damping).item()) / scale)
        worst[kind] = max(rel_err)
    assert worst["ngf_energy"] < 1e-12, worst
    assert worst["ngf"] > 1e-3, worst  # not a property of the complete form


def test_semi_implicit_euler_rollout_matches_torch(robot: ngf_rt.Robot, tmp_path: Path) -> None:
    """A file exported with `integrator = "semi_implicit_euler"`: the Rust runtime's rollout
    (and batched rollout) is the torch reference's semi-implicit Euler rollout, and not the
    explicit one."""
    pol = build(robot, "ngf_energy", seed=3)
    pol.integrator = "semi_implicit_euler"
    path = export(pol, tmp_path / "semi.safetensors")
    rust = ngf_rt.Policy.load(path, robot)
    assert rust.metadata["integrator"] == rust.integrator == "semi_implicit_euler"
    plain = export(build(robot, "ngf_energy", seed=3), tmp_path / "e.safetensors")
    assert ngf_rt.Policy.load(plain, robot).integrator == "explicit_euler"
    q, qd, p = states(robot, 2, seed=4)
    steps, dt = 300, 0.01
    rq, rqd = rust.rollout(q[0], qd[0], p[0], steps=steps, dt=dt)
    with torch.no_grad():
        tq, tqd = pol.rollout(*(torch.from_numpy(a[0]) for a in (q, qd, p)), steps, dt)
        eq, _ = rollout(pol, *(torch.from_numpy(a[0]) for a in (q, qd, p)), steps, dt)
    assert np.abs(rq - rq[0]).max() > 1e-2  # it moved
    assert rel(rq, tq.numpy()) <= 1e-8 and rel(rqd, tqd.numpy()) <= 1e-8
    assert rel(rq, eq.numpy()) > 1e-6  # explicit Euler is another rollout
    bq, _ = rust.rollout_batch(q, qd, p, steps=steps, dt=dt)
    assert np.array_equal(bq[0], rq)


def test_ngf_rollout_1000_steps_matches_torch(robot: ngf_rt.Robot, files: dict[str, Path]) -> None:
    pol = build(robot, "ngf", seed=3)
    rust = ngf_rt.Policy.load(files["ngf"], robot)
    q, qd, p = states(robot, 1, seed=4)
    steps, dt = 1000, 0.01
    rq, rqd = rust.rollout(q[0], qd[0], p[0], steps=steps, dt=dt)
    with torch.no_grad():
        tq, tqd = pol.rollout(*(torch.from_numpy(a[0]) for a in (q, qd, p)), steps, dt)
    assert rq.shape == (steps + 1, 23) and np.array_equal(rq[0], q[0])
    assert np.all(np.isfinite(rq)) and np.abs(rq - rq[0]).max() > 1e-2  # it moved
    assert rel(rq, tq.numpy()) <= 1e-8
    assert rel(rqd, tqd.numpy()) <= 1e-8


@pytest.mark.parametrize("kind", ["ngf", "rmp"])
def test_an_arm_without_a_hand_matches_torch(tmp_path: Path, kind: str) -> None:
    """example-robot-data's UR5 (no hand joints, k = 0: the task space is the palm alone,
    `hand_pca.basis` of shape [0, 0]): accelerations and a rollout equal the torch policy's."""
    from conftest import REFERENCE_ROBOTS

    urdf = REFERENCE_ROBOTS["ur5_robot"]()
    robot = ngf_rt.Robot(urdf)
    pol = build(robot, kind, seed=4, hand=[], palm_frame="tool0")
    assert pol.task_dim == 3 and tuple(pol.hand_pca.basis.shape) == (0, 0)
    rust = ngf_rt.Policy.load(export(pol, tmp_path / f"{kind}.safetensors", urdf), robot)
    assert rust.hand_joints == [] and rust.palm_frame == "tool0"
    q, qd, p = states(robot, 64, seed=2)
    with torch.no_grad():
        ref = pol(*(torch.from_numpy(a) for a in (q, qd, p))).numpy()
    worst = max(rel(rust.acceleration(q[i], qd[i], p[i]), ref[i]) for i in range(len(q)))
    assert np.abs(ref).max() > 1e-3  # the comparison is not between two near-zero vectors
    assert worst <= 1e-10, worst
    steps, dt = 300, 0.01
    rq, rqd = rust.rollout(q[0], qd[0], p[0], steps=steps, dt=dt)
    with torch.no_grad():
        tq, tqd = pol.rollout(*(torch.from_numpy(a[0]) for a in (q, qd, p)), steps, dt)
    assert np.all(np.isfinite(rq)) and np.abs(rq - rq[0]).max() > 1e-2  # it moved
    assert rel(rq, tq.numpy()) <= 1e-8 and rel(rqd, tqd.numpy()) <= 1e-8


def test_default_dt_and_metadata(robot: ngf_rt.Robot, files: dict[str, Path]) -> None:
    rust = ngf_rt.Policy.load(files["ngf"], robot)
    assert rust.dt == pytest.approx(1 / 60)
    assert rust.feature_names == [f"p{i}" for i in range(N_FEATURES)]
    assert rust.palm_frame == "palm" and rust.hand_joints == robot.joint_names[7:]
    assert rust.metadata["task"] == "test"
    q, qd, p = states(robot, 1, seed=5)
    a, _ = rust.rollout(q[0], qd[0], p[0], steps=3)
    b, _ = rust.rollout(q[0], qd[0], p[0], steps=3, dt=1 / 60)
    assert np.array_equal(a, b)


def test_bitwise_deterministic(robot: ngf_rt.Robot, files: dict[str, Path]) -> None:
    q, qd, p = states(robot, 3, seed=6)
    one, two = ngf_rt.Policy.load(files["ngf"], robot), ngf_rt.Policy.load(files["ngf"], robot)
    first = one.acceleration(q[0], qd[0], p[0])
    one.acceleration(q[1], qd[1], p[1])  # a dirty workspace changes nothing
    assert first.tobytes() == one.acceleration(q[0], qd[0], p[0]).tobytes()
    assert first.tobytes() == two.acceleration(q[0], qd[0], p[0]).tobytes()
    r1 = one.rollout(q[2], qd[2], p[2], steps=200)[0]
    assert r1.tobytes() == two.rollout(q[2], qd[2], p[2], steps=200)[0].tobytes()


def test_loads_with_urdf_path_default_and_override(
    robot: ngf_rt.Robot, files: dict[str, Path], tmp_path: Path
) -> None:
    ngf_rt.Policy.load(files["ngf"])  # bundled robot by default
    ngf_rt.Policy.load(str(files["ngf"]), urdf=str(ngf_rt.default_urdf()))
    edited = tmp_path / "edited.urdf"
    edited.write_text(ngf_rt.default_urdf().read_text() + "\n<!-- edited -->\n")
    with pytest.raises(ngf_rt.PolicyFileError, match="sha256"):
        ngf_rt.Policy.load(files["ngf"], urdf=edited)
    ngf_rt.Policy.load(files["ngf"], urdf=edited, check_urdf=False)


def _set(key: str, value: object):  # noqa: ANN202
    def change(t: dict, m: dict) -> None:
        m[key] = value

    return change


def _drop_tensor(name: str):  # noqa: ANN202
    return lambda t, m: t.pop(name)


def _tensor(name: str, value):  # noqa: ANN001, ANN202
    def change(t: dict, m: dict) -> None:
        t[name] = value(t[name])

    return change


def _pop(key: str):  # noqa: ANN202
    return lambda t, m: [m.pop(key)] and None


def _net(name: str, key: str, value: object):  # noqa: ANN202
    return lambda t, m: m["networks"][name].__setitem__(key, value)


# Every rule of the validator (docs/policy-file.md "What a reader refuses"): case ->
# (change to a good file, a pattern of the message[, the good file's kind, default ngf]).
# The same rules from Rust: crates/fabric-core/tests/policy_file.rs.
BAD_FILES = {
    # the format's identity
    "metadata not json": (lambda t, m: "{not json", "not JSON"),
    "metadata not an object": (lambda t, m: "[1, 2]", "not a JSON object"),
    "wrong format": (_set("format", "other.policy"), "format"),
    "wrong version": (_set("version", 2), "version"),
    "unknown kind": (_set("policy", "lqr"), "unknown policy kind"),
    # the metadata's shape, naming the field
    "missing field": (_pop("dt"), "missing field `dt`"),
    "mistyped field": (_set("dof", "23"), 'metadata "dof": invalid type'),
    "mistyped entry": (lambda t, m: m["joint_names"].__setitem__(3, 7), r'"joint_names\[3\]"'),
    "mistyped network field": (
        _net("h_task", "hidden", ["a"]),
        r'"networks\.h_task\.hidden\[0\]"',
    ),
    "mistyped urdf_sha256": (_set("urdf_sha256", 5), '"urdf_sha256"'),
    # the robot's joints
    "dof mismatch": (_set("dof", 22), "dof mismatch"),
    "joint count": (lambda t, m: [m["joint_names"].pop()] and None, "joint_names has 22 names"),
    "unknown joint": (lambda t, m: m["joint_names"].__setitem__(4, "elbow"), r'joint "elbow"'),
    "joint order": (
        lambda t, m: m.__setitem__("joint_names", m["joint_names"][1::-1] + m["joint_names"][2:]),
        "joint order",
    ),
    "bad dt": (_set("dt", -1.0), "dt"),
    # the task space
    "nn with hand joints": (
        _set("hand_joints", ["index_joint_0"]),
        "nn policy has no task space",
        "nn",
    ),
    "missing palm frame": (_pop("palm_frame"), '"palm_frame" is missing'),
    "unknown frame": (_set("palm_frame", "wrist"), r'palm_frame "wrist"'),
    "missing hand joints": (_pop("hand_joints"), 'no "hand_joints"'),
    "repeated hand joint": (
        lambda t, m: m["hand_joints"].__setitem__(1, m["hand_joints"][0]),
        "appears twice",
    ),
    "unknown hand joint": (
        lambda t, m: m["hand_joints"].__setitem__(0, "pinky_joint_0"),
        r'"pinky_joint_0"',
    ),
    "missing basis": (_drop_tensor("hand_pca.basis"), r'"hand_pca\.basis" is missing'),
    "basis shape": (
        _tensor("hand_pca.basis", lambda a: a[:, :0]),
        r"expected \[16, k\] with 1 <= k <= 16",
    ),
    "basis without hand joints": (
        lambda t, m: (
            [
                m.__setitem__("hand_joints", []),
                t.__setitem__("hand_pca.basis", np.zeros((0, 5))),
                t.__setitem__("hand_pca.mean", np.zeros(0)),
            ]
            and None
        ),
        r"has shape \[0, 5\], expected \[0, 0\]: with no hand joints k = 0",
    ),
    "basis not orthonormal": (
        _tensor("hand_pca.basis", lambda a: a + 1e-6 * (np.arange(a.size) == 0).reshape(a.shape)),
        "not orthonormal",
    ),
    "mean shape": (_tensor("hand_pca.mean", lambda a: a[:-1]), r'"hand_pca\.mean" has shape'),
    # the networks
    "unknown network": (
        lambda t, m: m["networks"].__setitem__("damping", m["networks"]["a_task"]),
        'network "damping" is not part of a "rmp" policy',
        "rmp",
    ),
    "missing network": (
        lambda t, m: m["networks"].pop("damping"),
        'network "damping" is missing from "networks"',
    ),
    "zero hidden width": (_net("h_task", "hidden", [0, 64]), "must be positive integers"),
    "activation": (_net("damping", "activation", "tanh"), 'activation "tanh" is not supported'),
    "network sizes": (lambda t, m: m["networks"]["h_task"].__setitem__("inputs", 3), "h_task"),
    # the tensors
    "missing tensor": (
        _drop_tensor("h_task.layers.1.weight"),
        r'"h_task\.layers\.1\.weight" is missing',
    ),
    "wrong shape": (
        _tensor("metric_config.layers.0.bias", lambda a: a[:-1]),
        r'"metric_config\.layers\.0\.bias" has shape',
    ),
    "wrong dtype": (
        _tensor("damping.layers.0.weight", lambda a: a.astype(np.float32)),
        "dtype F32",
    ),
    "nan weight": (
        _tensor("h_config.layers.2.weight", lambda a: np.where(a == a.flat[5], np.nan, a)),
        "non-finite",
    ),
    "zero in_std": (
        _tensor("metric_task.in_std", lambda a: np.where(np.arange(a.size) == 3, 0.0, a)),
        "non-positive",
    ),
    "extra tensor": (lambda t, m: t.__setitem__("extra.bias", np.zeros(2)), '"extra.bias"'),
    "urdf sha256": (_set("urdf_sha256", "0" * 64), "sha256"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_are_refused(
    robot: ngf_rt.Robot, files: dict[str, Path], tmp_path: Path, case: str
) -> None:
    """Each rule, from both Python entry points: the runtime's `Policy.load` and the
    trainer's `load_policy` (which validates through the same Rust reader)."""
    from ngf_rt.train import load_policy

    change, pattern, *kind = BAD_FILES[case]
    good = files[kind[0] if kind else "ngf"]
    ngf_rt.Policy.load(good, robot)  # the good file loads: the change is what is refused
    bad = mutate(good, tmp_path / "bad.safetensors", change)
    with pytest.raises(ngf_rt.PolicyFileError, match=pattern):
        ngf_rt.Policy.load(bad, robot)
    with pytest.raises(ngf_rt.PolicyFileError, match=pattern):
        load_policy(bad, robot)


def test_broken_containers_are_refused(
    robot: ngf_rt.Robot, files: dict[str, Path], tmp_path: Path
) -> None:
    data = files["ngf"].read_bytes()
    cases = {
        "truncated": data[: len(data) // 2],
        "random": np.random.default_rng(0).bytes(4096),
        "empty": b"",
    }
    for name, blob in cases.items():
        path = tmp_path / f"{name}.safetensors"
        path.write_bytes(blob)
        with pytest.raises(ngf_rt.PolicyFileError, match="safetensors"):
            ngf_rt.Policy.load(path, robot)
    tensors, _ = read(files["ngf"])
    with pytest.raises(ngf_rt.PolicyFileError, match='no "ngf_rt" entry'):
        ngf_rt.Policy.load(write(tmp_path / "nometa.safetensors", tensors, None), robot)
    with pytest.raises(FileNotFoundError, match="missing.safetensors"):
        ngf_rt.Policy.load(tmp_path / "missing.safetensors", robot)


def test_bad_arguments_are_refused(robot: ngf_rt.Robot, files: dict[str, Path]) -> None:
    rust = ngf_rt.Policy.load(files["ngf"], robot)
    q, qd, p = (a[0] for a in states(robot, 1, seed=7))
    with pytest.raises(ValueError, match="q has length 22, expected 23"):
        rust.acceleration(q[:-1], qd, p)
    with pytest.raises(ValueError, match=r"p has length 13, expected 14"):
        rust.acceleration(q, qd, p[:-1])
    bad = qd.copy()
    bad[3] = np.nan
    with pytest.raises(ValueError, match=r"qd\[3\] is not finite"):
        rust.acceleration(q, bad, p)
    with pytest.raises(ValueError, match=r"qd0\[3\] is not finite"):
        rust.rollout(q, bad, p, steps=3)
    with pytest.raises(ValueError, match="steps must be >= 0"):
        rust.rollout(q, qd, p, steps=-1)
    for dt in (float("nan"), float("inf"), 0.0, -0.01):
        with pytest.raises(ValueError, match="dt must be a positive finite"):
            rust.rollout(q, qd, p, steps=3, dt=dt)
    assert rust.rollout(q, qd, p, steps=0)[0].shape == (1, 23)
    assert np.all(np.isfinite(rust.acceleration(q, qd, p)))  # nothing was lost


def test_runtime_works_with_torch_blocked(files: dict[str, Path]) -> None:
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["torch"] = None  # any "import torch" now raises ImportError
        import numpy as np
        import ngf_rt
        pol = ngf_rt.Policy.load({str(files["ngf"])!r})
        q, qd = pol.rollout(np.zeros(23), np.full(23, 0.1), np.zeros(14), steps=10)
        assert q.shape == (11, 23) and np.isfinite(q).all()
        ngf_rt.Robot(ngf_rt.default_urdf()).gravity_torques(np.zeros(23))
        assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None]
        print("ok")
        """
    )
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=False
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
