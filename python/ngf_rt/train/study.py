"""The sample-efficiency study (the paper's Fig. 4a / 13a): test Delta vs. number of demos.

For each policy kind, data-set size N and seed, one training run on the first N training
demonstrations of the file (name order, so the sets are nested: 10 of them are among the 30),
then Delta on the held-out test demonstrations (object poses not trained on) and on the N
training ones. The seed changes the initial parameters only. Results go to `results.csv`
(one row per run, written as each run finishes, so an interrupted study resumes where it
stopped; a run itself resumes from its last checkpoint, `run_one`), `summary.csv` and
`summary.md` (mean and sample std of test Delta per policy and size) and `delta_vs_demos.png`
(mean +- 1 std band per policy).

Engines: runs go one after another (`jobs=1`), to a local process pool (`jobs > 1`), or to
Ray (`ray="auto"` joins a running cluster, `ray="local"` starts one here; `study_ray`). Each
run is `run_one(spec)`, a function of its spec and the data alone, so every engine writes the
same rows (but `seconds`). Rows are appended by this process as runs finish, once per key
(policy, demos, seed, epochs, net_size). A run that fails outright (an exception, or with
Ray a worker lost more often than the retries allow) gets no row: the study finishes the
others, then raises `StudyRunsFailed` naming it, and running the study again retries it.
A run that trains but diverges is a result: its row says so in `status`.

Network sizes (`net_sizes`): "table2" (the default: Table 2, `trainer.default_hidden`) or the
Appendix J ablation's "small" / "median" / "large" (Table 4, `trainer.network_size`); the
row's `net_size` records it. `results.csv` files written before that column existed read
as "table2", and rows appended to them keep their columns.
"""

from __future__ import annotations

import csv
import json
import math
import os
import socket
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ngf_rt._atomic import atomic_path, write_text

__all__ = [
    "DEFAULT_NET_SIZE",
    "RunSpec",
    "RunStatus",
    "StudyEstimate",
    "StudyProgress",
    "StudyRow",
    "StudyRunsFailed",
    "estimate_left",
    "run_one",
    "run_study",
    "study_status",
    "summarise",
    "write_summary",
]

#: The network size of a row that names none (Table 2; files written before `net_size`).
DEFAULT_NET_SIZE = "table2"

RESULT_FIELDS = (
    "policy",
    "demos",
    "seed",
    "epochs",
    "lr",
    "test_delta",
    "train_delta",
    "final_loss",
    "seconds",
    "policy_file",
    "source",
    "status",
    "net_size",
)


@dataclass
class RunSpec:
    """One training run of the study."""

    data: str
    policy: str
    demos: int
    seed: int
    epochs: int
    lr: float
    out_dir: str
    task: str
    threads: int = 1
    dtype: str = "float64"
    engine: str | None = None  # None: rust for ngf/rmp/nn (TrainConfig's rule)
    engine_threads: int | None = None  # rust engine workers (None: every core)
    net_size: str = DEFAULT_NET_SIZE  # "table2", or Table 4's "small" / "median" / "large"
    robot: str | None = None  # a robot profile file (None: the bundled kuka_allegro)
    integrator: str = "explicit_euler"  # Algorithm 2's update (TrainConfig.integrator)
    accel_weight: float = 0.0  # the acceleration penalty's weight (TrainConfig.accel_weight)
    checkpoint_every: int = 0  # epochs between the run's checkpoints (0: none; see run_one)


@dataclass
class StudyRow:
    """One line of `results.csv`: what a run was and what it scored."""

    policy: str
    demos: int
    seed: int
    epochs: int
    lr: float
    test_delta: float
    train_delta: float
    final_loss: float
    seconds: float
    policy_file: str
    source: str
    status: str = "ok"  # or why the run failed (e.g. the rollouts diverged)
    net_size: str = DEFAULT_NET_SIZE


#: A run's checkpoint in its folder while it trains (`RunSpec.checkpoint_every`).
RUN_CHECKPOINT = "checkpoint.pt"


