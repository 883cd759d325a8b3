"""The paper's main table (Table I) on a cfkit profile: DUMMY, BAS-30, LED-P-30, UB (and BAS-100, LED-P-100).

For each of `--seeds` replicas it trains every strategy on the profile's dataset (generated and split first
if the work directory does not hold them yet), evaluates it on the test set Q, and prints the paper's
layout: rho_u, rho_v, P30, P+30 (LED-P relative to BAS = 0 % and UB = 100 %, from the mean P30s), median
error D and the LED AUC, each with its 95 % confidence interval over the replicas, and the one-sided
Mann-Whitney U p-value of "LED-P-30 beats BAS-30" in P30. Finished runs are reused and a run stopped part way
continues from its last finished epoch, so an interrupted benchmark continues.

Run: `python benchmarks/paper_table.py --profile sim-mini --seeds 5 [--work runs/paper-table] [--with-100]
[--compile] [--jobs N]` (`--compile` trains through `torch.compile`; runs already in the work directory are reused
as they are). `--jobs` trains that many runs at once, each on its share of the CPU's cores (by default one run per
core on a CPU): at 96x96 this network trains 1.8x faster as two one-thread runs than as one two-thread run on a
2-core machine, since one thread keeps the activations channels-last and PyTorch's small convolutions and batch
norms scale poorly across threads. A run's figures depend on the thread count only through floating-point
rounding, which can still tip a run onto or off the early loss plateau.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cfkit.dataset.build import build_dataset
from cfkit.dataset.recipe import load_recipe
from cfkit.errors import CfkitError, ConfigError, Interrupted
from cfkit.learn.evaluate import evaluate
from cfkit.learn.metrics import confidence_interval_95, mann_whitney_greater, relative_improvement
from cfkit.learn.run import CONFIG_FILE
from cfkit.learn.train import TrainConfig, run_stalled, train
from cfkit.sim.generate import GenerateConfig, generate

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Row:
    """One row of the table: a strategy, its share of T_l, its pretext weight and epochs."""

    name: str
    strategy: str
    labeled_fraction: float | None
    lam: float | None
    epochs: int

    @property
    def base(self) -> str:
        """The BAS row with the same labels (LED-P-30 and its variants against BAS-30, ...)."""
        return "BAS-" + ("100" if self.labeled_fraction is None else f"{round(self.labeled_fraction * 100)}")

    @property
    def slug(self) -> str:
        """The run directory's name (without the seed)."""
        return self.name.lower().replace(" ", "-l")


# Profiles: which recipe makes the data and how long each strategy trains. Each strategy's epochs are
# passes over its own training set, as in the paper (so LED-P and UB, whose sets hold T_u, cost about ten times
# more per epoch than BAS-30). `sim-mini` is the paper's protocol, every strategy the same number of epochs,
# shortened from 200 to 40 to fit an hour on the CPU. `sim-mini-bas200` gives BAS-30 the paper's full 200
# epochs (about the compute of 20 LED-P epochs): the comparison at equal compute rather than equal epochs.
# Every profile has a control row (LEDP0-30, LEDP0-10): LED-P's batches (T_l and T_u) and steps with the pretext
# weight at 0, which tells the pretext's effect apart from that of LED-P's longer epochs.
SIM_MINI = ROOT / "datasets" / "sim-mini.yaml"
PROFILES = {
    "sim-mini": {
        "recipe": SIM_MINI,
        "rows": [
            Row("DUMMY", "dummy", 0.3, None, 1),
            Row("BAS-30", "bas", 0.3, None, 40),
            Row("LED-P-30", "ledp", 0.3, 0.001, 40),
            Row("LED-P-30 .0005", "ledp", 0.3, 0.0005, 40),  # the paper's second-best weight for LED-P-30
            Row("LEDP0-30", "ledp", 0.3, 0.0, 40),
            Row("UB", "ub", None, None, 40),
        ],
        "rows_100": [
            Row("BAS-100", "bas", None, None, 40),
            Row("LED-P-100", "ledp", None, 0.0005, 40),
        ],
    },
    "sim-mini-10": {  # the paper's other low-label row: 10 % of T_l (100 frames), same protocol as sim-mini
        "recipe": SIM_MINI,
        "rows": [
            Row("DUMMY", "dummy", 0.1, None, 1),
            Row("BAS-10", "bas", 0.1, None, 40),
            Row("LED-P-10", "ledp", 0.1, 0.001, 40),
            Row("LEDP0-10", "ledp", 0.1, 0.0, 40),
            Row("UB", "ub", None, None, 40),
        ],
        "rows_100": [],
    },
    "sim-mini-bas200": {
        "recipe": SIM_MINI,
        "rows": [
            Row("DUMMY", "dummy", 0.3, None, 1),
            Row("BAS-30", "bas", 0.3, None, 200),
            Row("LED-P-30", "ledp", 0.3, 0.001, 20),
            Row("LEDP0-30", "ledp", 0.3, 0.0, 20),
            Row("UB", "ub", None, None, 20),
        ],
        "rows_100": [],
    },
}
FIGURES = ("rho_u", "rho_v", "p30", "median_error_px", "led_auc")


