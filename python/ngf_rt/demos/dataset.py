"""The demonstration data set format (HDF5, version 1): reader, validator, writer, importers.

Why one strict format: training, the sample-efficiency study and evaluation all read it, and
a user's own recordings enter the project only through it. So the reader refuses anything it
cannot vouch for (a missing attribute, a wrong version, a wrong shape, a NaN, joint names
that are not the robot's) with a `ValueError` that names the problem, and the writer and the
importers run the same validation before they write.

Layout (the full description, for people writing their own files, is `docs/demos.md`):

    /                     attrs: format = "ngf_rt.demos", version = 1, task, dt,
                                 joint_names (JSON list), feature_names (JSON list),
                                 urdf_sha256; optional source (JSON object)
    /demos/<name>/q            (T + 1, n) float64   commanded joint positions, row 0 at t = 0
    /demos/<name>/features     (n_p,)     float64   the task features p
    /demos/<name>/object_pose  (7,)       float64   x, y, z, qw, qx, qy, qz (qw >= 0)
                          attrs: split ("train" | "test"), seed (integer >= 0)

Same content, same bytes: datasets are written without timestamps and in name order, so a
generator with a fixed seed makes byte-identical files.
"""

from __future__ import annotations

import csv
import json
import math
import re
import zipfile
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ngf_rt._atomic import atomic_path

__all__ = [
    "FORMAT",
    "VERSION",
    "Demo",
    "DemoSet",
    "import_csv",
    "import_npz",
    "load_demos",
    "save_demos",
]

FORMAT = "ngf_rt.demos"
VERSION = 1
_SPLITS = ("train", "test")
_NAME = re.compile(r"^(?!\.+$)[A-Za-z0-9_.\-]+$")  # an HDF5 group name; not "." or ".."
_QUAT_TOL = 1e-6  # |norm - 1| allowed in a stored quaternion
_IMPORT_QUAT_TOL = 1e-3  # importers normalise quaternions this close to unit norm
_LIMIT_TOL = 1e-6  # rad (or m) a stored q may pass a position limit by


@dataclass
class Demo:
    """One demonstration: commanded joint positions q (T + 1, n) sampled every `dt`."""

    name: str
    q: np.ndarray
    features: np.ndarray
    object_pose: np.ndarray
    split: str
    seed: int

    @property
    def steps(self) -> int:
        """T, the number of steps (q has T + 1 rows)."""
        return int(self.q.shape[0]) - 1


@dataclass
class DemoSet:
    """A demonstration set: the file's attributes and its demonstrations (in name order)."""

    task: str
    dt: float
    joint_names: list[str]
    feature_names: list[str]
    urdf_sha256: str
    demos: list[Demo]
    source: dict[str, Any] = field(default_factory=dict)

    @property
    def train(self) -> list[Demo]:
        """The demonstrations of the training split."""
        return [d for d in self.demos if d.split == "train"]

    @property
    def test(self) -> list[Demo]:
        """The demonstrations of the test split."""
        return [d for d in self.demos if d.split == "test"]

    def __len__(self) -> int:
        return len(self.demos)

    def __getitem__(self, name: str) -> Demo:
        for d in self.demos:
            if d.name == name:
                return d
        raise KeyError(name)

    def validate(self, robot: object | None = None, *, check_urdf: bool = True) -> None:
        """Raise ValueError naming the first problem (see `load_demos` for what is checked)."""
        _validate_header(self.task, self.dt, self.joint_names, self.feature_names, self.urdf_sha256)
        if not self.demos:
            raise ValueError("the set holds no demonstrations")
        seen = set()
        for d in self.demos:
            if d.name in seen:
                raise ValueError(f"demonstration name {d.name!r} appears twice")
            seen.add(d.name)
            _validate_demo(d, len(self.joint_names), self.feature_names)
        if robot is not None:
            _validate_robot(self, robot, check_urdf)


# --------------------------------------------------------------------------------------
# Validation


def _validate_header(
    task: object, dt: object, joint_names: object, feature_names: object, urdf_sha256: object
) -> None:
    if not isinstance(task, str) or not task:
        raise ValueError(f"attribute 'task' must be a non-empty string, got {task!r}")
    if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
        raise ValueError(f"attribute 'dt' must be a positive finite number of seconds, got {dt!r}")
    for key, names in (("joint_names", joint_names), ("feature_names", feature_names)):
        if not isinstance(names, list) or not all(isinstance(s, str) and s for s in names):
            raise ValueError(f"attribute {key!r} must be a JSON list of non-empty strings")
        if len(set(names)) != len(names):
            raise ValueError(f"attribute {key!r} has repeated names")
    if not joint_names:
        raise ValueError("attribute 'joint_names' is empty")
    if not isinstance(urdf_sha256, str) or not re.fullmatch(r"[0-9a-f]{64}", urdf_sha256):
        raise ValueError(
            f"attribute 'urdf_sha256' must be 64 lowercase hex digits, got {urdf_sha256!r}"
        )


