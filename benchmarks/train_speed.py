"""Training and inference speed of cfkit at 320x320, against the public reference code or a stand-in for it.

One run, same data (a simulated dataset at 320x320), the loops measured in turn, alternating (the machine's load
drifts), medians over repeats.

With `--reference REPO --reference-python PY` (a clone of idsia-robotics/leds-as-pretext and the venv that
`benchmarks/reference_env.sh` builds for it), the peer is the reference itself: `benchmarks/reference_loop.py`
runs its unmodified `train()` fed by its own `get_dataset(augment=True)` DataLoader, on the same frames written in
its HDF5 layout, in a process of that venv: under glibc's default allocator (as users run it) and with the
allocator thresholds cfkit sets for its users (`MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_`); and its model's
bare forward, backward and Adam step on random tensors (the loop without its data pipeline). Ratios of cfkit
against each are printed; targets 6x the reference as published, 2.5x the tuned one.

Without `--reference` the peer is a stand-in, and the output says so: a plain eager fp32 loop that augments
sample by sample on the CPU, as the reference code does (a `torch.utils.data.Dataset` whose `__getitem__` reads one
frame, casts it to float64, flips, rotates and shifts it with OpenCV and draws its target map at input resolution;
a `DataLoader` batches 64), with the allocator tuned.

cfkit is `cfkit train` itself (`--precision`, fp32 by default as the reference trains; whole-batch augmentation,
target maps from a table), eager and with `--compile` (`torch.compile` of the training step; the samples/s are the
second epoch's, so the one-off compilation in the first is left out and printed apart).

It also prints the fraction of this CPU's measured matmul peak (in cfkit's precision) that cfkit's training
reaches, and inference frames/s at batch 1 and 64. Run: `python benchmarks/train_speed.py [--frames 512]
[--repeats 3] [--reference REPO --reference-python PY]`.

Each change's gain (2-core AVX512 AMD EPYC, fp32, 320x320, batch 64; docs/speed.md has the runs):

| change | before | after |
|---|---|---|
| channels-last training on two threads (AVX512 CPUs) | 76.4 samples/s | 86.9 |
| inference: batch norms folded, channels-last | 320-337 frames/s (batch 64) | 568-658 |
| first layer's weight gradient as unfold + bmm (not kept) | 83.6 samples/s (bare step) | 75.9 |
| `--compile` (opt-in) | 94.7 samples/s eager | 90.2 |

With all kept: `cfkit train` 94.7 samples/s against the reference's 22.4 as published (4.23x) and 52.2 with the
allocator tuned (1.81x); 35.5 % of the fp32 matmul peak.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from cfkit.dataset.build import build_dataset
from cfkit.dataset.format import open_dataset
from cfkit.dataset.recipe import SplitConfig
from cfkit.learn.config import TrainConfig
from cfkit.learn.model import LedPretextFCN, macs_per_frame
from cfkit.learn.predict import inference_network
from cfkit.learn.run import read_metrics
from cfkit.learn.runtime import (
    MMAP_THRESHOLD_BYTES,
    TRIM_THRESHOLD_BYTES,
    keep_large_allocations,
    resolve_precision,
)
from cfkit.learn.train import train
from cfkit.record.generate import GenerateConfig, generate


class ReferenceStyleDataset(Dataset):
    """Per-sample reading and augmentation in float64, the way the reference code's dataset works."""

    def __init__(self, images: np.ndarray, u: np.ndarray, v: np.ndarray, led: np.ndarray, seed: int = 0):
        self.images, self.u, self.v, self.led = images, u, v, led
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.images)

    def __getitem__(self, i: int):
        image = np.asarray(self.images[i], dtype=np.float64) / 255.0
        h, w = image.shape
        u, v = float(self.u[i]), float(self.v[i])
        if self.rng.random() < 0.5:
            image = image[:, ::-1].copy()
            u = w - 1 - u
        angle = self.rng.uniform(-9, 9)
        shift = self.rng.uniform(-32, 32, 2)
        matrix = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle, 1.0)
        matrix[:, 2] += shift
        image = cv2.warpAffine(image, matrix, (w, h), borderMode=cv2.BORDER_REPLICATE)
        u, v = matrix @ np.array([u, v, 1.0])
        yy, xx = np.mgrid[0:h, 0:w]
        distance = np.sqrt((xx - u) ** 2 + (yy - v) ** 2)
        target = (1 - np.tanh((distance - 4.0) / 1.0)) / 2
        target = target.reshape(h // 8, 8, w // 8, 8).mean(axis=(1, 3))
        return (torch.from_numpy(image[None].astype(np.float32)), torch.from_numpy(target.astype(np.float32)),
                torch.tensor(float(self.led[i] == 1)))


def baseline_samples_per_s(dataset_dir: Path, seconds: float) -> float:
    ds = open_dataset(dataset_dir)
    rows = np.flatnonzero(ds.labels["split"] != 2)
    data = ReferenceStyleDataset(ds.images[rows], ds.labels["u"][rows], ds.labels["v"][rows], ds.labels["led"][rows])
    loader = DataLoader(data, batch_size=64, shuffle=True, num_workers=0, drop_last=True)
    model = LedPretextFCN("reference")
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-2)
    done, started = 0, None
    while True:
        for images, targets, led in loader:
            logits = model(images)
            position = torch.sigmoid(logits[:, 0])
            task = ((position - targets) ** 2).mean()
            probability = torch.sigmoid(logits[:, 1]).mean(dim=(1, 2)).clamp(1e-6, 1 - 1e-6)
            pretext = torch.nn.functional.binary_cross_entropy(probability, led)
            loss = 0.999 * task + 0.001 * pretext
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            if started is None:  # the first batch warms up allocations
                started = time.perf_counter()
                continue
            done += len(images)
            if time.perf_counter() - started > seconds:
                return done / (time.perf_counter() - started)


