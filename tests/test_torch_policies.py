"""The torch half of the policy spec (`ngf_rt.train`): kinematics, building blocks, policies, file.

Kinematics are checked against the Rust `ngf_rt.Robot`; the policies against the spec's
formulas re-implemented here in numpy (on top of `ngf_rt.Robot`), plus the structural
properties the spec guarantees (energy orthogonality, HD2 geometries, SPD metrics, b >= 0).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch  # noqa: E402  (the test extra installs it; a missing torch is a failure)
from safetensors import safe_open  # noqa: E402
from safetensors.numpy import save_file  # noqa: E402

import ngf_rt
from ngf_rt.train import (  # noqa: E402
    MLP,
    NGFPolicy,
    NNPolicy,
    RMPPolicy,
    TorchKinematics,
    fit_hand_pca,
    load_policy,
    metric_from_raw,
    rollout,
    save_policy,
    smooth_norm,
    softplus,
)
from ngf_rt.train.policies import POLICY_KINDS

FRAMES = list(ngf_rt.KUKA_ALLEGRO_FRAMES)
N_FEATURES = 4
HAND_JOINTS = [f"{f}_joint_{i}" for f in ("index", "middle", "ring", "thumb") for i in range(4)]
F64 = torch.float64


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


def random_states(robot, count, seed=0, speed=1.0):
    rng = np.random.default_rng(seed)
    lim = np.clip(robot.position_limits, -3.0, 3.0)
    q = rng.uniform(lim[:, 0], lim[:, 1], size=(count, robot.dof))
    qd = speed * rng.normal(size=(count, robot.dof))
    p = rng.normal(size=(count, N_FEATURES))
    return q, qd, p


def rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)


def scale_weights(policy, gain, seed=1):
    """Default init gives tiny outputs; scale the weights and randomise normalisation."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for net in policy.networks().values():
            for layer in net.layers:
                layer.weight.mul_(gain)
                layer.bias.uniform_(-0.5, 0.5, generator=gen)
            n = net.inputs
            net.set_normalization(
                0.1 * torch.randn(n, generator=gen, dtype=F64),
                0.5 + torch.rand(n, generator=gen, dtype=F64),
            )
    return policy


def make_policy(robot, kind, seed=0, gain=2.0):
    if kind == "nn":
        pol = NNPolicy(robot, N_FEATURES, hidden=(32, 16), seed=seed)
    else:
        rng = np.random.default_rng(seed)
        basis, _ = np.linalg.qr(rng.normal(size=(len(HAND_JOINTS), 5)))
        cls = POLICY_KINDS[kind]
        pol = cls(
            robot,
            n_features=N_FEATURES,
            hand_joints=HAND_JOINTS,
            hidden=(32, 16),
            pca_basis=basis,
            pca_mean=rng.normal(scale=0.1, size=len(HAND_JOINTS)),
            seed=seed,
        )
    return scale_weights(pol, gain, seed + 1)


# -- kinematics ------------------------------------------------------------------------------


def test_kinematics_match_robot(robot):
    q, qd, _ = random_states(robot, 25, seed=3, speed=2.0)
    kin = TorchKinematics(robot, FRAMES)
    pos, jac, jdqd = kin.with_jacobians(torch.from_numpy(q), torch.from_numpy(qd))
    assert pos.dtype == F64 and pos.shape == (25, 5, 3)
    assert jac.shape == (25, 5, 3, robot.dof) and jdqd.shape == (25, 5, 3)
    for b in range(q.shape[0]):
        ref = robot.frames(q[b], FRAMES, qd=qd[b])
        assert rel_err(pos[b], ref["pose"][:, :3, 3]) <= 1e-12
        assert rel_err(jac[b], ref["jacobian"][:, :3, :]) <= 1e-10
        assert rel_err(jdqd[b], ref["jdot_qdot"]) <= 1e-9
        for i, f in enumerate(FRAMES):
            assert rel_err(jac[b, i], robot.point_jacobian(q[b], f)) <= 1e-10
            assert rel_err(jdqd[b, i], robot.point_jdot_qdot(q[b], qd[b], f)) <= 1e-9
    q_t = torch.from_numpy(q)
    assert torch.equal(kin(q_t), pos)
    assert torch.equal(kin.fk(q_t), pos.reshape(25, 15))
    assert kin.state_dict() == {}


def test_kinematics_autograd_consistent(robot):
    """dx/dq by autograd is the Jacobian; d/dt(J qd) at qdd = 0 is Jd qd (forward-mode)."""
    q, qd, _ = random_states(robot, 1, seed=4)
    kin = TorchKinematics(robot, ["thumb_tip", "palm"])
    q_t, qd_t = torch.from_numpy(q), torch.from_numpy(qd)
    _, jac, jdqd = kin.with_jacobians(q_t, qd_t)
    auto = torch.autograd.functional.jacobian(lambda x: kin(x[None])[0], q_t[0])
    assert rel_err(auto, jac[0]) <= 1e-12

    def jqd(x):
        return (kin.with_jacobians(x[None], qd_t)[1][0] @ qd_t[0][:, None])[..., 0]

    _, dt_jqd = torch.autograd.functional.jvp(jqd, q_t[0], qd_t[0])
    assert rel_err(dt_jqd, jdqd[0]) <= 1e-10


