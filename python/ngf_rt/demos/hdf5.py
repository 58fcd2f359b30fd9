"""Reading and writing demonstration sets as HDF5 (the format: `dataset.py`, `docs/demos.md`):
`load_demos` (bounded, validated reads) and `save_demos` (validated, atomic, byte-stable)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from ngf_rt._atomic import atomic_path
from ngf_rt.demos.dataset import (
    FORMAT,
    VERSION,
    Demo,
    DemoSet,
    _validate_header,
)

__all__ = ["load_demos", "save_demos"]

# --------------------------------------------------------------------------------------
# Reading and writing


def _fixed(text: str) -> np.bytes_:
    """A string attribute stored as fixed-length UTF-8 bytes: libhdf5 can loop forever on a
    damaged variable-length string (found by fuzzing), a fixed-length one is read as bytes.
    Readers accept both (files written before this are variable-length)."""
    return np.bytes_(text.encode("utf-8"))


def _attr(obj: Any, key: str, where: str) -> Any:
    if key not in obj.attrs:
        raise ValueError(f"{where}: missing attribute {key!r}")
    v = obj.attrs[key]
    if isinstance(v, bytes):
        v = v.decode("utf-8")
    if isinstance(v, np.generic):
        v = v.item()
    return v


def _json_list(text: Any, key: str) -> list[Any]:
    if not isinstance(text, str):
        raise ValueError(f"attribute {key!r} must be a JSON string, got {type(text).__name__}")
    try:
        v = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"attribute {key!r} is not valid JSON: {e}") from None
    if not isinstance(v, list):
        raise ValueError(f"attribute {key!r} must be a JSON list")
    return v


#: Bytes one dataset of a demonstration file may declare per byte it stores: uncompressed
#: data stores every byte; deflate cannot beat ~1032:1.
_MAX_EXPANSION = {False: 1, True: 1032}


def _check_stored_size(ds: Any, where: str) -> None:
    """Refuse a dataset that declares more data than the file holds for it, before reading
    it: a few hundred bytes must not be able to ask for gigabytes."""
    declared = math.prod(int(d) for d in ds.shape) * ds.dtype.itemsize
    stored = int(ds.id.get_storage_size())
    filtered = bool(ds.compression) or ds.id.get_create_plist().get_nfilters() > 0
    if declared > _MAX_EXPANSION[filtered] * stored:
        raise ValueError(
            f"{where} declares shape {tuple(ds.shape)} ({declared} bytes) but the file stores "
            f"{stored} bytes for it: damaged or forged"
        )


def load_demos(
    path: str | Path, robot: object | None = None, *, check_urdf: bool = True
) -> DemoSet:
    """Read and validate a demonstration file.

    Checked, each refusal a ValueError naming the problem: HDF5 file; `format` and `version`;
    every root attribute present and well-formed (`task`, positive `dt`, `joint_names` and
    `feature_names` JSON lists of distinct names, `urdf_sha256`); a non-empty `/demos`
    group; per demonstration: `q`, `features`, `object_pose` present, float64, of shapes
    (T + 1, n) with T >= 1, (n_p,), (7,), finite, unit quaternions with qw >= 0 (also in
    features named `<prefix>_qw .. _qz`), `split` in {train, test}, integer `seed` >= 0.
    With a `robot`: the joint names equal the robot's (same order), `urdf_sha256` equals
    the robot's (unless `check_urdf=False`), and q lies within the position limits.
    A missing file raises FileNotFoundError.
    """
    import h5py

    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such demonstration file: {p}")
    try:
        f = h5py.File(p, "r")
    except OSError as e:
        raise ValueError(f"{p}: not a readable HDF5 file ({e})") from None
    try:
        s = _read_open_file(f, p)
    except (OSError, KeyError, RuntimeError, TypeError) as e:  # libhdf5 on a damaged file
        raise ValueError(f"{p}: damaged HDF5 file ({type(e).__name__}: {e})") from None
    finally:
        f.close()
    try:
        s.validate(robot, check_urdf=check_urdf)
    except ValueError as e:
        raise ValueError(f"{p}: {e}") from None
    return s


def _read_open_file(f: Any, p: Path) -> DemoSet:
    """The demonstration set in an open HDF5 file (validated by the caller)."""
    import h5py

    where = str(p)
    fmt = _attr(f, "format", where)
    if fmt != FORMAT:
        raise ValueError(f"{where}: attribute 'format' is {fmt!r}, expected {FORMAT!r}")
    version = _attr(f, "version", where)
    if isinstance(version, bool) or not isinstance(version, int) or version != VERSION:
        raise ValueError(
            f"{where}: unsupported version {version!r} (this reader knows version {VERSION})"
        )
    task = _attr(f, "task", where)
    dt = _attr(f, "dt", where)
    joint_names = _json_list(_attr(f, "joint_names", where), "joint_names")
    feature_names = _json_list(_attr(f, "feature_names", where), "feature_names")
    sha = _attr(f, "urdf_sha256", where)
    source: dict[str, Any] = {}
    if "source" in f.attrs:
        try:
            source = json.loads(_attr(f, "source", where))
        except (json.JSONDecodeError, TypeError):
            raise ValueError(f"{where}: attribute 'source' is not a JSON object") from None
        if not isinstance(source, dict):
            raise ValueError(f"{where}: attribute 'source' is not a JSON object")
    _validate_header(task, dt, joint_names, feature_names, sha)
    if "demos" not in f or not isinstance(f["demos"], h5py.Group):
        raise ValueError(f"{where}: missing group '/demos'")
    demos = []
    for name, g in f["demos"].items():
        w = f"{where}: demonstration {name!r}"
        if not isinstance(g, h5py.Group):
            raise ValueError(f"{w} is not a group")
        arrays = {}
        for key in ("q", "features", "object_pose"):
            if key not in g:
                raise ValueError(f"{w}: missing dataset {key!r}")
            ds = g[key]
            if not isinstance(ds, h5py.Dataset):
                raise ValueError(f"{w}: {key!r} is not a dataset")
            if ds.dtype != np.float64:
                raise ValueError(f"{w}: {key!r} must be float64, got {ds.dtype}")
            _check_stored_size(ds, f"{w}: {key!r}")
            arrays[key] = np.asarray(ds[()], dtype=np.float64)
        seed = _attr(g, "seed", w)
        demos.append(
            Demo(
                name,
                arrays["q"],
                arrays["features"],
                arrays["object_pose"],
                _attr(g, "split", w),
                seed,
            )
        )
    return DemoSet(task, float(dt), joint_names, feature_names, sha, demos, source)


def save_demos(path: str | Path, demos: DemoSet, robot: object | None = None) -> Path:
    """Validate `demos` (against `robot` too, when given) and write them to `path`.

    Deterministic: no timestamps, demonstrations in name order, attributes in a fixed order.
    """
    import h5py

    demos.validate(robot)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    with (
        atomic_path(p) as tmp,
        h5py.File(tmp, "w", libver=("earliest", "v110"), track_order=False) as f,
    ):
        f.attrs["format"] = _fixed(FORMAT)
        f.attrs["version"] = np.int64(VERSION)
        f.attrs["task"] = _fixed(demos.task)
        f.attrs["dt"] = np.float64(demos.dt)
        f.attrs["joint_names"] = _fixed(json.dumps(list(demos.joint_names)))
        f.attrs["feature_names"] = _fixed(json.dumps(list(demos.feature_names)))
        f.attrs["urdf_sha256"] = _fixed(demos.urdf_sha256)
        if demos.source:
            f.attrs["source"] = _fixed(json.dumps(demos.source, sort_keys=True))
        root = _group(f, "demos")
        for d in sorted(demos.demos, key=lambda d: d.name):
            g = _group(root, d.name)
            for key in ("q", "features", "object_pose"):
                g.create_dataset(
                    key,
                    data=np.ascontiguousarray(getattr(d, key), dtype=np.float64),
                    track_times=False,
                )
            g.attrs["split"] = _fixed(d.split)
            g.attrs["seed"] = np.int64(d.seed)
    return p


def _group(parent: Any, name: str) -> Any:
    """A child group whose object header holds no creation/modification times."""
    import h5py

    gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
    gcpl.set_obj_track_times(False)
    gid = h5py.h5g.create(parent.id, name.encode("utf-8"), gcpl=gcpl)
    return h5py.Group(gid)
