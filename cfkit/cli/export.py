"""`cfkit export`: a trained run to the integer network the GAP8 runs."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli.common import prepare_output_dir
from cfkit.cli.defaults import option

EXPORT = "cfkit.deploy.export:ExportConfig"
EPILOG = ("Example: cfkit export runs/led-p-30 --out deploy/led-p-30 --calib data/sim-mini "
          "--qat-epochs 2  (then build firmware_app/gap8 with deploy/led-p-30/model_int8.h)")


def register(app: typer.Typer) -> None:
    """Add `export` to the `cfkit` app."""
    app.command("export", epilog=EPILOG)(export)


def export(
    run: Path = typer.Argument(..., help="Run directory written by `cfkit train`."),
    out: Path = typer.Option(..., "--out", help="Output directory (created; must be empty unless --force)."),
    calib: Path | None = option(EXPORT, "calib", "--calib", help="Dataset directory: T_l and T_u frames calibrate "
                                "the activation ranges, Q gives the float vs int8 accuracy "
                                "(default: the dataset the run's config names)."),
    qat_epochs: int = option(EXPORT, "qat_epochs", "--qat-epochs", help="Epochs of quantization-aware fine-tuning "
                             "(distillation from the float model)."),
    calib_frames: int = option(EXPORT, "calib_frames", "--calib-frames", help="Calibration frames drawn from T_l "
                               "and T_u."),
    band_rows: int = option(EXPORT, "band_rows", "--band-rows", help="Row-band height of the C core (memory vs "
                            "barriers)."),
    seed: int = option(EXPORT, "seed", "--seed", help="Random seed of the calibration draw and the fine-tuning."),
    force: bool = typer.Option(False, "--force", help="Empty an existing output directory first."),
) -> None:
    """Quantize a trained run to int8 and write the GAP8 blob, its C header, ONNX and export.json."""
    from cfkit.cli.results import print_export
    from cfkit.deploy.export import ExportConfig, export_run, open_inputs

    cfg = ExportConfig(run_dir=run, out_dir=out, calib=calib, qat_epochs=qat_epochs, calib_frames=calib_frames,
                       band_rows=band_rows, seed=seed)
    inputs = open_inputs(cfg)  # bad input fails before the output directory is touched
    prepare_output_dir(out, force)
    result = export_run(cfg, inputs)
    print_export(result, out)