def run_one(spec: RunSpec) -> StudyRow:
    """Train one (policy, N, seed), export it, and evaluate it; safe in a worker process.

    With `spec.checkpoint_every` > 0 the run saves its trainer to `out_dir/checkpoint.pt`
    every that many epochs (atomically, one file) and, started again after a kill, resumes
    from it: the same updates as an uninterrupted run, so the same row (but `seconds`, which
    then adds the checkpointed epochs' seconds to this part's). The file is removed once the
    row is written. A checkpoint of other settings is refused (ValueError), not overwritten.
    """
    import torch

    from ngf_rt.demos import load_demos
    from ngf_rt.profile import resolve_profile
    from ngf_rt.train.config import RUST_ONLY
    from ngf_rt.train.trainer import EXPORTABLE, TrainConfig, Trainer, network_size

    torch.set_num_threads(max(1, int(spec.threads)))
    profile = resolve_profile(spec.robot)
    robot = profile.robot
    ds = load_demos(spec.data, robot)
    cfg = TrainConfig(
        policy=spec.policy,
        task=spec.task,
        epochs=spec.epochs,
        lr=spec.lr,
        seed=spec.seed,
        demos=spec.demos,
        hidden=network_size(spec.policy, spec.task, spec.net_size),
        dtype="float64" if spec.policy in EXPORTABLE else spec.dtype,
        engine=spec.engine if spec.policy in EXPORTABLE and spec.policy not in RUST_ONLY else None,
        integrator=spec.integrator,
        accel_weight=spec.accel_weight,
        **profile.train_settings(),
    )
    from ngf_rt.train.run import train_export_evaluate

    t0 = time.perf_counter()
    out = Path(spec.out_dir)
    ckpt = out / RUN_CHECKPOINT
    if spec.checkpoint_every > 0 and ckpt.exists():
        trainer = Trainer.resume(ckpt, robot, ds, threads=spec.engine_threads)
        if trainer.config.to_json() != cfg.to_json():
            raise ValueError(
                f"{ckpt} is a checkpoint of other settings than this run's; delete it to "
                "start the run over"
            )
        print(
            f"ngf study: {spec.policy} N={spec.demos} seed {spec.seed} resumes from its "
            f"checkpoint at epoch {trainer.epoch} ({ckpt})",
            file=sys.stderr,
            flush=True,
        )
    else:
        trainer = Trainer(cfg, robot, ds, threads=spec.engine_threads)
    seconds_before = sum(h.seconds for h in trainer.history)

    def save(log: Any) -> None:
        if log.epoch % spec.checkpoint_every == 0 and log.epoch < cfg.epochs:
            trainer.save_checkpoint(ckpt)

    try:
        result = train_export_evaluate(
            trainer, ds, out, data=spec.data, callback=save if spec.checkpoint_every > 0 else None
        )
    except (FloatingPointError, RuntimeError) as e:  # a diverged run is a result, not a crash
        nan = float("nan")
        row = StudyRow(
            policy=spec.policy,
            demos=spec.demos,
            seed=spec.seed,
            epochs=spec.epochs,
            lr=spec.lr,
            test_delta=nan,
            train_delta=nan,
            final_loss=nan,
            seconds=seconds_before + time.perf_counter() - t0,
            policy_file="",
            source="",
            status=f"failed at epoch {trainer.epoch + 1}: {e}".replace("\n", " ")[:200],
            net_size=spec.net_size,
        )
        out.mkdir(parents=True, exist_ok=True)
        write_text(out / "result.json", json.dumps(asdict(row), indent=1))
        ckpt.unlink(missing_ok=True)
        return row
    test, train, path = result.test, result.train, result.policy_file
    seconds = seconds_before + result.seconds
    row = StudyRow(
        policy=spec.policy,
        demos=spec.demos,
        seed=spec.seed,
        epochs=spec.epochs,
        lr=spec.lr,
        test_delta=test.delta if test is not None else float("nan"),
        train_delta=train.delta,
        final_loss=trainer.history[-1].loss if trainer.history else float("nan"),
        seconds=seconds,
        policy_file=str(path),
        source=train.source,
        status=ok_status(trainer.lr_backoffs),
        net_size=spec.net_size,
    )
    write_text(out / "result.json", json.dumps(asdict(row), indent=1))
    ckpt.unlink(missing_ok=True)
    return row


def _check_setting(out: Path, name: str, value: str, default: str) -> None:
    """One value of a training setting the rows do not name (`integrator`, `accel_weight`) per
    study folder: a non-default one is written to `out/NAME.txt` when the folder has no rows
    yet; a study asking for another is refused."""
    marker = out / f"{name}.txt"
    recorded = marker.read_text().strip() if marker.exists() else None
    has_rows = (out / "results.csv").exists()
    if recorded is None and has_rows:
        recorded = default  # a folder from before the option: the default
    if recorded is not None and recorded != value:
        raise ValueError(
            f"{out} holds a study with {name} {recorded!r}; this one asks for "
            f"{value!r}: use another folder"
        )
    if recorded is None and value != default:
        write_text(marker, value + "\n")


