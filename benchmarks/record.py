"""`cfkit record` against `cfkit sim serve` over loopback: dropped frames, latency and the recorder's CPU use.

The simulator runs in its own process (`cfkit sim serve`, 320x320 frames at 46 fps by default: the most the
AI-deck streams), so the CPU figure is the recording process alone: both cflib links (state logs, setpoints,
external poses at the mocap rate), the CPX client, the motion-capture client, the MCAP writer (zstd, fsync every
second) and the control loop. Figures are taken over the scripted part of the flight. Prints one line; not a
pass/fail test (targets: 0 dropped frames, CPU under 25 % of one core).

    .venv/bin/python benchmarks/record.py --fps 46 --seconds 20
"""

from __future__ import annotations

import argparse
import os
import queue
import resource
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class Probe:
    """A recording listener that times each frame once it is written, and the CPU over the scripted part."""

    def __init__(self) -> None:
        self.latency_ms: list[float] = []
        self.phase = ""
        self.window: dict[str, float] = {}
        self.frames_in_window = [0, 0]

    def on_status(self, status) -> None:
        if status.phase != self.phase:
            now = (time.monotonic(), cpu_s(), status.frames, status.dropped_frames)
            if status.phase == "scripted":
                self.window["start"] = now
            elif self.phase == "scripted":
                self.window["end"] = now
            self.phase = status.phase

    # FlightListener: the recorder calls `frame` right after writing the frame to the file.
    def frame(self, image, capture_ns, frame_id=None, truth=None):
        if self.phase == "scripted":
            self.latency_ms.append((time.time_ns() - capture_ns) / 1e6)

    def camera(self, *args):
        pass

    def pose(self, *args):
        pass

    def led(self, *args):
        pass

    def setpoint(self, *args):
        pass

    def scalar(self, *args):
        pass


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fps", type=float, default=46.0)
    parser.add_argument("--seconds", type=float, default=20.0, help="length of the scripted part, s")
    parser.add_argument("--env", default="office")
    parser.add_argument("--loss", type=float, default=0.0)
    args = parser.parse_args()

    from cfkit.io.recording_reader import open_recording
    from cfkit.record.config import RecordConfig
    from cfkit.record.record import record

    serve = subprocess.Popen(
        [sys.executable, "-c", "from cfkit.cli import main; main()", "sim", "serve", "--base-port", "0",
         "--camera-port", "0", "--mocap-port", "0", "--env", args.env, "--fps", str(args.fps), "--loss",
         str(args.loss), "--seconds", str(args.seconds + 120)],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line.strip()) for line in serve.stdout], daemon=True).start()
    try:
        endpoints = {}
        while (line := lines.get(timeout=60)) != "ready":
            name, _, uri = line.partition(" ")
            endpoints[name] = uri
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "bench.mcap"
            probe = Probe()
            config = RecordConfig(target=endpoints["target"], observer=endpoints["observer"],
                                  camera=endpoints["camera"], mocap=endpoints["mocap"], out=out,
                                  duration_s=args.seconds, coverage_png=False)
            result = record(config, listener=probe, on_status=probe.on_status)
            recording = open_recording(out)
            ids = [m.sequence for m in recording.messages("/observer/camera/image")]
            transfer = [(m.log_time_ns - m.publish_time_ns) / 1e6 for m in recording.messages("/observer/camera/image")]
            size_mb = out.stat().st_size / 1e6
    finally:
        serve.terminate()
        serve.wait(10)
    (t0, c0, f0, d0), (t1, c1, f1, d1) = probe.window["start"], probe.window["end"]
    wall = t1 - t0
    gaps = int(np.sum(np.diff(ids) - 1)) if len(ids) > 1 else 0
    latency = np.array(probe.latency_ms)
    print(f"{args.fps:g} fps 320x320 over loopback, {wall:.1f} s scripted ({result.reason}): "
          f"{(f1 - f0) / wall:.1f} fps recorded, dropped {d1 - d0} in the scripted part ({result.dropped_frames} "
          f"in all, {gaps} frame-id gaps in the file); capture-to-received {np.median(transfer):.1f} ms median, "
          f"capture-to-written {np.median(latency):.1f} ms median / {np.percentile(latency, 99):.1f} ms p99; "
          f"recorder CPU {100 * (c1 - c0) / wall:.1f} % of one core; file {size_mb:.0f} MB "
          f"({size_mb / (f1 - f0 + 1) * 1000:.0f} kB a frame)")


if __name__ == "__main__":
    main()
