"""The energy budget of NGF rollouts on `tray` as training approaches divergence (issue 17).

The spec's NGF (Algorithm 1, "complete form") is `qdd = -P_e a_geo - Mt^-1 ft_f - b qd` with
`ft_f = J1^T M1 (g + Jd1 qd)`. Along a rollout, the Euclidean energy `E = |qd|^2 / 2` changes
at the rate `qd . qdd`: the energised geometry contributes nothing (it is orthogonal to qd),
and what is left splits into

* `P_g = -qd . Mt^-1 J1^T M1 g`: the potential's gradient, weighted by the metrics;
* `P_curv = -qd . Mt^-1 J1^T M1 Jd1 qd`: the curvature term inside `ft_f`, quadratic in qd,
  so its power is cubic in the speed and of either sign;
* `P_damp = -b |qd|^2`;

and explicit Euler adds `|qdd|^2 dt / 2` per unit time on top (`P_euler`). This script trains
the tray study's NGF (seed 0, paper settings) to epoch 722 (as `bench/tray_divergence.py`),
then epoch by epoch rolls every training demonstration out and prints, for demonstration 4 and
for any that diverges, each term integrated over the rollout and over its last 20 steps, and
the largest `|P_curv| / b |qd|^2`.

With `--policy ngf_energy` (the kind whose forcing is `-J1^T g`, for which
`E = |qd|^2 / 2 + |h_task|_e` obeys `dE/dt = -b |qd|^2` exactly in continuous time) it prints
instead, per rollout, the total energy's change along the Euler steps, the damper's share of
it (`sum -b |qd|^2 dt`), and the rest: what explicit Euler itself adds; and the same for a
semi-implicit (symplectic) Euler rollout of the same policy (not the spec's Algorithm 2: a
comparison of integrators, the policy trained with Algorithm 2).

    python bench/tray_energy.py [--data data/tray.h5] [--start 722] [--last 730]
    python bench/tray_energy.py --policy ngf_energy --start 360 --last 385
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import cast

import torch

from ngf_rt.train.policies import NGFPolicy
from ngf_rt.train.trainer import Trainer
from tray_run import tray_trainer

DEMO = 4
TERMS = ("P_g", "P_curv", "P_damp", "P_euler")


def budget(
    tr: Trainer, q: torch.Tensor, qd: torch.Tensor, p: torch.Tensor, steps: int, dt: float
) -> tuple[list[dict[str, float]], bool]:
    """Per step of one torch rollout: the power of each term (W per unit inertia)."""
    rows: list[dict[str, float]] = []
    policy = cast(NGFPolicy, tr.policy)
    with torch.no_grad():
        for _ in range(steps):
            try:
                t = policy.terms(q, qd, p)
            except torch.linalg.LinAlgError:  # Mt no longer positive definite: diverged
                return rows, True
            if not all(bool(torch.isfinite(v).all()) for v in t.values()):
                return rows, True
            chol = torch.linalg.cholesky(t["Mt"])
            j1m1 = t["J1"].T @ t["M1"]
            pot_g = -torch.cholesky_solve((j1m1 @ t["g"]).unsqueeze(-1), chol).squeeze(-1)
            pot_curv = -torch.cholesky_solve((j1m1 @ t["Jd1_qd"]).unsqueeze(-1), chol).squeeze(-1)
            qq = float(qd @ qd)
            rows.append(
                {
                    "P_g": float(qd @ pot_g),
                    "P_curv": float(qd @ pot_curv),
                    "P_damp": -float(t["b"]) * qq,
                    "P_euler": float(t["qdd"] @ t["qdd"]) * dt / 2,
                    "speed": qq**0.5,
                    "b_qq": float(t["b"]) * qq,
                }
            )
            q, qd = q + qd * dt, qd + t["qdd"] * dt
            if not bool(torch.isfinite(qd).all()):
                return rows, True
    return rows, False


def energy_budget(
    tr: Trainer,
    q: torch.Tensor,
    qd: torch.Tensor,
    p: torch.Tensor,
    steps: int,
    dt: float,
    symplectic: bool = False,
) -> tuple[dict[str, float], int, bool]:
    """ngf_energy: along one torch rollout, E = |qd|^2 / 2 + |h_task|_e at every state; the
    change of E over the rollout, the damper's `sum -b |qd|^2 dt`, and the rest (the
    integrator's). Algorithm 2's explicit Euler, or (`symplectic`) semi-implicit Euler, whose
    new position takes the new velocity: not the spec's, for comparison only."""
    policy = cast(NGFPolicy, tr.policy)
    energy: list[float] = []
    damp = euler = 0.0
    with torch.no_grad():
        for k in range(steps + 1):
            try:
                t = policy.terms(q, qd, p)
            except torch.linalg.LinAlgError:
                break
            if not all(bool(torch.isfinite(v).all()) for v in t.values()):
                break
            energy.append(float(qd @ qd) / 2 + float(torch.sqrt(t["h1"] @ t["h1"] + 1e-12)))
            if k == steps:
                break
            damp -= float(t["b"]) * float(qd @ qd) * dt
            euler += float(t["qdd"] @ t["qdd"]) * dt * dt / 2
            if symplectic:
                qd = qd + t["qdd"] * dt
                q = q + qd * dt
            else:
                q, qd = q + qd * dt, qd + t["qdd"] * dt
            if not bool(torch.isfinite(qd).all()):
                break
    diverged = len(energy) < steps + 1
    change = energy[-1] - energy[0] if energy else 0.0
    return (
        {"dE": change, "damper": damp, "rest (Euler)": change - damp, "|qdd|^2 dt^2/2": euler},
        len(energy),
        diverged,
    )


