"""`cfkit train --nproc 2` against one process on every core, on the same machine in one run.

The same run (the paper's BAS on a dataset's joined `T_l` and `T_u`, fp32 unless `--precision` says otherwise,
batch 64) trained by one process with torch on every core, and by `--nproc N` processes of one core's share each
(channels-last on one thread, gradients averaged by gloo), alternating the two `--repeats` times. It prints each
one's training samples/s (the median over the repeats of each run's epochs after the first), their ratio (the
issue's target: at least 1.4x on 2 cores) and the CPU it ran on.

Run: `python benchmarks/nproc_speed.py DATASET [--epochs 3] [--repeats 3] [--nproc 2]`, e.g. on sim-mini (96x96) or
a 320x320 set.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
from pathlib import Path

import torch

from cfkit.learn.config import TrainConfig
from cfkit.learn.run import read_metrics
from cfkit.learn.train import train


def cpu_name() -> str:
    """The CPU's model name (`/proc/cpuinfo`), or the platform's word for it."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def samples_per_s(dataset: str, out: Path, epochs: int, nproc: int, precision: str) -> float:
    """The median samples/s of one run's epochs after the first."""
    train(TrainConfig(dataset=dataset, out=str(out), strategy="bas", labeled_fraction=0.3, epochs=epochs, seed=0,
                      nproc=nproc, precision=precision))
    return statistics.median(line["samples_per_s"] for line in read_metrics(out)[1:])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--nproc", type=int, default=2)
    parser.add_argument("--precision", default="fp32")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    one, ranked = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            torch.set_num_threads(cores)
            one.append(samples_per_s(args.dataset, Path(tmp) / f"one-{r}", args.epochs, 1, args.precision))
            ranked.append(samples_per_s(args.dataset, Path(tmp) / f"ranked-{r}", args.epochs, args.nproc,
                                        args.precision))
            print(f"repeat {r + 1}: one process on {cores} threads {one[-1]:.1f} samples/s, --nproc {args.nproc} "
                  f"{ranked[-1]:.1f}", flush=True)
    a, b = statistics.median(one), statistics.median(ranked)
    print(f"{cpu_name()}, {cores} cores, {args.precision}: one process {a:.1f} samples/s, --nproc {args.nproc} "
          f"{b:.1f} samples/s: {b / a:.2f}x (target 1.4x)")


if __name__ == "__main__":
    main()
