"""The NGF policy and its two baselines (RMP, NN) as float64 torch modules, per the policy spec.

Each policy maps a state and task features to a joint acceleration, batched:
`forward(q, qd, p)` takes (B, n), (B, n), (B, n_p) and returns (B, n); 1-D inputs give a 1-D
result, and a 1-D `p` with batched states is shared by the whole batch.

* `NGFPolicy` (`kind = "ngf"`): spec "NGF acceleration", steps 1-6.
* `NGFEnergyPolicy` (`kind = "ngf_energy"`): the same with the potential's plain gradient as
  its forcing (stable by construction with the Euclidean energy; outside the paper).
* `RMPPolicy` (`kind = "rmp"`): `qdd = -(Mt_1 + Mt_2)^{-1} (ft_1 + ft_2)`.
* `NNPolicy` (`kind = "nn"`): `qdd = accel([q, qd, p])`.

NGF and RMP work in two spaces: the stacked task space `x1 = [x_palm; E^T (q_h - mu_h)]`
(`d1 = 3 + k`) and the configuration space `x2 = q`. A robot without hand joints (an arm
alone) has `k = 0`: `x1 = x_palm`, `d1 = 3`, a (0, 0) hand PCA. The attribute names of the
networks and of the `hand_pca` submodule are the tensor prefixes of the policy file, so
`state_dict()` keys are exactly the file's tensor names. Which networks each kind has, their
order, inputs and sizes come from the policy file's one table, the Rust reader's
(`network_shapes`, `network_inputs`; docs/policy-file.md "Networks per kind").

Initialisation: every network is an `MLP` with torch's default `nn.Linear` initialisation. With
`seed` (an int, or a `torch.Generator`), the networks draw their parameters from that one
generator in the order of `network_names`, layer by layer, weight before bias (see
`ngf_rt.train.nets`), so a seed fixes the initial policy. Without it, torch's global RNG is used.
Input normalisation starts at mean 0, std 1; the hand PCA, when not given, starts at the first
`k` hand-joint axes (`E = I[:, :k]`) and mean 0.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Callable, ClassVar, Union

import numpy as np
import torch
from torch import Tensor, nn

import ngf_rt
from ngf_rt._core import policy_networks
from ngf_rt.train.kinematics import TorchKinematics
from ngf_rt.train.nets import MLP, metric_from_raw, softplus

#: Algorithm 2's updates: the spec's explicit Euler and ngf_rt's semi-implicit Euler.
INTEGRATORS = ("explicit_euler", "semi_implicit_euler")

__all__ = [
    "INTEGRATORS",
    "NGFPolicy",
    "NGFEnergyPolicy",
    "Policy",
    "TaskSpacePolicy",
    "NNPolicy",
    "RMPPolicy",
    "HandPCA",
    "network_inputs",
    "network_shapes",
    "rollout",
    "POLICY_KINDS",
]

Hidden = Union[Sequence[int], Mapping[str, Sequence[int]]]
Seed = Union[int, torch.Generator, None]
ArrayLike = Union[Tensor, np.ndarray, Sequence[float]]

#: Energy projection is skipped when `qd.qd` is not above this.
ENERGY_EPS = 1e-12


def _table(
    kind: str, dof: int = 0, k: int = 0, n_features: int = 0
) -> list[tuple[str, list[str], int, int]]:
    """The kind's rows of the policy file's network table (the Rust reader's)."""
    try:
        return policy_networks(kind, dof, k, n_features)
    except ValueError:
        raise ValueError(f"unknown policy kind {kind!r}; known: {list(POLICY_KINDS)}") from None


def network_shapes(kind: str, dof: int, k: int, n_features: int) -> dict[str, tuple[int, int]]:
    """`{network: (inputs, outputs)}` of a policy kind in the file's order, for `dof` joints,
    eigenspace dimension `k` and `n_features` features."""
    table = _table(kind, dof, k, n_features)
    return {name: (inputs, outputs) for name, _, inputs, outputs in table}


def network_inputs(kind: str) -> dict[str, tuple[str, ...]]:
    """`{network: the parts of its input}` of a policy kind in the file's order (`x1`, `xd1`,
    `q`, `qd`, `p`: e.g. `metric_task` reads `[x1, xd1, p]`)."""
    return {name: tuple(parts) for name, parts, _, _ in _table(kind)}


def _generator(seed: Seed) -> torch.Generator | None:
    if seed is None or isinstance(seed, torch.Generator):
        return seed
    return torch.Generator().manual_seed(int(seed))


def _hidden_for(hidden: Hidden, name: str) -> Sequence[int]:
    if isinstance(hidden, Mapping):
        if name not in hidden:
            raise ValueError(f"hidden sizes missing for network {name!r}")
        return hidden[name]
    return hidden


def _as_f64(x: ArrayLike) -> Tensor:
    if isinstance(x, Tensor):
        return x.to(torch.float64)
    return torch.as_tensor(np.asarray(x, dtype=np.float64))


class HandPCA(nn.Module):
    """The hand eigenspace: buffers `basis` (n_h, k) and `mean` (n_h,)."""

    basis: Tensor
    mean: Tensor

    def __init__(self, basis: ArrayLike, mean: ArrayLike) -> None:
        super().__init__()
        b, m = _as_f64(basis).clone(), _as_f64(mean).clone()
        if b.dim() != 2 or m.shape != (b.shape[0],):
            raise ValueError(
                f"hand PCA basis must be (n_h, k) and mean (n_h,), got {tuple(b.shape)}, "
                f"{tuple(m.shape)}"
            )
        if not (torch.isfinite(b).all() and torch.isfinite(m).all()):
            raise ValueError("hand PCA has non-finite values")
        self.register_buffer("basis", b.contiguous())
        self.register_buffer("mean", m.contiguous())


class Policy(nn.Module):
    """Base of the policy modules: joint order, feature count, networks, (un)batched calls.

    Subclasses set `kind` (the file's `policy` value) and `network_names`. `integrator` is
    Algorithm 2's update the policy is rolled out (and trained, and exported) with:
    "explicit_euler" (the spec's) or "semi_implicit_euler" (ngf_rt's extension, written to
    the file's `integrator` key; `docs/policy-file.md`).
    """

    kind: ClassVar[str]
    network_names: ClassVar[tuple[str, ...]]
    integrator: str = "explicit_euler"

    def __init__(
        self,
        robot: ngf_rt.Robot,
        n_features: int,
        joint_names: Sequence[str] | None,
    ) -> None:
        super().__init__()
        names = list(robot.joint_names)
        if joint_names is not None and list(joint_names) != names:
            raise ValueError(
                "joint_names must be the robot's actuated joints in URDF order "
                f"{names}, got {list(joint_names)}"
            )
        if int(n_features) < 0:
            raise ValueError(f"n_features must be >= 0, got {n_features}")
        self.dof = int(robot.dof)
        self.joint_names = tuple(names)
        self.n_features = int(n_features)

    def _build_networks(
        self, shapes: dict[str, tuple[int, int]], hidden: Hidden, seed: Seed
    ) -> None:
        gen = _generator(seed)
        for name in self.network_names:
            inputs, outputs = shapes[name]
            self.add_module(name, MLP(inputs, _hidden_for(hidden, name), outputs, generator=gen))

    def networks(self) -> dict[str, MLP]:
        """The networks by file name, in `network_names` order."""
        return {name: getattr(self, name) for name in self.network_names}

    def _batch(
        self, q: ArrayLike, qd: ArrayLike, p: ArrayLike
    ) -> tuple[Tensor, Tensor, Tensor, bool]:
        q_t, qd_t, p_t = _as_f64(q), _as_f64(qd), _as_f64(p)
        single = q_t.dim() == 1
        if single:
            q_t, qd_t = q_t.unsqueeze(0), qd_t.unsqueeze(0)
        if p_t.dim() == 1:
            p_t = p_t.unsqueeze(0).expand(q_t.shape[0], -1)
        n, n_p = self.dof, self.n_features
        if q_t.dim() != 2 or q_t.shape[1] != n:
            raise ValueError(f"q must be (B, {n}) or ({n},), got {tuple(q_t.shape)}")
        if qd_t.shape != q_t.shape:
            raise ValueError(f"qd must have q's shape {tuple(q_t.shape)}, got {tuple(qd_t.shape)}")
        if p_t.shape != (q_t.shape[0], n_p):
            raise ValueError(f"p must be (B, {n_p}) or ({n_p},), got {tuple(p_t.shape)}")
        return q_t, qd_t, p_t, single

    def _terms(self, q: Tensor, qd: Tensor, p: Tensor) -> dict[str, Tensor]:
        """The policy's computation; every concrete policy (NGF, RMP, NN) defines it."""
        raise TypeError(f"{type(self).__name__} is an abstract policy base: it defines no _terms")

    def terms(self, q: ArrayLike, qd: ArrayLike, p: ArrayLike) -> dict[str, Tensor]:
        """The named intermediate quantities of the acceleration (`"qdd"` is the result).

        Batched like `forward`; with 1-D inputs the batch axis is removed from every term.
        """
        q_t, qd_t, p_t, single = self._batch(q, qd, p)
        out = self._terms(q_t, qd_t, p_t)
        return {k: v.squeeze(0) for k, v in out.items()} if single else out

    def forward(self, q: ArrayLike, qd: ArrayLike, p: ArrayLike) -> Tensor:
        """Joint acceleration `qdd`, (B, n) (or (n,) for 1-D inputs)."""
        q_t, qd_t, p_t, single = self._batch(q, qd, p)
        qdd = self._terms(q_t, qd_t, p_t)["qdd"]
        return qdd.squeeze(0) if single else qdd

    def rollout(
        self, q0: ArrayLike, qd0: ArrayLike, p: ArrayLike, steps: int, dt: float
    ) -> tuple[Tensor, Tensor]:
        """`rollout(self, ...)`: motion generation (Algorithm 2) with `self.integrator`."""
        return rollout(self, q0, qd0, p, steps, dt, integrator=self.integrator)


class TaskSpacePolicy(Policy):
    """NGF and RMP: the stacked task space (palm + hand eigenspace) and configuration space.

    `hand_joints` may be empty (an arm without a hand): then `k` must be 0 and the task space
    is the palm alone; otherwise `1 <= k <= len(hand_joints)`.
    """

    # the networks, registered by `_build_networks` (annotated for type checkers)
    metric_task: MLP
    metric_config: MLP

    def __init__(
        self,
        robot: ngf_rt.Robot,
        *,
        n_features: int,
        hand_joints: Sequence[str],
        palm_frame: str = "palm",
        k: int = 5,
        hidden: Hidden = (128, 64),
        pca_basis: ArrayLike | None = None,
        pca_mean: ArrayLike | None = None,
        joint_names: Sequence[str] | None = None,
        seed: Seed = None,
    ) -> None:
        super().__init__(robot, n_features, joint_names)
        hand = list(hand_joints)
        unknown = [j for j in hand if j not in self.joint_names]
        if unknown:
            raise ValueError(f"hand_joints not among the robot's joints: {unknown}")
        if len(set(hand)) != len(hand):
            raise ValueError("hand_joints must be without repeats")
        if not hand and int(k) != 0:
            raise ValueError(f"k must be 0 with no hand joints (the palm alone), got {k}")
        if hand and not 1 <= int(k) <= len(hand):
            raise ValueError(f"k must be in 1..{len(hand)} (number of hand joints), got {k}")
        if palm_frame not in robot.frame_names:
            raise ValueError(f"palm_frame {palm_frame!r} is not a frame of the robot")
        self.k = int(k)
        self.hand_joints = tuple(hand)
        self.palm_frame = palm_frame
        self._hand_idx = tuple(self.joint_names.index(j) for j in hand)
        n_h = len(hand)
        if pca_basis is None:
            pca_basis = torch.eye(n_h, dtype=torch.float64)[:, : self.k]
        if pca_mean is None:
            pca_mean = torch.zeros(n_h, dtype=torch.float64)
        self.hand_pca = HandPCA(pca_basis, pca_mean)
        if tuple(self.hand_pca.basis.shape) != (n_h, self.k):
            raise ValueError(
                f"pca_basis must be ({n_h}, {self.k}), got {tuple(self.hand_pca.basis.shape)}"
            )
        self.kinematics = TorchKinematics(robot, [palm_frame])
        self._build_networks(network_shapes(self.kind, self.dof, self.k, n_features), hidden, seed)

    @property
    def task_dim(self) -> int:
        """`d1 = 3 + k`."""
        return 3 + self.k

    def task_map(self, q: Tensor, qd: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """`x1` (B, d1), `J1` (B, d1, n) and `Jd1 qd` (B, d1) of the stacked task space."""
        x_palm, j_palm, jd_palm = self.kinematics.with_jacobians(q, qd)
        basis, mean = self.hand_pca.basis, self.hand_pca.mean
        hand_idx = torch.tensor(self._hand_idx, dtype=torch.long, device=q.device)
        eigen = (q.index_select(1, hand_idx) - mean) @ basis
        x1 = torch.cat([x_palm[:, 0], eigen], dim=-1)
        selector = q.new_zeros(self.k, self.dof)
        selector[:, hand_idx] = basis.T
        j1 = torch.cat([j_palm[:, 0], selector.expand(q.shape[0], -1, -1)], dim=1)
        jd1 = torch.cat([jd_palm[:, 0], q.new_zeros(q.shape[0], self.k)], dim=-1)
        return x1, j1, jd1

    def _metrics(
        self, q: Tensor, qd: Tensor, p: Tensor, x1: Tensor, xd1: Tensor
    ) -> tuple[Tensor, Tensor]:
        m1 = metric_from_raw(self.metric_task(torch.cat([x1, xd1, p], -1)), self.task_dim)
        m2 = metric_from_raw(self.metric_config(torch.cat([q, qd, p], -1)), self.dof)
        return m1, m2


def _pullback(j: Tensor, m: Tensor, accel: Tensor) -> tuple[Tensor, Tensor]:
    """`J^T M J` (B,n,n) and `J^T M accel` (B,n)."""
    jt = j.transpose(-1, -2)
    return jt @ (m @ j), (jt @ (m @ accel.unsqueeze(-1))).squeeze(-1)


def _solve(chol: Tensor, rhs: Tensor) -> Tensor:
    return torch.cholesky_solve(rhs.unsqueeze(-1), chol).squeeze(-1)


def _dot(a: Tensor, b: Tensor) -> Tensor:
    return (a * b).sum(dim=-1, keepdim=True)


class NGFPolicy(TaskSpacePolicy):
    """Neural geometric fabric (spec "NGF acceleration", the complete form).

    Networks: `h_task`, `h_config`, `metric_task`, `metric_config`, `damping`.
    `terms()` returns, among others: `M1`, `M2`, `pi1`, `pi2`, `g` (the potential gradient),
    `Mt`, `ft`, `ft_f`, `a_geo` (`Mt^-1 ft`), `a_geo_energized` (`-P_e a_geo`), `potential`
    (`-Mt^-1 ft_f`), `b`, `damping_term` (`-b qd`) and `qdd` (their sum).
    """

    h_task: MLP
    h_config: MLP
    damping: MLP

    kind = "ngf"
    network_names = tuple(network_inputs(kind))

    def _terms(self, q: Tensor, qd: Tensor, p: Tensor) -> dict[str, Tensor]:
        x1, j1, jd1 = self.task_map(q, qd)
        xd1 = (j1 @ qd.unsqueeze(-1)).squeeze(-1)
        # 1. geometries (HD2); the potential gradient comes from the same h_task pass
        h1, g = self.h_task.forward_and_norm_gradient(torch.cat([x1, p], -1), range(self.task_dim))
        pi1 = h1 * _dot(xd1, xd1)
        pi2 = self.h_config(torch.cat([q, p], -1)) * _dot(qd, qd)
        # 2. pullback (J2 = I, Jd2 qd = 0)
        m1, m2 = self._metrics(q, qd, p, x1, xd1)
        mt1, ft1 = _pullback(j1, m1, pi1 + jd1)
        mt2, ft2 = m2, (m2 @ pi2.unsqueeze(-1)).squeeze(-1)
        # 3. potential: Mt_f = Mt_1
        ft_f = self._forcing_rhs(j1, m1, g, jd1)
        # 4. combine
        mt = mt1 + mt2 + mt1
        ft = ft1 + ft2
        chol = torch.linalg.cholesky(mt)
        # 5. energize with qd.qd / 2
        a_geo = _solve(chol, ft)
        qq = _dot(qd, qd)
        moving = qq > ENERGY_EPS
        safe_qq = torch.where(moving, qq, torch.ones_like(qq))
        projected = torch.where(moving, a_geo - qd * (_dot(qd, a_geo) / safe_qq), a_geo)
        # 6. acceleration
        b = softplus(self.damping(torch.cat([q, qd, p], -1)))
        energized = -projected
        potential = self._potential(chol, ft_f)
        damping_term = -b * qd
        qdd = energized + potential + damping_term
        return {
            "x1": x1,
            "J1": j1,
            "Jd1_qd": jd1,
            "xd1": xd1,
            "h1": h1,
            "pi1": pi1,
            "pi2": pi2,
            "g": g,
            "M1": m1,
            "M2": m2,
            "Mt1": mt1,
            "Mt2": mt2,
            "ft1": ft1,
            "ft2": ft2,
            "ft_f": ft_f,
            "Mt": mt,
            "ft": ft,
            "a_geo": a_geo,
            "a_geo_energized": energized,
            "potential": potential,
            "b": b.squeeze(-1),
            "damping_term": damping_term,
            "qdd": qdd,
        }

    def _forcing_rhs(self, j1: Tensor, m1: Tensor, g: Tensor, jd1: Tensor) -> Tensor:
        """`ft_f = J1^T M1 (g + Jd1 qd)` (spec step 3)."""
        return _pullback(j1, m1, g + jd1)[1]

    def _potential(self, chol: Tensor, ft_f: Tensor) -> Tensor:
        """The potential's term of qdd, `-Mt^-1 ft_f` (spec step 6)."""
        return -_solve(chol, ft_f)


class NGFEnergyPolicy(NGFPolicy):
    """NGF whose potential forcing is the plain gradient pulled back (`kind = "ngf_energy"`,
    an extension of the format by its rule for new kinds; not the paper's form):

        qdd = -P_e Mt^-1 ft - J1^T g - b qd

    with the same networks, metrics (Mt = 2 Mt_1 + Mt_2), geometries and energisation as
    `ngf`. Then `E = qd.qd / 2 + |h_task(x1, p)|_e` has `dE/dt = -b qd.qd` exactly (the
    energised geometry does no work, `qd.P_e a = 0`, and `-qd.J1^T g = -g.xd1` cancels the
    potential's rate), so every rollout's energy can only fall in continuous time. The
    complete form's `-Mt^-1 J1^T M1 (g + Jd1 qd)` does work of either sign (the metric
    weighting, and the un-energised curvature `Jd1 qd`): what `bench/tray_energy.py`
    measured in the tray runs that diverge. `terms()["ft_f"]` is `J1^T g` here.
    """

    kind = "ngf_energy"
    network_names = tuple(network_inputs(kind))

    def _forcing_rhs(self, j1: Tensor, m1: Tensor, g: Tensor, jd1: Tensor) -> Tensor:
        return (j1.transpose(-1, -2) @ g.unsqueeze(-1)).squeeze(-1)

    def _potential(self, chol: Tensor, ft_f: Tensor) -> Tensor:
        return -ft_f


class RMPPolicy(TaskSpacePolicy):
    """Riemannian motion policy baseline (spec "Baselines", `rmp`).

    Networks: `a_task`, `a_config`, `metric_task`, `metric_config`.
    """

    a_task: MLP
    a_config: MLP

    kind = "rmp"
    network_names = tuple(network_inputs(kind))

    def _terms(self, q: Tensor, qd: Tensor, p: Tensor) -> dict[str, Tensor]:
        x1, j1, jd1 = self.task_map(q, qd)
        xd1 = (j1 @ qd.unsqueeze(-1)).squeeze(-1)
        a1 = self.a_task(torch.cat([x1, xd1, p], -1))
        a2 = self.a_config(torch.cat([q, qd, p], -1))
        m1, m2 = self._metrics(q, qd, p, x1, xd1)
        mt1, ft1 = _pullback(j1, m1, a1 + jd1)
        mt2, ft2 = m2, (m2 @ a2.unsqueeze(-1)).squeeze(-1)
        mt = mt1 + mt2
        ft = ft1 + ft2
        qdd = -_solve(torch.linalg.cholesky(mt), ft)
        return {
            "x1": x1,
            "J1": j1,
            "Jd1_qd": jd1,
            "xd1": xd1,
            "a1": a1,
            "a2": a2,
            "M1": m1,
            "M2": m2,
            "Mt": mt,
            "ft": ft,
            "qdd": qdd,
        }


class NNPolicy(Policy):
    """Plain acceleration network baseline (spec "Baselines", `nn`): `qdd = accel([q, qd, p])`."""

    accel: MLP

    kind = "nn"
    network_names = tuple(network_inputs(kind))

    def __init__(
        self,
        robot: ngf_rt.Robot,
        n_features: int,
        hidden: Hidden = (512, 256),
        *,
        joint_names: Sequence[str] | None = None,
        seed: Seed = None,
    ) -> None:
        super().__init__(robot, n_features, joint_names)
        self._build_networks(network_shapes(self.kind, self.dof, 0, n_features), hidden, seed)

    def _terms(self, q: Tensor, qd: Tensor, p: Tensor) -> dict[str, Tensor]:
        return {"qdd": self.accel(torch.cat([q, qd, p], -1))}


POLICY_KINDS: dict[str, type[Policy]] = {
    "ngf": NGFPolicy,
    "rmp": RMPPolicy,
    "nn": NNPolicy,
    "ngf_energy": NGFEnergyPolicy,
}


def rollout(
    policy: Callable[[Tensor, Tensor, Tensor], Tensor],
    q0: ArrayLike,
    qd0: ArrayLike,
    p: ArrayLike,
    steps: int,
    dt: float,
    integrator: str = "explicit_euler",
) -> tuple[Tensor, Tensor]:
    """Explicit Euler (spec, Algorithm 2): `q_{i+1} = q_i + qd_i dt`, `qd_{i+1} = qd_i + qdd_i dt`;
    or `integrator="semi_implicit_euler"`: `qd_{i+1} = qd_i + qdd_i dt`, `q_{i+1} = q_i +
    qd_{i+1} dt`.

    Returns `q`, `qd` of shape (steps + 1, ...) (the initial state first), each row shaped
    like `q0`. Differentiable (back-propagation through time).
    """
    if int(steps) < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    q, qd, p_t = _as_f64(q0), _as_f64(qd0), _as_f64(p)
    qs, qds = [q], [qd]
    if integrator not in INTEGRATORS:
        raise ValueError(f"integrator must be one of {INTEGRATORS}, got {integrator!r}")
    for _ in range(int(steps)):
        qdd = policy(q, qd, p_t)
        if integrator == "semi_implicit_euler":
            qd = qd + qdd * dt
            q = q + qd * dt
        else:
            q, qd = q + qd * dt, qd + qdd * dt
        qs.append(q)
        qds.append(qd)
    return torch.stack(qs), torch.stack(qds)
