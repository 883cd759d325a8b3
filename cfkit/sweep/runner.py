"""Running a sweep: every trial an ordinary run directory, here on a process pool or on a Ray cluster.

`OUT/` holds `sweep.json` (the sweep as parsed: every trial it should have), `trials/<id>/` (one run directory
each: `cfkit train`, then `cfkit eval` on `Q`), `dataset/` when the grid names a recipe (and `dataset-<room>/` for
each room it holds out, from the same recordings), and `results.csv`: one row per trial that ended (`status` done
or failed, with its one-line error), rewritten whole (atomically) as trials end, so a stopped sweep keeps every
finished row. Running the same sweep again skips the trials that are done, continues those stopped part way from
their checkpoints, and retries the failed ones.

Backends: `local`, `jobs` trials at a time on this machine, each in a fresh process (spawn) on its share of the
cores (one at a time: in this process); `ray`, each trial a Ray task asking for its CPUs (and a GPU with
`device: cuda`), on a local Ray started here or on the cluster at `address` (`auto`: the one this machine is part
of). Every node must see the dataset and `OUT` at the same path (a shared file system).

Over 400 lines: the pool and the Ray backend run the same trial specs and record into the same results file;
the datasets they need are prepared here, once, before either starts.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from cfkit.errors import CfkitError, ConfigError, Interrupted
from cfkit.files import write_text_atomic
from cfkit.learn.evaluate import POINT_DECODERS
from cfkit.sweep.grid import SYNTHETIC_DIR, Sweep, Trial, slug

log = logging.getLogger(__name__)

BACKENDS = ("local", "ray")
RESULTS_FILE = "results.csv"
SWEEP_FILE = "sweep.json"
TRIALS_DIR = "trials"
DATASET_DIR = "dataset"
WORKER_RETRIES = 2  # a Ray task whose worker dies runs again this often before its trial is recorded as failed
FIGURES = ("p30", "p20", "p10", "rho_u", "rho_v", "gross_error_rate", "median_error_px", "led_auc")
# P30 on the frames of each LED state and exposure (eval.json's `subsets`), as `p30_<subset>`
SUBSETS = ("led_on", "led_off", "exposure_dark", "exposure_normal", "exposure_bright")
SUBSET_FIGURES = tuple(f"p30_{name}" for name in SUBSETS)
# P30 and the median error with each decoder (eval.json's `decoders`), as `p30_argmax`, `median_error_px_barycenter`
DECODED = ("p30", "median_error_px")
DECODER_FIGURES = tuple(f"{figure}_{decoder}" for decoder in POINT_DECODERS for figure in DECODED)
COLUMNS = ("trial", "row", "base", "held_out", "seed", "status", "error", "strategy", "lam", "labeled_fraction",
           "labeled", "subset_seed", "epochs", "mode", "variant", "options", *FIGURES, *SUBSET_FIGURES,
           *DECODER_FIGURES, "stalled", "train_s", "dataset_manifest_sha256")


@dataclass(frozen=True)
class TrialSpec:
    """What a worker needs to run one trial (plain values: it crosses process and machine boundaries)."""

    trial: str
    row: str
    base: str | None
    held_out: str | None  # the room held out of its dataset (None: the ordinary split)
    seed: int
    options: dict
    dataset: str
    out: str
    threads: int = 0  # torch threads; 0: leave torch's default
    mlflow: str | None = None  # the MLflow store the trial logs to besides RUN/tb/ (None: TensorBoard only)
    experiment: str = ""  # its MLflow experiment: the sweep's


def trial_row(spec: TrialSpec, error: str = "") -> dict:
    """A trial's `results.csv` row before its figures: done, or failed with `error`."""
    options = spec.options
    return {"trial": spec.trial, "row": spec.row, "base": spec.base or "", "held_out": spec.held_out or "",
            "seed": spec.seed, "status": "failed" if error else "done",
            "error": error, **{k: options.get(k, "") for k in ("strategy", "lam", "labeled_fraction", "labeled",
                                                               "subset_seed", "epochs", "mode", "variant")},
            "options": json.dumps(options, sort_keys=True)}


