"""`cfkit sweep` (many runs from a grid file, here or on Ray) and `cfkit report` (Table I and figures)."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli.config import config_option, write_effective_config
from cfkit.cli.defaults import option

SWEEP = "cfkit.sweep.runner:run_sweep"
REPORT = "cfkit.sweep.report:build_report"
SWEEP_EXAMPLE = ("Example: cfkit sweep experiments/table1-sim-mini.yaml --out sweeps/table1 --jobs 2  "
                 "(then: cfkit report sweeps/table1; a room held out: experiments/generalization.yaml)")
REPORT_EXAMPLE = "Example: cfkit report sweeps/table1  (or sweeps/generalization: the held-out rooms' table too)"


def register(app: typer.Typer) -> None:
    """Add `sweep` and `report` to the `cfkit` app."""
    app.command("sweep", epilog=SWEEP_EXAMPLE)(sweep)
    app.command("report", epilog=REPORT_EXAMPLE)(report)


def sweep(
    config_file: Path = config_option(),  # read by its callback, before the other options
    grid: Path = typer.Argument(..., help="Grid file (YAML): a dataset or recipe, seeds, held-out rooms, train "
                                "options, rows and grid (experiments/*.yaml)."),
    out: Path = typer.Option(..., "--out", help="Sweep directory: trials/<id>/ run directories, results.csv; "
                             "run the same command again to continue a stopped sweep."),
    backend: str = option(SWEEP, "backend", "--backend", help="local (a process pool here) or ray (Ray tasks; "
                          "the sweep extra installs Ray)."),
    jobs: int = option(SWEEP, "jobs", "--jobs", help="local: trials at a time (default one per core on a CPU); ray: "
                             "CPUs per trial (default 1)."),
    address: str = option(SWEEP, "address", "--address", help="ray: a running cluster's address (auto: the one "
                          "this machine is in); default: start Ray here."),
    dataset: Path = typer.Option(None, "--dataset", help="Train on this dataset directory instead of the grid's."),
    epochs: int = typer.Option(None, "--epochs", help="Every trained row's epochs instead of the grid's (a smoke "
                               "run; DUMMY keeps its own)."),
    seeds: int = typer.Option(None, "--seeds", help="Only the grid's first N seeds (a smoke run)."),
    mlflow: str = typer.Option(None, "--mlflow", help="Also log every trial to this MLflow store (a directory or a "
                               "tracking URI; off: none), in an experiment named after --out; default "
                               "$MLFLOW_TRACKING_URI, else mlruns/, where the mlflow extra is installed."),
) -> None:
    """Train and evaluate every (row, seed) of a grid file, each trial an ordinary run directory.

    With held_out, every row also trains with each room held out (its sequences Q, the other rooms T_l and T_u),
    on a dataset split from the recipe's recordings into --out/dataset-ROOM.

    Finished trials are skipped on a rerun, trials stopped part way continue from their checkpoints, failed ones
    are retried; a failed trial is recorded with its one-line error and does not stop the others. Ctrl-C stops
    every worker and leaves the sweep resumable. Every node must see the dataset and --out at the same path. The
    options as they took effect go to --out/command.yaml (a file --config reads back)."""
    import dataclasses

    from cfkit.cli.common import progress
    from cfkit.learn.tracking import resolve_mlflow
    from cfkit.sweep.grid import load_sweep
    from cfkit.sweep.runner import run_sweep
    from cfkit.text import plural

    plan = load_sweep(grid)
    if dataset is not None:
        plan = dataclasses.replace(plan, dataset=dataset, recipe=None)
    if epochs is not None:
        rows = tuple(r if r.strategy == "dummy" else dataclasses.replace(r, options={**r.options, "epochs": epochs})
                     for r in plan.rows)
        plan = dataclasses.replace(plan, rows=rows)
    if seeds is not None:
        plan = plan.first_seeds(seeds)
    with progress() as bar:
        task = bar.add_task("sweep", total=len(plan.trials()))

        def on_progress(p) -> None:
            bar.update(task, completed=p.done + p.failed + p.skipped,
                       description=f"sweep: {p.running} running, {p.failed} failed")

        result = run_sweep(plan, out, backend=backend, jobs=jobs, address=address, on_progress=on_progress,
                           mlflow=resolve_mlflow(mlflow))
    write_effective_config(out / "command.yaml")
    typer.echo(f"{plural(result.done, 'trial')} trained, {result.skipped} done before, {result.failed} failed; "
               f"results in {result.results}")
    for trial, error in result.failures.items():
        typer.echo(f"  failed: {trial}: {error}", err=True)
    if result.failed:
        raise typer.Exit(1)


def report(
    sweep_dir: Path = typer.Argument(..., help="Sweep directory (cfkit sweep --out)."),
    out: Path = option(REPORT, "out", "--out", help="Where to write the report (default: SWEEP_DIR/report)."),
    force: bool = option(REPORT, "force", "--force", help="Overwrite an earlier report."),
) -> None:
    """Print the paper's Table I from a sweep's results.csv (means and 95 % CIs over the seeds, the paired
    statistics of each LED-P row over its BAS, the paper's Mann-Whitney p) and write it as Markdown, LaTeX and
    CSV with its figures (P30 per row; P30 against lambda where LED-P rows differ in lambda; argmax against
    barycenter decoding). Where the sweep held rooms out, also the generalization table: P30 on each held-out
    room, in room, their ratio (retention) and LED-P minus BAS per room."""
    from cfkit.sweep.report import build_report

    result = build_report(sweep_dir, out, force)
    typer.echo(result.markdown)
    typer.echo(f"wrote {', '.join(p.name for p in result.files)} to {result.files[0].parent}")
