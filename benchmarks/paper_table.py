"""The paper's main table (Table I) on a cfkit profile, with the paired protocol that can resolve LED-P's effect.

Rows (profile `sim-mini`): DUMMY; BAS-TL-30 (`bas-tl`: T_l alone, an extra baseline the paper does not have);
BAS-30 (`bas`: the paper's BAS, LED-P's batches and steps with lambda = 0); LED-P-30 (lambda = 0.001, the paper's
best for 30 %, fixed before looking at Q); UB. `--with-100` adds BAS-100 and LED-P-100, `--sensitivity` LED-P-30
at the paper's other weights (0.01, 0.005, 0.0005: a sensitivity study, never a pick).

The protocol, as the reference code runs it: one labelled subset for every replica (`--subset-seed`, default 0)
and replica r trains with seed r, so BAS-30 and LED-P-30 of one replica see the same labelled frames, the same
initialisation and the same batches, and differ only in the pretext. For each LED-P row it prints the paired
difference from its BAS row over the replicas (mean, 95 % CI, SD, the one-sided Wilcoxon signed-rank p, the
power of a paired t-test for a 5 and an 8 point effect at the measured SD and the replicas 80 % power needs)
and, for the paper's own layout, the one-sided Mann-Whitney U p. Every row reports P10, P20 and P30 (scaled by
width / 320), the gross-error rate (beyond 30 px scaled), rho_u, rho_v, the median error and the LED AUC, each
with its 95 % CI over the replicas.

Finished runs are reused and a run stopped part way continues from its last finished epoch, so an interrupted
benchmark continues where it stopped. `--mode reference` trains in the reference code's mode (its pretext loss,
target map, initialisation and padding) into a separate folder of the same work directory.

Run: `python benchmarks/paper_table.py --profile sim-mini --replicas 10 [--mode cfkit|reference] [--rows BAS-30,
LED-P-30] [--work runs/paper-table] [--dataset DIR] [--epochs N] [--jobs N] [--compile]`. `--jobs` trains that
many runs at once, each on its share of the cores (default one run per core on a CPU: at 96x96 two one-thread
runs train 1.8x faster than one two-thread run on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch

from cfkit.dataset.build import build_dataset
from cfkit.dataset.recipe import load_recipe
from cfkit.errors import CfkitError, ConfigError, Interrupted
from cfkit.learn.config import TRAINING_MODES, TrainConfig
from cfkit.learn.evaluate import evaluate
from cfkit.learn.metrics import (
    confidence_interval_95,
    mann_whitney_greater,
    paired_comparison,
    relative_improvement,
)
from cfkit.learn.run import is_run, is_trained, read_eval
from cfkit.learn.train import run_stalled, train
from cfkit.record.generate import GenerateConfig, generate

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Row:
    """One row of the table: a strategy, its share of T_l, its pretext weight, epochs and the row it is paired with."""

    name: str
    strategy: str
    labeled_fraction: float | None
    lam: float | None
    epochs: int
    base: str | None = None  # the BAS row an LED-P row is compared with, replica by replica

    @property
    def slug(self) -> str:
        """The run directory's name (without the seed)."""
        return self.name.lower().replace(" ", "-l")


SIM_MINI = ROOT / "datasets" / "sim-mini.yaml"
# Every strategy trains the same number of epochs, each a pass over its own training set (so BAS, LED-P and UB
# take the same steps; BAS-TL takes a seventh of them), shortened from the paper's 200 to 40 to fit the CPU.
PROFILES = {
    "sim-mini": {
        "recipe": SIM_MINI,
        "rows": [
            Row("DUMMY", "dummy", 0.3, None, 1),
            Row("BAS-TL-30", "bas-tl", 0.3, None, 40),
            Row("BAS-30", "bas", 0.3, None, 40),
            Row("LED-P-30", "ledp", 0.3, 0.001, 40, base="BAS-30"),
            Row("UB", "ub", None, None, 40),
        ],
        "rows_100": [
            Row("BAS-100", "bas", None, None, 40),
            Row("LED-P-100", "ledp", None, 0.0005, 40, base="BAS-100"),
        ],
        "sensitivity": [Row(f"LED-P-30 {lam:g}", "ledp", 0.3, lam, 40, base="BAS-30") for lam in (0.01, 0.005, 0.0005)],
    },
    "sim-mini-10": {  # the paper's other low-label row: 10 % of T_l (100 frames)
        "recipe": SIM_MINI,
        "rows": [
            Row("DUMMY", "dummy", 0.1, None, 1),
            Row("BAS-TL-10", "bas-tl", 0.1, None, 40),
            Row("BAS-10", "bas", 0.1, None, 40),
            Row("LED-P-10", "ledp", 0.1, 0.001, 40, base="BAS-10"),
            Row("UB", "ub", None, None, 40),
        ],
        "rows_100": [],
        "sensitivity": [],
    },
}
FIGURES = ("rho_u", "rho_v", "p10", "p20", "p30", "gross_error_rate", "median_error_px", "led_auc")