def run_trial(spec: TrialSpec) -> dict:
    """Train (or continue) and evaluate one trial; returns its `results.csv` row. Never raises for a trial that
    fails (its row says why), except `Interrupted` (Ctrl-C), which stops the sweep."""
    import torch

    from cfkit.learn.config import TrainConfig
    from cfkit.learn.evaluate import evaluate
    from cfkit.learn.run import is_run, is_trained, read_eval
    from cfkit.learn.tracking import TrackingConfig
    from cfkit.learn.train import run_stalled, train

    if spec.threads:
        torch.set_num_threads(spec.threads)
    out = Path(spec.out)
    options = spec.options
    row = trial_row(spec)
    started = time.perf_counter()
    try:
        config = TrainConfig(dataset=spec.dataset, out=str(out), seed=spec.seed, **options)
        row.update(strategy=config.strategy, lam=config.lam, epochs=config.epochs, mode=config.mode,
                   variant=config.variant, subset_seed="" if config.subset_seed is None else config.subset_seed)
        if not is_trained(out):
            resume = is_run(out)  # stopped part way: continue from its last finished epoch
            if not resume and out.exists():
                shutil.rmtree(out)  # made but not begun: nothing to keep
            tracking = None
            if spec.mlflow is not None:
                tracking = TrackingConfig(mlflow=spec.mlflow, experiment=spec.experiment,
                                          tags={"sweep": spec.experiment, "row": spec.row, "seed": str(spec.seed),
                                                "trial": spec.trial})
            train(config, resume=resume, tracking=tracking)
        figures = read_eval(out) or {}
        if any(k not in figures for k in (*FIGURES, "decoders")):
            figures = evaluate(out, spec.dataset)  # into the trial's MLflow run too (its tracking.json)
        row.update({k: figures[k] for k in (*FIGURES, "dataset_manifest_sha256")})
        row.update({f"{k}_{d}": figures["decoders"][d][k] for d in POINT_DECODERS for k in DECODED})
        subsets = figures.get("subsets", {})
        row.update({f"p30_{name}": subsets[name]["p30"] for name in SUBSETS if name in subsets})
        stalled = run_stalled(out)
        row["stalled"] = "" if stalled is None else stalled
    except Interrupted:
        raise
    except CfkitError as exc:
        row.update(status="failed", error=str(exc))
    except Exception as exc:  # a bug in one trial must not stop the others: recorded, and logged in full
        log.exception("trial %s failed", spec.trial)
        row.update(status="failed", error=f"{type(exc).__name__}: {exc}")
    row["train_s"] = round(time.perf_counter() - started, 1)
    return row


def read_results(out: Path) -> list[dict]:
    """The rows of `OUT/results.csv` (none if it does not exist)."""
    from cfkit.files import read_text

    path = Path(out) / RESULTS_FILE
    if not path.is_file():
        return []
    return list(csv.DictReader(io.StringIO(read_text(path, "sweep results"))))


def write_results(out: Path, rows: list[dict]) -> None:
    """`OUT/results.csv`, whole, atomically, in trial order."""
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, COLUMNS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    text = buffer.getvalue()
    write_text_atomic(Path(out) / RESULTS_FILE, text)


@dataclass
class SweepProgress:
    """Where a sweep stands, for a progress display."""

    total: int
    done: int = 0
    failed: int = 0
    running: int = 0
    skipped: int = 0  # done by an earlier run of the sweep


@dataclass(frozen=True)
class SweepResult:
    """How a sweep ended."""

    out: Path
    results: Path
    done: int
    failed: int
    skipped: int
    failures: dict[str, str]  # trial -> its error