def report(epoch: int, demo: int, rows: list[dict[str, float]], diverged: bool, dt: float) -> None:
    """One line: each term integrated over the rollout and over its last 20 steps."""
    fmt = lambda d: " ".join(f"{k} {v:+.3g}" for k, v in d.items())  # noqa: E731
    whole = {k: sum(r[k] for r in rows) * dt for k in TERMS}
    near = {k: sum(r[k] for r in rows[-20:]) * dt for k in TERMS}
    ratio = max((abs(r["P_curv"]) / r["b_qq"] for r in rows if r["b_qq"] > 1e-12), default=0)
    end = f"diverges after step {len(rows)}" if diverged else f"{len(rows)} steps"
    print(
        f"epoch {epoch}, demo {demo}: {end}, last speed {rows[-1]['speed']:.3g} rad/s; "
        f"whole rollout ((rad/s)^2 of E): {fmt(whole)}; its last 20 steps: {fmt(near)}; "
        f"max |P_curv| / b|qd|^2 {ratio:.3g}",
        flush=True,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path("data/tray.h5"))
    ap.add_argument("--start", type=int, default=722)
    ap.add_argument("--last", type=int, default=730)
    ap.add_argument("--policy", choices=["ngf", "ngf_energy"], default="ngf")
    args = ap.parse_args()
    robot, ds, tr = tray_trainer(args.data, args.policy)
    tr.run(args.start)
    dt = float(ds.dt)
    p_all = [torch.tensor(d.features, dtype=torch.float64) for d in tr.demos]
    for epoch in range(args.start + 1, args.last + 1):
        for i, demo in enumerate(tr.demos):
            q0 = torch.tensor(demo.q[0], dtype=torch.float64)
            qd0 = torch.tensor((demo.q[1] - demo.q[0]) / dt, dtype=torch.float64)
            if args.policy == "ngf_energy":
                for symplectic in (False, True):
                    terms, done, diverged = energy_budget(
                        tr, q0, qd0, p_all[i], len(demo.q) - 1, dt, symplectic
                    )
                    if diverged or i == DEMO:
                        where = f"diverges after step {done}" if diverged else f"{done} steps"
                        line = " ".join(f"{k} {v:+.3g}" for k, v in terms.items())
                        how = "symplectic Euler" if symplectic else "Algorithm 2"
                        print(f"epoch {epoch}, demo {i}, {how}: {where}; {line}", flush=True)
                continue
            steps, diverged = budget(tr, q0, qd0, p_all[i], len(demo.q) - 1, dt)
            if diverged or i == DEMO:
                report(epoch, i, steps, diverged, dt)
        try:
            tr.step()
        except FloatingPointError as e:
            print(f"the trainer stops: {str(e)[:160]}")
            break


if __name__ == "__main__":
    main()