def ok_status(lr_backoffs: Sequence[int]) -> str:
    """A finished run's `status`: "ok", or "ok; ..." naming the epochs whose rollouts diverged
    and were rewound with a halved learning rate (`ngf_rt.train.trainer.LR_BACKOFFS`)."""
    if not lr_backoffs:
        return "ok"
    return "ok; learning rate halved after diverged rollouts at epoch " + ", ".join(
        str(e) for e in lr_backoffs
    )


def succeeded(status: str) -> bool:
    """Whether a row's `status` is a finished run's (see `ok_status`)."""
    return status == "ok" or status.startswith("ok;")


Key = tuple[str, int, int, int, str]


def _key(r: StudyRow | RunSpec) -> Key:
    """What identifies a run in `results.csv`: (policy, demos, seed, epochs, net_size)."""
    return (r.policy, r.demos, r.seed, r.epochs, r.net_size)


def _read_rows(path: Path) -> list[StudyRow]:
    """The rows of `results.csv`, the first one of each key (a file without `net_size`, from
    before the size ablation, is all "table2")."""
    if not path.exists():
        return []
    rows: list[StudyRow] = []
    seen: set[Key] = set()
    with path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            row = StudyRow(
                policy=r["policy"],
                demos=int(r["demos"]),
                seed=int(r["seed"]),
                epochs=int(r["epochs"]),
                lr=float(r["lr"]),
                test_delta=float(r["test_delta"]),
                train_delta=float(r["train_delta"]),
                final_loss=float(r["final_loss"]),
                seconds=float(r["seconds"]),
                policy_file=r["policy_file"],
                source=r["source"],
                status=r.get("status") or "ok",
                net_size=r.get("net_size") or DEFAULT_NET_SIZE,
            )
            if _key(row) in seen:
                continue  # a duplicate (two study processes ran it): the first one counts
            seen.add(_key(row))
            rows.append(row)
    return rows


def _append_row(path: Path, row: StudyRow) -> None:
    """Add a row: the file is rewritten whole and renamed into place, so a kill leaves every
    earlier row intact (an append could leave a half-written last line).

    A file from before a column existed keeps its header while the row's value there is the
    default (so a study that runs on, and the tools that read its file, see no change); a row
    that needs the column rewrites the file with the full header, older rows defaulted.
    """
    import io

    old = path.read_text() if path.exists() else ""
    header = next(csv.reader(io.StringIO(old)), []) if old else list(RESULT_FIELDS)
    values = asdict(row)
    missing = [f for f in RESULT_FIELDS if f not in header]
    if any(f != "net_size" or values[f] != DEFAULT_NET_SIZE for f in missing):
        old_rows = list(csv.DictReader(io.StringIO(old))) if old else []
        for r in old_rows:
            r["net_size"] = r.get("net_size") or DEFAULT_NET_SIZE
        header, old = list(RESULT_FIELDS), ""
    else:
        old_rows = []
    buf = io.StringIO()
    # "\n" like the earlier lines (read_text turns their "\r\n" into "\n"): one line ending
    w = csv.DictWriter(
        buf, fieldnames=header, extrasaction="ignore", restval="", lineterminator="\n"
    )
    if not old:
        w.writeheader()
    w.writerows(old_rows)
    w.writerow(values)
    write_text(path, old + buf.getvalue())


def _record(path: Path, row: StudyRow, on_row: Callable[[StudyRow], None] | None) -> bool:
    """Append `row` unless its key is already there (another study process on the folder, or
    a retried run that had finished): each key is counted once, the first row written."""
    if _key(row) in {_key(r) for r in _read_rows(path)}:
        return False
    _append_row(path, row)
    if on_row is not None:
        on_row(row)
    return True


class StudyRunsFailed(RuntimeError):
    """Runs that produced no row (an exception, or lost workers past the retries): the study
    ran every other run first; running it again retries these."""

    def __init__(self, failures: Sequence[tuple[RunSpec, str]]) -> None:
        self.failures = list(failures)
        lines = [
            f"  {s.policy} N={s.demos} seed {s.seed} ({s.epochs} epochs, {s.net_size}): {why}"
            for s, why in self.failures
        ]
        super().__init__(
            f"{len(lines)} run(s) failed and have no row (run the study again to retry them):\n"
            + "\n".join(lines)
        )


