"""The training settings, stated once: `TrainConfig` (every default and, for the fields the
`ngf train` / `ngf study` options are built from, its help text), the network sizes of Table 2
and of the Appendix J ablation (Table 4), and the loss's constants.

Torch-free on purpose: the CLI builds its options from here at start-up, and `ngf demos ...`
must not import torch.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import ngf_rt
from ngf_rt.engine import ENGINES

__all__ = [
    "EXPORTABLE",
    "FK_FRAMES",
    "INITIAL_VELOCITIES",
    "KINDS",
    "LAMBDA",
    "NET_SIZES",
    "RUST_ONLY",
    "TrainConfig",
    "default_hidden",
    "network_size",
]

#: Every policy kind the trainer builds. `ngf_energy`: NGF with the potential's plain gradient
#: as its forcing (`ngf_rt.train.policies.NGFEnergyPolicy`; outside the paper, see there).
KINDS = ("ngf", "rmp", "nn", "lstm", "ndp", "eef_gf", "ngf_energy")
#: How a rollout's qd_0 is chosen (see `ngf_rt.train.data.initial_velocity`).
INITIAL_VELOCITIES = ("difference", "zero")
LAMBDA = 0.1
#: Kinds exported to a policy file (run by the Rust runtime, trained by the rust engine).
EXPORTABLE = ("ngf", "rmp", "nn", "eef_gf", "ngf_energy")
#: Kinds with no torch engine: EEF-GF's fabric is Rust's only (no second fabric in torch).
RUST_ONLY = ("eef_gf",)
FK_FRAMES = tuple(ngf_rt.KUKA_ALLEGRO_FRAMES)

# Table 2 (pick and push = tasks 1 and 2; tray = task 3). NDP: Appendix K's median size for the
# first task; the tray size is our choice (one step smaller, as for the others).
_TABLE2: dict[str, dict[str, Any]] = {
    "ngf": {"large": (128, 64), "small": (64, 32)},
    "rmp": {"large": (128, 64), "small": (64, 32)},
    "nn": {"large": (512, 256), "small": (256, 128)},
    "lstm": {"large": {"hidden": 256, "head": (128, 64)}, "small": {"hidden": 128, "head": ()}},
    "ndp": {"large": (256, 128), "small": (128, 64)},
    "eef_gf": {"large": (512, 256), "small": (256, 128)},
}
_TABLE2["ngf_energy"] = _TABLE2["ngf"]


def default_hidden(kind: str, task: str) -> Any:
    """Network sizes of Table 2: the first two tasks (pick, push) vs. the third (tray)."""
    if kind not in _TABLE2:
        raise ValueError(f"unknown policy kind {kind!r}; known: {list(KINDS)}")
    return _TABLE2[kind]["small" if task == "tray" else "large"]


#: The network-size ablation of Appendix J (Table 4, run on the first task), by name; NDP:
#: Fig. 13b's [128, 64] / [256, 128] / [512, 256] with 5 / 10 / 20 RBFs. "table2" is
#: `default_hidden`, what training uses unless told otherwise.
NET_SIZES = ("table2", "small", "median", "large")
_TABLE4: dict[str, dict[str, Any]] = {
    "ngf": {"small": (64, 32), "median": (128, 64), "large": (256, 128)},
    "rmp": {"small": (64, 32), "median": (128, 64), "large": (256, 128)},
    "nn": {"small": (128, 64), "median": (256, 128), "large": (512, 256)},
    "lstm": {
        "small": {"hidden": 128, "head": ()},
        "median": {"hidden": 256, "head": (128, 64)},
        "large": {"hidden": 512, "head": (256, 128)},
    },
    "ndp": {
        "small": {"hidden": (128, 64), "n_basis": 5},
        "median": {"hidden": (256, 128), "n_basis": 10},
        "large": {"hidden": (512, 256), "n_basis": 20},
    },
    "eef_gf": {"small": (128, 64), "median": (256, 128), "large": (512, 256)},
}
_TABLE4["ngf_energy"] = _TABLE4["ngf"]


def network_size(kind: str, task: str, size: str = "table2") -> Any:
    """`TrainConfig.hidden` of a named size: "table2" (Table 2 for the task) or Table 4's
    "small" / "median" / "large" (the same for every task: the paper ran the ablation on
    the first one). Why a name: a study row records it, and the same name means the same
    networks in every row."""
    if size == "table2":
        return default_hidden(kind, task)
    if size not in NET_SIZES:
        raise ValueError(f"unknown network size {size!r}; known: {list(NET_SIZES)}")
    if kind not in _TABLE4:
        raise ValueError(f"unknown policy kind {kind!r}; known: {list(KINDS)}")
    return _TABLE4[kind][size]


@dataclass
class TrainConfig:
    """Everything a training run depends on besides the data (saved in checkpoints)."""

    # Fields with a `help` are the `ngf train` / `ngf study` options of the same name
    # (commands.py builds them from here: one default, one help text).
    policy: str = field(default="ngf", metadata={"help": "Policy kind."})
    task: str = "pick"
    epochs: int = field(default=2000, metadata={"help": "Training epochs (paper: 2000)."})
    lr: float = field(
        default=1e-3,
        metadata={"help": "Adam learning rate (Table 3: 1e-3; Appendix D's text: 1e-2)."},
    )
    weight_decay: float = 1e-6
    clip_norm: float = 1.0
    lam: float = LAMBDA
    seed: int = field(default=0, metadata={"help": "Seed of the initial parameters."})
    demos: int | None = field(
        default=None,
        metadata={"help": "Train on the first N training demos (name order); default: all."},
    )
    hidden: Any = None  # None: Table 2 for (policy, task)
    k: int = 5
    init_scale: float = 0.1  # the last layer of every network starts scaled by this
    initial_velocity: str = field(
        default="difference",
        metadata={"help": "qd_0 of each rollout: the demo's forward difference, or rest."},
    )
    dtype: str = field(
        default="float64",
        metadata={"help": "Training precision of lstm / ndp (ngf, rmp, nn train in float64)."},
    )
    # "rust": loss and exact gradient from the Rust core's training engine (ngf, rmp, nn;
    # float64); "torch": autograd through the torch policies (every kind). None: rust where
    # it applies.
    engine: str | None = field(
        default=None,
        metadata={
            "help": "rust: the Rust core's exact BPTT (ngf, rmp, nn; float64; their default); "
            "torch: autograd through the readable torch policies (every kind; lstm / ndp always)."
        },
    )
    integrator: str = field(
        default="explicit_euler",
        metadata={
            "help": "Algorithm 2's update for ngf / rmp / nn / ngf_energy: explicit_euler (the "
            "spec's) or semi_implicit_euler (ngf_rt's extension; the file says so)."
        },
    )
    accel_weight: float = field(
        default=0.0,
        metadata={
            "help": "Weight mu of an acceleration penalty mu/(2S) sum |qdd_t|^2 added to the "
            "loss (ngf_rt's extension; not for lstm / ndp; 0: the paper's loss)."
        },
    )
    hand_joints: list[str] | None = None  # None: the joints after the arm (bundled robot: 16)
    palm_frame: str = "palm"
    fk_frames: list[str] = field(default_factory=lambda: list(FK_FRAMES))
    # eef_gf: the fabric's parameters, a dict laid over the bundled robot's (None: those)
    fabric: Any = None

    def __post_init__(self) -> None:
        if self.policy not in KINDS:
            raise ValueError(f"unknown policy kind {self.policy!r}; known: {list(KINDS)}")
        if self.initial_velocity not in INITIAL_VELOCITIES:
            raise ValueError(f"initial_velocity must be one of {INITIAL_VELOCITIES}")
        if self.dtype not in ("float64", "float32"):
            raise ValueError(f"dtype must be 'float64' or 'float32', got {self.dtype!r}")
        if self.epochs < 0 or self.lr <= 0 or self.clip_norm <= 0 or self.weight_decay < 0:
            raise ValueError("epochs >= 0, lr > 0, clip_norm > 0 and weight_decay >= 0 required")
        if self.integrator not in ("explicit_euler", "semi_implicit_euler"):
            raise ValueError(
                "integrator must be 'explicit_euler' or 'semi_implicit_euler', "
                f"got {self.integrator!r}"
            )
        if self.integrator != "explicit_euler" and self.policy in ("lstm", "ndp", "eef_gf"):
            raise ValueError(f"{self.policy} rolls out its own way: integrator must be the default")
        if not (math.isfinite(self.accel_weight) and self.accel_weight >= 0):
            raise ValueError(f"accel_weight must be a finite number >= 0, got {self.accel_weight}")
        if self.accel_weight != 0 and self.policy in ("lstm", "ndp"):
            raise ValueError(
                "accel_weight is for the acceleration policies (ngf, rmp, nn, ngf_energy, "
                f"eef_gf); {self.policy} must leave it at 0"
            )
        if self.demos is not None and self.demos < 1:
            raise ValueError(f"demos must be >= 1, got {self.demos}")
        if self.hidden is None:
            self.hidden = default_hidden(self.policy, self.task)
        if self.dtype == "float32" and self.policy in EXPORTABLE:
            raise ValueError(
                f"{self.policy} trains in float64 (the rust engine is faster than float32 "
                "torch ever was); dtype='float32' is for the torch-only kinds lstm and ndp"
            )
        if self.engine is None:
            self.engine = "rust" if self.policy in EXPORTABLE else "torch"
        if self.engine not in ENGINES:
            raise ValueError(f"engine must be one of {ENGINES}, got {self.engine!r}")
        if self.engine == "torch" and self.policy in RUST_ONLY:
            raise ValueError(
                f"{self.policy} trains with the rust engine only: its fabric has no torch "
                "implementation (the engine back-propagates through the Rust fabric)"
            )
        if self.engine == "rust":
            if self.policy not in EXPORTABLE:
                raise ValueError(
                    f"the rust engine trains {EXPORTABLE}; {self.policy!r} trains with "
                    "engine='torch'"
                )

    @property
    def torch_dtype(self) -> Any:
        """torch.float64 or torch.float32 (torch imported here: this module is torch-free)."""
        import torch

        return torch.float64 if self.dtype == "float64" else torch.float32

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        if isinstance(d["hidden"], tuple):
            d["hidden"] = list(d["hidden"])
        if isinstance(d["hidden"], dict):
            d["hidden"] = {
                k: list(v) if isinstance(v, tuple) else v for k, v in d["hidden"].items()
            }
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})