def _quaternion_groups(names: Sequence[str]) -> list[int]:
    """Start indices of (prefix_qw, prefix_qx, prefix_qy, prefix_qz) runs among feature names."""
    out = []
    for i in range(len(names) - 3):
        if names[i].endswith("_qw"):
            prefix = names[i][:-3]
            if list(names[i : i + 4]) == [f"{prefix}_q{c}" for c in "wxyz"]:
                out.append(i)
    return out


def _check_quaternion(q: np.ndarray, what: str) -> None:
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > _QUAT_TOL:
        raise ValueError(
            f"{what}: quaternion (qw, qx, qy, qz) must have unit norm, got norm {n:.9g}"
        )
    if q[0] < 0:
        raise ValueError(f"{what}: quaternion must have qw >= 0, got qw = {q[0]:.9g}")
    if q[0] == 0 and q[1 + int(np.argmax(np.abs(q[1:])))] < 0:
        raise ValueError(
            f"{what}: a half-turn quaternion (qw = 0) must have its largest component positive"
        )


def _validate_demo(d: Demo, n: int, feature_names: Sequence[str]) -> None:
    where = f"demonstration {d.name!r}"
    if not isinstance(d.name, str) or not _NAME.match(d.name):
        raise ValueError(f"demonstration name {d.name!r} must be letters, digits, '_', '-' or '.'")
    for key, arr, shape in (
        ("q", d.q, None),
        ("features", d.features, (len(feature_names),)),
        ("object_pose", d.object_pose, (7,)),
    ):
        if not isinstance(arr, np.ndarray) or arr.dtype != np.float64:
            raise ValueError(
                f"{where}: {key!r} must be a float64 array, got {getattr(arr, 'dtype', type(arr))}"
            )
        if shape is not None and arr.shape != shape:
            raise ValueError(f"{where}: {key!r} must have shape {shape}, got {arr.shape}")
        if not np.isfinite(arr).all():
            raise ValueError(f"{where}: {key!r} holds NaN or infinite values")
    if d.q.ndim != 2 or d.q.shape[1] != n or d.q.shape[0] < 2:
        raise ValueError(f"{where}: 'q' must have shape (T + 1, {n}) with T >= 1, got {d.q.shape}")
    _check_quaternion(d.object_pose[3:], f"{where}: 'object_pose'")
    for i in _quaternion_groups(feature_names):
        _check_quaternion(d.features[i : i + 4], f"{where}: features {feature_names[i][:-3]}_q*")
    if d.split not in _SPLITS:
        raise ValueError(f"{where}: attribute 'split' must be 'train' or 'test', got {d.split!r}")
    if isinstance(d.seed, bool) or not isinstance(d.seed, (int, np.integer)) or d.seed < 0:
        raise ValueError(f"{where}: attribute 'seed' must be an integer >= 0, got {d.seed!r}")


def _validate_robot(s: DemoSet, robot: Any, check_urdf: bool) -> None:
    names = list(robot.joint_names)
    if s.joint_names != names:
        missing = [j for j in names if j not in s.joint_names]
        extra = [j for j in s.joint_names if j not in names]
        detail = (
            f"missing {missing}, unknown {extra}"
            if missing or extra
            else "same names, different order"
        )
        raise ValueError(f"joint_names do not match the robot {robot.name!r} ({detail})")
    if check_urdf and s.urdf_sha256 != robot.urdf_sha256:
        raise ValueError(
            f"urdf_sha256 {s.urdf_sha256[:12]}... is not the robot's URDF "
            f"({robot.urdf_sha256[:12]}...); pass check_urdf=False to load it anyway"
        )
    lim = np.asarray(robot.position_limits)
    for d in s.demos:
        low = d.q < lim[:, 0] - _LIMIT_TOL
        high = d.q > lim[:, 1] + _LIMIT_TOL
        if low.any() or high.any():
            t, j = np.argwhere(low | high)[0]
            raise ValueError(
                f"demonstration {d.name!r}: q[{t}, {names[j]}] = {d.q[t, j]:.6g} is outside the "
                f"position limits [{lim[j, 0]:.6g}, {lim[j, 1]:.6g}]"
            )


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