class StudyProgress:
    """The line printed as runs finish: runs done / total, CPU-hours so far (the sum of the
    rows' `seconds`), and the time to finish at this session's pace (wall time per new run,
    so it counts however many workers run at once)."""

    def __init__(self, total: int, done: Sequence[StudyRow]) -> None:
        self.total = int(total)
        self.done = len(done)
        self.cpu_seconds = float(sum(r.seconds for r in done if math.isfinite(r.seconds)))
        self.new = 0
        self.started = time.perf_counter()

    def add(self, row: StudyRow) -> str:
        """Count a finished run; the progress line."""
        self.done += 1
        self.new += 1
        if math.isfinite(row.seconds):
            self.cpu_seconds += row.seconds
        return self.line()

    def line(self) -> str:
        """`done/total runs, CPU-hours, estimate to finish`."""
        left = max(self.total - self.done, 0)
        if left == 0:
            eta = "done"
        elif self.new == 0:
            eta = "? to go"
        else:
            eta = _duration((time.perf_counter() - self.started) / self.new * left) + " to go"
        hours = self.cpu_seconds / 3600
        cpu = f"{hours:.2f}" if hours >= 0.1 else f"{hours:.3f}"
        return f"{self.done}/{self.total} runs, {cpu} CPU-h, {eta}"


def _duration(seconds: float) -> str:
    """A readable duration for the progress line."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def _this_process() -> str:
    """`host boot-id pid`: a process, told apart from one of another machine or boot."""
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        boot = "-"
    return f"{socket.gethostname()} {boot} {os.getpid()}"


def _claim(run_dir: Path) -> str | None:
    """Claim a run for this process (`run_dir/claim.txt`): None when claimed, else the live
    process that holds it. Two sequential studies on one folder (e.g. one per core) then
    share its runs instead of training the same one twice; a claim left by a process that
    is gone (killed, or from another boot) is taken over."""
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "claim.txt"
    me = _this_process()
    try:
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        holder = _live_claim(run_dir)
        if holder is not None:
            return holder  # alive: its run
        # a stale claim: taken over (two processes doing so at the same instant would both
        # run the run; harmless, as the first row written counts)
        write_text(path, me + "\n")
        return None
    with os.fdopen(fd, "w") as fh:
        fh.write(me + "\n")
    return None


def _release(run_dir: Path) -> None:
    """Drop this process's claim on a run (see `_claim`)."""
    path = run_dir / "claim.txt"
    try:
        if path.read_text().strip() == _this_process():
            path.unlink()
    except OSError:
        pass


def _plan(
    net_sizes: Sequence[str], sizes: Sequence[int], policies: Sequence[str], seeds: int
) -> list[tuple[str, int, str, int]]:
    """A study's runs as (net size, N, policy, seed), in the order they are run."""
    return [
        (size, int(n), pol, s)
        for size in net_sizes
        for n in sizes
        for pol in policies
        for s in range(int(seeds))
    ]


@dataclass
class RunStatus:
    """Where one planned run of a study folder stands (`study_status`)."""

    policy: str
    demos: int
    seed: int
    net_size: str
    #: "done" (a row), "running" (claimed by a live process), "interrupted" (a checkpoint and
    #: no live claim: the next study resumes it) or "to do"
    state: str
    #: the checkpoint's epoch, where there is one
    epoch: int | None = None
    #: the claiming process (`host boot-id pid`), where running
    holder: str | None = None


def study_status(
    out: str | Path,
    *,
    policies: Sequence[str],
    sizes: Sequence[int],
    seeds: int,
    epochs: int,
    net_sizes: Sequence[str] = (DEFAULT_NET_SIZE,),
) -> list[RunStatus]:
    """What a study folder holds of the study these arguments plan, run by run, without
    running anything (`ngf study --status`)."""
    import torch

    out = Path(out)
    have = {_key(r) for r in _read_rows(out / "results.csv")}
    status = []
    for size, n, pol, s in _plan(net_sizes, sizes, policies, seeds):
        st = RunStatus(pol, n, s, size, "to do")
        run_dir = _run_dir(out, pol, n, s, size)
        if (pol, n, s, int(epochs), size) in have:
            st.state = "done"
        else:
            ckpt = run_dir / RUN_CHECKPOINT
            if ckpt.exists():
                try:
                    st.epoch = int(
                        torch.load(str(ckpt), map_location="cpu", weights_only=True)["epoch"]
                    )
                except Exception:  # noqa: BLE001 - being rewritten, or damaged: no epoch to say
                    st.epoch = None
                st.state = "interrupted"
            holder = _live_claim(run_dir)
            if holder is not None:
                st.state, st.holder = "running", holder
        status.append(st)
    return status


