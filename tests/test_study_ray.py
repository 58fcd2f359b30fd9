"""The study's engines (issue 17): Ray = the process pool, lost workers, resume; the noise-floor
reference; the network-size ablation (`--sizes`).

Small and fast: a generated pick set of 3 + 2 demonstrations, a few epochs, and, where the
test is about the bookkeeping (retries, resume), runners that return a row without training.
One local Ray instance (2 CPUs) serves the module.
"""

from __future__ import annotations

import csv
import os
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import ngf_rt
from ngf_rt.demos import generate, save_demos
from ngf_rt.train import study

ray = pytest.importorskip("ray")


@pytest.fixture(scope="module")
def robot() -> ngf_rt.Robot:
    return ngf_rt.Robot(ngf_rt.default_urdf())


@pytest.fixture(scope="module")
def pick(robot):
    """A generated pick set (it records its generator, so the noise floor applies)."""
    return generate("pick", 3, 2, 0, robot=robot)


@pytest.fixture(scope="module")
def pick_file(pick, robot, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("demos") / "pick.h5"
    save_demos(path, pick, robot)
    return path


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray instance for the module (`run_specs` uses an initialised Ray as it is).

    The workers cannot import this file: its functions travel by value.
    """
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield ray
    ray.shutdown()


def study_args(pick_file: Path, out: Path, **kw):
    args = dict(
        data=pick_file, task="pick", policies=["ngf", "nn"], sizes=[2], seeds=1, epochs=2,
        lr=1e-3, out=out,
    )  # fmt: skip
    args.update(kw)
    return args


def comparable(rows):
    """Every column but the run's wall time and its file's folder."""
    out = []
    for r in sorted(rows, key=study._key):
        d = asdict(r)
        d.pop("seconds")
        d["policy_file"] = Path(d["policy_file"]).name
        out.append(d)
    return out


def fake_row(spec: study.RunSpec) -> study.StudyRow:
    """The row of a run that trains nothing (bookkeeping tests)."""
    v = 0.1 + 0.01 * spec.seed
    return study.StudyRow(
        spec.policy, spec.demos, spec.seed, spec.epochs, spec.lr, v, v, 0.0, 0.5, "", "fake",
        net_size=spec.net_size,
    )  # fmt: skip


def csv_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return list(csv.DictReader(fh))


# -- Ray gives the process pool's rows -----------------------------------------------------------


def test_ray_rows_equal_process_pool(pick_file, tmp_path, local_ray):
    pool = study.run_study(**study_args(pick_file, tmp_path / "pool", jobs=2))
    lines = []
    on_ray = study.run_study(**study_args(pick_file, tmp_path / "ray", ray="local"),
                             progress=lines.append)  # fmt: skip
    assert len(pool) == len(on_ray) == 2
    assert all(r.status == "ok" and np.isfinite(r.test_delta) for r in on_ray)
    assert comparable(pool) == comparable(on_ray)  # bit for bit, seconds aside
    # the same run in turn in this process, too
    serial = study.run_study(**study_args(pick_file, tmp_path / "serial", policies=["nn"]))
    assert comparable(serial) == [c for c in comparable(on_ray) if c["policy"] == "nn"]
    # progress: done / total, CPU-hours, estimate
    assert lines[0].startswith("1/2 runs, ") and "CPU-h" in lines[0] and "to go" in lines[0]
    assert lines[-1].startswith("2/2 runs, ") and lines[-1].endswith("done")


# -- lost workers, failures, resume --------------------------------------------------------------


def test_lost_worker_is_retried_and_counted_once(tmp_path, local_ray):
    marks = tmp_path / "marks"
    marks.mkdir()

    def crashing(spec):
        """Seed 1's first attempt kills its worker process mid-run."""
        (marks / f"{spec.seed}_{os.getpid()}_{time.monotonic_ns()}").touch()
        if spec.seed == 1 and not (marks / "crashed").exists():
            (marks / "crashed").touch()
            os._exit(1)
        return fake_row(spec)

    rows = study.run_study(
        data="unused.h5", task="pick", policies=["ngf"], sizes=[10], seeds=3, epochs=5,
        lr=1e-3, out=tmp_path / "s", ray="local", runner=crashing,
    )  # fmt: skip
    assert (marks / "crashed").exists()
    attempts = [p.name.split("_")[0] for p in marks.iterdir() if p.name != "crashed"]
    assert sorted(attempts) == ["0", "1", "1", "2"]  # seed 1 ran twice
    got = csv_rows(tmp_path / "s" / "results.csv")
    assert sorted(r["seed"] for r in got) == ["0", "1", "2"]  # each once
    assert [r.seed for r in sorted(rows, key=study._key)] == [0, 1, 2]


def test_runs_failing_past_retries_raise_and_resume(tmp_path, local_ray):
    out = tmp_path / "s"

    def always_crashes(spec):
        if spec.seed == 1:
            os._exit(1)
        if spec.seed == 2:
            raise ValueError("bad data")
        return fake_row(spec)

    kw = dict(data="unused.h5", task="pick", policies=["ngf"], sizes=[10], seeds=3, epochs=5,
              lr=1e-3, out=out, ray="local")  # fmt: skip
    with pytest.raises(study.StudyRunsFailed) as err:
        study.run_study(**kw, runner=always_crashes, retries=1)
    msg = str(err.value)
    assert "2 run(s) failed" in msg and "run the study again" in msg
    assert "seed 1" in msg and "worker lost 2 times" in msg
    assert "seed 2" in msg and "ValueError: bad data" in msg
    assert [r["seed"] for r in csv_rows(out / "results.csv")] == ["0"]  # no row for a failure
    ran = []

    def counting(spec):
        ran.append(spec.seed)  # runs in this process: jobs=1, no Ray
        return fake_row(spec)

    kw.pop("ray")
    rows = study.run_study(**kw, runner=counting)
    assert sorted(ran) == [1, 2] and sorted(r.seed for r in rows) == [0, 1, 2]


@pytest.mark.parametrize("engine", [None, "local"])
def test_interrupted_study_runs_only_the_missing_runs(tmp_path, engine, request):
    if engine is not None:
        request.getfixturevalue("local_ray")
    out = tmp_path / "s"
    kw = dict(data="unused.h5", task="pick", policies=["ngf", "nn"], sizes=[10], seeds=2,
              epochs=5, lr=1e-3, out=out, ray=engine)  # fmt: skip

    def slow(spec):
        if spec.seed == 1:
            time.sleep(2.0)  # still running when the driver is interrupted
        return fake_row(spec)

    def interrupt(row):
        raise KeyboardInterrupt  # like Ctrl-C right after the first row was written

    with pytest.raises(KeyboardInterrupt):
        study.run_study(**kw, runner=slow, on_row=interrupt)
    first = {(r["policy"], r["seed"]) for r in csv_rows(out / "results.csv")}
    assert len(first) == 1
    marks = tmp_path / "marks"
    marks.mkdir()

    def counting(spec):
        (marks / f"{spec.policy}_{spec.seed}").touch()
        return fake_row(spec)

    rows = study.run_study(**kw, runner=counting)
    ran = {tuple(p.name.split("_")) for p in marks.iterdir()}
    assert ran == {("ngf", "0"), ("ngf", "1"), ("nn", "0"), ("nn", "1")} - first
    got = csv_rows(out / "results.csv")
    assert len(got) == 4 and len({(r["policy"], r["seed"]) for r in got}) == 4
    assert len(rows) == 4


def test_missing_ray_is_a_clear_error(pick_file, tmp_path, monkeypatch):
    from ngf_rt.train.commands import study_command

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails
    args = ["--data", str(pick_file), "--demos", "2", "--seeds", "1", "--epochs", "1",
            "--policies", "nn", "--ray", "local", "-o", str(tmp_path / "s")]  # fmt: skip
    res = CliRunner().invoke(study_command, args)
    assert res.exit_code == 2
    assert "--ray needs the ray package" in res.output and "ngf_rt[ray]" in res.output
    assert not (tmp_path / "s" / "results.csv").exists()


# -- the noise floor -----------------------------------------------------------------------------


def test_noise_floor_is_regenerated_and_below_nearest_demo(robot, pick, monkeypatch):
    from ngf_rt.demos import expert
    from ngf_rt.train import metrics

    calls = []
    real = expert.redemonstrate

    def spy(task, slots, noise_seeds, **kw):
        calls.append(list(noise_seeds))
        return real(task, slots, noise_seeds, **kw)

    monkeypatch.setattr(expert, "redemonstrate", spy)
    floor, how = metrics.noise_floor(robot, pick, draws=2)
    refs = metrics.reference_deltas(robot, pick.train, pick.test)
    assert floor is not None and 0 < floor < refs["nearest demo"] < refs["stand still"]
    assert "2 expert re-draws of each of the 2 test demonstrations" in how
    # first the stored demonstrations are reproduced (own noise), then re-drawn (new noise)
    assert calls[0] == [None, None] and all(s is not None for c in calls[1:] for s in c)
    # by hand: the same re-draws, scored with eq. (12) and averaged
    test = pick.test
    slots = [("test", i, 2, d.seed) for i, d in enumerate(test)]
    deltas, draws = [], []
    for k in range(2):
        outs = real("pick", slots, [metrics._noise_seed(d.seed, k, 0) for d in test])
        assert all(o.ok for o in outs)  # (none rejected for this set)
        for o, d in zip(outs, test):
            assert np.array_equal(o.q[0], d.q[0]) and np.array_equal(o.scene.features(), d.features)
            assert not np.array_equal(o.q[: len(d.q)], d.q[: len(o.q)])
        ro = [metrics._replay(d.q[0], o.q, d.steps) for o, d in zip(outs, test)]
        deltas.append(metrics.delta_from_rollouts(robot, ro, [d.q for d in test])[0])
        draws.append(ro)
    assert floor == pytest.approx(np.mean(deltas), rel=1e-12)
    # and the Delta of the re-draws' mean motion, a floor for a policy that predicts it
    mean = [np.mean([r[i] for r in draws], axis=0) for i in range(len(test))]
    mean_delta = metrics.delta_from_rollouts(robot, mean, [d.q for d in test])[0]
    assert "time-indexed mean" in how and f"scores {1e3 * mean_delta:.1f} mm" in how
    assert mean_delta < floor


def test_noise_floor_is_absent_with_a_reason(robot, pick):
    import copy

    from ngf_rt.train.metrics import noise_floor

    imported = copy.copy(pick)
    imported.source = {"imported_from": "rec.npz", "importer": "npz"}
    assert noise_floor(robot, imported) == (
        None,
        "not computed: imported data (npz), no generator to re-demonstrate its scenes with",
    )
    changed = copy.deepcopy(pick)
    changed.test[0].q[5:, 0] += 1e-3  # not what the generator makes from its seed
    floor, why = noise_floor(robot, changed)
    assert floor is None and "no longer reproduces test_000" in why


# -- network sizes ------------------------------------------------------------------------------


def test_sizes_write_rows_per_size(pick_file, robot, tmp_path):
    from ngf_rt.train.commands import study_command
    from ngf_rt.train.trainer import load_trained

    out = tmp_path / "s"
    args = ["--data", str(pick_file), "--demos", "2", "--seeds", "1", "--epochs", "1",
            "--policies", "nn", "ndp", "--sizes", "small", "large", "-o", str(out)]  # fmt: skip
    res = CliRunner().invoke(study_command, args)
    assert res.exit_code == 0, res.output + repr(res.exception)
    rows = csv_rows(out / "results.csv")
    assert sorted((r["policy"], r["net_size"]) for r in rows) == [
        ("ndp", "large"), ("ndp", "small"), ("nn", "large"), ("nn", "small"),
    ]  # fmt: skip
    by = {(r["policy"], r["net_size"]): r for r in rows}
    nn_small, _ = load_trained(by["nn", "small"]["policy_file"], robot)
    nn_large, _ = load_trained(by["nn", "large"]["policy_file"], robot)
    assert nn_small.accel.hidden == (128, 64) and nn_large.accel.hidden == (512, 256)
    ndp_small, _ = load_trained(by["ndp", "small"]["policy_file"], robot)
    assert ndp_small.n_basis == 5
    md = (out / "summary.md").read_text()
    assert "Network size small: nn (128, 64); ndp hidden (128, 64), n_basis 5" in md
    assert "Network size large: nn (512, 256)" in md
    # per size: a test table and a training table, each with an nn row
    assert md.count("| nn |") == 4 and "| *reference: noise floor* |" in md
    assert md.count("Training Delta (the final policy on its training demonstrations)") == 2
    summary = csv_rows(out / "summary.csv")
    assert {r["net_size"] for r in summary} == {"small", "large"}
    # resume keys include the size: the same command runs nothing; a new size runs only it
    res = CliRunner().invoke(study_command, args[:-5] + ["--sizes", "small", "median", "-o",
                                                         str(out)])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert res.output.count(" new, ") == 2  # nn and ndp at "median"
    assert len(csv_rows(out / "results.csv")) == 6


def test_results_without_net_size_still_read_and_append(tmp_path):
    """A results.csv from before the ablation: read as table2, appended to in its own columns
    while rows are table2, rewritten with the new column when a row needs it."""
    path = tmp_path / "results.csv"
    old_fields = [f for f in study.RESULT_FIELDS if f != "net_size"]
    path.write_text(
        ",".join(old_fields) + "\n"
        "ngf,10,0,5,0.001,0.15,0.1,0.01,60.0,runs/x.safetensors,rust runtime,ok\n"
    )
    (old,) = study._read_rows(path)
    assert old.net_size == "table2" and old.test_delta == 0.15
    spec = study.RunSpec("d.h5", "ngf", 10, 1, 5, 1e-3, "o", "pick")
    study._append_row(path, fake_row(spec))
    lines = path.read_text().splitlines()
    assert lines[0] == ",".join(old_fields) and len(lines) == 3  # the old header kept
    spec.net_size = "small"
    study._append_row(path, fake_row(spec))
    got = csv_rows(path)
    assert list(got[0]) == list(study.RESULT_FIELDS)
    assert [r["net_size"] for r in got] == ["table2", "table2", "small"]
    assert [study._key(r) for r in study._read_rows(path)] == [
        ("ngf", 10, 0, 5, "table2"), ("ngf", 10, 1, 5, "table2"), ("ngf", 10, 1, 5, "small"),
    ]  # fmt: skip


def test_progress_line():
    done = [study.StudyRow("ngf", 10, s, 5, 1e-3, 0.1, 0.1, 0.0, 1800.0, "", "") for s in (0, 1)]
    meter = study.StudyProgress(4, done)
    assert meter.line() == "2/4 runs, 1.00 CPU-h, ? to go"
    meter.started -= 600  # ten minutes for the next run: 10 min for the last one
    assert meter.add(done[0]) == "3/4 runs, 1.50 CPU-h, 10 min to go"
    assert meter.add(done[0]).endswith("2.00 CPU-h, done")


def test_ray_auto_without_a_cluster_says_what_to_do(monkeypatch):
    from ngf_rt.train import study_ray

    class NoCluster:
        """A ray that finds no cluster (what ray.init(address="auto") does then)."""

        @staticmethod
        def is_initialized():
            return False

        @staticmethod
        def init(**kw):
            raise ConnectionError("Could not find any running Ray instance.")

    monkeypatch.setattr(study_ray, "import_ray", lambda: NoCluster)
    spec = study.RunSpec("d.h5", "ngf", 10, 0, 5, 1e-3, "o", "pick")
    with pytest.raises(ConnectionError, match="--ray auto found no Ray cluster.*ray start --head"):
        study_ray.run_specs([spec], results=Path("unused.csv"), mode="auto", runner=fake_row)
    # nothing to run: no cluster needed
    assert study_ray.run_specs([], results=Path("unused.csv"), mode="auto", runner=fake_row) == []
