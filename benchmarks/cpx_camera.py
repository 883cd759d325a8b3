"""CpxCamera throughput: frames from the simulated AI-deck over loopback, with the client's CPU use.

The server runs in its own process, so the CPU figure is the client's alone (its reader thread plus the reading
loop). Prints one line of figures; not a pass/fail test.

    .venv/bin/python benchmarks/cpx_camera.py --width 320 --height 320 --fps 46 --seconds 10
"""

from __future__ import annotations

import argparse
import multiprocessing
import resource
import time


def serve(width: int, height: int, fps: float, jpeg: bool, ready, stop) -> None:
    import numpy as np

    from cfkit.sim.aideck_server import AideckServer

    rng = np.random.default_rng(0)
    images = [rng.integers(0, 256, (height, width), dtype=np.uint8) for _ in range(8)]
    count = [0]

    def source():
        count[0] += 1
        return images[count[0] % len(images)]

    with AideckServer(source, fps=fps, jpeg=jpeg) as server:
        ready.put(server.uri)
        stop.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=320)
    parser.add_argument("--fps", type=float, default=46.0)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--jpeg", action="store_true")
    args = parser.parse_args()

    from cfkit.io.camera import CpxCamera

    ctx = multiprocessing.get_context("spawn")
    ready, stop = ctx.Queue(), ctx.Event()
    server = ctx.Process(target=serve, args=(args.width, args.height, args.fps, args.jpeg, ready, stop))
    server.start()
    try:
        uri = ready.get(timeout=30)
        with CpxCamera(uri) as camera:
            camera.read(5.0)  # warm up: first frame in
            dropped0 = camera.dropped_frames
            r0, t0, frames = resource.getrusage(resource.RUSAGE_SELF), time.monotonic(), 0
            while time.monotonic() - t0 < args.seconds:
                camera.read(2.0)
                frames += 1
            r1, t1 = resource.getrusage(resource.RUSAGE_SELF), time.monotonic()
            dropped = camera.dropped_frames - dropped0
    finally:
        stop.set()
        server.join(5)
    cpu = (r1.ru_utime + r1.ru_stime) - (r0.ru_utime + r0.ru_stime)
    print(f"{args.width}x{args.height} {'jpeg' if args.jpeg else 'raw'}: {frames / (t1 - t0):.1f} fps received "
          f"(server {args.fps:g}), {dropped} dropped, client CPU {100 * cpu / (t1 - t0):.1f} % of one core")


if __name__ == "__main__":
    main()
