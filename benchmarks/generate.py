"""Speed of simulated recording: `cfkit sim generate` end to end, and the recorder's write path alone.

- generate: frames/s of render + encode + write (with mocap at 100 Hz, setpoints, ground truth) on one
  process, at 30 fps camera rate. Target: at least 150 frames/s per core.
- recorder: frames/s the MCAP writer sustains for 320x320 frames (with fsync every second), 100 Hz poses
  interleaved. Target: at least 1000 frames/s.
Run: `python benchmarks/generate.py [--seconds 20] [--repeats 3]`.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2
import numpy as np

from cfkit.flight.session import SequenceRecorder
from cfkit.geometry import CameraCalibration, camera_extrinsics
from cfkit.io.recording import RecordingWriter, SequenceMetadata
from cfkit.record.generate import GenerateConfig, generate_sequence


def bench_generate(seconds: float, workdir: Path, index: int) -> float:
    config = GenerateConfig(out=workdir, duration_s=seconds, fps=30.0)
    start = time.perf_counter()
    report = generate_sequence(config, index)
    return report.frames / (time.perf_counter() - start)


def bench_recorder(frames: int, workdir: Path, index: int) -> float:
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (320, 320), dtype=np.uint8) for _ in range(8)]
    metadata = SequenceMetadata("bench", "normal", "toggle", 0, False, CameraCalibration.aideck(), camera_extrinsics())
    position, quaternion = np.zeros(3), np.array([0, 0, 0, 1.0])
    start = time.perf_counter()
    with RecordingWriter(workdir / f"recorder-{index}.mcap", metadata) as writer:
        recorder = SequenceRecorder(writer)
        for i in range(frames):
            t = 10**18 + i * 33_333_333  # 30 fps of log time: a flush+fsync every 30 frames
            recorder.frame(images[i % 8], i, t, t)
            for k in range(3):  # 100 Hz mocap for both drones between frames
                recorder.pose("target", position, quaternion, t + k, t + k)
                recorder.pose("observer", position, quaternion, t + k, t + k)
    return frames / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per generate run")
    parser.add_argument("--frames", type=int, default=2000, help="frames per recorder run")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        workdir = Path(tmp)
        for index in range(3):  # warm up: build every room, import everything
            bench_generate(0.5, workdir, 100 + index)
        generate_rates = [bench_generate(args.seconds, workdir, i) for i in range(args.repeats)]
        recorder_rates = [bench_recorder(args.frames, workdir, i) for i in range(args.repeats)]
    g, r = float(np.median(generate_rates)), float(np.median(recorder_rates))
    print(f"generate (render + encode + write, 30 fps, one process): median {g:.0f} frames/s "
          f"(runs {', '.join(f'{x:.0f}' for x in generate_rates)}); target 150: {g / 150:.2f}x")
    print(f"recorder write path (320x320 + 100 Hz poses, fsync each second): median {r:.0f} frames/s "
          f"(runs {', '.join(f'{x:.0f}' for x in recorder_rates)}); target 1000: {r / 1000:.2f}x")


if __name__ == "__main__":
    main()