def make_dataset(recipe_path: Path, work: Path) -> Path:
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


def run_row(row: Row, seed: int, dataset: Path, work: Path, compile_step: bool = False) -> dict:
    out = work / "runs" / f"{row.slug}-s{seed}"
    if not ((out / "model.pt").is_file() or (out / "dummy.json").is_file()):
        config = TrainConfig(dataset=str(dataset), out=str(out), strategy=row.strategy, lam=row.lam,
                             labeled_fraction=row.labeled_fraction, epochs=row.epochs, seed=seed,
                             compile=compile_step)
        # A run stopped part way (Ctrl-C) continues from its last finished epoch, as `cfkit train --resume` would;
        # a directory made but not begun holds nothing to keep.
        resume = (out / CONFIG_FILE).is_file()
        if resume:
            print(f"  continuing {row.name} seed {seed} from its checkpoint in {out}", flush=True)
        elif out.exists():
            shutil.rmtree(out)
        started = time.perf_counter()
        try:
            train(config, resume=resume)
        except ConfigError as exc:  # the run was begun with other settings, e.g. by an older version of the profile
            raise ConfigError(f"{exc}, or delete {out} to train it afresh") from exc
        print(f"  trained {row.name} seed {seed} in {time.perf_counter() - started:.0f} s", flush=True)
    if not (out / "eval.json").is_file():
        evaluate(out, dataset)
    result = json.loads((out / "eval.json").read_text())
    result["stalled"] = run_stalled(out)
    return result


def _use_threads(threads: int) -> None:
    torch.set_num_threads(threads)


def default_jobs() -> int:
    """One run per core on a CPU; one at a time on a GPU, which a single run of this network already fills."""
    return 1 if torch.cuda.is_available() else len(os.sched_getaffinity(0))


