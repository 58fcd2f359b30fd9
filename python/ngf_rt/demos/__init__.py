"""Demonstrations: three manipulation tasks, a synthetic expert, and the data set format.

* `scenes`: the `pick` (sugar box), `push` (coffee can) and `tray` (toolbox tray) scenes,
  their random object poses and targets, the 14 named features, and the expert's plans.
* `expert`: minimum-jerk timing, inverse kinematics, hand synergies, rejection checks;
  `generate(task, n_train, n_test, seed)` makes a `DemoSet`.
* `dataset`: the HDF5 format (`save_demos`, `load_demos`, validation) and importers from
  `.npz` and CSV (`import_npz`, `import_csv`); the format is documented in `docs/demos.md`.
* `collision`: signed-distance checks of the URDF's collision primitives.
* `plot`: joint trajectories and 3-D palm/fingertip paths (matplotlib, Agg backend).

Nothing here imports torch; h5py and matplotlib are imported only when a file is read,
written or plotted.
"""

from __future__ import annotations

from ngf_rt.demos.dataset import Demo, DemoSet
from ngf_rt.demos.expert import DT, HOME_ARM, ExpertConfig, demonstrate, generate
from ngf_rt.demos.hdf5 import load_demos, save_demos
from ngf_rt.demos.importers import import_csv, import_npz
from ngf_rt.demos.scenes import FEATURE_NAMES, HAND_JOINTS, TASKS, make_scene

__all__ = [
    "DT",
    "FEATURE_NAMES",
    "HAND_JOINTS",
    "HOME_ARM",
    "TASKS",
    "Demo",
    "DemoSet",
    "ExpertConfig",
    "demonstrate",
    "generate",
    "import_csv",
    "import_npz",
    "load_demos",
    "make_scene",
    "save_demos",
]
