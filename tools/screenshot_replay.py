"""Screenshot of `cfkit replay` in Rerun's own viewer, rendered headless (for the README).

Generates a short simulated recording, replays it to a .rrd (optionally with `--model RUN`), starts the
`rerun` viewer of the rerun-sdk wheel headless on 127.0.0.1, opens the file, moves the time cursor to a frame
with the target well in view and saves a PNG. Needs a Vulkan driver; without a GPU, Mesa's software
rasterizer (Debian: `apt-get install mesa-vulkan-drivers`) renders it in a few seconds.
Run: `python tools/screenshot_replay.py --out docs/images/replay.png [--model RUN] [--size 1600x900]`.
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("docs/images/replay.png"))
    parser.add_argument("--model", type=Path, default=None)
    parser.add_argument("--size", default="1600x900")
    parser.add_argument("--env", default="mocap-lab")
    parser.add_argument("--seed", type=int, default=2)
    parser.add_argument("--duration", type=float, default=12.0)
    args = parser.parse_args()

    from rerun.experimental import ViewerClient

    from cfkit.dataset.labels import label_frames, read_sequence
    from cfkit.learn.run import load_trained
    from cfkit.record.generate import GenerateConfig, generate_sequence
    from cfkit.viz import entities as E
    from cfkit.viz.blueprint import recording_blueprint
    from cfkit.viz.output import ViewerOutput
    from cfkit.viz.replay import replay_recording
    from cfkit.viz.server import _accepts, free_port, rerun_binary

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        # Sequence 1 of a one-room run gets the middle exposure setting.
        generate_sequence(GenerateConfig(out=tmp, duration_s=args.duration, fps=15.0, seed=args.seed,
                                         environments=(args.env,)), 1)
        recording = tmp / "seq-0001.mcap"
        trained = load_trained(args.model) if args.model else None
        rrd = tmp / "replay.rrd"
        with ViewerOutput(rrd, blueprint=recording_blueprint(trained is not None)) as output:
            replay_recording(recording, output.rec, model=trained)
        # The frame to show: the target in view with its LEDs on, near the image centre and within 1.2 m,
        # after the first LED switches.
        seq = read_sequence(recording)
        labels = label_frames(seq, seq.calibration, 0.05, 0.15, (0.1, 1.2))
        centre = np.hypot(labels.u - seq.calibration.cx, labels.v - seq.calibration.cy)
        good = labels.visible & (labels.led == 1) & (np.arange(len(centre)) > len(centre) // 3)
        score = np.where(good, centre, np.inf)
        capture_ns = int(seq.capture_ns[int(np.argmin(score))])

        port = free_port()
        viewer = subprocess.Popen([str(rerun_binary()), "--headless", "--bind", "127.0.0.1", "--port", str(port),
                                   "--hide-welcome-screen", "--window-size", args.size],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 30
            while not _accepts(port):
                if viewer.poll() is not None or time.monotonic() > deadline:
                    raise SystemExit("the headless viewer did not start (no Vulkan driver? see the docstring)")
                time.sleep(0.1)
            client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
            client.open(str(rrd))
            time.sleep(2)  # let the file load before moving the cursor
            client.set_time(E.TIMELINE_TIME, timestamp=np.datetime64(capture_ns, "ns"), play_state="paused")
            time.sleep(8)  # the start-up notifications fade out
            args.out.parent.mkdir(parents=True, exist_ok=True)
            client.save_screenshot(str(args.out.resolve()))
        finally:
            viewer.terminate()
            viewer.wait(10)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
