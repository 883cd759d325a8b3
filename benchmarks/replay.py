"""Speed and memory of `cfkit replay`: frames/s to a .rrd file, with and without `--model`.

Generates a simulated recording once (not timed) and a run directory with an untrained model of the
reference variant (inference costs the same as a trained one). Each measurement runs in a fresh process
(the same library calls as the command: `check_replayable`, `ViewerOutput`, `replay_recording`) so its
peak RSS is its own. The memory line replays a recording and the same recording repeated 8x in a row:
replay streams the frames, so the peak should barely move.
Run: `python benchmarks/replay.py [--duration 30] [--fps 15] [--repeats 3]`.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def child(recording: str, out: str, model: str | None) -> None:
    """One timed replay; prints a JSON line."""
    from cfkit.learn.run import load_trained
    from cfkit.viz.blueprint import recording_blueprint
    from cfkit.viz.output import ViewerOutput
    from cfkit.viz.replay import check_replayable, replay_recording

    trained = load_trained(model) if model else None
    start = time.perf_counter()
    check_replayable(recording, trained)
    with ViewerOutput(Path(out), blueprint=recording_blueprint(trained is not None)) as output:
        stats = replay_recording(recording, output.rec, model=trained)
    seconds = time.perf_counter() - start  # includes the final flush of the .rrd
    print(json.dumps({"frames": stats.frames, "seconds": seconds,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "rrd_mb": Path(out).stat().st_size / 1e6}))


def measure(recording: Path, out: Path, model: Path | None) -> dict:
    command = [sys.executable, __file__, "--child", str(recording), str(out)] + ([str(model)] if model else [])
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def repeat_recording(source: Path, destination: Path, times: int) -> None:
    """The recording `times` times in a row, shifted in time (a longer flight without rendering it)."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(source, "rb") as f:
        messages = list(make_reader(f).iter_messages())
    span = messages[-1][2].log_time - messages[0][2].log_time + 10**9
    with open(destination, "wb") as out:
        writer = Writer(out)
        writer.start()
        schemas, channels = {}, {}
        for k in range(times):
            for schema, channel, message in messages:
                if schema.id not in schemas:
                    schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
                if channel.id not in channels:
                    channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                                   schemas[schema.id])
                writer.add_message(channels[channel.id], message.log_time + k * span, message.data,
                                   message.publish_time + k * span, message.sequence)
        writer.finish()


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        child(sys.argv[2], sys.argv[3], sys.argv[4] if len(sys.argv) > 4 else None)
        return
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--fps", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    from cfkit.learn.model import LedPretextFCN
    from cfkit.learn.run import save_weights, write_config
    from cfkit.record.generate import GenerateConfig, generate_sequence

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print(f"generating one sequence of {args.duration:g} s at {args.fps:g} fps ...")
        generate_sequence(GenerateConfig(out=tmp, duration_s=args.duration, fps=args.fps, seed=1), 0)
        recording = tmp / "seq-0000.mcap"
        run = tmp / "run"
        run.mkdir()
        save_weights(run, LedPretextFCN("reference").state_dict())
        write_config(run, {"variant": "reference", "image_size": [320, 320], "strategy": "LED-P"})
        for label, model in (("without --model", None), ("with --model (reference variant, torch CPU)", run)):
            results = [measure(recording, tmp / "out.rrd", model) for _ in range(args.repeats)]
            rates = [r["frames"] / r["seconds"] for r in results]
            print(f"cfkit replay {label}: {results[0]['frames']} frames of 320x320, median "
                  f"{float(np.median(rates)):.0f} frames/s (runs {', '.join(f'{r:.0f}' for r in rates)}), "
                  f".rrd {results[0]['rrd_mb']:.0f} MB")
        long = tmp / "long.mcap"
        repeat_recording(recording, long, 8)
        short_run, long_run = measure(recording, tmp / "s.rrd", None), measure(long, tmp / "l.rrd", None)
        print(f"memory: peak RSS {short_run['peak_rss_mb']:.0f} MB for {short_run['frames']} frames, "
              f"{long_run['peak_rss_mb']:.0f} MB for {long_run['frames']} frames "
              f"({long_run['frames'] * 320 * 320 / 1e6:.0f} MB of pixels)")


if __name__ == "__main__":
    main()