# --------------------------------------------------------------------------------------
# Importers


def _canonical_quaternions(v: np.ndarray, starts: Sequence[int], what: str) -> np.ndarray:
    """Normalise quaternions close to unit norm and give them the stored sign (qw >= 0)."""
    from ngf_rt.demos.scenes import canonical_quat

    out = np.array(v, dtype=np.float64)
    for i in starts:
        q = out[i : i + 4]
        n = float(np.linalg.norm(q))
        if not math.isfinite(n) or abs(n - 1.0) > _IMPORT_QUAT_TOL:
            raise ValueError(
                f"{what}: quaternion {q.tolist()} is not a unit quaternion (norm {n:.6g})"
            )
        out[i : i + 4] = canonical_quat(q)
    return out


def _robot_or_default(robot: object | None) -> Any:
    if robot is not None:
        return robot
    import ngf_rt

    return ngf_rt.Robot(ngf_rt.default_urdf())


def _reorder(
    q: np.ndarray, names: Sequence[str], robot_names: Sequence[str], what: str
) -> np.ndarray:
    """Columns of q (named `names`) in the robot's joint order (mapped by name, never index)."""
    missing = [j for j in robot_names if j not in names]
    if missing:
        raise ValueError(f"{what}: no column for joint(s) {missing}")
    extra = [j for j in names if j not in robot_names]
    if extra:
        raise ValueError(f"{what}: unknown joint(s) {extra}")
    idx = [list(names).index(j) for j in robot_names]
    return np.ascontiguousarray(q[:, idx], dtype=np.float64)


def _assemble(
    rows: list[dict[str, Any]],
    *,
    task: str,
    dt: float,
    joint_names: Sequence[str] | None,
    feature_names: Sequence[str],
    robot: Any,
    source: dict[str, Any],
) -> DemoSet:
    robot_names = list(robot.joint_names)
    qstarts = _quaternion_groups(feature_names)
    demos = []
    for i, r in enumerate(rows):
        what = f"demonstration {r['name']!r}"
        q = np.asarray(r["q"], dtype=np.float64)
        if q.ndim != 2:
            raise ValueError(f"{what}: q must be 2-D (T + 1, n), got shape {q.shape}")
        names = list(joint_names) if joint_names is not None else robot_names
        if q.shape[1] != len(names):
            raise ValueError(
                f"{what}: q has {q.shape[1]} columns, expected {len(names)} (one per joint)"
            )
        q = _reorder(q, names, robot_names, what)
        feats = np.asarray(r["features"], dtype=np.float64).reshape(-1)
        if feats.shape != (len(feature_names),):
            raise ValueError(
                f"{what}: {feats.size} features, expected {len(feature_names)} "
                f"({list(feature_names)})"
            )
        obj = np.asarray(r["object_pose"], dtype=np.float64).reshape(-1)
        if obj.shape != (7,):
            raise ValueError(
                f"{what}: object_pose must have 7 values (x, y, z, qw, qx, qy, qz), got {obj.size}"
            )
        seed = r.get("seed")
        demos.append(
            Demo(
                name=str(r["name"]),
                q=q,
                features=_canonical_quaternions(feats, qstarts, what),
                object_pose=_canonical_quaternions(obj, [3], what),
                split=str(r.get("split") or "train"),
                seed=int(i if seed is None else seed),
            )
        )
    s = DemoSet(task, float(dt), robot_names, list(feature_names), robot.urdf_sha256, demos, source)
    s.validate(robot)
    return s


def _scalar(v: np.ndarray) -> Any:
    a = np.asarray(v)
    if a.ndim != 0:
        raise ValueError(f"expected a scalar, got shape {a.shape}")
    return a.item()


def _check_npz_headers(path: Path) -> None:
    """Refuse an .npz whose members' headers declare more data than the members hold (numpy
    would allocate what a header says before reading)."""
    try:
        zf = zipfile.ZipFile(path)
    except (zipfile.BadZipFile, OSError) as e:
        raise ValueError(f"{path}: not an .npz (zip) file ({e})") from None
    with zf:
        for info in zf.infolist():
            try:  # a damaged member's first bytes raise zlib / zip errors too
                with zf.open(info) as fh:
                    major, _minor = np.lib.format.read_magic(fh)
                    read_header = (
                        np.lib.format.read_array_header_1_0
                        if major == 1
                        else np.lib.format.read_array_header_2_0
                    )
                    shape, _, dtype = read_header(fh)
            except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:
                raise ValueError(f"{path}: member {info.filename!r}: {e}") from None
            declared = math.prod(int(d) for d in shape) * dtype.itemsize
            if declared > info.file_size:
                raise ValueError(
                    f"{path}: member {info.filename!r} declares shape {shape} ({declared} "
                    f"bytes) but holds {info.file_size}: damaged or forged"
                )


