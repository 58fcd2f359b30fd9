"""The one way long commands report progress: a tqdm bar (tqdm is a dependency)."""

from __future__ import annotations

from typing import Any

from tqdm import tqdm

__all__ = ["progress"]


def progress(total: int, desc: str, unit: str, *, initial: int = 0, leave: bool = True) -> Any:
    """A tqdm bar on stderr for `total` units (`initial` already done)."""
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, leave=leave, dynamic_ncols=True)