def run_all(rows: list[Row], seeds: int, dataset: Path, work: Path, jobs: int, compile_step: bool) -> dict:
    """Every row of every seed, `jobs` runs at a time; returns {row name: [result per seed]}."""
    tasks = [(row, seed) for seed in range(seeds) for row in rows]
    if jobs == 1:
        results = {(row.name, seed): run_row(row, seed, dataset, work, compile_step) for row, seed in tasks}
    else:
        threads = max(1, torch.get_num_threads() // jobs)
        print(f"training {jobs} runs at a time, {threads} thread(s) each", flush=True)
        # spawn: a fresh interpreter per worker, as torch's thread pools do not survive fork. Leaving the block
        # (Ctrl-C, a failed run) terminates the workers, so none goes on to the next queued run.
        with multiprocessing.get_context("spawn").Pool(jobs, initializer=_use_threads, initargs=(threads,)) as pool:
            pending = {(row.name, seed): pool.apply_async(run_row, (row, seed, dataset, work, compile_step))
                       for row, seed in tasks}
            results = {key: result.get() for key, result in pending.items()}
    return {row.name: [results[(row.name, seed)] for seed in range(seeds)] for row in rows}


def fmt(values: list[float], percent: bool = True) -> str:
    mean, half = confidence_interval_95(np.array(values))
    scale = 100.0 if percent else 1.0
    return f"{mean * scale:6.1f} +-{half * scale:4.1f}" if np.isfinite(half) else f"{mean * scale:6.1f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--profile", default="sim-mini", choices=sorted(PROFILES))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--work", type=Path, default=ROOT / "runs" / "paper-table")
    parser.add_argument("--with-100", action="store_true", help="also BAS-100 and LED-P-100 (all of T_l)")
    parser.add_argument("--compile", action="store_true", help="train with torch.compile (about 1.27x at 96x96; the "
                                                               "documented figures were trained eagerly)")
    parser.add_argument("--jobs", type=int, default=default_jobs(),
                        help="runs trained at once, each on its share of the cores (default: one per core on a CPU)")
    args = parser.parse_args()
    if args.jobs < 1:
        parser.error("--jobs must be at least 1")
    started = time.perf_counter()
    profile = PROFILES[args.profile]
    work = args.work / args.profile
    dataset = make_dataset(profile["recipe"], work)
    rows = profile["rows"] + (profile["rows_100"] if args.with_100 else [])
    try:
        results = run_all(rows, args.seeds, dataset, work, args.jobs, args.compile)
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C reaches the workers too, whose train() raises Interrupted
        sys.exit(f"interrupted: the finished runs are kept in {work / 'runs'}; run the same command to continue")
    except CfkitError as exc:
        sys.exit(f"paper_table: error: {exc}")
    p30 = {name: [r["p30"] for r in runs] for name, runs in results.items()}
    print(f"\nprofile {args.profile}, {args.seeds} replicas, {args.jobs} run(s) at a time, dataset {dataset}")
    print(f"{'model':15s} {'lambda':>7s} {'rho_u [%]':>13s} {'rho_v [%]':>13s} {'P30 [%]':>13s} {'P+30 [%]':>13s} "
          f"{'D [px]':>13s} {'AUC [%]':>13s} {'stalled':>8s}")
    summary = {}
    for row in rows:
        runs = results[row.name]
        plus = ""
        if row.strategy == "ledp":
            base = row.base
            if base in p30 and "UB" in p30:
                # From the means over the replicas: per replica, the span UB - BAS can be near zero and the
                # ratio meaningless.
                means = [float(np.mean(p30[name])) for name in (row.name, base, "UB")]
                # Undefined unless UB stands clearly above BAS (in the paper, about 94 % against 68 %).
                gain = relative_improvement(*means) if means[2] - means[1] >= 0.02 else float("nan")
                plus = f"{gain * 100:6.1f}" if np.isfinite(gain) else "n/a"
                summary[row.name + " P+30"] = gain
        values = {k: [r[k] for r in runs] for k in FIGURES}
        correlation = ("-", "-") if row.strategy == "dummy" else (fmt(values["rho_u"]), fmt(values["rho_v"]))
        lam = f"{row.lam:g}" if row.strategy == "ledp" else "-"
        # Runs whose task loss had hardly fallen by the first learning-rate drop (cfkit.learn.train.stalled).
        stalled_runs = "-" if row.strategy == "dummy" else f"{sum(bool(r.get('stalled')) for r in runs)}/{len(runs)}"
        print(f"{row.name:15s} {lam:>7s} {correlation[0]:>13s} {correlation[1]:>13s} {fmt(values['p30']):>13s} "
              f"{plus:>13s} "
              f"{fmt(values['median_error_px'], percent=False):>13s} "
              f"{'-' if row.strategy == 'dummy' else fmt(values['led_auc']):>13s} {stalled_runs:>8s}")
        summary[row.name] = {**values, "stalled": [r.get("stalled") for r in runs]}
    p_values = {}
    for row in (r for r in rows if r.strategy == "ledp" and r.lam):
        base = row.base
        if base in p30:
            p_values[row.name] = mann_whitney_greater(np.array(p30[row.name]), np.array(p30[base]))
            print(f"\none-sided Mann-Whitney U, {row.name} > {base} in P30: p = {p_values[row.name]:.3f} (target < "
                  f"0.05); P+30 {summary[row.name + ' P+30'] * 100:.1f} % (target >= 30 %, the paper's LED-P-30: "
                  "30.9 %; NaN: UB not above BAS)")
    elapsed = time.perf_counter() - started
    print(f"whole benchmark: {elapsed / 60:.1f} min (target < 60 min on this machine)")
    (work / "results.json").write_text(json.dumps({"profile": args.profile, "seeds": args.seeds, "rows": summary,
                                                   "mann_whitney_p": p_values, "minutes": elapsed / 60,
                                                   "jobs": args.jobs}, indent=2))


if __name__ == "__main__":
    main()
