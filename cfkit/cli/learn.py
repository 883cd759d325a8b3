"""`cfkit train` and `cfkit eval`."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer

from cfkit.cli import completion
from cfkit.cli.config import config_option
from cfkit.cli.defaults import library_constant, option

if TYPE_CHECKING:
    from cfkit.learn.config import TrainConfig  # imports torch: not at CLI start-up
    from cfkit.learn.tracking import TrackingConfig

TRAIN = "cfkit.learn.config:TrainConfig"
EVALUATE = "cfkit.learn.evaluate:evaluate"
SPLITS_HELP = library_constant("cfkit.dataset.splits:SPLITS_HELP")


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit train data/sim-mini --strategy ledp --labeled-fraction 0.3 --epochs 40 "
                       "--out runs/led-p-30  (then: tensorboard --logdir runs; with the mlflow extra the run is "
                       "also in mlruns/: docs/tracking.md)")(train)
    app.command("eval", epilog="Example: cfkit eval runs/led-p-30 data/sim-mini")(evaluate)


def train(
    config_file: Path = config_option(),  # read by its callback; the run's config.json is the effective config
    dataset: Path = typer.Argument(..., help="Dataset directory (from cfkit split)."),
    strategy: str = option(
        TRAIN, "strategy", "--strategy", autocompletion=completion.strategies,
     help="ledp (LED-P); bas (the paper's BAS: LED-P's batches with lambda 0); "
        "bas-tl (T_l alone); bas-tl-steps (T_l alone, LED-P's batches an epoch); ub; dummy; Table I's "
        "alternatives: aep (AE-P), ednn (EDNN, with --synthetic), frontnet, clip (with --encoder-weights)."),
    lam: float = option(TRAIN, "lam", "--lambda", help="Pretext weight lambda (ledp; default 0.001)."),
    labeled: int = option(TRAIN, "labeled", "--labeled", help="Use N frames of T_l (seeded subsample)."),
    labeled_fraction: float = option(TRAIN, "labeled_fraction", "--labeled-fraction", help="Use this fraction of "
                                     "T_l (0.3: BAS-30, LED-P-30)."),
    subset_seed: int = option(TRAIN, "subset_seed", "--subset-seed", help="Seed of the T_l subsample (default: "
                              "--seed); fix it to vary only the training across replicas."),
    mode: str = option(TRAIN, "mode", "--mode", help="Training mode: cfkit, or reference (the reference code's "
                       "pretext loss, target map, initialisation and padding)."),
    epochs: int = option(TRAIN, "epochs", "--epochs", help="Passes over the training frames (the paper: 200)."),
    batch: int = option(TRAIN, "batch", "--batch", help="Mini-batch size."),
    seed: int = option(TRAIN, "seed", "--seed", help="Seed of subsample, initialisation, batches, augmentation."),
    device: str = option(TRAIN, "device", "--device", help="cpu, cuda or auto."),
    precision: str = option(
        TRAIN, "precision", "--precision", help="auto (bf16 where the CPU or GPU computes it natively: AMX or "
        "AVX512-BF16, about 2x faster; fp32 elsewhere, where bf16 is emulated and 5-7x slower), bf16 or fp32."),
    variant: str = option(TRAIN, "variant", "--variant", help="Model variant: reference or paper."),
    compile_model: bool = option(
        TRAIN, "compile", "--compile", help="torch.compile the training step: 1.2-1.5x faster at 320x320 on a 2-core "
        "CPU, after a one-off compilation of 10-40 s (a few s once cached); needs a C++ compiler (without one: a "
        "warning, then eager)."),
    pretext_epochs: int = option(TRAIN, "pretext_epochs", "--pretext-epochs", help="aep and ednn: epochs of the "
                                 "autoencoder or of the synthetic pre-training, before --epochs of the task "
                                 "(default: --epochs)."),
    bottleneck: int = option(TRAIN, "bottleneck", "--bottleneck", help="aep: bottleneck neurons (the paper: 512, "
                             "1024)."),
    synthetic: Path = option(TRAIN, "synthetic", "--synthetic", help="ednn: the synthetic set T_s (a dataset "
                             "from cfkit sim synthetic, of the dataset's image size)."),
    encoder_weights: Path = option(TRAIN, "encoder_weights", "--encoder-weights", help="clip: a local CLIP "
                                   "weights folder (Hugging Face layout, e.g. openai/clip-vit-base-patch32)."),
    head_width: int = option(TRAIN, "head_width", "--head-width", help="clip: hidden neurons of the head (the "
                             "paper's CLIP-16 and CLIP-512)."),
    nproc: str = option(TRAIN, "nproc", "--nproc", help="Processes that train the run data-parallel "
                        "(torch.distributed: gloo on CPUs, NCCL on GPUs), each on its share of every batch and of the "
                        "cores; auto: one per core or GPU. The FCN's strategies."),
    out: Path = typer.Option(None, "--out", help="Run directory to write (must not exist unless --resume)."),
    resume: bool = option("cfkit.learn.train:train", "resume", "--resume", help="Continue an interrupted run from "
                          "its checkpoint."),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the model's parameters and MACs per frame and "
                                                          "the training set, then stop."),
    mlflow: str = typer.Option(
        None, "--mlflow", help="Also log to this MLflow store: a directory (a SQLite store in it) or a tracking URI "
        "(sqlite:///..., http://...); off: not at all. Default: $MLFLOW_TRACKING_URI, else mlruns/, where the "
        "mlflow extra is installed. TensorBoard files go to RUN/tb/ always."),
) -> None:
    """Train the FCN with one strategy (ledp, bas, ub, ...) or an alternative of Table I into a run directory.

    Train the paper's FCN with one strategy, or one of Table I's alternatives (aep, ednn, frontnet, clip), and
    write a run directory (config.json, metrics.jsonl,
    model.pt, tb/); Ctrl-C leaves a checkpoint that --resume continues. Losses, a figure of the position maps per
    epoch, the eval figures of cfkit eval and the model are logged to TensorBoard and, with the mlflow extra, to
    MLflow."""
    from cfkit.errors import ConfigError
    from cfkit.learn.config import TrainConfig
    from cfkit.learn.tracking import TrackingConfig, resolve_mlflow
    from cfkit.learn.train import describe
    from cfkit.text import plural

    if out is None and not dry_run:
        raise ConfigError("--out RUN is required")
    config = TrainConfig(dataset=str(dataset), out=str(out or "dry-run"), strategy=strategy, lam=lam, labeled=labeled,
                         labeled_fraction=labeled_fraction, subset_seed=subset_seed, mode=mode, epochs=epochs,
                         batch=batch, seed=seed, device=device, precision=precision, variant=variant,
                         compile=compile_model, pretext_epochs=pretext_epochs, bottleneck=bottleneck,
                         synthetic=str(synthetic) if synthetic else None,
                         encoder_weights=str(encoder_weights) if encoder_weights else None, head_width=head_width,
                         nproc=nproc if nproc == "auto" else _count(nproc, "--nproc"))
    tracking = TrackingConfig(mlflow=resolve_mlflow(mlflow))
    if dry_run:
        info = describe(config)
        macs = info["macs_per_frame"]
        typer.echo(f"model {info['variant']}: {info['parameters']:,} parameters, "
                   + (f"{macs / 1e6:.1f} M MACs per {info['image_size'][1]}x{info['image_size'][0]} frame, "
                      if macs is not None else "") + f"output {info['output_size'][1]}x{info['output_size'][0]}")
        typer.echo(f"{strategy}: {info['training_frames']} training frames ({info['labelled_frames']} position-"
                   f"labelled), {plural(info['batches_per_epoch'], 'batch', 'batches')} x "
                   f"{plural(info['epochs'], 'epoch')}, "
                   f"lambda {info['lambda']}, {info['mode']} mode, "
                   f"learning rates {', '.join(f'{lr:g}' for lr in info['learning_rates'])}")
        typer.echo(f"on {info['device']} in {info['precision']}"
                   + (" (auto: bf16 where the hardware computes it natively)" if precision == "auto" else ""))
        return
    train_with_progress(config, resume, tracking)


def train_with_progress(config: TrainConfig, resume: bool = False, tracking: TrackingConfig | None = None) -> Path:
    """`cfkit train` once its options are a config: the run with a progress bar, then its closing line."""
    from cfkit.cli.results import trained_line, training_progress
    from cfkit.learn.distributed import launched_rank
    from cfkit.learn.run import read_tracking
    from cfkit.learn.train import train as run_training

    rank = launched_rank()
    if rank is not None and not rank.main:  # one of torchrun's processes: rank 0 reports
        return run_training(config, resume=resume, tracking=tracking)
    with training_progress(config) as on_batch:
        path = run_training(config, resume=resume, on_batch=on_batch, tracking=tracking)
    typer.echo(trained_line(path))
    logged = read_tracking(path).get("mlflow")
    if tracking is not None and tracking.mlflow is not None and isinstance(logged, dict):
        typer.echo(f"MLflow run {logged.get('run_id')} in {logged.get('tracking_uri')}")
    return path


def evaluate(
    run: Path = typer.Argument(..., help="Run directory (from cfkit train)."),
    dataset: Path = typer.Argument(..., help="Dataset directory."),
    split: str = option(EVALUATE, "split", "--split", help=f"{SPLITS_HELP}."),
    decode: str = option(EVALUATE, "decode", "--decode", help="argmax, barycenter, or multi: every drone in the "
                         "frame, on a multi-drone set (cfkit sim multi): precision and recall within 30 px "
                         "(scaled), written to eval-multi.json."),
) -> None:
    """Compute the paper's metrics on a split: writes eval.json and predictions.npz into the run."""
    from cfkit.cli.results import print_detection, print_evaluation
    from cfkit.learn.evaluate import evaluate as run_eval

    result = run_eval(run, dataset, split, decode)
    if decode == "multi":
        print_detection(run, split, result)
    else:
        print_evaluation(run, split, decode, result)


def _count(text: str, name: str) -> int:
    """An option's whole number, or a one-line error naming it."""
    from cfkit.errors import ConfigError

    try:
        return int(text)
    except ValueError:
        raise ConfigError(f"{name} must be a whole number or auto, got {text!r}") from None