def test_kinematics_refuse_unknown_frame(robot):
    with pytest.raises(ValueError, match="unknown frame"):
        TorchKinematics(robot, ["palm", "nope"])


# -- building blocks -------------------------------------------------------------------------


def test_softplus_exact():
    import mpmath

    mpmath.mp.dps = 50
    z = np.concatenate([np.linspace(-40, 40, 801), [19.9, 20.0, 20.1, 25.0, 30.0, 0.0, -1e-3]])
    ours = softplus(torch.from_numpy(z)).numpy()
    ref = np.array([float(mpmath.log(1 + mpmath.exp(mpmath.mpf(float(v))))) for v in z])
    assert np.all(np.abs(ours - ref) <= 4e-16 * np.maximum(np.abs(ref), 1.0))
    # torch's F.softplus switches to the identity above 20: not the spec's function
    at25 = torch.tensor([25.0], dtype=F64)
    assert abs(float(softplus(at25) - torch.nn.functional.softplus(at25))) > 1e-11


def test_smooth_norm():
    v = torch.tensor([[3.0, 4.0], [0.0, 0.0]], dtype=F64)
    assert torch.equal(smooth_norm(v), torch.sqrt(torch.tensor([25.0 + 1e-12, 1e-12], dtype=F64)))


def test_metric_from_raw_order():
    r = torch.tensor([0.3, -1.2, 2.0, 0.7, 0.4, -0.5], dtype=F64)

    def sp(x):
        return math.log1p(math.exp(-abs(x))) + max(x, 0.0) + 1e-5

    lower = np.array(
        [[sp(0.3), 0.0, 0.0], [-1.2, sp(2.0), 0.0], [0.7, 0.4, sp(-0.5)]], dtype=np.float64
    )
    m = metric_from_raw(r, 3)
    assert np.allclose(m.numpy(), lower @ lower.T, rtol=0, atol=1e-15)
    batch = metric_from_raw(torch.stack([r, 2 * r]), 3)
    assert batch.shape == (2, 3, 3) and torch.equal(batch[0], m)
    with pytest.raises(ValueError):
        metric_from_raw(r[:5], 3)


def test_mlp_layout_and_default_init():
    net = MLP(7, (5, 4), 3, generator=torch.Generator().manual_seed(11))
    assert list(net.state_dict()) == [
        "in_mean",
        "in_std",
        "layers.0.weight",
        "layers.0.bias",
        "layers.1.weight",
        "layers.1.bias",
        "layers.2.weight",
        "layers.2.bias",
    ]
    assert net.layers[0].weight.shape == (5, 7) and net.layers[0].weight.dtype == F64
    assert torch.equal(net.in_mean, torch.zeros(7, dtype=F64))
    assert torch.equal(net.in_std, torch.ones(7, dtype=F64))
    # the generator reproduces torch's default nn.Linear init under the same seed
    torch.manual_seed(11)
    plain = MLP(7, (5, 4), 3)
    for a, b in zip(net.parameters(), plain.parameters()):
        assert torch.equal(a, b)
    u = torch.randn(2, 7, dtype=F64)
    z = u
    for i, layer in enumerate(net.layers):
        z = z @ layer.weight.T + layer.bias
        if i < 2:
            z = torch.relu(z)
    assert torch.allclose(net(u), z, rtol=1e-14, atol=1e-15)


def test_mlp_set_normalization_refuses_bad():
    net = MLP(3, (4,), 2)
    for std in ([1.0, 0.0, 1.0], [1.0, -1.0, 1.0], [1.0, float("nan"), 1.0]):
        with pytest.raises(ValueError):
            net.set_normalization([0.0, 0.0, 0.0], std)
    with pytest.raises(ValueError):
        net.set_normalization([0.0, float("inf"), 0.0], [1.0, 1.0, 1.0])
    with pytest.raises(ValueError):
        net.set_normalization([0.0, 0.0], [1.0, 1.0])
    net.set_normalization([1.0, 2.0, 3.0], [0.5, 1.0, 2.0])
    u = torch.ones(3, dtype=F64)
    assert torch.equal(
        net(u), net.layers[1](torch.relu(net.layers[0](torch.tensor([0.0, -1.0, -1.0], dtype=F64))))
    )


