"""Where NGF training on `tray` diverges (issue 17; docs/training.md, "Diverged rollouts").

Trains the tray study's NGF (seed 0, the paper's settings) to epoch 722, then, epoch by epoch,
rolls training demonstration 4 out with the torch policy and prints the largest damping b,
|qdd|, each of its terms, |qd| and cond(Mt) along the rollout, and `b dt` against the ratio
|energised geometry| / |qd| at which explicit Euler's energy gain beats the damper.
`python bench/tray_divergence.py` (data/tray.h5: `bash bench/paper_study.sh` restores it).
About two minutes on one core.
"""

from __future__ import annotations

import math
from pathlib import Path

import torch

from tray_run import tray_trainer

START, LAST, DEMO = 722, 729, 4


def main() -> None:
    _, ds, tr = tray_trainer(Path("data/tray.h5"))
    tr.run(START)
    demo = tr.demos[DEMO]
    dt = float(ds.dt)
    q0 = torch.tensor(demo.q[0], dtype=torch.float64)
    qd0 = torch.tensor((demo.q[1] - demo.q[0]) / dt, dtype=torch.float64)
    p = torch.tensor(demo.features, dtype=torch.float64)
    keys = {"b": "b", "qdd": "qdd", "energised": "a_geo_energized", "potential": "potential"}
    for epoch in range(START + 1, LAST + 1):
        worst = dict.fromkeys([*keys, "qd", "ratio"], 0.0)
        cond, diverged = 0.0, None
        with torch.no_grad():
            q, qd = q0.clone(), qd0.clone()
            for t in range(len(demo.q) - 1):
                terms = tr.policy.terms(q, qd, p)
                for k, name in keys.items():
                    worst[k] = max(worst[k], float(terms[name].abs().max()))
                speed = float(qd.norm())
                worst["qd"] = max(worst["qd"], float(qd.abs().max()))
                if speed > 1e-6:
                    worst["ratio"] = max(
                        worst["ratio"], float(terms["a_geo_energized"].norm()) / speed
                    )
                ev = torch.linalg.eigvalsh(terms["Mt"])
                cond = max(cond, float(ev[-1] / ev[0]))
                q, qd = q + qd * dt, qd + terms["qdd"] * dt
                if not bool(torch.isfinite(qd).all()):
                    diverged = t
                    break
        line = " ".join(f"{k} {v:.3g}" for k, v in worst.items())
        where = f", diverged at step {diverged}" if diverged is not None else ""
        print(
            f"epoch {epoch}: max {line}; b dt {worst['b'] * dt:.3g}, "
            f"sqrt(2 b / dt) {math.sqrt(2 * worst['b'] / dt):.3g}, cond(Mt) {cond:.3g}{where}",
            flush=True,
        )
        try:
            tr.step()
        except FloatingPointError as e:
            print(f"the trainer stops: {str(e)[:160]}")
            break


if __name__ == "__main__":
    main()
