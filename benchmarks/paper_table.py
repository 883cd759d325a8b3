"""The paper's main table (Table I) on a cfkit profile: a thin call of `cfkit sweep` and `cfkit report`.

Profiles are the grids in `experiments/`: `sim-mini` is `table1-sim-mini.yaml` (DUMMY; BAS-TL-30, `bas-tl`: T_l
alone, an extra baseline the paper does not have; BAS-30, `bas`: the paper's BAS, LED-P's batches and steps with
lambda = 0; LED-P-30, lambda = 0.001, the paper's best for 30 %, fixed before looking at Q; UB), `sim-mini-10` the
same at 10 % of T_l. `--with-100` adds BAS-100 and LED-P-100 (lambda 0.0005), `--sensitivity` LED-P-30 at the
paper's other weights (0.01, 0.005, 0.0005: a sensitivity study, never a pick).

The protocol, as the reference code runs it: one labelled subset for every replica (`--subset-seed`, default 0)
and replica r trains with seed r, so BAS-30 and LED-P-30 of one replica see the same labelled frames, the same
initialisation and the same batches, and differ only in the pretext. The report gives each row's figures with
their 95 % CI over the replicas, the paired difference of each LED-P row from its BAS (mean, CI, SD, one-sided
Wilcoxon p, the power for a 5-point effect) and the paper's unpaired Mann-Whitney p; `stalled` counts the runs
of each row still on the early loss plateau at their first learning-rate drop.

Finished runs are reused and a stopped one continues from its checkpoint (the sweep's rules). `--mode reference`
trains in the reference code's mode into a separate sweep directory of the same work directory.

Run: `python benchmarks/paper_table.py --profile sim-mini --replicas 10 [--mode cfkit|reference] [--rows BAS-30,
LED-P-30] [--work runs/paper-table] [--dataset DIR] [--epochs N] [--jobs N] [--compile]`: the same as `cfkit sweep
experiments/table1-sim-mini.yaml --out DIR` with those overrides, then `cfkit report DIR`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

from cfkit.errors import CfkitError, Interrupted
from cfkit.learn.config import TRAINING_MODES
from cfkit.sweep.grid import SweepRow, load_sweep
from cfkit.sweep.report import build_report
from cfkit.sweep.runner import default_jobs, read_results, run_sweep

ROOT = Path(__file__).resolve().parent.parent
PROFILES = {"sim-mini": ("table1-sim-mini.yaml", 0.3), "sim-mini-10": ("table1-sim-mini.yaml", 0.1)}


def rows_of(profile: str, with_100: bool, sensitivity: bool) -> list[SweepRow]:
    """The profile's rows (the grid's, at the profile's labelled share), plus the optional ones."""
    grid, share = PROFILES[profile]
    percent = f"{share * 100:g}"
    rows = []
    for row in load_sweep(ROOT / "experiments" / grid).rows:
        options = dict(row.options)
        if "labeled_fraction" in options:
            options["labeled_fraction"] = share
        rename = {"BAS-TL-30": f"BAS-TL-{percent}", "BAS-30": f"BAS-{percent}", "LED-P-30": f"LED-P-{percent}"}
        rows.append(SweepRow(rename.get(row.name, row.name), options, rename.get(row.base, row.base)))
    common = {k: v for k, v in rows[-1].options.items() if k not in ("strategy", "lam", "labeled_fraction")}
    if with_100:
        rows += [SweepRow("BAS-100", {**common, "strategy": "bas"}),
                 SweepRow("LED-P-100", {**common, "strategy": "ledp", "lam": 0.0005}, "BAS-100")]
    if sensitivity:
        rows += [SweepRow(f"LED-P-{percent} {lam:g}", {**common, "strategy": "ledp", "lam": lam,
                                                       "labeled_fraction": share}, f"BAS-{percent}")
                 for lam in (0.01, 0.005, 0.0005)]
    return rows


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
    parser.add_argument("--sensitivity", action="store_true", help="also LED-P at lambda 0.01, 0.005, 0.0005")
    parser.add_argument("--epochs", type=int, help="every trained row's epochs instead of the profile's (a smoke run)")
    parser.add_argument("--compile", action="store_true", help="train with torch.compile (the documented figures "
                                                               "were trained eagerly)")
    parser.add_argument("--jobs", type=int, default=default_jobs(),
                        help="runs trained at once, each on its share of the cores (default: one per core on a CPU)")
    args = parser.parse_args()
    if args.jobs < 1 or args.replicas < 1:
        parser.error("--jobs and --replicas must be at least 1")
    started = time.perf_counter()
    rows = rows_of(args.profile, args.with_100, args.sensitivity)
    if args.rows:
        wanted = [name.strip() for name in args.rows.split(",")]
        unknown = sorted(set(wanted) - {r.name for r in rows})
        if unknown:
            parser.error(f"unknown rows {', '.join(unknown)}; the profile has {', '.join(r.name for r in rows)}")
        rows = [r for r in rows if r.name in wanted]
        rows = [r if r.base in wanted else dataclasses.replace(r, base=None) for r in rows]
    extra = {"subset_seed": args.subset_seed, "mode": args.mode, **({"compile": True} if args.compile else {})}
    rows = [dataclasses.replace(r, options={**r.options, **extra, **(
        {"epochs": args.epochs} if args.epochs and r.strategy != "dummy" else {})}) for r in rows]
    sweep = load_sweep(ROOT / "experiments" / PROFILES[args.profile][0])
    sweep = dataclasses.replace(sweep, rows=tuple(rows), seeds=tuple(range(args.replicas)),
                                **({"dataset": args.dataset, "recipe": None} if args.dataset else {}))
    work = args.work / args.profile
    out = work / ("sweep" if args.mode == "cfkit" else f"sweep-{args.mode}") / f"subset{args.subset_seed}"
    try:
        result = run_sweep(sweep, out, jobs=args.jobs)
        report = build_report(out, force=True)
    except (KeyboardInterrupt, Interrupted):  # Ctrl-C reaches the workers too, whose train() raises Interrupted
        sys.exit(f"interrupted: the finished runs are kept under {out}; run the same command to continue")
    except CfkitError as exc:
        sys.exit(f"paper_table: error: {exc}")
    print(report.markdown)
    stalled = {}
    for trial in read_results(out):
        if trial["status"] == "done" and trial["strategy"] != "dummy":
            stalled.setdefault(trial["row"], []).append(trial["stalled"] == "True")
    for row, flags in stalled.items():
        print(f"{row}: {sum(flags)}/{len(flags)} runs still on the early loss plateau at their first rate drop")
    print(f"\nprofile {args.profile}, {args.mode} mode, {args.replicas} replicas (training seeds "
          f"0-{args.replicas - 1}, labelled subset seed {args.subset_seed}), {args.jobs} run(s) at a time, "
          f"{result.done} trained now, {result.skipped} reused, {result.failed} failed; the report is in "
          f"{report.files[0].parent}")
    print(f"whole benchmark: {(time.perf_counter() - started) / 60:.1f} min")


if __name__ == "__main__":
    main()