#: Largest trajectory file `import_csv` reads (a day of a 23-joint robot at 100 Hz is ~1 GB).
MAX_CSV_BYTES = 2**30


def _regular_file(path: Path, what: str) -> None:
    """A trajectory must be a regular file of bounded size (not /dev/zero, a FIFO, ...)."""
    import stat

    try:
        st = path.stat()
    except OSError as e:
        raise ValueError(f"{what} {path}: cannot read it ({e.strerror})") from None
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{what} {path} is not a regular file")
    if st.st_size > MAX_CSV_BYTES:
        raise ValueError(f"{what} {path} has {st.st_size} bytes, more than {MAX_CSV_BYTES}")


def import_npz(
    path: str | Path,
    *,
    task: str | None = None,
    dt: float | None = None,
    joint_names: Sequence[str] | None = None,
    feature_names: Sequence[str] | None = None,
    robot: object | None = None,
) -> DemoSet:
    """Import recordings from a NumPy `.npz` file (layouts in `docs/demos.md`).

    Either stacked arrays `q` (N, T + 1, n), `features` (N, n_p), `object_pose` (N, 7) with
    optional `name`, `split`, `seed` (N,); or one group of keys per demonstration,
    `<name>/q`, `<name>/features`, `<name>/object_pose`, optional `<name>/split`,
    `<name>/seed`. Optional metadata keys `task`, `dt`, `joint_names`, `feature_names`;
    arguments given here take precedence. Joint columns are mapped to the robot's order by
    name; quaternions are normalised and made qw >= 0. The result is validated against
    `robot` (default: the bundled one) and stamped with its `urdf_sha256`.
    """
    from ngf_rt.demos.scenes import FEATURE_NAMES

    p = Path(path)
    rob = _robot_or_default(robot)
    _check_npz_headers(p)
    try:
        with np.load(p, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error) as e:
        raise ValueError(f"{p}: damaged .npz file ({type(e).__name__}: {e})") from None
    meta_task = (
        task if task is not None else (str(_scalar(data["task"])) if "task" in data else None)
    )
    meta_dt = dt if dt is not None else (float(_scalar(data["dt"])) if "dt" in data else None)
    if meta_task is None:
        raise ValueError(f"{p}: no task (give task=... or store a 'task' key)")
    if meta_dt is None:
        raise ValueError(f"{p}: no dt (give dt=... or store a 'dt' key)")
    jn = (
        joint_names
        if joint_names is not None
        else ([str(s) for s in data["joint_names"]] if "joint_names" in data else None)
    )
    fn = (
        list(feature_names)
        if feature_names is not None
        else (
            [str(s) for s in data["feature_names"]]
            if "feature_names" in data
            else list(FEATURE_NAMES)
        )
    )
    rows: list[dict[str, Any]] = []
    if "q" in data:
        q = data["q"]
        if q.ndim != 3:
            raise ValueError(f"{p}: stacked 'q' must be (N, T + 1, n), got shape {q.shape}")
        n_demo = q.shape[0]
        for key in ("features", "object_pose"):
            if key not in data:
                raise ValueError(f"{p}: missing array {key!r}")
            if len(data[key]) != n_demo:
                raise ValueError(
                    f"{p}: {key!r} has {len(data[key])} rows, 'q' has {n_demo} demonstrations"
                )
        for i in range(n_demo):
            rows.append(
                {
                    "name": str(data["name"][i]) if "name" in data else f"demo_{i:03d}",
                    "q": q[i],
                    "features": data["features"][i],
                    "object_pose": data["object_pose"][i],
                    "split": str(data["split"][i]) if "split" in data else None,
                    "seed": int(data["seed"][i]) if "seed" in data else None,
                }
            )
    else:
        names = sorted({k.split("/", 1)[0] for k in data if "/" in k})
        if not names:
            raise ValueError(f"{p}: no demonstrations (neither a stacked 'q' nor '<name>/q' keys)")
        for name in names:
            for key in ("q", "features", "object_pose"):
                if f"{name}/{key}" not in data:
                    raise ValueError(f"{p}: demonstration {name!r} has no {key!r}")
            rows.append(
                {
                    "name": name,
                    "q": data[f"{name}/q"],
                    "features": data[f"{name}/features"],
                    "object_pose": data[f"{name}/object_pose"],
                    "split": str(_scalar(data[f"{name}/split"]))
                    if f"{name}/split" in data
                    else None,
                    "seed": int(_scalar(data[f"{name}/seed"])) if f"{name}/seed" in data else None,
                }
            )
    try:
        return _assemble(
            rows,
            task=meta_task,
            dt=meta_dt,
            joint_names=jn,
            feature_names=fn,
            robot=rob,
            source={"imported_from": p.name, "importer": "npz"},
        )
    except ValueError as e:
        raise ValueError(f"{p}: {e}") from None