def cfkit_samples_per_s(dataset_dir: Path, work: Path, repeat: int, compile_step: bool,
                        precision: str) -> tuple[float, float]:
    """Samples/s of `cfkit train`'s second epoch (allocations warm, compiled) and how much longer the first took."""
    out = work / f"cfkit-{repeat}-{'compiled' if compile_step else 'eager'}"
    train(TrainConfig(dataset=str(dataset_dir), out=str(out), strategy="ub", epochs=2, seed=repeat,
                      compile=compile_step, precision=precision))
    epochs = read_metrics(out)
    return float(epochs[-1]["samples_per_s"]), float(epochs[0]["seconds"] - epochs[-1]["seconds"])


REFERENCE_LOOP = Path(__file__).with_name("reference_loop.py")
# cfkit's own allocator setting (`keep_large_allocations`), as the environment variables glibc reads at start.
TUNED_ALLOCATOR = {"MALLOC_MMAP_THRESHOLD_": str(MMAP_THRESHOLD_BYTES),
                   "MALLOC_TRIM_THRESHOLD_": str(TRIM_THRESHOLD_BYTES)}


def reference_samples_per_s(python: Path, repo: Path, h5: Path, loop: str, tuned: bool, seconds: float,
                            workers: int) -> float:
    """Samples/s of the reference code's loop, in a process of its own venv."""
    env = {k: v for k, v in os.environ.items() if k not in TUNED_ALLOCATOR}
    if tuned:
        env.update(TUNED_ALLOCATOR)
    done = subprocess.run([str(python), str(REFERENCE_LOOP), "--reference", str(repo), "--h5", str(h5),
                           "--loop", loop, "--seconds", str(seconds), "--workers", str(workers)],
                          env=env, check=True, capture_output=True, text=True)
    return float(json.loads(done.stdout.strip().splitlines()[-1])["samples_per_s"])


def matmul_peak_gflops(dtype: torch.dtype) -> float:
    a = torch.randn(2048, 2048).to(dtype)
    b = torch.randn(2048, 2048).to(dtype)
    for _ in range(2):
        a @ b
    started = time.perf_counter()
    n = 6
    for _ in range(n):
        a @ b
    return n * 2 * 2048**3 / (time.perf_counter() - started) / 1e9


