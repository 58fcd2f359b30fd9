"""Crash-safe file writes: every file the product writes goes to a temporary file beside its
target, is flushed to disk and renamed into place, so a kill at any moment leaves either the
old file or the new one, never a truncated one (rename is atomic within a file system)."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Union

__all__ = ["atomic_path", "write_text", "write_bytes"]

PathLike = Union[str, "os.PathLike[str]"]


def _fsync(path: Path, flags: int = os.O_RDONLY) -> None:
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: PathLike) -> Iterator[Path]:
    """A temporary path beside `path` to write to; when the block ends without an error it is
    flushed to disk and renamed onto `path` (and the folder entry synced); on an error it is
    removed and `path` is untouched."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        _fsync(tmp)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    try:
        _fsync(target.parent)
    except OSError:  # some file systems cannot sync a folder; the rename itself is atomic
        pass


def write_text(path: PathLike, text: str) -> Path:
    """Replace `path`'s contents with `text`, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_bytes(path: PathLike, data: bytes) -> Path:
    """Replace `path`'s contents with `data`, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