def test_norm_gradient_analytic_equals_autograd():
    gen = torch.Generator().manual_seed(5)
    net = MLP(9, (16, 8), 6, generator=gen)
    with torch.no_grad():
        for layer in net.layers:
            layer.weight.mul_(3.0)
    net.set_normalization(torch.randn(9, generator=gen, dtype=F64), 0.3 + torch.rand(9, dtype=F64))
    idx = [0, 2, 3, 7]
    u = torch.randn(50, 9, generator=gen, dtype=F64, requires_grad=True)
    (auto,) = torch.autograd.grad(smooth_norm(net(u)).sum(), u)
    analytic = net.forward_and_norm_gradient(u, idx)[1]
    assert rel_err(analytic.detach(), auto[:, idx]) <= 1e-12
    h, g = net.forward_and_norm_gradient(u, idx)
    assert torch.equal(h, net(u)) and torch.equal(g, analytic)
    # it stays differentiable (training back-propagates through the potential)
    small = MLP(3, (4,), 2, generator=torch.Generator().manual_seed(2))
    x = torch.tensor([[0.3, -0.2, 0.5]], dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda t: small.forward_and_norm_gradient(t, [0, 2])[1], (x,))
    loss = net.forward_and_norm_gradient(u, idx)[1].square().sum()
    grads = torch.autograd.grad(loss, list(net.parameters()))
    assert all(torch.isfinite(gr).all() for gr in grads)


def test_ngf_potential_gradient_is_autograd_of_norm(robot):
    pol = make_policy(robot, "ngf")
    q, qd, p = (torch.from_numpy(a) for a in random_states(robot, 8, seed=9))
    t = pol.terms(q, qd, p)
    x1 = t["x1"].detach().requires_grad_(True)
    (auto,) = torch.autograd.grad(smooth_norm(pol.h_task(torch.cat([x1, p], -1))).sum(), x1)
    assert rel_err(t["g"].detach(), auto) <= 1e-12


# -- PCA -------------------------------------------------------------------------------------


def test_fit_hand_pca():
    rng = np.random.default_rng(0)
    mix = rng.normal(size=(6, 6)) * np.array([3.0, 2.0, 1.5, 1.0, 0.5, 0.1])
    demos = [rng.normal(size=(t, 6)) @ mix.T + 1.0 for t in (40, 25, 60)]
    demos = [np.concatenate([d, rng.normal(size=(d.shape[0], 2))], axis=1) for d in demos]
    hand_idx = [0, 1, 2, 3, 4, 5]
    basis, mean = fit_hand_pca(demos, hand_idx, k=3)
    data = np.concatenate(demos)[:, hand_idx]
    assert basis.shape == (6, 3) and mean.shape == (6,)
    assert np.allclose(mean, data.mean(axis=0), atol=1e-14)
    assert np.allclose(basis.T @ basis, np.eye(3), atol=1e-13)
    w, v = np.linalg.eigh(np.cov((data - mean).T))
    top = v[:, ::-1][:, :3]
    for j in range(3):
        col = basis[:, j]
        assert col[np.argmax(np.abs(col))] > 0
        assert abs(abs(col @ top[:, j]) - 1.0) < 1e-10
    again, _ = fit_hand_pca([-d + 0 for d in [demos[0] * 1.0]] + demos[1:], hand_idx, k=3)
    assert np.all([again[np.argmax(np.abs(again[:, j])), j] > 0 for j in range(3)])
    with pytest.raises(ValueError):
        fit_hand_pca(demos, hand_idx, k=7)
    with pytest.raises(ValueError):
        fit_hand_pca([], hand_idx)
    with pytest.raises(ValueError):
        fit_hand_pca([np.zeros((0, 8))], hand_idx)
    bad = demos[0].copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError):
        fit_hand_pca([bad], hand_idx)


_PCA_BITS = """
import sys, numpy as np
from ngf_rt.train.pca import fit_hand_pca
data = np.load(sys.argv[1])
demos = [data[:300], data[300:711], data[711:]]
basis, mean = fit_hand_pca(demos, list(range(16)), k=5)
vt = np.linalg.svd(data - mean, full_matrices=False)[2]
sys.stdout.write(basis.tobytes().hex() + " " + mean.tobytes().hex() + " " + vt[:5].tobytes().hex())
"""


