"""Experiment commands: run, report, replay, export."""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ..errors import InputError
from ..vocab import EXECUTORS, MAX_TRIALS
from .options import WORKERS, cap_workers, float_range, int_range

if TYPE_CHECKING:
    from ..experiment.config import Experiment


@click.command()
@click.argument("experiment_file", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="Results folder. [default: the file's 'out']")
@click.option("--workers", type=WORKERS, default=None,
              help="Processes (or Ray CPUs) for the classical strategies; a process pool gets at most one per "
              "core and per episode. [default: all cores, at most 8]")
@click.option("--executor", type=click.Choice(EXECUTORS), default="process", show_default=True,
              help="process: a local process pool; ray: Ray tasks (a local Ray, or a cluster with --ray-address); "
              "inline: every episode in this process, one at a time (for debugging).")
@click.option("--ray-address", default=None,
              help="Ray cluster to join, e.g. ray://head:10001 or auto. [default: $RAY_ADDRESS, else a local Ray]")
@click.option("--full", is_flag=True,
              help="Run every strategy on every world (lifts llm_worlds and per-strategy 'worlds' limits).")
@click.option("--report/--no-report", "with_report", default=True, show_default=True,
              help="Write the report (report.md, report.html, table.csv, figures) when the run finishes.")
@click.option("--progress/--no-progress", default=None, help="Progress bar. [default: when stderr is a terminal]")
def run(experiment_file: str, out: str | None, workers: int | None, executor: str, ray_address: str | None,
        full: bool, with_report: bool, progress: bool | None) -> None:
    """Run (or resume) the experiment of EXPERIMENT_FILE into its results folder.

    Episodes already in the folder's store (results.sqlite) are skipped, so the
    same command resumes an interrupted run (Ctrl-C or a crash). A strategy
    whose options changed under the same name is refused: rename it or use a
    new --out. LLM strategies whose model is unreachable here (no API key, no
    endpoint) follow their 'fallback' (by default the embedded SmolLM2-135M on a
    subset of the worlds); the output and the report say so.
    """
    from ..experiment import run_experiment
    from ..experiment.config import load_experiment
    from ..fileio import check_output

    # The results folder is checked before any work (the runner reads the file again, naming it in the store).
    exp = load_experiment(experiment_file)
    check_output(out if out is not None else exp.out, folder=True,
                 what="--out" if out is not None else f"{experiment_file}: out")
    if executor == "process":  # a Ray cluster may have more CPUs than this machine
        workers = cap_workers(workers, _most_episodes(exp))
    summary = run_experiment(
        experiment_file, out=out, workers=workers, executor=executor,  # type: ignore[arg-type]
        ray_address=ray_address, full=full, progress=progress, report=with_report, argv=sys.argv,
    )
    if summary.interrupted:
        # LLM threads may still be inside a native model call; leave without interpreter teardown
        # (everything finished is committed and the store is closed).
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(130)
    if summary.errors:
        sys.exit(1)


def _most_episodes(exp: Experiment) -> int | None:
    """The most episodes ``exp`` can have (None for a folder of worlds, not counted here): the cap of its workers."""
    w = exp.worlds
    if w.preset is None:
        return None
    worlds = min(w.count, len(w.subset) if w.subset is not None else w.count, w.first or w.count)
    return worlds * exp.trials * len(exp.strategies)


def _outdir(path: str) -> Path:
    p = Path(path)
    if not (p / "results.sqlite").exists():
        raise InputError("no results store (results.sqlite) here; run `goalassign run` first", p)
    return p


@click.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--boot", type=int_range(100, 1_000_000), default=10_000, show_default=True,
              help="Bootstrap resamples of the confidence intervals.")
@click.option("--study", "study_dir", type=click.Path(file_okay=False), default=None,
              help="A human study (goalassign study create) on the same worlds: add its Human rows.")
def report(outdir: str, boot: int, study_dir: str | None) -> None:
    """Write report.md, report.html (self-contained), table.csv (lifelong.csv for task-pool rows) and PNG
    figures into OUTDIR.

    The table has, per strategy, the mean makespan on the column the paper
    used with a 95% bootstrap CI, the paired gap to Optimal, the share of worlds
    solved optimally, failures, collisions, LLM calls, tokens and cost, the
    paper's value, the model actually used and the number of worlds.
    """
    from ..fileio import check_output
    from ..report import write_report

    # --- human studies (goalassign.study): OUTDIR may be a study folder, or --study adds its rows
    if study_dir is None and (Path(outdir) / "study.sqlite").exists() and not (Path(outdir) / "results.sqlite").exists():
        from ..study.report import write_study_report

        check_output(outdir, folder=True, what="OUTDIR")  # before the scoring, not after it
        paths = write_study_report(outdir, n_boot=boot)
    else:
        store = _outdir(outdir)
        check_output(store, folder=True, what="OUTDIR")
        extra = None
        if study_dir is not None:
            from ..study.report import rows_for_store

            extra = rows_for_store(study_dir, store, n_boot=boot)
        paths = write_report(store, n_boot=boot, extra_rows=extra)
    # --- end human studies
    for key in ("md", "html", "csv", "lifelong_csv"):
        if key in paths:
            click.echo(str(paths[key]))
    for fig in paths.get("figures", []):
        click.echo(str(fig))


@click.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--world", "world", required=True, help="World id (e.g. w00003).")
@click.option("--strategy", required=True, help="Strategy name, as in the experiment file.")
@click.option("--trial", type=int_range(0, MAX_TRIALS - 1), default=0, show_default=True,
              help="Trial number (0 for an experiment of one trial).")
@click.option("--out", "out_file", type=click.Path(dir_okay=False), required=True,
              help="Animation file: .gif (Pillow) or .html (self-contained SVG animation).")
@click.option("--fps", type=float_range(0.1, 30), default=2.0, show_default=True, help="Frames per second.")
def replay(outdir: str, world: str, strategy: str, trial: int, out_file: str, fps: float) -> None:
    """Animate one stored episode: the grid, each agent's path, target and arrival.

    For LLM strategies each agent's ranking and reasoning at each step are
    shown beside the grid.
    """
    from ..fileio import check_output
    from ..replay import write_replay

    check_output(out_file, what="--out")
    path = write_replay(_outdir(outdir), world=world, strategy=strategy, trial=trial, out=out_file, fps=fps)
    click.echo(str(path))


@click.command()
@click.argument("outdir", type=click.Path(file_okay=False))
@click.option("--to", "dest", type=click.Path(file_okay=False), default=None, help="Folder for the files. [default: OUTDIR]")
def export(outdir: str, dest: str | None) -> None:
    """Write episodes.csv, calls.csv, episodes.parquet and calls.parquet from OUTDIR's store."""
    from ..experiment.export import export_store
    from ..fileio import check_output

    src = _outdir(outdir)
    check_output(dest if dest is not None else src, folder=True, what="--to")
    for p in export_store(src, dest):
        click.echo(str(p))


COMMANDS = [run, report, replay, export]