def inference_fps(batch: int, folded: bool = True, seconds: float = 3.0) -> float:
    """Frames/s of the network at 320x320 as `cfkit eval` and the predictors run it (`inference_network`), or of
    the model as it is (`folded=False`)."""
    model = LedPretextFCN("reference").eval()
    network, memory_format = inference_network(model) if folded else (model, torch.contiguous_format)
    x = torch.rand(batch, 1, 320, 320).contiguous(memory_format=memory_format)
    with torch.inference_mode():
        network(x)
        done, started = 0, time.perf_counter()
        while time.perf_counter() - started < seconds:
            network(x)
            done += batch
    return done / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=512, help="training frames of the benchmark dataset")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=40.0, help="length of each baseline measurement")
    parser.add_argument("--precision", choices=("fp32", "auto", "bf16"), default="fp32",
                        help="cfkit's training precision (the reference trains fp32)")
    parser.add_argument("--reference", type=Path, metavar="REPO", help="clone of idsia-robotics/leds-as-pretext")
    parser.add_argument("--reference-python", type=Path, metavar="PY",
                        help="python of the venv benchmarks/reference_env.sh built")
    parser.add_argument("--reference-workers", type=int, default=0, help="the reference DataLoader's workers")
    args = parser.parse_args()
    if (args.reference is None) != (args.reference_python is None):
        parser.error("--reference and --reference-python go together")
    keep_large_allocations()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        sequences = 4
        generate(GenerateConfig(out=work / "rec", sequences=sequences, fps=10.0,
                                duration_s=math.ceil(args.frames * 2 / sequences / 10.0), workers=2))
        dataset = build_dataset([work / "rec"], SplitConfig(labeled=64, test_fraction=0.5), work / "ds").path
        h5 = work / "reference.h5"
        if args.reference is not None:
            subprocess.run([str(args.reference_python), str(REFERENCE_LOOP), "--reference", str(args.reference),
                            "--h5", str(h5), "--make-h5", str(dataset), "--frames", str(args.frames)], check=True)
        peers: dict[str, list[float]] = {}
        ours, compiled, compile_s = [], [], []
        for repeat in range(args.repeats):  # alternate: the machine's load drifts
            if args.reference is None:
                peers.setdefault("stand-in baseline (eager fp32, per-sample augmentation, allocator tuned)",
                                 []).append(baseline_samples_per_s(dataset, args.seconds))
            else:
                for name, loop, tuned in (("reference as published (default allocator)", "reference", False),
                                          ("reference, allocator tuned", "reference", True),
                                          ("reference model's bare step on random tensors, tuned", "bare", True)):
                    peers.setdefault(name, []).append(reference_samples_per_s(
                        args.reference_python, args.reference, h5, loop, tuned, args.seconds,
                        args.reference_workers))
            ours.append(cfkit_samples_per_s(dataset, work, repeat, False, args.precision)[0])
            rate, extra = cfkit_samples_per_s(dataset, work, repeat, True, args.precision)
            compiled.append(rate)
            compile_s.append(extra)
            measured = ", ".join(f"{name} {rates[-1]:.1f}" for name, rates in peers.items())
            print(f"repeat {repeat + 1}: {measured}; cfkit {ours[-1]:.1f}, cfkit --compile {compiled[-1]:.1f} "
                  f"samples/s (its first epoch {extra:+.0f} s)", flush=True)
    c, cc = float(np.median(ours)), float(np.median(compiled))
    print(f"training at 320x320, batch 64, cfkit in {args.precision} (medians of {args.repeats}):")
    print(f"  cfkit train            {c:7.1f} samples/s")
    print(f"  cfkit train --compile  {cc:7.1f} samples/s")
    for name, rates in peers.items():
        p = float(np.median(rates))
        print(f"  {name}: {p:.1f} samples/s; cfkit {c / p:.2f}x, compiled {cc / p:.2f}x")
    if args.reference is None:
        print("  (the peer is a stand-in written to resemble the reference code; pass --reference for the real one)")
    else:
        print(f"  targets: 6x the reference as published, 2.5x the tuned one (DataLoader workers: "
              f"{args.reference_workers})")
    print(f"  the compiled runs' first epochs took up to {max(compile_s):.0f} s longer (compilation; a few s where "
          f"inductor's on-disk cache already holds the graph)")
    flops_per_sample = 3 * 2 * macs_per_frame("reference", 320, 320)  # forward + backward ~ 3x the forward
    precision = resolve_precision(args.precision, torch.device("cpu"))
    peak = matmul_peak_gflops(torch.bfloat16 if precision == "bf16" else torch.float32)
    # Emulated bf16 (no AMX or AVX512-BF16) is not a peak anyone trains at, and its 2048^3 matmuls take minutes.
    print(f"{precision} matmul peak of this CPU ({torch.backends.cpu.get_cpu_capability()}): {peak:.0f} GFLOP/s; "
          f"cfkit's training ({precision}) reaches {c * flops_per_sample / 1e9:.1f} GFLOP/s = "
          f"{c * flops_per_sample / 1e9 / peak:.1%} of it, {cc * flops_per_sample / 1e9 / peak:.1%} with --compile")
    print(f"inference at 320x320 (fp32, eval, batch norms folded): batch 1 {inference_fps(1):.0f} frames/s, batch 64 "
          f"{inference_fps(64):.0f} frames/s (target 500); the model as it is: batch 1 {inference_fps(1, False):.0f}, "
          f"batch 64 {inference_fps(64, False):.0f}")


if __name__ == "__main__":
    main()
