"""`cfkit export`: a trained run to the integer network the GAP8 runs."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli.common import prepare_output_dir

EPILOG = ("Example: cfkit export runs/train/led-p-30 --out deploy/led-p-30 --calib datasets/sim-mini "
          "--qat-epochs 2  (then build firmware_app/gap8 with deploy/led-p-30/model_int8.h)")


def register(app: typer.Typer) -> None:
    """Add `export` to the `cfkit` app."""
    app.command("export", epilog=EPILOG)(export)


def export(
    run: Path = typer.Argument(..., help="Run directory written by `cfkit train`."),
    out: Path = typer.Option(..., "--out", help="Output directory (created; must be empty unless --force)."),
    calib: Path | None = typer.Option(None, "--calib", help="Dataset directory: T_l and T_u frames calibrate "
                                      "the activation ranges, Q gives the float vs int8 accuracy "
                                      "(default: the dataset the run's config names)."),
    qat_epochs: int = typer.Option(0, "--qat-epochs", help="Epochs of quantization-aware fine-tuning "
                                   "(distillation from the float model)."),
    calib_frames: int = typer.Option(256, "--calib-frames", help="Calibration frames drawn from T_l and T_u."),
    band_rows: int = typer.Option(1, "--band-rows", help="Row-band height of the C core (memory vs barriers)."),
    seed: int = typer.Option(0, "--seed", help="Random seed of the calibration draw and the fine-tuning."),
    force: bool = typer.Option(False, "--force", help="Empty an existing output directory first."),
) -> None:
    """Quantize a trained run to int8 and write the GAP8 blob, its C header, ONNX and export.json."""
    from cfkit.deploy.export import ExportConfig, export_run, open_inputs

    cfg = ExportConfig(run_dir=run, out_dir=out, calib=calib, qat_epochs=qat_epochs, calib_frames=calib_frames,
                       band_rows=band_rows, seed=seed)
    inputs = open_inputs(cfg)  # bad input fails before the output directory is touched
    prepare_output_dir(out, force)
    result = export_run(cfg, inputs)
    print_export(result, out)


def print_export(result, out: Path) -> None:
    """What `cfkit export` prints of an `ExportResult`: accuracy, blob, memory plan, GAP8 estimate."""
    r = result.report
    acc, plan, gap8 = r["accuracy"], r["memory_plan"], r["gap8_estimate"]

    def pct(value) -> str:
        return "n/a" if value is None else f"{100 * value:.1f} %"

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