@dataclass
class StudyEstimate:
    """What a study folder's runs have cost and what the rest will (`estimate_left`)."""

    #: the sum of the `seconds` of the planned runs' rows (one engine thread per run: CPU
    #: seconds)
    done_seconds: float
    #: the runs not done whose cell has a finished row: that cell's mean `seconds`, less what
    #: a checkpoint already holds (its share of the epochs)
    left_seconds: float
    #: runs not done whose cell has no finished row yet (no estimate for them)
    unestimated: int


def estimate_left(out: str | Path, runs: Sequence[RunStatus], epochs: int) -> StudyEstimate:
    """The CPU seconds the runs of `runs` (from `study_status`) took, and an estimate for
    those not done yet, from the cell means of the folder's rows."""
    rows = [r for r in _read_rows(Path(out) / "results.csv") if r.epochs == int(epochs)]
    cost: dict[tuple[str, int, str], list[float]] = {}
    for r in rows:
        if succeeded(r.status) and math.isfinite(r.seconds):
            cost.setdefault((r.policy, r.demos, r.net_size), []).append(r.seconds)
    left, unestimated = 0.0, 0
    for st in runs:
        if st.state == "done":
            continue
        seconds = cost.get((st.policy, st.demos, st.net_size))
        if not seconds:
            unestimated += 1
            continue
        share = 1.0 - min(max((st.epoch or 0) / int(epochs), 0.0), 1.0)
        left += share * float(np.mean(seconds))
    planned = {(st.policy, st.demos, st.seed, st.net_size) for st in runs}
    done = float(
        sum(
            r.seconds
            for r in rows
            if (r.policy, r.demos, r.seed, r.net_size) in planned and math.isfinite(r.seconds)
        )
    )
    return StudyEstimate(done, left, unestimated)


def _live_claim(run_dir: Path) -> str | None:
    """The live process (not this one) that claims `run_dir`, if any (see `_claim`)."""
    path = run_dir / "claim.txt"
    try:
        parts = path.read_text().split()
    except OSError:
        return None
    host, boot, _ = _this_process().split()
    if len(parts) != 3 or parts[:2] != [host, boot] or not parts[2].isdigit():
        return None
    pid = int(parts[2])
    if pid == os.getpid():
        return None
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return None
    except PermissionError:
        pass  # alive, another user's
    return " ".join(parts)


def _run_dir(out: Path, policy: str, demos: int, seed: int, net_size: str) -> Path:
    """A run's folder; the default size keeps the names folders had before the ablation."""
    size = "" if net_size == DEFAULT_NET_SIZE else f"_{net_size}"
    return out / "runs" / f"{policy}{size}_n{int(demos):03d}_s{seed}"


