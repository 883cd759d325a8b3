"""Where `cfkit train`'s time goes: its epoch loop under torch.profiler, by phase and by operator family.

Trains the paper's UB (every frame labelled: the full step, nothing skipped) on DATASET for one warm-up epoch and
profiles the second (`--batches` batches of it). The loop names its phases (`cfkit.load`, `augment`, `targets`,
`forward`, `loss`, `backward`, `optimizer`); the operators inside forward and backward are summed by family
(convolution, batch norm, ReLU, sigmoid, ...) by their self CPU time. It prints each phase's and each family's
share of the step, the step's samples/s and the fraction of this CPU's fp32 matmul peak it reaches (the
FLOPs of the network's convolutions, forward + backward taken as 3x the forward).

The profiler slows the step (its events, and allocations it keeps from glibc's heap) and books the time of
memory-bound kernels unevenly, so a second table times each block of the network alone, without it: the
convolution, batch norm and ReLU of each layer, forward and backward, at the shapes the step gives them, in the
layout training uses; their sum against the whole bare step shows what is left for the rest.

Run: `python benchmarks/profile_step.py DATASET [--batches 8] [--precision fp32] [--trace trace.json]` (a 320x320
set, e.g. from `cfkit sim generate` + `cfkit split`). `--trace` writes a Chrome trace (chrome://tracing, Perfetto).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import torch
from nproc_speed import cpu_name
from torch.profiler import ProfilerActivity, profile
from train_speed import matmul_peak_gflops

from cfkit.dataset.format import open_dataset
from cfkit.learn.config import TrainConfig
from cfkit.learn.model import LedPretextFCN, macs_per_frame
from cfkit.learn.runtime import channels_last, keep_large_allocations
from cfkit.learn.train import train

PHASES = ("load", "augment", "targets", "forward", "loss", "backward", "optimizer")
# Operator families by the name of the aten operator (its self time; the first match wins).
FAMILIES = (("convolution", ("conv", "mkldnn_convolution")), ("batch norm", ("batch_norm",)),
            ("ReLU", ("relu", "threshold")), ("sigmoid", ("sigmoid",)), ("optimizer", ("adam", "_foreach", "lerp",
                                                                                     "addcdiv", "addcmul")),
            ("copies and layout", ("copy_", "contiguous", "to_dense", "clone", "empty", "zero_", "fill_")),
            ("elementwise and reductions", ("add", "mul", "div", "sub", "mean", "sum", "pow", "sqrt", "exp",
                                            "log", "clamp", "where", "neg", "abs", "max", "min")))


def family(name: str) -> str:
    op = name.removeprefix("aten::")
    for label, needles in FAMILIES:
        if any(n in op for n in needles):
            return label
    return "other"


class ProfiledEpoch:
    """`on_batch` that profiles batches [1, 1 + batches) of the run's second epoch (the first warms up)."""

    def __init__(self, batches: int, trace: Path | None):
        self.batches, self.trace = batches, trace
        self.profiler: profile | None = None
        self.started = self.seconds = 0.0
        self.done = False

    def __call__(self, batch: int, per_epoch: int, figures: dict) -> None:
        if figures["epoch"] != 2 or self.done:
            return
        if self.profiler is None and batch == 1:
            self.profiler = profile(activities=[ProfilerActivity.CPU])
            self.profiler.__enter__()
            self.started = time.perf_counter()
        elif self.profiler is not None and (batch == 1 + self.batches or batch == per_epoch):
            self.seconds = time.perf_counter() - self.started
            self.batches = batch - 1
            self.profiler.__exit__(None, None, None)
            self.done = True
            if self.trace is not None:
                self.profiler.export_chrome_trace(str(self.trace))


