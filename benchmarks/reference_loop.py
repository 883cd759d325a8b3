"""Times the public reference code's own training loop: run with the reference's venv, not cfkit's.

`benchmarks/train_speed.py --reference REPO --reference-python VENV/bin/python` calls this script; it imports
nothing of cfkit (the reference pins numpy < 2.1 and needs torchvision and h5py, which cfkit does not), and
nothing of the reference is copied here: it is imported from the user's clone (`REPO/code`).

- `--make-h5 DATASET`: writes a cfkit dataset directory (numpy files) as an HDF5 file in the reference's layout
  (`image` uint8 `[N, 1, 320, 320]`, `proj_u`, `proj_v`, `led_status` `[N, 1]`, `pose_rel` `[N, 4]`, `subset`
  all `TR1`), read by its `get_dataset`.
- `--loop reference`: the reference's `train()` of `code/train_led_pretext.py`, fed by its own
  `get_dataset(H5, ["TR1"], augment=True)` in a `DataLoader` (batch 64, shuffled, as its `__main__` builds it;
  `--workers` worker processes), with `MkModel_led` and Adam. The first pass over the set warms up; the samples/s
  are those of the passes after it until `--seconds` have gone.
- `--loop bare`: the same model's forward, loss, backward and Adam step on random tensors: the loop without
  its data pipeline.

Prints one JSON line: `{"loop": ..., "samples_per_s": ..., "torchvision": ...}`. The allocator setting comes from
the environment (`MALLOC_MMAP_THRESHOLD_`, `MALLOC_TRIM_THRESHOLD_`), as the caller sets it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def make_h5(dataset: Path, out: Path, frames: int) -> None:
    import h5py

    images = np.load(dataset / "images.npy", mmap_mode="r")
    with np.load(dataset / "labels.npz") as labels:
        rows = np.flatnonzero(labels["visible"])[:frames]
        u, v, led, pose = labels["u"][rows], labels["v"][rows], labels["led"][rows], labels["pose"][rows]
    with h5py.File(out, "w", libver="v112") as f:
        f["image"] = np.asarray(images[rows])[:, None]
        f["proj_u"] = u.astype(np.float64)
        f["proj_v"] = v.astype(np.float64)
        f["led_status"] = (led == 1).astype(np.float64)[:, None]
        f["pose_rel"] = np.concatenate([pose[:, :3], np.zeros((len(rows), 1), np.float32)], axis=1)
        f["subset"] = np.zeros(len(rows), np.int64)  # TR1


_TORCHVISION_SCHEMAS = None  # the operator schemas importable_torchvision declares, kept alive with the process


def importable_torchvision() -> str:
    """Lets torchvision import on a CPU-only torch; says what was done.

    PyPI's torchvision wheels are CUDA builds: beside a CPU torch their C operators (nms, roi_align, ...) cannot
    load, and torchvision's import then fails on its two unguarded `register_fake` calls (`torchvision::nms`,
    `qnms`). The reference uses only `torchvision.transforms`, which is Python over torch's own operators, so the
    two schemas are declared (no kernels) and the operators stay unavailable, as they are on any failed load.
    """
    import importlib.util

    import torch

    spec = importlib.util.find_spec("torchvision")
    if spec is None:
        raise SystemExit("torchvision is not installed in this venv: build it with benchmarks/reference_env.sh")
    extension = next(Path(spec.submodule_search_locations[0]).glob("_C*.so"), None)
    try:
        torch.ops.load_library(str(extension))
        return "torchvision with its C operators"
    except (OSError, RuntimeError, TypeError):
        global _TORCHVISION_SCHEMAS
        _TORCHVISION_SCHEMAS = torch.library.Library("torchvision", "DEF")
        for name in ("nms", "qnms"):
            _TORCHVISION_SCHEMAS.define(f"{name}(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")
        return "torchvision's Python parts (its C operators are a CUDA build; the transforms do not use them)"


def reference_loop(repo: Path, h5: Path, seconds: float, workers: int) -> float:
    import torch

    sys.path.insert(0, str(repo / "code"))
    from dataset import get_dataset
    from model import MkModel_led
    from train_led_pretext import train

    data = get_dataset(h5, ["TR1"], augment=True)
    loader = torch.utils.data.DataLoader(data, batch_size=64, shuffle=True, num_workers=workers, drop_last=True)
    model = MkModel_led()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)

    def one_pass() -> None:
        train(model, loader, optimizer, "cpu", w_pos=0.999, frac_pos=1.0, frac_led=1.0)

    one_pass()  # warm-up: allocations, worker start
    done, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        one_pass()
        done += len(loader) * 64
    return done / (time.perf_counter() - started)


def bare_loop(repo: Path, seconds: float) -> float:
    import torch

    sys.path.insert(0, str(repo / "code"))
    from model import MkModel_led

    model = MkModel_led()
    optimizer = torch.optim.Adam(model.parameters(), lr=2e-3)
    x = torch.rand(64, 1, 320, 320)
    target = torch.rand(64, 1, 40, 40)
    led = torch.randint(0, 2, (64,))

    def step() -> None:
        led_prob, position = model(x)
        loss = 0.001 * torch.nn.functional.cross_entropy(led_prob, led) + 0.999 * torch.nn.functional.mse_loss(
            position, target)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    step()
    done, started = 0, time.perf_counter()
    while time.perf_counter() - started < seconds:
        step()
        done += 64
    return done / (time.perf_counter() - started)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--reference", type=Path, required=True, help="clone of idsia-robotics/leds-as-pretext")
    parser.add_argument("--h5", type=Path, required=True, help="the HDF5 file to write or read")
    parser.add_argument("--make-h5", type=Path, metavar="DATASET", help="write DATASET as --h5 and exit")
    parser.add_argument("--frames", type=int, default=512, help="frames written by --make-h5")
    parser.add_argument("--loop", choices=("reference", "bare"), default="reference")
    parser.add_argument("--seconds", type=float, default=40.0)
    parser.add_argument("--workers", type=int, default=0, help="DataLoader workers")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    args = parser.parse_args()
    if not (args.reference / "code" / "train_led_pretext.py").is_file():
        parser.error(f"{args.reference} is not a clone of leds-as-pretext (no code/train_led_pretext.py)")
    if args.make_h5 is not None:
        make_h5(args.make_h5, args.h5, args.frames)
        return
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    torchvision = importable_torchvision()
    rate = (reference_loop(args.reference, args.h5, args.seconds, args.workers) if args.loop == "reference"
            else bare_loop(args.reference, args.seconds))
    print(json.dumps({"loop": args.loop, "samples_per_s": rate, "torchvision": torchvision}))


if __name__ == "__main__":
    main()
