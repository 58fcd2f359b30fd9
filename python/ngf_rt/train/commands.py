"""Click commands `train`, `eval`, `study` and `curves` (register them on the `ngf` group).

Nothing here imports torch at module level: `ngf --help` must start without it. torch, the
trainer and matplotlib are imported inside the commands.

    from ngf_rt.train.commands import register   # or: train_command, eval_command, ...
    register(main)                               # adds `ngf train`, `ngf eval`, `ngf study`

`--demos`, `--policies` and `--sizes` of `study` take several values after one flag
(`--demos 10 30 60 80`), as well as repeated flags or commas.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from ngf_rt._atomic import write_text
from ngf_rt._cli_options import ROBOT_OPTION, StudyCommand, load_data_for, profile_option_value
from ngf_rt.engine import ENGINES
from ngf_rt.train.config import KINDS
from ngf_rt.train.plots import plot_histories, plot_rollouts, read_history

__all__ = [
    "curves_command",
    "eval_command",
    "plot_histories",
    "read_history",
    "register",
    "study_command",
    "train_command",
]

POLICY_KINDS = KINDS
#: `ngf study`'s default: the paper's kinds but eef_gf, which is asked for by name
#: (`--policies ... eef_gf`): a study resumed with its old command line gets no new, long runs;
#: and ngf_energy (not the paper's) is asked for by name too.
STUDY_DEFAULT_KINDS = tuple(k for k in KINDS if k not in ("eef_gf", "ngf_energy"))


def _load(data: Path, task: str | None, robot_profile: str | None) -> tuple[Any, Any, Any]:
    """(robot, data set, profile) for `--robot`; data of another robot is refused."""
    profile = profile_option_value(robot_profile)
    ds = load_data_for(data, profile, task)
    return profile.robot, ds, profile


def _progress(total: int, initial: int, desc: str) -> Any:
    from ngf_rt._progress import progress

    return progress(total, desc, "epoch", initial=initial)


def config_option(name: str, *decls: str, **settings: Any) -> Any:
    """A click option for the `TrainConfig` field `name` (`--name-with-dashes`): its default
    and help text are the field's (the one place they are stated); `settings` add the type,
    choices, `multiple`, ... Why: `ngf train` and `ngf study` cannot drift from the config."""
    import dataclasses

    from ngf_rt.train.config import TrainConfig

    f = {x.name: x for x in dataclasses.fields(TrainConfig)}[name]
    default = f.default if f.default is not dataclasses.MISSING else None
    if settings.get("multiple"):
        default = (default,) if default is not None else ()
    return click.option(
        *(decls or ("--" + name.replace("_", "-"),)),
        default=settings.pop("default", default),
        show_default=default is not None,
        help=f.metadata.get("help"),
        **settings,
    )


#: `--engine`, shared by `ngf train` and `ngf study` (engines: `TrainConfig.engine`).
_ENGINE_OPTION = config_option("engine", type=click.Choice(list(ENGINES)))


def _latest_checkpoint(path: Path) -> Path:
    """The checkpoint to resume from: `path`, or a folder's newest that reads; a damaged one
    (e.g. a kill in the middle of writing it, before writes were atomic) is named and the
    previous one used."""
    if not path.is_dir():
        return path
    found = sorted(path.glob("epoch_*.pt"))
    if not found:
        raise click.BadParameter(f"no checkpoints (epoch_*.pt) in {path}", param_hint="--resume")
    import torch

    for cand in reversed(found):
        try:
            torch.load(str(cand), map_location="cpu", weights_only=True)
            return cand
        except Exception as e:  # noqa: BLE001 - torch raises RuntimeError, EOFError, ...
            click.echo(
                f"warning: checkpoint {cand} is damaged ({type(e).__name__}: {e}); "
                "trying the previous one",
                err=True,
            )
    raise click.BadParameter(f"every checkpoint in {path} is damaged", param_hint="--resume")


@click.command("train", short_help="Train a policy on demonstrations (BPTT).")
@click.option("--task", default=None, help="Task of the data file (checked); default: the file's.")
@click.option(
    "--data",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    required=True,
    help="Demonstration file (HDF5, `ngf demos generate`).",
)
@config_option("policy", type=click.Choice(POLICY_KINDS))
@config_option("demos", type=int)
@config_option("epochs", type=int)
@config_option("seed", type=int)
@config_option("lr", type=float)
@click.option(
    "--eval-every",
    type=int,
    default=50,
    show_default=True,
    help="Test Delta (exported policy) every N epochs; 0: only at the end.",
)
@click.option("--checkpoint-every", type=int, default=100, show_default=True)
@click.option(
    "--resume",
    type=click.Path(exists=True, path_type=Path),
    default=None,
    help="A checkpoint (or a folder of them: the latest) to continue from.",
)
@config_option("dtype", type=click.Choice(["float64", "float32"]))
@config_option("initial_velocity", type=click.Choice(["difference", "zero"]))
@config_option("integrator", type=click.Choice(["explicit_euler", "semi_implicit_euler"]))
@config_option("accel_weight", type=click.FloatRange(min=0.0))
@_ENGINE_OPTION
@click.option(
    "--threads",
    type=int,
    default=None,
    help="Rust engine: worker threads (default: every core; results do not depend on it). "
    "torch: intra-op threads (default 1: small tensors run fastest on one).",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    required=True,
    help="Run folder: policy file, train.log, history.csv, checkpoints/.",
)
@ROBOT_OPTION
def train_command(
    task: str | None,
    data: Path,
    policy: str,
    demos: int | None,
    epochs: int,
    seed: int,
    lr: float,
    eval_every: int,
    checkpoint_every: int,
    resume: Path | None,
    dtype: str,
    initial_velocity: str,
    integrator: str,
    accel_weight: float,
    engine: str | None,
    threads: int | None,
    out: Path,
    robot_profile: str | None,
) -> None:
    """Train a policy on demonstrations by multi-step prediction (full BPTT).

    Writes OUT/policy.safetensors (ngf, rmp, nn, eef_gf: runs in `ngf_rt.Policy`) or OUT/policy.pt
    (lstm, ndp: torch only), OUT/train.log, OUT/history.csv, OUT/metrics.json and
    OUT/checkpoints/epoch_NNNNN.pt.
    """
    import torch

    from ngf_rt.train.metrics import evaluate
    from ngf_rt.train.trainer import TrainConfig, Trainer

    torch.set_num_threads(threads or 1)
    robot, ds, profile = _load(data, task, robot_profile)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_dir = out / "checkpoints"
    if resume is not None:
        trainer = Trainer.resume(
            _latest_checkpoint(resume), robot, ds, epochs=epochs, threads=threads
        )
    else:
        try:
            cfg = TrainConfig(
                policy=policy,
                task=ds.task,
                epochs=epochs,
                lr=lr,
                seed=seed,
                demos=demos,
                dtype=dtype,
                initial_velocity=initial_velocity,
                integrator=integrator,
                accel_weight=accel_weight,
                engine=engine,
                **profile.train_settings(),
            )
        except ValueError as e:  # e.g. --engine rust with an lstm, or ngf with --dtype float32
            raise click.UsageError(str(e)) from e
        try:
            trainer = Trainer(cfg, robot, ds, threads=threads)
        except ValueError as e:  # e.g. a k that does not fit the hand joints
            raise click.ClickException(str(e)) from e
    cfg = trainer.config
    log_path = out / "train.log"
    hist_path = out / "history.csv"
    log = log_path.open("a")
    header = "epoch,loss,train_delta,test_delta,grad_norm,seconds\n"
    if trainer.epoch == 0 or not hist_path.exists():
        write_text(hist_path, header)
    else:
        # rows written after the checkpoint (and a half-written last line of a killed run)
        # are cut, so each epoch is listed once when the resumed run writes them again
        kept = [header]
        for line in hist_path.read_text().splitlines()[1:]:
            fields = line.split(",")
            if len(fields) == 6 and fields[0].isdigit() and int(fields[0]) <= trainer.epoch:
                kept.append(line + "\n")
        write_text(hist_path, "".join(kept))

    def note(msg: str) -> None:
        log.write(msg + "\n")
        log.flush()

    note(f"# {time.strftime('%Y-%m-%d %H:%M:%S')} ngf train: {json.dumps(cfg.to_json())}")
    note(
        f"# data {data}: {len(trainer.demos)} training demos, {len(ds.test)} test demos, "
        f"dt {ds.dt}, T {min(trainer.batch.steps)}..{max(trainer.batch.steps)}; "
        f"start at epoch {trainer.epoch}"
    )
    test_delta = float("nan")

    def test_now() -> float:
        if not ds.test:
            return float("nan")
        return evaluate(
            trainer.policy,
            ds.test,
            dt=ds.dt,
            robot=robot,
            initial=cfg.initial_velocity,
            frames=cfg.fk_frames,
        ).delta

    if trainer.epoch == 0 and eval_every > 0:
        test_delta = test_now()  # the untrained policy's, for comparison
        note(f"epoch 0 test_delta {test_delta:.6g} (untrained)")
    bar = _progress(cfg.epochs, trainer.epoch, f"{cfg.policy} x{len(trainer.demos)}")

    def on_epoch(e: Any) -> None:
        nonlocal test_delta
        tested = ""
        if eval_every > 0 and (e.epoch % eval_every == 0 or e.epoch == cfg.epochs):
            test_delta = test_now()
            tested = f"{test_delta:.6g}"
        with hist_path.open("a") as fh:
            fh.write(
                f"{e.epoch},{e.loss:.9g},{e.delta:.9g},{tested},{e.grad_norm:.6g},{e.seconds:.4f}\n"
            )
        note(
            f"epoch {e.epoch} loss {e.loss:.6g} train_delta {e.delta:.6g} "
            f"test_delta {tested or '-'} grad_norm {e.grad_norm:.4g} {e.seconds:.3f}s"
        )
        bar.set_postfix(
            loss=f"{e.loss:.3g}",
            delta=f"{e.delta * 1e3:.1f}mm",
            test=f"{test_delta * 1e3:.1f}mm",
        )
        bar.update(1)

    from ngf_rt.train.run import train_export_evaluate

    try:
        result = train_export_evaluate(
            trainer,
            ds,
            out,
            data=data,
            callback=on_epoch,
            checkpoint_dir=ckpt_dir,
            checkpoint_every=checkpoint_every,
        )
    finally:
        bar.close()
    path, test, train, seconds = result.policy_file, result.test, result.train, result.seconds
    metrics = {
        "policy_file": str(path),
        "kind": cfg.policy,
        "epochs": trainer.epoch,
        "demos": len(trainer.demos),
        "train_delta": train.delta,
        "test_delta": None if test is None else test.delta,
        "delta_source": train.source,
        "final_loss": trainer.history[-1].loss if trainer.history else None,
        "train_seconds": seconds,
    }
    write_text(out / "metrics.json", json.dumps(metrics, indent=1))
    note(f"# done: {json.dumps(metrics)}")
    log.close()
    click.echo(f"policy -> {path}")
    click.echo(
        f"Delta train {train.delta * 1e3:.2f} mm"
        + ("" if test is None else f", test {test.delta * 1e3:.2f} mm")
        + f" ({train.source}); {seconds:.1f} s"
    )


@click.command("curves", short_help="Plot training curves (loss, Delta) of runs.")
@click.argument("runs", nargs=-1, required=True, type=click.Path(exists=True, path_type=Path))
@click.option("--label", "labels", multiple=True, help="Legend label per run (in order).")
@click.option(
    "-o", "--out", type=click.Path(path_type=Path), default=Path("curves.png"), show_default=True
)
def curves_command(runs: tuple[Path, ...], labels: tuple[str, ...], out: Path) -> None:
    """Loss and Delta against epoch for each RUN (a run folder of `ngf train`, or its
    history.csv), in one figure; prints the last test Delta of each."""
    import math

    for run in runs:
        try:
            h = read_history(run)
        except (FileNotFoundError, ValueError) as e:
            raise click.ClickException(str(e)) from None
        tests = [(e, d) for e, d in zip(h["epoch"], h.get("test_delta", [])) if not math.isnan(d)]
        last = (
            f"test Delta {1e3 * tests[-1][1]:.2f} mm at epoch {int(tests[-1][0])}"
            if tests
            else "no test Delta"
        )
        click.echo(f"{run}: {int(h['epoch'][-1])} epochs, loss {h['loss'][-1]:.4g}, {last}")
    click.echo(f"-> {plot_histories(runs, out, labels=labels)}")


@click.command("eval", short_help="Imitation error Delta of a policy, and a plot.")
@click.argument("policy", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--data", type=click.Path(exists=True, dir_okay=False, path_type=Path), required=True)
@click.option(
    "--split", type=click.Choice(["test", "train", "all"]), default="test", show_default=True
)
@click.option(
    "--initial-velocity",
    type=click.Choice(["difference", "zero"]),
    default="difference",
    show_default=True,
)
@click.option(
    "--plot",
    "plot_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Rollouts vs demonstrations (PNG); default: POLICY's folder/eval_SPLIT.png.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@ROBOT_OPTION
def eval_command(
    policy: Path,
    data: Path,
    split: str,
    initial_velocity: str,
    plot_path: Path | None,
    as_json: bool,
    robot_profile: str | None,
) -> None:
    """Imitation error Delta (equation 12) of POLICY on a split of FILE, and a plot.

    Policy files (ngf, rmp, nn, eef_gf) are rolled out by the Rust runtime; torch files (lstm, ndp)
    by torch.
    """
    from ngf_rt.train.metrics import evaluate

    robot, ds, profile = _load(data, None, robot_profile)
    demos = {"test": ds.test, "train": ds.train, "all": ds.demos}[split]
    if not demos:
        raise click.ClickException(f"{data} has no {split} demonstrations")
    ev = evaluate(
        policy,
        demos,
        dt=ds.dt,
        robot=robot,
        initial=initial_velocity,
        joint_names=ds.joint_names,
        feature_names=ds.feature_names,
        frames=profile.fk_frames,
    )
    plot_path = plot_path or policy.parent / f"eval_{split}.png"
    plot_rollouts(
        robot,
        demos,
        ev.rollouts,
        plot_path,
        title=f"{policy.name} on {data.name} ({split}): Delta {ev.delta * 1e3:.2f} mm",
        frames=profile.fk_frames,
    )
    if as_json:
        click.echo(
            json.dumps(
                {
                    "delta": ev.delta,
                    "per_demo": dict(zip(ev.names, ev.per_demo)),
                    "source": ev.source,
                    "kind": ev.kind,
                    "plot": str(plot_path),
                }
            )
        )
        return
    click.echo(f"{ev.kind} policy {policy} on {len(demos)} {split} demos ({ev.source}):")
    click.echo(f"Delta = {ev.delta:.6g} m ({ev.delta * 1e3:.2f} mm)")
    worst = sorted(zip(ev.per_demo, ev.names), reverse=True)[:3]
    click.echo("worst: " + ", ".join(f"{n} {v * 1e3:.2f} mm" for v, n in worst))
    click.echo(f"plot -> {plot_path}")


def _print_status(
    out: Path,
    policies: tuple[str, ...],
    sizes: tuple[int, ...],
    seeds: int,
    epochs: int,
    net_sizes: tuple[str, ...],
) -> None:
    """`ngf study --status`: the runs that are not done, and a count of each state."""
    from collections import Counter

    from ngf_rt.train.study import estimate_left, study_status

    runs = study_status(
        out, policies=policies, sizes=sizes, seeds=seeds, epochs=epochs, net_sizes=net_sizes
    )
    counts = Counter(r.state for r in runs)
    click.echo(
        f"{out}: {len(runs)} runs of {epochs} epochs: "
        + ", ".join(f"{counts[k]} {k}" for k in ("done", "running", "interrupted", "to do"))
    )
    est = estimate_left(out, runs, epochs)
    unknown = (
        f"; {est.unestimated} runs in cells with no row yet, not counted" if est.unestimated else ""
    )
    click.echo(
        f"  CPU-hours: {est.done_seconds / 3600:.2f} done (the rows' seconds), about "
        f"{est.left_seconds / 3600:.2f} to do (each cell's mean so far, less its checkpoints)"
        + unknown
    )
    for r in runs:
        if r.state == "done":
            continue
        size = "" if r.net_size == "table2" else f" ({r.net_size})"
        at = "" if r.epoch is None else f", checkpoint at epoch {r.epoch}"
        who = "" if r.holder is None else f", by {r.holder}"
        click.echo(f"  {r.policy:6s}{size} N={r.demos:3d} seed {r.seed}: {r.state}{at}{who}")


@click.command("study", cls=StudyCommand, short_help="Test Delta vs. number of demos, per policy.")
@click.option("--task", default=None, help="Task of the data file (checked).")
@click.option("--data", type=click.Path(exists=True, dir_okay=False, path_type=Path), required=True)
@click.option(
    "--demos",
    "sizes",
    type=int,
    multiple=True,
    default=(10, 30, 60, 80),
    show_default=True,
    help="Data-set sizes (several values after one flag).",
)
@click.option("--seeds", type=int, default=5, show_default=True)
@click.option(
    "--policies",
    type=click.Choice(POLICY_KINDS),
    multiple=True,
    default=STUDY_DEFAULT_KINDS,
    show_default=True,
    help="Policy kinds (several values after one flag); eef_gf and ngf_energy only when named.",
)
@config_option("epochs", type=int)
@config_option("lr", type=float)
@click.option(
    "--sizes",
    "net_sizes",
    type=click.Choice(["table2", "small", "median", "large"]),
    multiple=True,
    default=("table2",),
    show_default=True,
    help="Network sizes: table2 (Table 2) or Appendix J's small / median / large (Table 4); "
    "several values after one flag.",
)
@click.option(
    "--jobs",
    type=int,
    default=None,
    help="Runs in parallel (default 1: processes, one thread each; with 1, the Rust engine "
    "uses every core). With --ray local: Ray's CPUs (default every core).",
)
@click.option(
    "--ray",
    "ray_mode",
    type=click.Choice(["auto", "local"]),
    default=None,
    help="Run on Ray, one task per run: auto joins a running cluster (RAY_ADDRESS), local "
    "starts one here. Without it, runs stay in this machine's processes.",
)
@click.option(
    "--retries",
    type=int,
    default=None,
    help="With --ray: reruns of a run whose worker was lost (default 2).",
)
@config_option("dtype", type=click.Choice(["float64", "float32"]))
@config_option("integrator", type=click.Choice(["explicit_euler", "semi_implicit_euler"]))
@config_option("accel_weight", type=click.FloatRange(min=0.0))
@_ENGINE_OPTION
@click.option(
    "--threads",
    type=int,
    default=None,
    help="Rust engine worker threads per run (default: every core with --jobs 1, else 1).",
)
@click.option(
    "--checkpoint-every",
    type=click.IntRange(min=0),
    default=50,
    show_default=True,
    help="Epochs between a run's checkpoints (OUT/runs/RUN/checkpoint.pt, removed when the "
    "run is done): a study killed mid-run resumes that run from there, to the same row. 0: none.",
)
@click.option(
    "--status",
    is_flag=True,
    help="Say where the study in OUT stands, run by run (done, running in another process, "
    "interrupted at a checkpoint, to do), and run nothing.",
)
@click.option(
    "--sim",
    is_flag=True,
    help="Also run each exported ngf / rmp / nn policy in MuJoCo (ngf_rt.sim, first and second "
    "attempt on the test scenes): OUT/sim.csv, sim_summary.md, sim_success.png.",
)
@click.option(
    "-o",
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Study folder (default: runs/study_TASK).",
)
@ROBOT_OPTION
def study_command(
    task: str | None,
    data: Path,
    sizes: tuple[int, ...],
    seeds: int,
    policies: tuple[str, ...],
    epochs: int,
    lr: float,
    net_sizes: tuple[str, ...],
    jobs: int | None,
    ray_mode: str | None,
    retries: int | None,
    dtype: str,
    integrator: str,
    accel_weight: float,
    engine: str | None,
    threads: int | None,
    checkpoint_every: int,
    status: bool,
    sim: bool,
    out: Path | None,
    robot_profile: str | None,
) -> None:
    """Sample-efficiency study: test Delta per policy and number of demonstrations.

    Writes OUT/results.csv (one row per run; an interrupted study resumes, a run from its last
    checkpoint), OUT/summary.csv,
    OUT/summary.md and OUT/delta_vs_demos.png.
    """
    from ngf_rt.train.study import StudyRunsFailed, run_study, summarise, write_summary

    if ray_mode is not None:
        from ngf_rt.train.study_ray import import_ray

        try:
            import_ray()
        except ImportError as e:
            raise click.UsageError(str(e)) from None
    net_sizes = tuple(dict.fromkeys(net_sizes))

    robot, ds, profile = _load(data, task, robot_profile)
    n_train = len(ds.train)
    too_big = [n for n in sizes if n > n_train]
    if too_big:
        raise click.BadParameter(
            f"{too_big} > the {n_train} training demos of {data}", param_hint="--demos"
        )
    out = out or Path("runs") / f"study_{ds.task}"
    if status:
        _print_status(out, policies, sizes, seeds, epochs, net_sizes)
        return
    total = len(net_sizes) * len(sizes) * len(policies) * seeds
    nets = f" x {len(net_sizes)} network sizes" if len(net_sizes) > 1 else ""
    where = f", on Ray ({ray_mode})" if ray_mode else ""
    click.echo(
        f"study {ds.task}: {len(policies)} policies x {len(sizes)} sizes{nets} x {seeds} seeds "
        f"= {total} runs of {epochs} epochs -> {out}{where}"
    )

    import time

    started, finished = time.perf_counter(), 0

    def on_row(r: Any) -> None:
        nonlocal finished
        finished += 1
        elapsed = time.perf_counter() - started
        size = "" if r.net_size == "table2" else f" ({r.net_size})"
        click.echo(
            f"  [{finished} new, {elapsed / 60:.0f} min] "
            f"{r.policy:5s}{size} N={r.demos:3d} seed {r.seed}: test Delta "
            f"{r.test_delta * 1e3:.2f} mm, train {r.train_delta * 1e3:.2f} mm "
            f"({r.seconds:.0f} s)"
        )
        sys.stdout.flush()

    def on_progress(line: str) -> None:
        click.echo(f"  progress: {line}")
        sys.stdout.flush()

    failed: StudyRunsFailed | None = None
    try:
        run_study(
            data=data,
            task=ds.task,
            policies=policies,
            sizes=sizes,
            seeds=seeds,
            epochs=epochs,
            lr=lr,
            out=out,
            jobs=jobs,
            dtype=dtype,
            engine=engine,
            threads=threads,
            on_row=on_row,
            net_sizes=net_sizes,
            ray=ray_mode,
            retries=retries,
            progress=on_progress,
            robot=None if profile.path is None or robot_profile is None else str(profile.path),
            integrator=integrator,
            accel_weight=accel_weight,
            checkpoint_every=checkpoint_every,
        )
    except StudyRunsFailed as e:  # summarise what finished, then say what did not
        failed = e
    except ValueError as e:  # e.g. a folder made with another integrator
        raise click.UsageError(str(e)) from None
    except ConnectionError as e:  # --ray auto without a cluster
        raise click.ClickException(str(e)) from None
    from ngf_rt.train.study import _read_rows

    rows = _read_rows(out / "results.csv")
    table = summarise(rows, policies, sizes, epochs, net_sizes)
    title = (
        f"{ds.task}: {epochs} epochs, lr {lr:g}, {seeds} seeds, test set {len(ds.test)} "
        f"demos ({data.name})"
    )
    from ngf_rt.train.metrics import NOISE_FLOOR, noise_floor, reference_deltas

    references = {
        n: reference_deltas(robot, ds.train[:n], ds.test, frames=profile.fk_frames) for n in sizes
    }
    try:
        floor, how = noise_floor(robot, ds)
    except (RuntimeError, ValueError) as e:  # a reference must not cost the study's summary
        floor, how = None, f"not computed: {e}"
    if floor is not None:
        for n in sizes:
            references[n][NOISE_FLOOR] = floor
    notes = [f"*reference: {NOISE_FLOOR}*: {how}."]
    paths = write_summary(
        table,
        out,
        policies=policies,
        sizes=sizes,
        title=title,
        references=references,
        notes=notes,
        task=ds.task,
        rows=rows,
    )
    click.echo(paths["md"].read_text())
    click.echo(f"-> {paths['csv']}, {paths['md']}, {paths['png']}")
    if sim:
        _study_sim(rows, out, data, policies, sizes, jobs or 1)
    if failed is not None:
        raise click.ClickException(str(failed))


def _study_sim(
    rows: Sequence[Any],
    out: Path,
    data: Path,
    policies: Sequence[str],
    sizes: Sequence[int],
    jobs: int,
) -> None:
    """`ngf study --sim`: closed-loop rates of the study's runtime policies (study_sim.py)."""
    try:
        import mujoco  # noqa: F401
    except ImportError as e:
        raise click.ClickException("--sim needs MuJoCo: pip install 'ngf_rt[sim]'") from e
    from ngf_rt.train.study_sim import evaluate_study, write_sim_summary

    def said(r: Any) -> None:
        click.echo(
            f"  sim {r.policy:<5} N={r.demos:>3} seed {r.seed}: success {100 * r.first_attempt:.0f}"
            f" % / {100 * r.after_second:.0f} % (1st / within 2), safe {100 * r.safe:.0f} %"
        )

    sim_rows = evaluate_study(rows, out, data, jobs=jobs, on_row=said)
    if not sim_rows:
        click.echo("--sim: no ngf / rmp / nn policy file to run (lstm and ndp are torch-only)")
        return
    paths = write_sim_summary(sim_rows, out, policies=policies, sizes=sizes)
    click.echo(paths["md"].read_text())
    click.echo(f"-> {paths['md']}, {paths['png']}")


def register(group: click.Group) -> None:
    """Add `train`, `eval`, `study` and `curves` to `group` (the `ngf` CLI)."""
    for cmd in (train_command, eval_command, study_command, curves_command):
        group.add_command(cmd)