def dataset_dir(out: Path, held_out: str | None) -> Path:
    """Where a sweep splits its recipe's recordings: `OUT/dataset`, or `OUT/dataset-<room>` with a room held out."""
    return out / (DATASET_DIR if held_out is None else f"{DATASET_DIR}-{slug(held_out)}")


def prepare_datasets(sweep: Sweep, out: Path) -> dict[str | None, Path]:
    """The sweep's dataset for each entry of its `held_out` (None: the ordinary split): its `dataset` (checked),
    or its `recipe` generated once and split into `dataset_dir` for each (once).

    Raises:
        InputError: the dataset is missing or damaged, the recipe unreadable.
        ConfigError: a recipe without a `generate` block (it splits real recordings), a held-out room that no
            recording is in.
    """
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.format import open_dataset
    from cfkit.dataset.recipe import load_recipe
    from cfkit.record.generate import GenerateConfig, generate

    if sweep.dataset is not None:
        open_dataset(sweep.dataset)  # a missing or damaged dataset fails here, not in every trial
        return {None: sweep.dataset}
    recipe = load_recipe(sweep.recipe)
    if not recipe.generate:
        raise ConfigError(f"the recipe {sweep.recipe} has no generate block to simulate its recordings: split "
                          "your recordings with it (cfkit split) and name the dataset in the grid (dataset:)")
    recordings = out / "recordings"
    datasets = {room: dataset_dir(out, room) for room in sweep.held_out}
    for room, dataset in datasets.items():
        if not (dataset / "manifest.json").is_file():
            if not any(recordings.glob("*.mcap")):
                options = {k: tuple(v) if isinstance(v, list) else v for k, v in recipe.generate.items()}
                generate(GenerateConfig(out=recordings, workers=min(2, default_jobs()), **options))
            build_dataset([recordings], recipe.override(test_environment=room), dataset, force=True)
    return datasets


def prepare_synthetic(sweep: Sweep, out: Path, datasets: dict[str | None, Path]) -> Path | None:
    """The grid's `synthetic:` set, rendered once into `OUT/synthetic` at the datasets' image size (None: the grid
    has none, or no row needs it)."""
    if sweep.synthetic is None or not any(r.strategy == "ednn" and not r.options.get("synthetic")
                                          for r in sweep.rows):
        return None
    path = out / SYNTHETIC_DIR
    if not (path / "manifest.json").is_file():
        from cfkit.dataset.build import write_generated
        from cfkit.dataset.format import open_dataset
        from cfkit.sim.synthetic import SYNTHETIC_DESCRIPTION, SyntheticConfig, render_synthetic

        side = open_dataset(next(iter(datasets.values()))).image_size[0]
        options = {k: tuple(v) if isinstance(v, list) else v for k, v in sweep.synthetic.items()}
        config = SyntheticConfig(size=side, workers=min(2, default_jobs()), **options)
        write_generated(path, render_synthetic(config), "T_l", SYNTHETIC_DESCRIPTION, config.seed, force=True)
    return path


def _specs(out: Path, datasets: dict[str | None, Path], threads: int, trials: list[Trial],
           mlflow: str | None, synthetic: Path | None = None) -> list[TrialSpec]:
    def options(row) -> dict:
        if row.strategy == "ednn" and not row.options.get("synthetic") and synthetic is not None:
            return {**row.options, "synthetic": str(synthetic)}
        return dict(row.options)

    return [TrialSpec(t.id, t.row.name, t.row.base, t.held_out, t.seed, options(t.row), str(datasets[t.held_out]),
                      str(out / TRIALS_DIR / t.id), threads, mlflow, out.resolve().name) for t in trials]


def default_jobs() -> int:
    """One trial per core on a CPU (at 96x96 two one-thread runs train 1.8x faster than one two-thread run on 2
    cores); one at a time on a GPU, which one run of this network already fills."""
    import torch

    return 1 if torch.cuda.is_available() else len(os.sched_getaffinity(0))


