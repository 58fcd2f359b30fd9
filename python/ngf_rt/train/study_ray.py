"""Ray as the scale-out engine of `ngf study`: one Ray task per training run, rows kept here.

Why: a study at the paper's settings is tens of CPU-hours of independent runs; Ray spreads
them over every core of a cluster (or of this machine) without changing a result. Each task
is `runner(spec)` (`study.run_one`), a function of its `RunSpec` and the data alone (the seed
is in the spec), so the rows equal those of the local engines except `seconds`.

* ``mode="auto"``: join a running cluster, ``ray.init(address="auto")`` (which reads
  `RAY_ADDRESS` when it is set). The workers need ngf_rt installed and the data file and the
  study folder at the same paths (a shared file system): each run writes its policy file
  into its folder, and this process appends the rows.
* ``mode="local"``: start a Ray instance on this machine with `cpus` CPUs (default: every
  core). A Ray instance already initialised in this process is used as it is, either way.

Each task asks for as many CPUs as its run has engine threads (`RunSpec.engine_threads`,
default 1). Failures: a task whose worker dies (killed, out of memory, a lost node) is rerun
by Ray up to `retries` times (`max_retries`); an exception raised by the run is not retried
(the run is deterministic: it would raise again). Rows are appended in this process as tasks
finish (`ray.wait`), once per key (`study._record`), so a retried run is never counted twice.
A run that still fails gets no row and is returned with the reason; `study.run_study` then
raises `StudyRunsFailed` naming it, after every other run, and a rerun of the study retries
it. If this process is interrupted, the tasks in flight are cancelled; finished rows stay.

ray is imported only here, and only when a study asks for it: the package works without it
(`pip install 'ngf_rt[ray]'` adds it).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Callable

from ngf_rt.train.study import RunSpec, StudyRow, _record

__all__ = ["DEFAULT_RETRIES", "RAY_MODES", "import_ray", "run_specs"]

#: `--ray` values: join a running cluster, or start one on this machine.
RAY_MODES = ("auto", "local")
#: Reruns of a run whose worker was lost, before it is reported as failed.
DEFAULT_RETRIES = 2


def import_ray() -> Any:
    """The `ray` module, or an ImportError that says how to get it (it is an optional extra)."""
    try:
        import ray
    except ImportError as e:
        raise ImportError(
            "--ray needs the ray package, which is not installed: "
            "pip install 'ngf_rt[ray]' (or pip install ray)"
        ) from e
    return ray


def _connect(ray: Any, mode: str, cpus: int | None) -> bool:
    """Initialise Ray for `mode` unless this process already has; True if this call did."""
    if mode not in RAY_MODES:
        raise ValueError(f"ray mode must be one of {RAY_MODES}, got {mode!r}")
    if ray.is_initialized():
        return False
    if mode == "auto":
        try:
            ray.init(address="auto", logging_level="WARNING")
        except ConnectionError as e:
            raise ConnectionError(
                f"--ray auto found no Ray cluster to join ({e}); start one (`ray start --head`, "
                "then `ray start --address HEAD:6379` on each worker machine), set RAY_ADDRESS, "
                "or use --ray local"
            ) from None
    else:
        ray.init(
            address="local",
            num_cpus=int(cpus or os.cpu_count() or 1),
            include_dashboard=False,
            logging_level="WARNING",
        )
    return True


def _run_task(runner: Callable[[RunSpec], StudyRow], spec: RunSpec) -> StudyRow:
    """The body of one Ray task: one training run."""
    return runner(spec)


def run_specs(
    specs: Sequence[RunSpec],
    *,
    results: Path,
    mode: str,
    runner: Callable[[RunSpec], StudyRow],
    on_row: Callable[[StudyRow], None] | None = None,
    cpus: int | None = None,
    retries: int = DEFAULT_RETRIES,
) -> list[tuple[RunSpec, str]]:
    """Run `specs` as Ray tasks, appending each row to `results` as it finishes.

    Returns the runs that produced no row, each with why (see the module docstring).
    """
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    if not specs:
        return []  # every run has its row: no cluster needed
    ray = import_ray()
    started = _connect(ray, mode, cpus)
    failures: list[tuple[RunSpec, str]] = []
    pending: dict[Any, RunSpec] = {}
    try:
        task = ray.remote(_run_task)
        for spec in specs:
            opts = task.options(
                num_cpus=max(1, int(spec.engine_threads or 1)),
                max_retries=int(retries),
                retry_exceptions=False,
            )
            pending[opts.remote(runner, spec)] = spec
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            spec = pending.pop(ready[0])
            try:
                row = ray.get(ready[0])
            except ray.exceptions.RayTaskError as e:  # the run raised: deterministic
                cause = getattr(e, "cause", None) or e
                why = f"raised {type(cause).__name__}: {cause}".replace("\n", " ")
                failures.append((spec, why[:300]))
                continue
            except ray.exceptions.RayError as e:  # the worker was lost, `retries` reruns too
                why = f"worker lost {retries + 1} times ({type(e).__name__})"
                failures.append((spec, why))
                continue
            _record(results, row, on_row)
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    finally:
        if started:
            ray.shutdown()
    return failures