def make_dataset(recipe_path: Path, work: Path) -> Path:
    """The profile's dataset in `work/dataset`, generated and split first if it is not there yet."""
    recipe = load_recipe(recipe_path)
    recordings, dataset = work / "recordings", work / "dataset"
    if not (dataset / "manifest.json").is_file():
        if not any(recordings.glob("*.mcap")):
            options = dict(recipe.generate)
            for key in ("led_interval_s", "distance_range_m", "environments"):
                if key in options:
                    options[key] = tuple(options[key])
            print(f"generating recordings: {options}", flush=True)
            generate(GenerateConfig(out=recordings, workers=2, **options))
        print(f"splitting with {recipe_path.name}", flush=True)
        build_dataset([recordings], recipe, dataset, force=True)
    return dataset


@dataclass(frozen=True)
class Task:
    """One run: a row, a replica, and how it is trained."""

    row: Row
    replica: int
    subset_seed: int
    mode: str
    dataset: Path
    runs: Path
    compile_step: bool


def run_task(task: Task) -> dict:
    """Train (or continue, or reuse) and evaluate one run; returns its eval.json with `stalled` added."""
    row = task.row
    out = task.runs / f"{row.slug}-s{task.replica}"
    if not is_trained(out):
        config = TrainConfig(dataset=str(task.dataset), out=str(out), strategy=row.strategy, lam=row.lam,
                             labeled_fraction=row.labeled_fraction, subset_seed=task.subset_seed, mode=task.mode,
                             epochs=row.epochs, seed=task.replica, compile=task.compile_step)
        # A run stopped part way (Ctrl-C) continues from its last finished epoch, as `cfkit train --resume` would;
        # a directory made but not begun holds nothing to keep.
        resume = is_run(out)
        if resume:
            print(f"  continuing {row.name} replica {task.replica} from its checkpoint in {out}", flush=True)
        elif out.exists():
            shutil.rmtree(out)
        started = time.perf_counter()
        try:
            train(config, resume=resume)
        except ConfigError as exc:  # begun with other settings, e.g. by an older version of the profile
            raise ConfigError(f"{exc}, or delete {out} to train it afresh") from exc
        print(f"  trained {row.name} replica {task.replica} in {time.perf_counter() - started:.0f} s", flush=True)
    result = read_eval(out) or {}
    if "gross_error_rate" not in result:  # not evaluated yet, or by a version without every figure
        result = evaluate(out, task.dataset)
    result["stalled"] = run_stalled(out)
    return result


def _use_threads(threads: int) -> None:
    torch.set_num_threads(threads)


def default_jobs() -> int:
    """One run per core on a CPU; one at a time on a GPU, which a single run of this network already fills."""
    return 1 if torch.cuda.is_available() else len(os.sched_getaffinity(0))


