"""The tracker's gate on flown tracks: how many of the network's peaks `--tracker kalman` rejects, and whether the
rejected ones were wrong.

Reads `cfkit fly-track` recordings (any tracker): each prediction (`/observer/prediction`) against the target's
true image point of the same frame (`/observer/camera/annotations/truth`, from the motion capture), and replays
the predictions, at their capture times, through `cfkit.track.tracker.TargetTracker` for each process noise
`--accel-psd` given (the measurement noise is the recording's own `track_meas_noise_px`, else `--noise`). Per
value: the share of peaks rejected, how many of the rejected were more than `--wrong-px` off the truth, and how
many such wrong peaks the track accepted. A gate
matched to the flight rejects about 5 % of good peaks (the chi-square 0.95 bound) and keeps the wrong ones out;
far more than 5 % of good peaks rejected means the process model is too tight for the image motion in flight.
With `--tracker kalman` recordings the in-flight outcome counts are printed beside the replay.

    python benchmarks/tracker_gate.py FLIGHT.mcap [...] [--accel-psd 1e4 3e4 1e5] [--wrong-px 30]
        [--max-misses K] [--confirm-frames N]

`--max-misses` and `--confirm-frames` replay another track life (the defaults: `TrackerParams`'); each replay
also prints its outcomes. A replay is open loop: the flight's images came from the servo that flew it.
"""

from __future__ import annotations

import argparse
import math
from collections import Counter
from pathlib import Path

import numpy as np

from cfkit.io import recording as rec
from cfkit.io.recording_reader import open_recording
from cfkit.track.report import TRACK_METADATA, load_run
from cfkit.track.tracker import Outcome, TargetTracker, TrackerParams


def flown_predictions(path: Path) -> tuple[list[tuple[int, float, float, float, float]], float | None]:
    """The recording's predictions in order as `(capture ns, u, v, confidence, px off the truth or NaN)`, and its
    tracker's measurement noise (px; None if it flew without the tracker)."""
    recording = open_recording(path)
    truth = {}
    for message in recording.messages(rec.TOPIC_TRUTH_ANNOTATIONS):
        annotation = message.decode()
        if annotation.points and annotation.points[0].points:
            points = annotation.points[0].points
            truth[annotation.points[0].timestamp.ToNanoseconds()] = (np.mean([p.x for p in points]),
                                                                     np.mean([p.y for p in points]))
    predictions = []
    for message in recording.messages(rec.TOPIC_PREDICTION):
        p = message.decode()
        stamp = p.timestamp.ToNanoseconds()
        true = truth.get(stamp)
        predictions.append((stamp, p.u, p.v, p.confidence,
                            math.hypot(p.u - true[0], p.v - true[1]) if true is not None else math.nan))
    noise = recording.metadata().get(TRACK_METADATA, {}).get("track_meas_noise_px")
    return predictions, float(noise) if noise else None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", type=Path, nargs="+", help="cfkit fly-track recordings")
    parser.add_argument("--accel-psd", type=float, nargs="+", default=[1e4, 3e4, 1e5],
                        help="process noise values to replay, px^2/s^3 (TrackerParams.accel_psd_px2_per_s3)")
    parser.add_argument("--noise", type=float, default=TrackerParams().meas_noise_px,
                        help="measurement noise for recordings that do not name theirs, px")
    parser.add_argument("--min-confidence", type=float, default=0.2)
    parser.add_argument("--wrong-px", type=float, default=30.0, help="a peak this far off the truth is wrong")
    parser.add_argument("--max-misses", type=int, default=TrackerParams().max_misses, help="K of the replays")
    parser.add_argument("--confirm-frames", type=int, default=TrackerParams().confirm_frames, help="N of the replays")
    args = parser.parse_args()

    flights = [flown_predictions(path) for path in args.recordings]
    peaks = sum(len(p) for p, _ in flights)
    wrong = sum(e > args.wrong_px for p, _ in flights for *_, e in p)
    confident_wrong = sum(e > args.wrong_px and c >= args.min_confidence for p, _ in flights for *_, c, e in p)
    print(f"{len(flights)} recordings, {peaks} predictions, {wrong} more than {args.wrong_px:g} px off the truth "
          f"({confident_wrong} of them confident)")
    flown = Counter()
    for path in args.recordings:
        flown.update(load_run(path).track_outcomes)
    if flown:
        total = sum(flown.values())
        print(f"in flight: {flown['rejected']} of {total} outcomes rejected ({flown['rejected'] / total:.1%}); "
              + ", ".join(f"{count} {name}" for name, count in flown.items() if count))
    default = TrackerParams().accel_psd_px2_per_s3
    for q in args.accel_psd:
        outcomes, rejected_wrong, accepted_wrong = Counter(), 0, 0
        for predictions, noise in flights:
            tracker = TargetTracker(TrackerParams(meas_noise_px=noise or args.noise, accel_psd_px2_per_s3=q,
                                                  max_misses=args.max_misses, confirm_frames=args.confirm_frames))
            for stamp, u, v, confidence, off in predictions:
                outcome = tracker.step(round(stamp / 1e6) & 0xFFFFFFFF, u, v, confidence >= args.min_confidence)
                outcomes[outcome.name.lower()] += 1
                rejected_wrong += outcome == Outcome.REJECTED and off > args.wrong_px
                accepted_wrong += outcome == Outcome.ACCEPTED and off > args.wrong_px
        rejected = outcomes["rejected"]
        counts = ", ".join(f"{outcomes[o.name.lower()]} {o.name.lower()}" for o in Outcome)
        print(f"replayed at accel_psd {q:g} px^2/s^3{' (the default)' if q == default else ''}, K {args.max_misses}, "
              f"N {args.confirm_frames}: {rejected} of {peaks} rejected ({rejected / peaks:.1%}), {rejected_wrong} of "
              f"them wrong; {accepted_wrong} wrong peaks accepted; {counts}")


if __name__ == "__main__":
    main()