def import_csv(
    meta: str | Path,
    *,
    task: str,
    dt: float,
    feature_names: Sequence[str] | None = None,
    robot: object | None = None,
) -> DemoSet:
    """Import recordings from CSV files: one index file `meta`, one trajectory file per row.

    `meta` has a header and one row per demonstration with columns `name`, `file` (the
    trajectory CSV, relative to `meta`'s folder), optional `split` and `seed`, the object
    pose `object_x, object_y, object_z, object_qw, object_qx, object_qy, object_qz`, and one
    column per feature name (default: the 14 `FEATURE_NAMES`; object_* columns may be both).
    A trajectory file has a header of joint names (any order: mapped by name), optionally a
    `time` column (seconds; must advance by `dt`), and one row per time step.
    """
    from ngf_rt.demos.scenes import FEATURE_NAMES

    mp = Path(meta)
    _regular_file(mp, "index")
    rob = _robot_or_default(robot)
    fn = list(feature_names) if feature_names is not None else list(FEATURE_NAMES)
    obj_cols = [f"object_{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz")]
    with mp.open(newline="", encoding="utf-8") as fh:
        table = list(csv.DictReader(fh))
    if not table:
        raise ValueError(f"{mp}: no demonstrations listed")
    header = set(table[0].keys())
    need = ["name", "file", *obj_cols, *fn]
    missing = [c for c in dict.fromkeys(need) if c not in header]
    if missing:
        raise ValueError(f"{mp}: missing column(s) {missing}")
    rows: list[dict[str, Any]] = []
    for k, r in enumerate(table, start=2):
        try:
            obj = [float(r[c]) for c in obj_cols]
            feats = [float(r[c]) for c in fn]
        except (TypeError, ValueError):
            raise ValueError(f"{mp}, line {k}: a pose or feature value is not a number") from None
        traj = mp.parent / r["file"]
        _regular_file(traj, f"{mp}, line {k}: trajectory")
        with traj.open(newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            cols = next(reader, None)
            if cols is None:
                raise ValueError(f"{traj}: empty file")
            try:
                values = np.array(
                    [[float(x) for x in line] for line in reader if line], dtype=np.float64
                )
            except ValueError:
                raise ValueError(f"{traj}: a value is not a number") from None
        cols = [c.strip() for c in cols]
        if values.ndim != 2 or values.shape[1] != len(cols):
            raise ValueError(f"{traj}: rows must have {len(cols)} values like the header")
        if "time" in cols:
            t = values[:, cols.index("time")]
            if len(t) > 1 and np.abs(np.diff(t) - dt).max() > 1e-4:
                raise ValueError(f"{traj}: 'time' does not advance by dt = {dt} s")
            keep = [i for i, c in enumerate(cols) if c != "time"]
            values, cols = values[:, keep], [cols[i] for i in keep]
        rows.append(
            {
                "name": r["name"],
                "q": values,
                "features": feats,
                "object_pose": obj,
                "split": (r.get("split") or "train").strip(),
                "seed": int(r["seed"]) if r.get("seed") not in (None, "") else None,
                "columns": cols,
            }
        )
    # map each file's columns to the robot's order here (files may differ from each other)
    robot_names = list(rob.joint_names)
    for r in rows:
        r["q"] = _reorder(
            r["q"], r.pop("columns"), robot_names, f"{mp}: demonstration {r['name']!r}"
        )
    try:
        return _assemble(
            rows,
            task=task,
            dt=dt,
            joint_names=robot_names,
            feature_names=fn,
            robot=rob,
            source={"imported_from": mp.name, "importer": "csv"},
        )
    except ValueError as e:
        raise ValueError(f"{mp}: {e}") from None
