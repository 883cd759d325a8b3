"""How cfkit's cost grows with the data: `cfkit sim generate`, `cfkit split` and a `cfkit train` epoch at 320x320.

For each size (default 1k, 4k and 16k frames) it generates recordings (sequences of 200 frames, 10 fps, two
workers), splits them with the nano2nano recipe's proportions (half the sequences for `Q`, 1000 labelled frames,
320x320) and trains LED-P for `--epochs` epochs in fp32 on `T_l ∪ T_u` (every training frame: the epoch grows
with the data). Each stage runs as its own `python -m cfkit` process; its wall time and peak resident memory (the
largest process of the stage, from `wait4`) are printed, with the per-frame times and, from the smallest size to
the largest, the change of the per-frame epoch time (target: within 10 %) and of the training's peak memory
(target: under 200 MB: frames are read from `images.npy` batch by batch, not loaded). The training runs
`--repeats` times per size: the median epoch time, and the range of its peaks (the lowest is compared), which vary
by a few hundred MB run to run with how glibc's heap fragments (its threshold keeps up to 2 GiB for the next step).

Run: `python benchmarks/scaling.py [--sizes 1000,4000,16000] [--epochs 1] [--work DIR]` (about 25 min on 2 cores).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cfkit.dataset.format import open_dataset
from cfkit.learn.run import read_metrics

FRAMES_PER_SEQUENCE = 200
FPS = 10.0


def run_stage(args: list[str]) -> tuple[float, float]:
    """Wall seconds and peak resident MB of `python -m cfkit ARGS` (its largest process)."""
    started = time.perf_counter()
    child = subprocess.Popen([sys.executable, "-m", "cfkit", *args], stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    child.returncode = os.waitstatus_to_exitcode(status)
    if child.returncode:
        raise SystemExit(f"cfkit {' '.join(args)} failed (exit {child.returncode})")
    return time.perf_counter() - started, usage.ru_maxrss / 1024  # ru_maxrss is in KiB on Linux


def measure(size: int, work: Path, epochs: int, repeats: int) -> dict:
    """Every stage at one dataset size."""
    sequences = max(2, round(size / FRAMES_PER_SEQUENCE))
    rec, data, run = work / f"rec-{size}", work / f"data-{size}", work / f"run-{size}"
    generate_s, generate_mb = run_stage(["sim", "generate", "--out", str(rec), "--sequences", str(sequences),
                                         "--duration", str(FRAMES_PER_SEQUENCE / FPS), "--fps", str(FPS),
                                         "--workers", "2", "--force"])
    split_s, split_mb = run_stage(["split", str(rec), "--out", str(data), "--test-fraction", "0.5",
                                   "--labeled", str(min(1000, size // 4)), "--force"])
    frames = open_dataset(data).manifest["frames"]
    epochs_s, samples, peaks = [], 0, []
    for _ in range(repeats):  # the training's peak varies run to run with how glibc's heap fragments
        shutil.rmtree(run, ignore_errors=True)  # train refuses an existing run directory
        _, train_mb = run_stage(["train", str(data), "--out", str(run), "--strategy", "ledp", "--epochs",
                                 str(epochs), "--precision", "fp32", "--mlflow", "off"])
        epoch = read_metrics(run)[-1]
        epochs_s.append(epoch["seconds"])
        samples = epoch["samples"]
        peaks.append(train_mb)
    return {"size": size, "frames": frames, "generate_s": generate_s, "generate_mb": generate_mb,
            "split_s": split_s, "split_mb": split_mb, "train_mb": min(peaks), "train_mb_max": max(peaks),
            "epoch_s": sorted(epochs_s)[len(epochs_s) // 2], "epoch_samples": samples}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="1000,4000,16000", help="frames per dataset, comma-separated")
    parser.add_argument("--epochs", type=int, default=1, help="epochs trained; the last one's time is reported")
    parser.add_argument("--repeats", type=int, default=2, help="trainings per size (median time, peak range)")
    parser.add_argument("--work", type=Path, help="keep the data here (default: a temporary directory)")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows = []
        for size in sizes:
            rows.append(measure(size, work, args.epochs, args.repeats))
            r = rows[-1]
            print(f"{r['frames']:6d} frames: generate {r['generate_s']:6.1f} s ({r['generate_mb']:5.0f} MB), "
                  f"split {r['split_s']:5.1f} s ({r['split_mb']:5.0f} MB), train epoch {r['epoch_s']:6.1f} s over "
                  f"{r['epoch_samples']} samples ({r['train_mb']:.0f}-{r['train_mb_max']:.0f} MB peak)", flush=True)
    print("\nframes | generate ms/frame | split ms/frame | train epoch ms/sample | peak MB generate / split / train")
    for r in rows:
        print(f"{r['frames']:6d} | {1e3 * r['generate_s'] / r['frames']:17.2f} | "
              f"{1e3 * r['split_s'] / r['frames']:14.2f} | {1e3 * r['epoch_s'] / r['epoch_samples']:21.2f} | "
              f"{r['generate_mb']:.0f} / {r['split_mb']:.0f} / {r['train_mb']:.0f}-{r['train_mb_max']:.0f}")
    first, last = rows[0], rows[-1]
    per_sample = [r["epoch_s"] / r["epoch_samples"] for r in (first, last)]
    print(f"\nfrom {first['frames']} to {last['frames']} frames: train epoch time per sample "
          f"{per_sample[1] / per_sample[0] - 1:+.1%} (target within ±10 %), training peak memory (the lowest of "
          f"each size's runs) {last['train_mb'] - first['train_mb']:+.0f} MB (target under 200 MB; its runs "
          f"spread over {max(r['train_mb_max'] - r['train_mb'] for r in rows):.0f} MB at most); split peak memory "
          f"{last['split_mb'] - first['split_mb']:+.0f} MB, generate "
          f"{last['generate_mb'] - first['generate_mb']:+.0f} MB")


if __name__ == "__main__":
    main()