def run_sweep(sweep: Sweep, out: str | Path, backend: str = "local", jobs: int | None = None,
              address: str | None = None, on_progress: Callable[[SweepProgress], None] | None = None,
              mlflow: str | None = None) -> SweepResult:
    """Run every trial of `sweep` not yet done into `out` (see the module docstring).

    Args:
        sweep: the grid (`load_sweep`).
        out: the sweep directory; created, or continued if it holds this sweep.
        backend: `local` or `ray`.
        jobs: trials at a time (local; default one per core) or CPUs per trial on Ray (default 1).
        address: Ray: a cluster's address (`auto`: the one this machine is in); None: a local Ray.
        on_progress: called as trials start and end.
        mlflow: the MLflow store each trial also logs to (an experiment named after `out`, tagged with the row,
            seed and trial; `cfkit.learn.tracking.resolve_mlflow` gives the command's default); None: TensorBoard
            only (every trial's `RUN/tb/`).

    Raises:
        ConfigError: an unknown backend, `jobs` below 1, `out` holding another sweep, Ray not installed.
        Interrupted: Ctrl-C; every finished trial is in results.csv and rerunning continues the sweep.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"unknown backend {backend!r}; choose from {', '.join(BACKENDS)}")
    if jobs is not None and jobs < 1:
        raise ConfigError(f"--jobs must be at least 1, got {jobs}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _claim(out, sweep)
    datasets = prepare_datasets(sweep, out)
    synthetic = prepare_synthetic(sweep, out, datasets)
    if mlflow is not None:
        from cfkit.learn.tracking import prepare_experiment

        prepare_experiment(mlflow, out.resolve().name)  # the trials' processes then only add runs to it
    trials = sweep.trials()
    previous = {r["trial"]: r for r in read_results(out)}
    finished = {t: r for t, r in previous.items() if r.get("status") == "done"}
    todo = [t for t in trials if t.id not in finished]
    progress = SweepProgress(total=len(trials), skipped=len(trials) - len(todo))
    rows = dict(finished)
    order = [t.id for t in trials]

    def record(row: dict) -> None:
        rows[row["trial"]] = row
        progress.running -= 1
        progress.done += row["status"] == "done"
        progress.failed += row["status"] == "failed"
        write_results(out, [rows[t] for t in order if t in rows])
        if on_progress is not None:
            on_progress(progress)

    def started(count: int = 1) -> None:
        progress.running += count
        if on_progress is not None:
            on_progress(progress)

    if on_progress is not None:
        on_progress(progress)
    if todo:
        if backend == "ray":
            _run_ray(_specs(out, datasets, 0, todo, mlflow, synthetic), jobs or 1, address, started, record)
        else:
            _run_local(_specs(out, datasets, 0, todo, mlflow, synthetic), jobs or default_jobs(), started, record)
    failures = {t: rows[t]["error"] for t in order if t in rows and rows[t]["status"] == "failed"}
    return SweepResult(out, out / RESULTS_FILE, progress.done, progress.failed, progress.skipped, failures)


def read_sweep(out: Path) -> Sweep | None:
    """The sweep of `OUT/sweep.json` (None without one): which trials it should have, its rows' order.

    Raises:
        InputError: the file is unreadable or holds no sweep.
    """
    from cfkit.errors import InputError
    from cfkit.files import read_json

    path = Path(out) / SWEEP_FILE
    if not path.is_file():
        return None
    try:
        return Sweep.from_dict(read_json(path, "sweep file"))
    except ConfigError as exc:
        raise InputError(path, str(exc)) from None


def _claim(out: Path, sweep: Sweep) -> None:
    """Write `OUT/sweep.json`, or check that the one there is this sweep's (a rerun continues it)."""
    path = out / SWEEP_FILE
    wanted = sweep.to_dict()
    if path.is_file():
        held = read_sweep(out)
        if held.to_dict() != json.loads(json.dumps(wanted)):
            raise ConfigError(f"{out} holds another sweep ({SWEEP_FILE} differs): choose another --out, or delete "
                              "it to start afresh")
        return
    text = json.dumps(wanted, indent=2) + "\n"
    write_text_atomic(path, text)


