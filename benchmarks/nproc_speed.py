"""`cfkit train --nproc 2` against one process on every core, on the same machine in one run.

The same run (the paper's BAS on a dataset's joined `T_l` and `T_u`, fp32 unless `--precision` says otherwise,
batch 64) trained by one process with torch on every core, and by `--nproc N` processes of one core's share each
(channels-last on one thread, gradients averaged by gloo), alternating the two `--repeats` times; and, as the
bound `--nproc` could reach, N independent one-thread processes each training the same run on batches of
64 / N at once (the ranks' work with no gradient exchange and no waiting for each other). It prints each one's
training samples/s (the median over the repeats of each run's epochs after the first; the bound's is the sum of
its processes'), the ratios (the issue's target: at least 1.4x on 2 cores) and the CPU it ran on.

Run: `python benchmarks/nproc_speed.py DATASET [--epochs 3] [--repeats 3] [--nproc 2]`, e.g. on sim-mini (96x96) or
a 320x320 set.
"""

from __future__ import annotations

import argparse
import multiprocessing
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


def samples_per_s(dataset: str, out: Path, epochs: int, nproc: int, precision: str, batch: int = 64) -> float:
    """The median samples/s of one run's epochs after the first."""
    train(TrainConfig(dataset=dataset, out=str(out), strategy="bas", labeled_fraction=0.3, epochs=epochs, seed=0,
                      nproc=nproc, precision=precision, batch=batch))
    return statistics.median(line["samples_per_s"] for line in read_metrics(out)[1:])


def _one_thread_run(args: tuple) -> float:
    torch.set_num_threads(1)
    return samples_per_s(*args)


def independent_samples_per_s(dataset: str, out: Path, epochs: int, nproc: int, precision: str) -> float:
    """Samples/s of `nproc` one-thread processes training at once on batches of 64 / nproc, summed."""
    jobs = [(dataset, out / f"alone-{i}", epochs, 1, precision, 64 // nproc) for i in range(nproc)]
    with multiprocessing.get_context("spawn").Pool(nproc) as pool:
        return sum(pool.map(_one_thread_run, jobs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--nproc", type=int, default=2)
    parser.add_argument("--precision", default="fp32")
    args = parser.parse_args()
    cores = len(os.sched_getaffinity(0))
    one, ranked, bound = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            torch.set_num_threads(cores)
            one.append(samples_per_s(args.dataset, Path(tmp) / f"one-{r}", args.epochs, 1, args.precision))
            ranked.append(samples_per_s(args.dataset, Path(tmp) / f"ranked-{r}", args.epochs, args.nproc,
                                        args.precision))
            bound.append(independent_samples_per_s(args.dataset, Path(tmp) / f"bound-{r}", args.epochs, args.nproc,
                                                   args.precision))
            print(f"repeat {r + 1}: one process on {cores} threads {one[-1]:.1f} samples/s, --nproc {args.nproc} "
                  f"{ranked[-1]:.1f}, {args.nproc} independent one-thread processes {bound[-1]:.1f}", flush=True)
    a, b, c = statistics.median(one), statistics.median(ranked), statistics.median(bound)
    print(f"{cpu_name()} ({torch.backends.cpu.get_cpu_capability()}), {cores} cores, {args.precision}: one process "
          f"{a:.1f} samples/s, --nproc {args.nproc} {b:.1f} samples/s: {b / a:.2f}x (target 1.4x); {args.nproc} "
          f"independent one-thread processes {c:.1f} ({c / a:.2f}x): --nproc reaches {b / c:.0%} of that bound, the "
          f"rest is the gradient exchange and the ranks waiting for each other")


if __name__ == "__main__":
    main()
