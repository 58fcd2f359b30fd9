"""Importers of a user's own recordings into a `DemoSet`: NumPy `.npz` files and CSV index files
(layouts in `docs/demos.md`), mapped to the robot's joint order and validated."""

from __future__ import annotations

import csv
import math
import zipfile
import zlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ngf_rt.demos.dataset import (
    _IMPORT_QUAT_TOL,
    Demo,
    DemoSet,
    _quaternion_groups,
)

__all__ = ["import_csv", "import_npz"]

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
