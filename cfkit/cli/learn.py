"""`cfkit train` and `cfkit eval`."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import typer

if TYPE_CHECKING:
    from cfkit.learn.config import TrainConfig  # imports torch: not at CLI start-up


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit train data/sim-mini --strategy ledp --labeled-fraction 0.3 --epochs 40 "
                       "--out runs/ledp-30")(train)
    app.command("eval", epilog="Example: cfkit eval runs/ledp-30 data/sim-mini")(evaluate)


def train(
    dataset: Path = typer.Argument(..., help="Dataset directory (from cfkit split)."),
    strategy: str = typer.Option(
        "ledp", "--strategy", help="ledp (LED-P); bas (the paper's BAS: LED-P's batches with lambda 0); bas-tl (T_l "
                                   "alone); bas-tl-steps (T_l alone, LED-P's batches an epoch); ub; dummy."),
    lam: float = typer.Option(None, "--lambda", help="Pretext weight lambda (ledp; default 0.001)."),
    labeled: int = typer.Option(None, "--labeled", help="Use N frames of T_l (seeded subsample)."),
    labeled_fraction: float = typer.Option(None, "--labeled-fraction", help="Use this fraction of T_l (0.3: BAS-30, "
                                                                            "LED-P-30)."),
    subset_seed: int = typer.Option(None, "--subset-seed", help="Seed of the T_l subsample (default: --seed); fix "
                                                                "it to vary only the training across replicas."),
    mode: str = typer.Option("cfkit", "--mode", help="Training mode: cfkit, or reference (the reference code's "
                                                     "pretext loss, target map, initialisation and padding)."),
    epochs: int = typer.Option(200, "--epochs", help="Passes over the training frames (the paper: 200)."),
    batch: int = typer.Option(64, "--batch", help="Mini-batch size."),
    seed: int = typer.Option(0, "--seed", help="Seed of subsample, initialisation, batches, augmentation."),
    device: str = typer.Option("auto", "--device", help="cpu, cuda or auto."),
    precision: str = typer.Option(
        "auto", "--precision", help="auto (bf16 where the CPU or GPU computes it natively: AMX or AVX512-BF16, "
                                    "about 2x faster; fp32 elsewhere, where bf16 is emulated and 5-7x slower), bf16 "
                                    "or fp32."),
    variant: str = typer.Option("reference", "--variant", help="Model variant: reference or paper."),
    compile_model: bool = typer.Option(
        False, "--compile", help="torch.compile the training step: 1.2-1.5x faster at 320x320 on a 2-core CPU, after a "
                                 "one-off compilation of 10-40 s (a few s once cached); needs a C++ compiler (without "
                                 "one: a warning, then eager)."),
    out: Path = typer.Option(None, "--out", help="Run directory to write (must not exist unless --resume)."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run from its checkpoint."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the model's parameters and MACs per frame and "
                                                          "the training set, then stop."),
) -> None:
    """Train the FCN with one strategy (ledp, bas, bas-tl, bas-tl-steps, ub, dummy) into a run directory.

    Train the paper's FCN with one strategy and write a run directory (config.json, metrics.jsonl,
    model.pt); Ctrl-C leaves a checkpoint that --resume continues."""
    from cfkit.errors import ConfigError
    from cfkit.learn.config import TrainConfig
    from cfkit.learn.train import describe

    if out is None and not dry_run:
        raise ConfigError("--out RUN is required")
    config = TrainConfig(dataset=str(dataset), out=str(out or "dry-run"), strategy=strategy, lam=lam, labeled=labeled,
                         labeled_fraction=labeled_fraction, subset_seed=subset_seed, mode=mode, epochs=epochs,
                         batch=batch, seed=seed, device=device, precision=precision, variant=variant,
                         compile=compile_model)
    if dry_run:
        info = describe(config)
        typer.echo(f"model {info['variant']}: {info['parameters']:,} parameters, "
                   f"{info['macs_per_frame'] / 1e6:.1f} M MACs per {info['image_size'][1]}x{info['image_size'][0]} "
                   f"frame, output {info['output_size'][1]}x{info['output_size'][0]}")
        typer.echo(f"{strategy}: {info['training_frames']} training frames ({info['labelled_frames']} position-"
                   f"labelled), {info['batches_per_epoch']} batches x {info['epochs']} epochs, "
                   f"lambda {info['lambda']}, {info['mode']} mode, "
                   f"learning rates {', '.join(f'{lr:g}' for lr in info['learning_rates'])}")
        typer.echo(f"on {info['device']} in {info['precision']}"
                   + (" (auto: bf16 where the hardware computes it natively)" if precision == "auto" else ""))
        return
    train_with_progress(config, resume)


def train_with_progress(config: TrainConfig, resume: bool = False) -> Path:
    """`cfkit train` once its options are a config: the run with a progress bar, then its closing line."""
    from cfkit.learn.train import train as run_training

    with training_progress(config) as on_batch:
        path = run_training(config, resume=resume, on_batch=on_batch)
    typer.echo(trained_line(path))
    return path


@contextlib.contextmanager
def training_progress(config: TrainConfig) -> Iterator[Callable[[int, int, dict], None]]:
    """A progress bar on stderr for one training (epoch, losses, samples/s); yields `train`'s `on_batch`."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    strategy, epochs = config.strategy, config.epochs
    console = Console(stderr=True)
    with Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[figures]}"),
                  TimeRemainingColumn(), console=console, transient=True) as bar:
        task = bar.add_task(f"{strategy} epoch 1/{epochs}", total=epochs, figures="")

        def on_batch(b: int, per_epoch: int, figures: dict) -> None:
            bar.update(task, completed=figures["epoch"] - 1 + b / per_epoch,
                       description=f"{strategy} epoch {figures['epoch']}/{epochs}",
                       figures=f"task {figures['loss_task']:.2e} pretext {figures['loss_pretext']:.3f} "
                               f"{figures['samples_per_s']:.0f} samples/s")

        yield on_batch


