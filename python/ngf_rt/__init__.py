"""ngf_rt: neural geometric fabrics, trained in torch and run in Rust.

The runtime (this package's top level) never imports torch: `Robot` gives URDF kinematics and
gravity torques, `Policy` runs a policy file (Algorithms 1 and 2; an `eef_gf` file loads as
an `EefGfPolicy`: a network over the fabric), `Fabric` is the
hand-designed geometric fabric (palm pose and hand targets, limits, collisions), `Controller`
tracks either at 1 kHz (PD + gravity, safety layer), and `loss_and_gradient` /
`TrainingBatch` give the training loss and its exact gradient (the training engine), all
from the compiled core.
Training lives in `ngf_rt.train` (needs torch).
"""

from __future__ import annotations

from pathlib import Path

from ngf_rt._core import (
    Command,
    Controller,
    EefGfPolicy,
    Fabric,
    Policy,
    PolicyFileError,
    Robot,
    UrdfError,
    __version__,
    run_loop,
)
from ngf_rt.engine import TrainingBatch, loss_and_gradient

__all__ = [
    "KUKA_ALLEGRO_FRAMES",
    "Command",
    "Controller",
    "EefGfPolicy",
    "Fabric",
    "Policy",
    "PolicyFileError",
    "Robot",
    "TrainingBatch",
    "UrdfError",
    "__version__",
    "default_urdf",
    "loss_and_gradient",
    "run_loop",
]

#: The named frames of the reference robot: palm, then the four fingertips (the order of fk).
KUKA_ALLEGRO_FRAMES = ("palm", "index_tip", "middle_tip", "ring_tip", "thumb_tip")


def default_urdf() -> Path:
    """Path of the bundled `kuka_allegro.urdf` (KUKA iiwa7 + right Allegro hand, 23 DOF)."""
    return Path(__file__).parent / "data" / "kuka_allegro.urdf"