def test_fit_hand_pca_bits_do_not_depend_on_the_blas_kernels(tmp_path: Path) -> None:
    """The hand PCA gives the same bits whichever kernels numpy's OpenBLAS picks for the CPU
    (its SkylakeX kernels are what an AVX-512 Xeon gets; Haswell's run on any AVX2 CPU), where
    a LAPACK SVD of the same data need not (the cause of study rows that differed between
    machines: `docs/results/fingerprint/`). The data are made here and read by each child (a
    matrix product of its own would itself depend on the kernels)."""
    import os
    import subprocess
    import sys

    cores = ["Haswell"]
    flags = Path("/proc/cpuinfo").read_text() if Path("/proc/cpuinfo").exists() else ""
    if "avx512f" in flags:
        cores.append("SkylakeX")
    if len(cores) < 2:
        pytest.skip("this CPU runs one OpenBLAS kernel family only (no AVX-512)")
    rng = np.random.default_rng(3)
    mix = rng.normal(size=(16, 16)) * np.geomspace(3.0, 1e-3, 16)
    np.save(tmp_path / "data.npy", rng.normal(size=(968, 16)) @ mix.T + 0.5)
    out = {}
    for core in cores:
        env = {**os.environ, "OPENBLAS_CORETYPE": core}
        run = subprocess.run(
            [sys.executable, "-c", _PCA_BITS, str(tmp_path / "data.npy")],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        out[core] = run.stdout.split()
    assert out["Haswell"][:2] == out["SkylakeX"][:2]  # basis and mean: the same bits
    # and the basis agrees with LAPACK's to rounding
    b = np.frombuffer(bytes.fromhex(out["Haswell"][0])).reshape(16, 5)
    vt = np.frombuffer(bytes.fromhex(out["Haswell"][2])).reshape(5, 16)
    assert np.allclose(np.abs(np.sum(b.T * vt, axis=1)), 1.0, atol=1e-12)
    print(
        "LAPACK's basis the same bits under both kernels:", out["Haswell"][2] == out["SkylakeX"][2]
    )


def test_fit_hand_pca_fewer_samples_than_k() -> None:
    """Fewer samples than k: the basis is completed by directions of zero variance, still
    orthonormal, and the directions the data has come first."""
    demos = [np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 2.0, 0.0, 0.0]])]
    basis, mean = fit_hand_pca(demos, [0, 1, 2, 3], k=3)
    assert np.allclose(mean, [0.5, 1.0, 0.0, 0.0])
    assert np.allclose(basis.T @ basis, np.eye(3), atol=1e-14)
    assert np.allclose(basis[:, 0], np.array([1.0, 2.0, 0.0, 0.0]) / np.sqrt(5.0), atol=1e-14)


def test_no_hand_joints_means_k_0(robot: ngf_rt.Robot) -> None:
    """An arm without a hand: an empty hand gives a (0, 0) basis and k = 0 only; a hand needs
    1 <= k <= n_h."""
    demos = [np.random.default_rng(1).normal(size=(20, 23))]
    basis, mean = fit_hand_pca(demos, [], k=0)
    assert basis.shape == (0, 0) and mean.shape == (0,)
    with pytest.raises(ValueError, match="with no hand joints k must be 0, got 1"):
        fit_hand_pca(demos, [], k=1)
    with pytest.raises(ValueError, match=r"k must be in 1\.\.2 \(number of hand joints\), got 0"):
        fit_hand_pca(demos, [7, 8], k=0)
    pol = NGFPolicy(robot, n_features=2, hand_joints=[], k=0, hidden=(8,))
    assert pol.task_dim == 3 and tuple(pol.hand_pca.basis.shape) == (0, 0)
    x1, j1, jd1 = pol.task_map(torch.zeros(1, 23, dtype=F64), torch.ones(1, 23, dtype=F64))
    assert x1.shape == (1, 3) and j1.shape == (1, 3, 23) and jd1.shape == (1, 3)
    with pytest.raises(ValueError, match="k must be 0 with no hand joints"):
        NGFPolicy(robot, n_features=2, hand_joints=[], k=1, hidden=(8,))
    with pytest.raises(ValueError, match=r"k must be in 1\.\.1"):
        RMPPolicy(robot, n_features=2, hand_joints=robot.joint_names[7:8], k=0, hidden=(8,))


# -- a numpy reference of the spec on top of the Rust kinematics ----------------------------


def np_mlp(net, u):
    sd = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    z = (u - sd["in_mean"]) / sd["in_std"]
    n_layers = len(net.layers)
    for i in range(n_layers):
        z = sd[f"layers.{i}.weight"] @ z + sd[f"layers.{i}.bias"]
        if i < n_layers - 1:
            z = np.maximum(z, 0.0)
    return z


def np_softplus(z):
    return np.maximum(z, 0.0) + np.log1p(np.exp(-np.abs(z)))


def np_metric(r, d):
    lower = np.zeros((d, d))
    lower[np.tril_indices(d)] = r  # numpy's tril order is torch's: row-major
    lower[np.diag_indices(d)] = np_softplus(np.diag(lower)) + 1e-5
    return lower @ lower.T


def np_norm_grad(net, u, idx, eps=1e-6):
    """Central differences of |MLP(u)|_e w.r.t. u[idx] (h is piecewise linear)."""
    out = []
    for i in idx:
        e = np.zeros_like(u)
        e[i] = eps
        hp, hm = np_mlp(net, u + e), np_mlp(net, u - e)
        out.append((np.sqrt(hp @ hp + 1e-12) - np.sqrt(hm @ hm + 1e-12)) / (2 * eps))
    return np.array(out)