def run_study(
    *,
    data: str | Path,
    task: str,
    policies: Sequence[str],
    sizes: Sequence[int],
    seeds: int,
    epochs: int,
    lr: float,
    out: str | Path,
    jobs: int | None = None,
    dtype: str = "float64",
    engine: str | None = None,
    threads: int | None = None,
    on_row: Callable[[StudyRow], None] | None = None,
    net_sizes: Sequence[str] = (DEFAULT_NET_SIZE,),
    ray: str | None = None,
    retries: int | None = None,
    progress: Callable[[str], None] | None = None,
    runner: Callable[[RunSpec], StudyRow] | None = None,
    robot: str | None = None,
    integrator: str = "explicit_euler",
    accel_weight: float = 0.0,
    checkpoint_every: int = 50,
) -> list[StudyRow]:
    """Run every (net size, policy, N, seed) not already in `out/results.csv`; return all rows.

    `ray`: None (this machine: in turn, or `jobs` processes; default 1), "auto" or "local"
    (`study_ray`; with "local", `jobs` is Ray's number of CPUs, default every core);
    `retries`: how often Ray reruns a run whose worker was lost (default
    `study_ray.DEFAULT_RETRIES`). `progress` receives a `StudyProgress` line after each new
    row; `runner` replaces `run_one` (tests). `integrator`: Algorithm 2's update of every run;
    rows do not name it, so a folder holds one: a non-default one is recorded in
    `out/integrator.txt`, and a study refuses a folder made with another. `accel_weight`: the
    acceleration penalty of every run (not for lstm / ndp), recorded the same way
    in `out/accel_weight.txt`. `checkpoint_every`: epochs between a run's checkpoints, from
    which a killed run resumes where it was (`run_one`; 0: none). Run in turn (`jobs` 1), a
    study leaves a run that another live process has claimed to that process (`_claim`), so
    two such studies of one folder share its runs.
    Raises `StudyRunsFailed` at the end if a run produced no row.
    """
    from ngf_rt.train.trainer import NET_SIZES

    bad = [s for s in net_sizes if s not in NET_SIZES]
    if bad:
        raise ValueError(f"unknown network size(s) {bad}; known: {list(NET_SIZES)}")
    run = runner if runner is not None else run_one
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = out / "results.csv"
    accel_weight = float(accel_weight)
    if accel_weight != 0:
        other = [p for p in policies if p in ("lstm", "ndp")]
        if other:
            raise ValueError(
                f"accel_weight={accel_weight} penalises the acceleration policies' rollouts; "
                f"{other} have none: study them in a folder without it"
            )
    _check_setting(out, "integrator", integrator, "explicit_euler")
    _check_setting(out, "accel_weight", repr(accel_weight), repr(0.0))
    if threads is not None:
        engine_threads: int | None = threads
    else:  # one thread per run when runs share the machine; every core for a lone run
        engine_threads = None if ((jobs or 1) <= 1 and ray is None) else 1
    planned = [
        RunSpec(
            data=str(data),
            policy=pol,
            demos=int(n),
            seed=s,
            epochs=int(epochs),
            lr=float(lr),
            out_dir=str(_run_dir(out, pol, int(n), s, size)),
            task=task,
            dtype=dtype,
            engine=engine,
            engine_threads=engine_threads,
            net_size=size,
            robot=None if robot is None else str(robot),
            integrator=integrator,
            accel_weight=accel_weight,
            checkpoint_every=int(checkpoint_every),
        )
        for size, n, pol, s in _plan(net_sizes, sizes, policies, seeds)
    ]
    wanted = {_key(p) for p in planned}
    done = [r for r in _read_rows(results) if _key(r) in wanted]
    have = {_key(r) for r in done}
    specs = [p for p in planned if _key(p) not in have]
    meter = StudyProgress(len(planned), done)

    def finished(row: StudyRow) -> None:
        if on_row is not None:
            on_row(row)
        if progress is not None:
            progress(meter.add(row))

    failures: list[tuple[RunSpec, str]] = []
    if ray is not None:
        from ngf_rt.train.study_ray import DEFAULT_RETRIES, run_specs

        failures = run_specs(
            specs,
            results=results,
            mode=ray,
            cpus=jobs,
            runner=run,
            on_row=finished,
            retries=DEFAULT_RETRIES if retries is None else retries,
        )
    elif (jobs or 1) <= 1:
        for spec in specs:
            # another study process on the same folder may have finished this run meanwhile,
            # or be running it now
            if _key(spec) in {_key(r) for r in _read_rows(results)}:
                continue
            holder = _claim(Path(spec.out_dir))
            if holder is not None:
                if progress is not None:
                    progress(
                        f"{spec.policy} N={spec.demos} seed {spec.seed} is running in another "
                        f"process ({holder}): left to it"
                    )
                continue
            try:
                row = run(spec)
            except Exception as e:  # reported with the others at the end
                failures.append((spec, f"{type(e).__name__}: {e}"))
                continue
            else:
                _record(results, row, finished)
            finally:
                _release(Path(spec.out_dir))
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(run, spec): spec for spec in specs}
            for fut in as_completed(futures):
                try:
                    row = fut.result()
                except Exception as e:  # reported with the others at the end
                    failures.append((futures[fut], f"{type(e).__name__}: {e}"))
                    continue
                _record(results, row, finished)
    if failures:
        raise StudyRunsFailed(failures)
    return _read_rows(results)  # with what other processes on this folder added