def _start_worker(threads: int, sweep: int) -> None:
    """A pool worker: its share of threads, and a watch on the sweep's process `sweep` (`stop_if_orphaned`; its pid
    from the sweep itself, as a worker started after the sweep died would read init's as its parent's)."""
    import torch

    torch.set_num_threads(threads)
    threading.Thread(target=stop_if_orphaned, args=(sweep,), daemon=True).start()


def stop_if_orphaned(parent: int, every_s: float = 1.0) -> None:
    """Interrupt this process (as Ctrl-C would: its training saves the last finished epoch) once `parent` is gone,
    so that no worker trains on for a sweep that is no longer there (killed, or its terminal closed)."""
    while os.getppid() == parent:
        time.sleep(every_s)
    os.kill(os.getpid(), signal.SIGINT)


def _run_local(specs: list[TrialSpec], jobs: int, started: Callable[[int], None],
               record: Callable[[dict], None]) -> None:
    """`jobs` trials at a time: in this process if 1, else each in a spawned worker with its share of threads."""
    import multiprocessing

    import torch

    if jobs == 1:
        for spec in specs:
            started(1)
            record(run_trial(spec))
        return
    threads = max(1, torch.get_num_threads() // jobs)
    specs = [_with_threads(s, threads) for s in specs]
    # spawn: torch's thread pools do not survive fork. Leaving the block (Ctrl-C) terminates the workers, whose
    # train() saves its last finished epoch on the SIGINT they get too.
    pool = multiprocessing.get_context("spawn").Pool(jobs, initializer=_start_worker, initargs=(threads, os.getpid()))
    with pool:
        started(min(jobs, len(specs)))
        for i, row in enumerate(pool.imap_unordered(run_trial, specs)):
            record(row)
            if i + jobs < len(specs):
                started(1)


def _run_ray(specs: list[TrialSpec], cpus: int, address: str | None, started: Callable[[int], None],
             record: Callable[[dict], None], trial: Callable[[TrialSpec], dict] = run_trial,
             retries: int = WORKER_RETRIES) -> None:
    """Each trial a Ray task of `cpus` CPUs (and one GPU where it trains on cuda). A task whose worker dies
    (killed, out of memory, its node lost) runs again, `retries` times; after that its row says so."""
    try:
        import ray
    except ImportError:
        raise ConfigError("--backend ray needs Ray: pip install 'cfkit[sweep]'") from None
    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, include_dashboard=False, log_to_driver=False)
        else:
            ray.init(num_cpus=max(cpus, len(os.sched_getaffinity(0))), include_dashboard=False,
                     log_to_driver=False)
    try:
        task = ray.remote(trial)
        of = {task.options(num_cpus=cpus, num_gpus=1 if s.options.get("device") == "cuda" else 0,
                           max_retries=retries).remote(_with_threads(s, cpus)): s for s in specs}
        pending = list(of)
        started(len(pending))
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                try:
                    record(ray.get(ready[0]))
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.as_instanceof_cause()
                    if isinstance(cause, Interrupted):
                        raise Interrupted("sweep stopped: run it again to go on") from None
                    record(trial_row(of[ready[0]], f"{type(cause).__name__}: {cause}"))
                except ray.exceptions.RayError as exc:  # its worker died on every try
                    record(trial_row(of[ready[0]], f"its Ray worker died {retries + 1} times "
                                                   f"({type(exc).__name__}); run the sweep again to retry it"))
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise Interrupted("sweep stopped: the finished trials are in results.csv; run it again to go on") \
                from None
    finally:
        if started_here:
            ray.shutdown()


def _with_threads(spec: TrialSpec, threads: int) -> TrialSpec:
    """The spec a worker runs: torch limited to the CPUs the task asked for (a Ray task) or its share (the pool)."""
    return TrialSpec(**{**asdict(spec), "threads": threads})