def np_reference(pol, robot, q, qd, p):
    n = robot.dof
    if pol.kind == "nn":
        return np_mlp(pol.accel, np.concatenate([q, qd, p]))
    basis, mean = pol.hand_pca.basis.numpy(), pol.hand_pca.mean.numpy()
    hand = [robot.joint_names.index(j) for j in pol.hand_joints]
    k = basis.shape[1]
    d1 = 3 + k
    x1 = np.concatenate([robot.frame_pose(q, "palm")[:3, 3], basis.T @ (q[hand] - mean)])
    sel = np.zeros((k, n))
    sel[:, hand] = basis.T
    j1 = np.vstack([robot.point_jacobian(q, "palm"), sel])
    jd1 = np.concatenate([robot.point_jdot_qdot(q, qd, "palm"), np.zeros(k)])
    xd1 = j1 @ qd
    m1 = np_metric(np_mlp(pol.metric_task, np.concatenate([x1, xd1, p])), d1)
    m2 = np_metric(np_mlp(pol.metric_config, np.concatenate([q, qd, p])), n)
    mt1 = j1.T @ m1 @ j1
    if pol.kind == "rmp":
        a1 = np_mlp(pol.a_task, np.concatenate([x1, xd1, p]))
        a2 = np_mlp(pol.a_config, np.concatenate([q, qd, p]))
        ft = j1.T @ m1 @ (a1 + jd1) + m2 @ a2
        return -np.linalg.solve(mt1 + m2, ft), None
    pi1 = np_mlp(pol.h_task, np.concatenate([x1, p])) * (xd1 @ xd1)
    pi2 = np_mlp(pol.h_config, np.concatenate([q, p])) * (qd @ qd)
    g = np_norm_grad(pol.h_task, np.concatenate([x1, p]), range(d1))
    mt = mt1 + m2 + mt1
    ft = j1.T @ m1 @ (pi1 + jd1) + m2 @ pi2
    ft_f = j1.T @ m1 @ (g + jd1)
    a = np.linalg.solve(mt, ft)
    pa = a - qd * (qd @ a) / (qd @ qd) if qd @ qd > 1e-12 else a
    b = np_softplus(np_mlp(pol.damping, np.concatenate([q, qd, p])))[0]
    return -pa - np.linalg.solve(mt, ft_f) - b * qd, g


@pytest.mark.parametrize("kind", ["ngf", "rmp", "nn"])
def test_policy_matches_numpy_reference(robot, kind):
    pol = make_policy(robot, kind)
    q, qd, p = random_states(robot, 6, seed=21)
    qd[0] = 0.0  # the energy projection is skipped at rest
    out = pol(torch.from_numpy(q), torch.from_numpy(qd), torch.from_numpy(p)).detach().numpy()
    assert out.shape == q.shape and out.dtype == np.float64
    for b in range(q.shape[0]):
        ref = np_reference(pol, robot, q[b], qd[b], p[b])
        ref_qdd = ref if kind == "nn" else ref[0]
        # the reference potential gradient is a central difference, hence ngf's looser bound
        assert rel_err(out[b], ref_qdd) <= {"ngf": 1e-8, "rmp": 1e-11, "nn": 1e-13}[kind]
        assert np.all(np.isfinite(out[b]))


# -- NGF structure ---------------------------------------------------------------------------


def test_ngf_energized_geometry_orthogonal_to_qd(robot):
    pol = make_policy(robot, "ngf", seed=3)
    q, qd, p = (torch.from_numpy(a) for a in random_states(robot, 32, seed=5, speed=1.5))
    t = pol.terms(q, qd, p)
    e = t["a_geo_energized"].detach()
    dot = (e * qd).sum(-1).abs()
    assert torch.all(dot <= 1e-10 * e.norm(dim=-1) * qd.norm(dim=-1))
    assert torch.max(e.norm(dim=-1)) > 1e-3  # not trivially zero
    qdd = t["a_geo_energized"] + t["potential"] + t["damping_term"]
    assert torch.equal(qdd, t["qdd"])
    assert torch.equal(t["damping_term"], -t["b"][:, None] * qd)


def test_ngf_geometry_is_hd2(robot):
    """Scaling qd by a scales pi_k, Jd qd, and (metrics held fixed) ft and Mt^-1 ft by a^2."""
    pol = make_policy(robot, "ngf", seed=4)
    q, qd, p = (torch.from_numpy(a) for a in random_states(robot, 16, seed=6))
    with torch.no_grad():
        base = pol.terms(q, qd, p)
    m1, m2, j1 = base["M1"], base["M2"], base["J1"]
    mt = base["Mt"]

    def forces(t):
        f1 = (j1.mT @ (m1 @ (t["pi1"] + t["Jd1_qd"])[..., None]))[..., 0]
        f2 = (m2 @ t["pi2"][..., None])[..., 0]
        return f1 + f2

    assert torch.allclose(
        forces(base), base["ft"], rtol=1e-13, atol=1e-13 * float(base["ft"].abs().max())
    )
    for a in (0.5, 2.0, -3.0):
        with torch.no_grad():
            sc = pol.terms(q, a * qd, p)
        for key in ("pi1", "pi2", "Jd1_qd", "xd1"):
            power = 1 if key == "xd1" else 2
            assert rel_err(sc[key].detach(), a**power * base[key].detach()) <= 1e-10, key
        assert rel_err(forces(sc).detach(), a**2 * base["ft"].detach()) <= 1e-10
        a_fixed = torch.linalg.solve(mt, forces(sc)[..., None])[..., 0]
        assert rel_err(a_fixed.detach(), a**2 * base["a_geo"].detach()) <= 1e-9
        # the potential's force g does not depend on qd
        assert torch.equal(sc["g"], base["g"])