def summarise(
    rows: Sequence[StudyRow],
    policies: Sequence[str],
    sizes: Sequence[int],
    epochs: int,
    net_sizes: Sequence[str] = (DEFAULT_NET_SIZE,),
) -> list[dict[str, Any]]:
    """Mean and sample std (ddof = 1; 0 for one seed) of test and train Delta per cell, a cell
    being (net size, policy, N).

    Failed runs (diverged rollouts) are left out of the statistics and counted in `failed`.
    """
    table = []
    for size in net_sizes:
        for pol in policies:
            for n in sizes:
                runs = [r for r in rows if cell_key(r) == (pol, int(n), int(epochs), size)]
                cell = finished(runs)
                test = np.array([r.test_delta for r in cell])
                train = np.array([r.train_delta for r in cell])
                table.append(
                    {
                        "net_size": size,
                        "policy": pol,
                        "demos": int(n),
                        "seeds": int(test.size),
                        "failed": len(runs) - len(cell),
                        "test_delta_mean": float(test.mean()) if test.size else math.nan,
                        "test_delta_std": _sd(test),
                        "train_delta_mean": float(train.mean()) if train.size else math.nan,
                        "train_delta_std": _sd(train),
                    }
                )
    return table


def cell_key(r: StudyRow) -> tuple[str, int, int, str]:
    """The cell a row belongs to: (policy, N, epochs, net size)."""
    return (r.policy, r.demos, r.epochs, r.net_size)


def finished(rows: Sequence[StudyRow]) -> list[StudyRow]:
    """The rows that count in a cell's statistics: succeeded, with a finite test Delta (a
    failed run is counted apart)."""
    return [r for r in rows if succeeded(r.status) and math.isfinite(r.test_delta)]


def _sd(x: np.ndarray) -> float:
    """Sample std (ddof = 1), 0 for a single value: the spread over seeds of one cell."""
    return float(x.std(ddof=1)) if x.size > 1 else 0.0


_REFERENCE_NOTES = {
    "stand still": "*stand still* holds q_0",
    "mean demo": "*mean demo* replays the mean training displacement",
    "nearest demo": "*nearest demo* replays the training demonstration with the nearest features",
    "noise floor": "*noise floor* scores the expert itself, re-demonstrating each test scene "
    "with other timing and noise (`metrics.noise_floor`)",
}


def _size_label(size: str, policies: Sequence[str], task: str | None) -> str:
    """`small: ngf (64, 32), nn (128, 64)`: a size's name and the networks it means."""
    if task is None:
        return size
    from ngf_rt.train.trainer import network_size

    def show(h: Any) -> str:
        if isinstance(h, dict):
            return ", ".join(f"{k} {show(v)}" for k, v in h.items())
        return str(tuple(h)) if isinstance(h, (list, tuple)) else str(h)

    return f"{size}: " + "; ".join(f"{p} {show(network_size(p, task, size))}" for p in policies)


