"""Speed of `cfkit split` at 320x320: frames/s from MCAP recordings to a dataset directory.

Generates simulated recordings once (not timed), then times `build_dataset` (read, decompress, decode,
synchronise, label, check against the ground truth, write). Target: at least 2000 frames/s.
Run: `python benchmarks/split.py [--sequences 8] [--duration 30] [--repeats 3]`.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from cfkit.dataset.build import build_dataset
from cfkit.dataset.recipe import SplitConfig
from cfkit.record.generate import GenerateConfig, generate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sequences", type=int, default=8)
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        recordings = Path(tmp) / "recordings"
        print(f"generating {args.sequences} sequences of {args.duration:g} s at {args.fps:g} fps ...")
        generate(GenerateConfig(out=recordings, sequences=args.sequences, duration_s=args.duration, fps=args.fps,
                                workers=2))
        rates = []
        for repeat in range(args.repeats):
            start = time.perf_counter()
            result = build_dataset([recordings], SplitConfig(labeled=100), Path(tmp) / f"ds{repeat}")
            rates.append(result.manifest["frames"] / (time.perf_counter() - start))
        frames = result.manifest["frames"]
    median = float(np.median(rates))
    print(f"cfkit split, {frames} frames of 320x320: median {median:.0f} frames/s "
          f"(runs {', '.join(f'{r:.0f}' for r in rates)}); target 2000: {median / 2000:.2f}x")


if __name__ == "__main__":
    main()