def test_ngf_metrics_spd_and_damping_nonnegative(robot):
    pol = make_policy(robot, "ngf", seed=7, gain=3.0)
    q, qd, p = (torch.from_numpy(a) for a in random_states(robot, 32, seed=8))
    t = {k: v.detach() for k, v in pol.terms(q, qd, p).items()}
    for key in ("Mt", "M1", "M2"):
        m = t[key]
        assert rel_err(m, m.mT) <= 1e-12, key
        eig = torch.linalg.eigvalsh(0.5 * (m + m.mT))
        # L L^T with diag(L) >= 1e-5 is SPD; in floating point tiny eigenvalues may round
        assert torch.all(eig[:, 0] >= -1e-13 * eig[:, -1]), key
    assert torch.all(torch.linalg.cholesky_ex(t["Mt"]).info == 0)
    assert torch.all(torch.linalg.eigvalsh(t["Mt"])[:, 0] > 0)
    assert torch.equal(t["Mt"], t["Mt1"] + t["Mt2"] + t["Mt1"])
    assert torch.all(t["b"] >= 0)
    assert t["b"].shape == (32,)
    # b stays >= 0 for large negative damping outputs too
    with torch.no_grad():
        pol.damping.layers[-1].bias.fill_(-1e3)
    assert torch.all(pol.terms(q, qd, p)["b"] >= 0)


def test_ngf_at_rest_is_potential_only(robot):
    pol = make_policy(robot, "ngf", seed=2)
    q, _, p = (torch.from_numpy(a) for a in random_states(robot, 4, seed=1))
    t = pol.terms(q, torch.zeros_like(q), p)
    assert torch.equal(t["a_geo"], torch.zeros_like(q))
    assert torch.equal(t["qdd"], t["potential"] + torch.zeros_like(q))
    assert torch.all(torch.isfinite(t["qdd"]))


def test_policies_differentiable(robot):
    pol = make_policy(robot, "ngf", seed=1)
    q, qd, p = (torch.from_numpy(a) for a in random_states(robot, 3, seed=2))
    q.requires_grad_(True)
    qd.requires_grad_(True)
    loss = pol(q, qd, p).square().sum()
    grads = torch.autograd.grad(loss, [q, qd, *pol.parameters()])
    assert all(torch.isfinite(g).all() for g in grads)
    assert grads[0].abs().max() > 0 and grads[1].abs().max() > 0


@pytest.mark.parametrize("kind", ["ngf", "rmp", "nn"])
def test_unbatched_equals_batched(robot, kind):
    pol = make_policy(robot, kind)
    q, qd, p = (torch.from_numpy(a) for a in random_states(robot, 5, seed=12))
    batched = pol(q, qd, p)
    for b in range(5):
        single = pol(q[b], qd[b], p[b])
        assert single.shape == (robot.dof,)
        # equal up to rounding: BLAS/LAPACK kernels differ with the batch size, and Mt^-1
        # amplifies the last-bit differences by its condition number (about 1e4 here)
        assert rel_err(single.detach(), batched[b].detach()) <= 1e-11
    shared = pol(q, qd, p[0])
    assert torch.allclose(shared, pol(q, qd, p[:1].expand(5, -1)), rtol=0, atol=0)
    with pytest.raises(ValueError):
        pol(q[:, :-1], qd[:, :-1], p)
    with pytest.raises(ValueError):
        pol(q, qd, p[:, :-1])