def timed(step, repeats: int = 5) -> float:
    """Median seconds of `step()` after one warm-up call."""
    step()
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        step()
        times.append(time.perf_counter() - started)
    return sorted(times)[len(times) // 2]


def layer_budget(batch: int, height: int, width: int, memory_format: torch.memory_format) -> None:
    """Forward + backward of each block alone, and of the whole network with Adam, timed without the profiler."""
    model = LedPretextFCN("reference").train().to(memory_format=memory_format)
    x = torch.rand(batch, 1, height, width).contiguous(memory_format=memory_format)
    blocks, block = [], []
    for layer in model.layers:
        block.append(layer)
        if isinstance(layer, torch.nn.ReLU) or layer is model.layers[-1]:
            blocks.append(torch.nn.Sequential(*block))
            block = []
    print(f"\nlayer budget, each block alone ({'channels-last' if memory_format == torch.channels_last else 'plain'}"
          f" layout, batch {batch}, no profiler)")
    print("block                          input             fwd+bwd ms")
    total = 0.0
    for b in blocks:
        conv = b[0]
        inputs = x.detach().requires_grad_(conv.in_channels > 1)  # the first layer needs no input gradient

        def step(b=b, inputs=inputs):
            b(inputs).sum().backward()

        seconds = timed(step)
        total += seconds
        name = f"conv {conv.in_channels}->{conv.out_channels} k{conv.kernel_size[0]} s{conv.stride[0]}" + (
            " + BN + ReLU" if len(b) > 1 else "")
        print(f"{name:<30} {'x'.join(str(d) for d in x.shape[1:]):<17} {seconds * 1e3:8.1f}")
        with torch.no_grad():
            x = b(x)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    images = torch.rand(batch, 1, height, width).contiguous(memory_format=memory_format)

    def whole():
        optimizer.zero_grad(set_to_none=True)
        model(images).sigmoid().square().mean().backward()
        optimizer.step()

    seconds = timed(whole)
    print(f"{'sum of the blocks':<48} {total * 1e3:8.1f}")
    print(f"{'whole network + loss + Adam':<48} {seconds * 1e3:8.1f}  ({batch / seconds:.1f} samples/s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--batches", type=int, default=8, help="batches profiled")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--precision", choices=("fp32", "bf16", "auto"), default="fp32")
    parser.add_argument("--trace", type=Path, help="write a Chrome trace here")
    args = parser.parse_args()
    height, width = open_dataset(args.dataset).image_size
    profiled = ProfiledEpoch(args.batches, args.trace)
    with tempfile.TemporaryDirectory() as tmp:
        train(TrainConfig(dataset=str(args.dataset), out=str(Path(tmp) / "run"), strategy="ub", epochs=2,
                          batch=args.batch, precision=args.precision), on_batch=profiled)
    if profiled.profiler is None or not profiled.done:
        raise SystemExit("the second epoch ended before a batch was profiled: a larger dataset or smaller --batch")
    events = profiled.profiler.key_averages()
    step_us = profiled.seconds * 1e6 / profiled.batches
    phases = {e.key.removeprefix("cfkit."): e.cpu_time_total / profiled.batches for e in events
              if e.key.startswith("cfkit.")}
    families: dict[str, float] = defaultdict(float)
    for e in events:
        if e.key.startswith("aten::"):
            families[family(e.key)] += e.self_cpu_time_total / profiled.batches
    samples_per_s = args.batch * 1e6 / step_us
    flops = 3 * 2 * macs_per_frame("reference", height, width) * samples_per_s
    peak = matmul_peak_gflops(torch.float32) * 1e9
    print(f"{cpu_name()} ({torch.backends.cpu.get_cpu_capability()}), {torch.get_num_threads()} threads, "
          f"{height}x{width}, batch {args.batch}, {args.precision}: {profiled.batches} batches profiled, "
          f"{step_us / 1e3:.0f} ms a step under the profiler, "
          f"{samples_per_s:.1f} samples/s, {flops / 1e9:.1f} GFLOP/s = {flops / peak:.1%} of the fp32 matmul peak "
          f"({peak / 1e9:.0f} GFLOP/s)")
    print("\nphase        ms/step  share")
    for name in PHASES:
        ms = phases.get(name, 0.0) / 1e3
        print(f"{name:<12} {ms:7.1f}  {ms * 1e3 / step_us:5.1%}")
    rest = step_us - sum(phases.values())
    print(f"{'(between)':<12} {rest / 1e3:7.1f}  {rest / step_us:5.1%}")
    print("\noperator family (self CPU time)   ms/step  share")
    for name, us in sorted(families.items(), key=lambda kv: -kv[1]):
        print(f"{name:<33} {us / 1e3:7.1f}  {us / step_us:5.1%}")
    print("\ntop operators by self CPU time:")
    print(events.table(sort_by="self_cpu_time_total", row_limit=15, max_name_column_width=40))
    keep_large_allocations()  # as training does
    layout = torch.channels_last if channels_last(args.precision, torch.device("cpu")) else torch.contiguous_format
    layer_budget(args.batch, height, width, layout)


if __name__ == "__main__":
    main()