def write_summary(
    table: Sequence[dict[str, Any]],
    out: str | Path,
    *,
    policies: Sequence[str],
    sizes: Sequence[int],
    title: str,
    references: dict[int, dict[str, float]] | None = None,
    notes: Sequence[str] = (),
    task: str | None = None,
    rows: Sequence[StudyRow] = (),
) -> dict[str, Path]:
    """`summary.csv`, `summary.md` (test and training Delta in mm, mean +- std) and
    `delta_vs_demos.png`.

    `rows`: the study's rows; where given, and ngf is among `policies` with another policy,
    `summary.md` also tests the paper's claim per N (`compare.claim_section`: ngf against each
    other policy over the seeds).

    `references`: per size N, Delta of policy-free references (`metrics.reference_deltas`,
    `metrics.noise_floor`), shown as extra table rows and dashed grey lines; `notes`: lines
    added below the table (e.g. why a reference is absent). With several network sizes in
    `table`, one table and one panel per size (`task` names the networks in the headings).
    """
    out = Path(out)
    paths = {
        "csv": out / "summary.csv",
        "md": out / "summary.md",
        "png": out / "delta_vs_demos.png",
    }
    with atomic_path(paths["csv"]) as tmp, tmp.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0].keys()))
        w.writeheader()
        w.writerows(table)
    net_sizes = list(dict.fromkeys(r.get("net_size", DEFAULT_NET_SIZE) for r in table))
    cell = {(r.get("net_size", DEFAULT_NET_SIZE), r["policy"], r["demos"]): r for r in table}
    ref_names = sorted({k for v in (references or {}).values() for k in v})
    lines = [
        f"{title}",
        "",
        "Test imitation error Delta (eq. 12), mm, mean +- std over seeds (n = seeds per cell)",
    ]
    header = [
        "| policy | " + " | ".join(f"N = {n}" for n in sizes) + " |",
        "|---|" + "---:|" * len(sizes),
    ]
    for size in net_sizes:
        lines.append("")
        if len(net_sizes) > 1 or size != DEFAULT_NET_SIZE:
            lines += [f"Network size {_size_label(size, policies, task)}", ""]
        lines += header
        for pol in policies:
            vals = []
            for n in sizes:
                r = cell[(size, pol, n)]
                failed = f", {r['failed']} failed" if r.get("failed") else ""
                if r["seeds"] == 0:
                    vals.append("-" + (f" ({r['failed']} failed)" if r.get("failed") else ""))
                else:
                    m, sd = 1e3 * r["test_delta_mean"], 1e3 * r["test_delta_std"]
                    vals.append(f"{m:.1f} +- {sd:.1f} (n={r['seeds']}{failed})")
            lines.append(f"| {pol} | " + " | ".join(vals) + " |")
        for name in ref_names:
            vals = [
                f"{1e3 * references[n][name]:.1f}"
                if references and n in references and name in references[n]
                else "-"
                for n in sizes
            ]
            lines.append(f"| *reference: {name}* | " + " | ".join(vals) + " |")
        best = []
        for n in sizes:
            cands = [
                (cell[(size, p, n)]["test_delta_mean"], p)
                for p in policies
                if cell[(size, p, n)]["seeds"]
            ]
            if cands:
                best.append(f"N = {n}: {min(cands)[1]}")
        lines += ["", "Lowest mean test Delta: " + ", ".join(best)]
        if rows:
            from ngf_rt.train.compare import claim_section

            epochs = max(r.epochs for r in rows)
            claim = claim_section(rows, table, policies, sizes, epochs, net_size=size)
            lines += ["", *claim] if claim else []
        # how well each cell fits its own demonstrations: a low training Delta beside a high
        # test Delta is generalisation, not optimisation, that is missing
        lines += [
            "",
            "Training Delta (the final policy on its training demonstrations), mm, mean +- std",
            "",
            *header,
        ]
        for pol in policies:
            vals = []
            for n in sizes:
                r = cell[(size, pol, n)]
                if r["seeds"] == 0:
                    vals.append("-")
                else:
                    m, sd = 1e3 * r["train_delta_mean"], 1e3 * r["train_delta_std"]
                    vals.append(f"{m:.1f} +- {sd:.1f}")
            lines.append(f"| {pol} | " + " | ".join(vals) + " |")
    if ref_names:
        said = "; ".join(
            _REFERENCE_NOTES.get(n, f"*{n}*") for n in REFERENCE_ORDER if n in ref_names
        )
        lines += ["", f"References (no learning, same test set): {said}."]
    lines += [*([""] if notes else []), *notes, ""]
    write_text(paths["md"], "\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = len(net_sizes)
    fig, axes = plt.subplots(1, panels, figsize=(6 * panels, 4), sharey=True, squeeze=False)
    styles = {"mean demo": ":", "nearest demo": "--", "noise floor": "-."}
    for ax, size in zip(axes[0], net_sizes):
        for pol in policies:
            done = [cell[(size, pol, n)] for n in sizes if cell[(size, pol, n)]["seeds"]]
            if not done:
                continue
            x = np.array([c["demos"] for c in done])
            m = 1e3 * np.array([c["test_delta_mean"] for c in done])
            sd = 1e3 * np.array([c["test_delta_std"] for c in done])
            # error bars as well as the band: a cell on its own (one N) has no band to draw
            line = ax.errorbar(x, m, yerr=sd, marker="o", capsize=3, label=pol.upper())
            ax.fill_between(x, m - sd, m + sd, alpha=0.2, color=line[0].get_color())
        for name in ref_names:
            if name not in styles or not references:
                continue  # "stand still" is far above the policies: it would squash the plot
            xs = [n for n in sizes if n in references and name in references[n]]
            ys = [1e3 * references[n][name] for n in xs]
            ax.plot(
                xs,
                ys,
                color="grey",
                ls=styles[name],
                lw=1.2,
                marker="_",
                markersize=16,
                label=f"ref: {name}",
            )  # the marker shows a reference at a single N too
        ax.set_xlabel("number of training demonstrations")
        ax.set_xticks(list(sizes))
        ax.set_title(title if panels == 1 else f"{title}\nnetwork size {size}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2, loc="upper right")
    axes[0][0].set_ylabel("test imitation error Delta (mm)")
    fig.tight_layout()
    with atomic_path(paths["png"]) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return paths


#: The order the references are explained in below a table.
REFERENCE_ORDER = ("stand still", "mean demo", "nearest demo", "noise floor")