def test_state_dict_names_are_the_file_names(robot):
    pol = make_policy(robot, "ngf")
    keys = set(pol.state_dict())
    assert {"hand_pca.basis", "hand_pca.mean", "h_task.in_mean", "damping.layers.2.bias"} <= keys
    prefixes = {k.split(".")[0] for k in keys}
    assert prefixes == {"h_task", "h_config", "metric_task", "metric_config", "damping", "hand_pca"}
    shapes = {name: (net.inputs, net.outputs) for name, net in pol.networks().items()}
    n, d1, n_p = robot.dof, 8, N_FEATURES
    assert shapes == {
        "h_task": (d1 + n_p, d1),
        "h_config": (n + n_p, n),
        "metric_task": (2 * d1 + n_p, d1 * (d1 + 1) // 2),
        "metric_config": (2 * n + n_p, n * (n + 1) // 2),
        "damping": (2 * n + n_p, 1),
    }
    assert {k.split(".")[0] for k in make_policy(robot, "rmp").state_dict()} == {
        "a_task",
        "a_config",
        "metric_task",
        "metric_config",
        "hand_pca",
    }


def test_seed_fixes_initial_policy(robot):
    a = NGFPolicy(robot, n_features=2, hand_joints=HAND_JOINTS, seed=42)
    b = NGFPolicy(robot, n_features=2, hand_joints=HAND_JOINTS, seed=42)
    c = NGFPolicy(robot, n_features=2, hand_joints=HAND_JOINTS, seed=43)
    sa, sb, sc = a.state_dict(), b.state_dict(), c.state_dict()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not torch.equal(sa["h_task.layers.0.weight"], sc["h_task.layers.0.weight"])


def test_rollout_is_explicit_euler(robot):
    pol = make_policy(robot, "ngf", seed=5, gain=1.0)
    q0, qd0, p = (torch.from_numpy(a[0]) for a in random_states(robot, 1, seed=3, speed=0.2))
    dt = 0.01
    qs, qds = rollout(pol, q0, qd0, p, 4, dt)
    assert qs.shape == (5, robot.dof) and qds.shape == (5, robot.dof)
    assert torch.equal(qs[0], q0) and torch.equal(qds[0], qd0)
    q, qd = q0, qd0
    for i in range(4):
        qdd = pol(q, qd, p)
        q, qd = q + qd * dt, qd + qdd * dt
        assert torch.equal(qs[i + 1], q) and torch.equal(qds[i + 1], qd)
    qs2, _ = pol.rollout(q0, qd0, p, 4, dt)
    assert torch.equal(qs, qs2)


# -- the policy file -------------------------------------------------------------------------


def save(pol, path, **kw):
    save_policy(
        pol,
        path,
        dt=0.05,
        feature_names=[f"f{i}" for i in range(N_FEATURES)],
        urdf_path=ngf_rt.default_urdf(),
        task="unit test",
        training={"seed": 0, "epochs": 0},
        **kw,
    )


def test_one_network_table(robot):
    """The trainer's networks per kind are the policy file's table (the Rust reader's): the
    same kinds, names and order, and input parts whose widths add up to the inputs."""
    from ngf_rt._core import policy_kinds, policy_networks
    from ngf_rt.train.config import EXPORTABLE
    from ngf_rt.train.policies import POLICY_KINDS, network_inputs

    # eef_gf is exportable too, as file version 2 with its own reader and network
    assert list(POLICY_KINDS) == policy_kinds() == [k for k in EXPORTABLE if k != "eef_gf"]
    n, k, n_p = robot.dof, 5, N_FEATURES
    width = {"x1": 3 + k, "xd1": 3 + k, "q": n, "qd": n, "p": n_p}
    for kind in policy_kinds():
        pol = make_policy(robot, kind)
        table = policy_networks(kind, n, k if kind != "nn" else 0, n_p)
        assert [row[0] for row in table] == list(pol.network_names) == list(pol.networks())
        for name, parts, inputs, outputs in table:
            assert network_inputs(kind)[name] == tuple(parts)
            assert sum(width[part] for part in parts) == inputs
            net = pol.networks()[name]
            assert (net.inputs, net.outputs) == (inputs, outputs)
    with pytest.raises(ValueError, match="unknown policy kind 'lqr'"):
        network_inputs("lqr")


@pytest.mark.parametrize("kind", ["ngf", "rmp", "nn", "ngf_energy"])
def test_save_load_round_trip(robot, tmp_path, kind):
    pol = make_policy(robot, kind)
    path = tmp_path / f"{kind}.safetensors"
    save(pol, path)
    with safe_open(str(path), framework="numpy") as f:
        meta_all = f.metadata()
        names = set(f.keys())
        dtypes = {f.get_tensor(k).dtype for k in names}
    assert list(meta_all) == ["ngf_rt"] and dtypes == {np.dtype(np.float64)}
    assert names == set(pol.state_dict())
    meta = json.loads(meta_all["ngf_rt"])
    assert meta["format"] == "ngf_rt.policy" and meta["version"] == 1
    assert meta["policy"] == kind and meta["dof"] == robot.dof
    assert meta["joint_names"] == list(robot.joint_names)
    assert meta["hand_joints"] == ([] if kind == "nn" else HAND_JOINTS)
    assert ("palm_frame" in meta) == (kind != "nn")
    assert meta["dt"] == 0.05 and meta["created_by"] == f"ngf_rt {ngf_rt.__version__}"
    assert meta["task"] == "unit test" and meta["training"] == {"seed": 0, "epochs": 0}
    assert len(meta["urdf_sha256"]) == 64
    for name, net in meta["networks"].items():
        assert net == {
            "hidden": [32, 16],
            "activation": "relu",
            "inputs": getattr(pol, name).inputs,
            "outputs": getattr(pol, name).outputs,
        }

    back = load_policy(path, robot)
    assert type(back) is type(pol)
    q, qd, p = (torch.from_numpy(a) for a in random_states(robot, 7, seed=13))
    with torch.no_grad():
        assert torch.equal(back(q, qd, p), pol(q, qd, p))


def rewrite(src, dst, *, meta=None, tensors=None):
    with safe_open(str(src), framework="numpy") as f:
        m = json.loads(f.metadata()["ngf_rt"])
        t = {k: f.get_tensor(k) for k in f.keys()}
    if meta:
        meta(m)
    if tensors:
        tensors(t)
    save_file(t, str(dst), metadata={"ngf_rt": json.dumps(m)})
    return dst


def _set(key, value):
    return lambda m: m.__setitem__(key, value)


BAD_FILES = [
    ("format", dict(meta=_set("format", "other")), "format"),
    ("version", dict(meta=_set("version", 2)), "version"),
    ("kind", dict(meta=_set("policy", "lstm")), "unknown policy kind"),
    ("dof", dict(meta=_set("dof", 7)), "dof"),
    ("joint", dict(meta=lambda m: m["joint_names"].__setitem__(0, "elbow")), "elbow"),
    ("palm", dict(meta=_set("palm_frame", "wrist")), "palm_frame"),
    ("hand", dict(meta=lambda m: m["hand_joints"].__setitem__(0, "pinky")), "pinky"),
    ("dt", dict(meta=_set("dt", -1.0)), "dt"),
    ("activation", dict(meta=lambda m: m["networks"]["damping"].update(activation="tanh")), "act"),
    ("missing", dict(tensors=lambda t: t.pop("h_task.layers.1.bias")), "is missing"),
    ("extra", dict(tensors=lambda t: t.update(junk=np.zeros(2))), '"junk"'),
    (
        "dtype",
        dict(tensors=lambda t: t.update({"h_config.in_mean": t["h_config.in_mean"].astype("f4")})),
        "dtype",
    ),
    (
        "shape",
        dict(tensors=lambda t: t.update({"damping.layers.0.weight": np.zeros((32, 3))})),
        "shape",
    ),
    (
        "nan",
        dict(tensors=lambda t: t["metric_task.layers.0.bias"].__setitem__(0, np.nan)),
        "non-finite",
    ),
    ("std", dict(tensors=lambda t: t["h_task.in_std"].__setitem__(1, 0.0)), "non-positive"),
    ("net", dict(meta=lambda m: m["networks"].pop("damping")), "networks"),
]


@pytest.mark.parametrize("case", BAD_FILES, ids=[c[0] for c in BAD_FILES])
def test_load_refuses_bad_files(robot, tmp_path, case):
    _, edits, message = case
    good = tmp_path / "good.safetensors"
    save(make_policy(robot, "ngf"), good)
    bad = rewrite(good, tmp_path / "bad.safetensors", **edits)
    with pytest.raises(ValueError, match=message):
        load_policy(bad, robot)


def test_load_checks_urdf_and_container(robot, tmp_path):
    good = tmp_path / "good.safetensors"
    save(make_policy(robot, "ngf"), good)
    other = ngf_rt.Robot.from_string(ngf_rt.default_urdf().read_text() + "\n")
    assert other.urdf_sha256 != robot.urdf_sha256
    with pytest.raises(ValueError, match="sha256"):
        load_policy(good, other)
    load_policy(good, other, check_urdf=False)
    with safe_open(str(good), framework="numpy") as f:
        recorded = json.loads(f.metadata()["ngf_rt"])["urdf_sha256"]
    assert recorded == hashlib.sha256(ngf_rt.default_urdf().read_bytes()).hexdigest()
    assert recorded == robot.urdf_sha256
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a safetensors file at all")
    with pytest.raises(ValueError, match="safetensors"):
        load_policy(junk, robot)
    no_meta = tmp_path / "nometa.safetensors"
    save_file({"x": np.zeros(1)}, str(no_meta))
    with pytest.raises(ValueError, match="metadata"):
        load_policy(no_meta, robot)


def test_save_refuses_bad_arguments(robot, tmp_path):
    pol = make_policy(robot, "nn")
    with pytest.raises(ValueError, match="feature_names"):
        save_policy(pol, tmp_path / "x.safetensors", dt=0.1, feature_names=["a"])
    with pytest.raises(ValueError, match="dt"):
        save_policy(pol, tmp_path / "x.safetensors", dt=0.0, feature_names=["a"] * N_FEATURES)


@pytest.mark.parametrize("kind", ["ngf", "rmp", "nn", "ngf_energy"])
def test_file_runs_the_same_in_rust(robot, tmp_path, kind):
    """A file written here gives the torch accelerations and rollouts in the Rust runtime."""
    pol = make_policy(robot, kind, gain=1.0)
    path = tmp_path / f"{kind}.safetensors"
    save(pol, path)
    rust = ngf_rt.Policy.load(str(path), robot)
    q, qd, p = random_states(robot, 6, seed=21, speed=0.3)
    qd[0] = 0.0
    with torch.no_grad():
        ours = pol(torch.from_numpy(q), torch.from_numpy(qd), torch.from_numpy(p)).numpy()
        tq, tqd = pol.rollout(*(torch.from_numpy(a[1]) for a in (q, qd, p)), 30, 0.01)
    for b in range(q.shape[0]):
        assert rel_err(rust.acceleration(q[b], qd[b], p[b]), ours[b]) <= 1e-11
    rq, rqd = rust.rollout(q[1], qd[1], p[1], steps=30, dt=0.01)
    assert rel_err(rq, tq.numpy()) <= 1e-12 and rel_err(rqd, tqd.numpy()) <= 1e-11