def run_all(tasks: list[Task], jobs: int) -> dict[tuple[str, int], dict]:
    """Every task, `jobs` at a time, in the order given; returns {(row name, replica): eval figures}."""
    if jobs == 1:
        return {(t.row.name, t.replica): run_task(t) for t in tasks}
    threads = max(1, torch.get_num_threads() // jobs)
    print(f"training {jobs} runs at a time, {threads} thread(s) each", flush=True)
    # spawn: a fresh interpreter per worker, as torch's thread pools do not survive fork. Leaving the block
    # (Ctrl-C, a failed run) terminates the workers, so none goes on to the next queued run.
    with multiprocessing.get_context("spawn").Pool(jobs, initializer=_use_threads, initargs=(threads,)) as pool:
        pending = {(t.row.name, t.replica): pool.apply_async(run_task, (t,)) for t in tasks}
        return {key: result.get() for key, result in pending.items()}


def fmt(values: list[float], percent: bool = True) -> str:
    mean, half = confidence_interval_95(np.array(values))
    scale = 100.0 if percent else 1.0
    return f"{mean * scale:5.1f} +-{half * scale:4.1f}" if np.isfinite(half) else f"{mean * scale:5.1f}"


def interleaved(rows: list[Row], replicas: int) -> list[tuple[Row, int]]:
    """Replica by replica, the paired rows first, so a stopped benchmark has whole pairs to compare."""
    paired = {r.name for r in rows if r.base} | {r.base for r in rows if r.base}
    order = sorted(rows, key=lambda r: r.name not in paired)
    return [(row, replica) for replica in range(replicas) for row in order]


def report(rows: list[Row], results: dict[tuple[str, int], dict], replicas: int) -> dict:
    """Print the table and the comparisons; returns them for results.json."""
    by_row = {row.name: [results[(row.name, r)] for r in range(replicas)] for row in rows}
    p30 = {name: np.array([r["p30"] for r in runs]) for name, runs in by_row.items()}
    columns = ("rho_u [%]", "rho_v [%]", "P10 [%]", "P20 [%]", "P30 [%]", "gross [%]", "P+30 [%]", "D [px]",
               "AUC [%]")
    print(f"{'model':16s} {'lambda':>7s} " + " ".join(f"{c:>12s}" for c in columns) + f" {'stalled':>8s}")
    summary: dict = {"rows": {}, "paired": {}, "mann_whitney_p": {}}
    for row in rows:
        runs = by_row[row.name]
        values = {k: [r[k] for r in runs] for k in FIGURES}
        plus = "-"
        if row.base and row.base in p30 and "UB" in p30:
            # From the means over the replicas; undefined unless UB stands clearly above BAS.
            means = [float(p30[name].mean()) for name in (row.name, row.base, "UB")]
            gain = relative_improvement(*means) if means[2] - means[1] >= 0.02 else float("nan")
            plus = f"{gain * 100:5.1f}" if np.isfinite(gain) else "n/a"
            summary["rows"].setdefault(row.name, {})["p_plus_30"] = gain
        dummy = row.strategy == "dummy"
        cells = ["-" if dummy and k.startswith("rho") else fmt(values[k], percent=k != "median_error_px")
                 for k in ("rho_u", "rho_v", "p10", "p20", "p30", "gross_error_rate")]
        cells += [plus, fmt(values["median_error_px"], percent=False), "-" if dummy else fmt(values["led_auc"])]
        lam = f"{row.lam:g}" if row.strategy == "ledp" else ("0" if row.strategy == "bas" else "-")
        stalled = "-" if dummy else f"{sum(bool(r.get('stalled')) for r in runs)}/{len(runs)}"
        print(f"{row.name:16s} {lam:>7s} " + " ".join(f"{c:>12s}" for c in cells) + f" {stalled:>8s}")
        summary["rows"].setdefault(row.name, {}).update(values, stalled=[r.get("stalled") for r in runs])
    for row in (r for r in rows if r.base in p30):
        name, base = row.name, row.base
        if replicas >= 2:
            c = paired_comparison(p30[name], p30[base])
            summary["paired"][name] = {**asdict(c), "base": base}
            print(f"\n{name} minus {base} (the paper's BAS: LED-P's batches, lambda 0), paired over {c.count} replicas "
                  f"in P30: {c.mean * 100:+.1f} points, 95 % CI [{(c.mean - c.half_width) * 100:+.1f}, "
                  f"{(c.mean + c.half_width) * 100:+.1f}], SD {c.sd * 100:.1f}; one-sided Wilcoxon signed-rank "
                  f"p = {c.wilcoxon_p:.3f} (target < 0.05)")
            print("  per replica: " + ", ".join(f"{d * 100:+.1f}" for d in p30[name] - p30[base]))
            print("  power of a one-sided paired t-test at 5 % with these replicas at this SD: "
                  + ", ".join(f"{e * 100:.0f} points {p:.0%} (80 % needs {c.pairs_for_80[e]} replicas)"
                              for e, p in c.power.items()))
        p = mann_whitney_greater(p30[name], p30[base])
        summary["mann_whitney_p"][name] = p
        print(f"  the paper's unpaired test, one-sided Mann-Whitney U of {name} > {base}: p = {p:.3f}")
    if "BAS-TL-30" in p30 and "BAS-30" in p30:
        gap = p30["BAS-30"] - p30["BAS-TL-30"]
        print(f"\nBAS-30 (LED-P's batches) minus BAS-TL-30 (T_l alone, fewer steps): {gap.mean() * 100:+.1f} points "
              "mean over the replicas")
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="sim-mini", choices=sorted(PROFILES))
    parser.add_argument("--replicas", type=int, default=10, help="training seeds 0..N-1 (default 10)")
    parser.add_argument("--subset-seed", type=int, default=0, help="seed of the one labelled subset (default 0)")
    parser.add_argument("--mode", default="cfkit", choices=sorted(TRAINING_MODES), help="training mode")
    parser.add_argument("--rows", help="only these rows, comma-separated (e.g. BAS-30,LED-P-30)")
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "paper-table")
    parser.add_argument("--dataset", type=Path, help="an existing dataset directory instead of the profile's own")
    parser.add_argument("--with-100", action="store_true", help="also BAS-100 and LED-P-100 (all of T_l)")
    parser.add_argument("--sensitivity", action="store_true", help="also LED-P-30 at lambda 0.01, 0.005, 0.0005")
    parser.add_argument("--epochs", type=int, help="every trained row's epochs instead of the profile's (a smoke run)")
    parser.add_argument("--compile", action="store_true", help="train with torch.compile (the documented figures "
                                                               "were trained eagerly)")
    parser.add_argument("--jobs", type=int, default=default_jobs(),
                        help="runs trained at once, each on its share of the cores (default: one per core on a CPU)")
    args = parser.parse_args()
    if args.jobs < 1 or args.replicas < 1:
        parser.error("--jobs and --replicas must be at least 1")
    started = time.perf_counter()
    profile = PROFILES[args.profile]
    work = args.work / args.profile
    rows = (profile["rows"] + (profile["rows_100"] if args.with_100 else [])
            + (profile["sensitivity"] if args.sensitivity else []))
    if args.rows:
        wanted = [name.strip() for name in args.rows.split(",")]
        unknown = sorted(set(wanted) - {r.name for r in rows})
        if unknown:
            parser.error(f"unknown rows {', '.join(unknown)}; the profile has {', '.join(r.name for r in rows)}")
        rows = [r for r in rows if r.name in wanted]
    if args.epochs:
        rows = [replace(r, epochs=args.epochs) if r.strategy != "dummy" else r for r in rows]
    try:
        dataset = args.dataset or make_dataset(profile["recipe"], work)
        runs = work / ("runs" if args.mode == "cfkit" else f"runs-{args.mode}") / f"subset{args.subset_seed}"
        tasks = [Task(row, replica, args.subset_seed, args.mode, dataset, runs, args.compile)
                 for row, replica in interleaved(rows, args.replicas)]
        results = run_all(tasks, args.jobs)
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C reaches the workers too, whose train() raises Interrupted
        sys.exit(f"interrupted: the finished runs are kept under {work}; run the same command to continue")
    except CfkitError as exc:
        sys.exit(f"paper_table: error: {exc}")
    print(f"\nprofile {args.profile}, {args.mode} mode, {args.replicas} replicas (training seeds "
          f"0-{args.replicas - 1}, labelled subset seed {args.subset_seed}), {args.jobs} run(s) at a time, "
          f"dataset {dataset}")
    summary = report(rows, results, args.replicas)
    elapsed = time.perf_counter() - started
    print(f"whole benchmark: {elapsed / 60:.1f} min")
    (runs / "results.json").write_text(json.dumps({
        "profile": args.profile, "mode": args.mode, "replicas": args.replicas, "subset_seed": args.subset_seed,
        "dataset": str(dataset), "minutes": elapsed / 60, "jobs": args.jobs, **summary}, indent=2))


if __name__ == "__main__":
    main()
