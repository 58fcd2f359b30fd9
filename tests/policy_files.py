"""Policy files for tests: a torch-exported file, and spec-breaking mutations of it written with
safetensors' numpy API (no torch needed to write them)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file, save_file

Tensors = dict[str, np.ndarray]
Meta = dict[str, Any]


def read(path: Path) -> tuple[Tensors, Meta]:
    with safe_open(str(path), framework="numpy") as f:
        meta = json.loads(f.metadata()["ngf_rt"])
    return load_file(str(path)), meta


def write(path: Path, tensors: Tensors, meta: Meta | str | None) -> Path:
    metadata = (
        None if meta is None else {"ngf_rt": meta if isinstance(meta, str) else json.dumps(meta)}
    )
    save_file(tensors, str(path), metadata=metadata)
    return path


def mutate(src: Path, dst: Path, change: Callable[[Tensors, Meta], Any]) -> Path:
    tensors, meta = read(src)
    out = change(tensors, meta)
    if isinstance(out, str):
        return write(dst, tensors, out)
    return write(dst, tensors, meta)
