"""The int8 network against the float one, and the C inference core's speed and memory.

Exports a trained run like `cfkit export` (into a temporary directory) and prints: float vs int8 P30,
median error and LED AUC on the dataset's test split Q (the target: P30 drops by at most 1 point), the host
C core's frames/s (built with -O2, one core, bit-identical to the numpy reference, which is checked on the
frames it times), its peak memory at the chosen band height, and the GAP8 frame-rate estimate at 175 MHz on
8 cores next to the paper's measured 21 fps.
Run: `python benchmarks/int8.py RUN DATASET [--qat-epochs 0] [--frames 64] [--band-rows 1]`
(e.g. RUN = a `cfkit train` run directory, DATASET = datasets/sim-mini).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from cfkit.deploy import ccore
from cfkit.deploy.blob import write_blob
from cfkit.deploy.dataset import SPLIT_TEST
from cfkit.deploy.export import ExportConfig, export_run, open_inputs
from cfkit.deploy.intmodel import run_integer


def _pct(value: float | None) -> str:
    return "   n/a" if value is None else f"{100 * value:5.1f}%"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="trained run directory")
    parser.add_argument("dataset", type=Path, help="dataset directory (calibration: T_l, T_u; accuracy: Q)")
    parser.add_argument("--qat-epochs", type=int, default=0)
    parser.add_argument("--frames", type=int, default=64, help="Q frames the C core is timed on")
    parser.add_argument("--band-rows", type=int, default=1)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        cfg = ExportConfig(run_dir=args.run, out_dir=Path(tmp), calib=args.dataset, qat_epochs=args.qat_epochs,
                           band_rows=args.band_rows)
        inputs = open_inputs(cfg)
        start = time.perf_counter()
        result = export_run(cfg, inputs)
        export_s = time.perf_counter() - start
        library = ccore.build("gap8", Path(tmp) / "build", sanitize=False)
        blob = write_blob(result.integer_model)
        core = ccore.NetCore(library, blob, args.band_rows)
        dataset = inputs.dataset
        test = dataset.indices(SPLIT_TEST)[:args.frames]
        frames = np.asarray(dataset.images[test]) if len(test) else np.asarray(dataset.images[:args.frames])
        core.infer(frames[0])  # warm-up
        start = time.perf_counter()
        maps = core.infer_batch(frames)
        c_fps = len(frames) / (time.perf_counter() - start)
        start = time.perf_counter()
        reference = run_integer(result.integer_model, frames)
        numpy_fps = len(frames) / (time.perf_counter() - start)
        memory = core.memory()

    r = result.report
    acc, plan, gap8 = r["accuracy"], r["memory_plan"], r["gap8_estimate"]
    size = f"{r['image_size'][1]}x{r['image_size'][0]}"
    print(f"run {args.run} ({r['variant']}, {size}, {r['macs_per_frame'] / 1e6:.1f} M MAC/frame), "
          f"export {export_s:.1f} s")
    if acc.get("frames"):
        print(f"{'accuracy on Q':24s} {'float':>8s} {'int8':>8s}   ({acc['visible']} visible of {acc['frames']})")
        for key, label in (("p30", "P30"), ("led_auc", "LED AUC")):
            print(f"{label:24s} {_pct(acc['float'][key]):>8s} {_pct(acc['int8'][key]):>8s}")
        print(f"{'median error':24s} {acc['float']['median_error_px']:7.1f}px {acc['int8']['median_error_px']:7.1f}px")
        print(f"P30 drop {acc['p30_drop_points']:.2f} points (target <= 1): "
              f"{'met' if acc['meets_target'] else 'NOT met'}; argmax agreement {_pct(acc['argmax_agreement'])}")
    else:
        print("no test frames (split Q) in the dataset: accuracy not measured")
    print(f"host C core: {c_fps:.1f} frames/s on one core (-O2), numpy reference {numpy_fps:.1f} frames/s; "
          f"bit-identical on {len(frames)} frames: {bool(np.array_equal(maps, reference))}")
    print(f"peak memory (band {args.band_rows}): {memory['total']} B = blob {memory['blob']} + input {memory['input']} "
          f"+ activations {memory['arena']} + outputs {memory['output']} + state {memory['state']} (host structs)")
    print(f"GAP8 L2 plan: {plan['l2_total_bytes']} of {plan['l2_bytes']} B "
          f"({'fits' if plan['fits_l2'] else 'does NOT fit'})")
    print(f"GAP8 estimate: {gap8['fps']:.1f} fps at 175 MHz on 8 cores ({gap8['macs_per_cycle']:.1f} MAC/cycle), "
          f"portable C core {gap8['portable_core_fps']:.1f} fps; paper measured {gap8['paper_measured_fps']:g} fps")


if __name__ == "__main__":
    main()