def trained_line(run: Path) -> str:
    """`wrote RUN; last epoch: ...`: the line `cfkit train` ends with."""
    from cfkit.learn.run import read_metrics

    metrics = read_metrics(run)
    last = metrics[-1] if metrics else None
    summary = f"; last epoch: task loss {last['loss_task']:.2e}, pretext {last['loss_pretext']:.3f}, " \
              f"{last['samples_per_s']:.0f} samples/s" if last else ""
    return f"wrote {run}{summary}"


def evaluate(
    run: Path = typer.Argument(..., help="Run directory (from cfkit train)."),
    dataset: Path = typer.Argument(..., help="Dataset directory."),
    split: str = typer.Option("test", "--split", help="test (Q), T_l or T_u."),
    decode: str = typer.Option("argmax", "--decode", help="argmax or barycenter."),
) -> None:
    """Compute the paper's metrics on a split: writes eval.json and predictions.npz into the run."""
    from cfkit.learn.evaluate import evaluate as run_eval

    print_evaluation(run, split, decode, run_eval(run, dataset, split, decode))


def print_evaluation(run: Path, split: str, decode: str, result: dict) -> None:
    """What `cfkit eval` prints: a table of the figures, overall and per subset."""
    from rich.console import Console
    from rich.table import Table

    table = Table("frames", "rho_u", "rho_v", "P10", "P20", "P30", "gross", "median error", "LED AUC",
                  title=f"{run} on {split} ({decode})")

    def row(name: str, r: dict) -> None:
        table.add_row(f"{name} ({r['count']})", f"{r['rho_u']:.3f}", f"{r['rho_v']:.3f}", f"{r['p10']:.1%}",
                      f"{r['p20']:.1%}", f"{r['p30']:.1%}", f"{r['gross_error_rate']:.1%}",
                      f"{r['median_error_px']:.1f} px", f"{r['led_auc']:.3f}")

    row("all", result)
    for name, sub in result["subsets"].items():
        if sub["count"]:
            row(name, sub)
    Console().print(table)
