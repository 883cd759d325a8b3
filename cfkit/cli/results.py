"""What `cfkit train`, `cfkit eval` and `cfkit export` print, shared by those commands and `cfkit demo`."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from cfkit.text import known, number, plural

if TYPE_CHECKING:
    from cfkit.learn.config import TrainConfig  # imports torch: not at CLI start-up


@contextlib.contextmanager
def training_progress(config: TrainConfig) -> Iterator[Callable[[int, int, dict], None]]:
    """Progress on stderr for one training (epoch, losses, samples/s, ETA); yields `train`'s `on_batch`.

    A bar on a terminal; elsewhere a line every 10 s (see `cfkit.cli.common.progress`).
    """
    from cfkit.cli.common import progress

    strategy, epochs = config.strategy, config.total_epochs
    with progress(figures=True) as bar:
        task = bar.add_task(f"{strategy} epoch 1/{epochs}", total=epochs, figures="")

        def on_batch(b: int, per_epoch: int, figures: dict) -> None:
            bar.update(task, completed=figures["epoch"] - 1 + b / per_epoch,
                       description=f"{strategy} epoch {figures['epoch']}/{epochs}",
                       figures=f"task {number(figures['loss_task'], '.2e')} "
                               f"pretext {number(figures['loss_pretext'], '.3f')} "
                               f"{number(figures['samples_per_s'], '.0f')} samples/s")

        yield on_batch


def trained_line(run: Path) -> str:
    """`wrote RUN; last epoch: ...`: the line `cfkit train` ends with."""
    from cfkit.learn.run import read_metrics

    metrics = read_metrics(run)
    if not metrics:
        return f"wrote {run}"
    last = metrics[-1]
    return (f"wrote {run}; last epoch: task loss {number(last['loss_task'], '.2e')}, "
            f"pretext {number(last['loss_pretext'], '.3f')}, {number(last['samples_per_s'], '.0f')} samples/s")


def print_evaluation(run: Path, split: str, decode: str, result: dict) -> None:
    """What `cfkit eval` prints: a table of the figures, overall and per subset."""
    from rich.console import Console

    from cfkit.cli.common import summary_table

    table = summary_table("frames", "rho_u", "rho_v", "P10", "P20", "P30", "gross", "median\nerror", "LED\nAUC",
                          title=f"{run} on {split} ({decode})")
    rows = [("all", result), *((name, sub) for name, sub in result["subsets"].items() if sub["count"])]
    for name, r in rows:
        table.add_row(f"{name} ({r['count']})", number(r["rho_u"], ".3f"), number(r["rho_v"], ".3f"),
                      number(r["p10"], ".1%"), number(r["p20"], ".1%"), number(r["p30"], ".1%"),
                      number(r["gross_error_rate"], ".1%"), number(r["median_error_px"], ".1f", " px"),
                      number(r["led_auc"], ".3f"))
    reasons = {"rho needs predictions that vary (DUMMY's are constant)": ("rho_u", "rho_v"),
               "the LED AUC needs frames of both LED states": ("led_auc",)}
    missing = [why for why, keys in reasons.items() if any(not known(r[k]) for _, r in rows for k in keys)]
    if missing:  # say why a figure is missing rather than print nan
        table.caption = "-: not defined: " + "; ".join(missing)
    Console().print(table)


def print_detection(run: Path, split: str, result: dict) -> None:
    """What `cfkit eval --decode multi` prints: precision, recall and F1 of every drone found, and their counts."""
    typer.echo(f"{run} on {split} (multi, within {result['threshold_px']:g} px): precision "
               f"{number(result['precision'], '.1%')}, recall {number(result['recall'], '.1%')}, F1 "
               f"{number(result['f1'], '.3f')}; {plural(result['detections'], 'detection')} of "
               f"{plural(result['targets'], 'target')} in view in {plural(result['frames'], 'frame')}: "
               f"{result['true_positives']} found, {result['false_positives']} false, {result['false_negatives']} "
               "missed")


def print_export(result, out: Path) -> None:
    """What `cfkit export` prints of an `ExportResult`: accuracy, blob, memory plan, GAP8 estimate."""
    r = result.report
    acc, plan, gap8 = r["accuracy"], r["memory_plan"], r["gap8_estimate"]

    def pct(value) -> str:
        return number(None if value is None else 100 * value, ".1f", " %")

    rows = [
        ("variant", f"{r['variant']} {r['image_size'][1]}x{r['image_size'][0]}, {r['macs_per_frame'] / 1e6:.1f} M MAC"),
        ("P30 float / int8", f"{pct(acc.get('float', {}).get('p30'))} / {pct(acc.get('int8', {}).get('p30'))} "
                             f"on {acc.get('visible', 0)} visible Q frames"),
        ("argmax agreement", pct(acc.get("argmax_agreement"))),
        ("blob", f"{r['blob']['bytes']} B, CRC-32 {r['blob']['crc32']}"),
        ("GAP8 L2 plan", f"{plan['l2_total_bytes'] / 1024:.0f} of {plan['l2_bytes'] / 1024:.0f} KB "
                         f"({'fits' if plan['fits_l2'] else 'DOES NOT FIT'}); activations "
                         f"{plan['activation_bytes'] / 1024:.1f} KB"),
        ("GAP8 estimate", f"{gap8['fps']:.1f} fps at 175 MHz on 8 cores (paper: {gap8['paper_measured_fps']:g})"),
    ]
    for name, value in rows:
        typer.echo(f"{name:<18} {value}")
    typer.echo(f"wrote {out}")
