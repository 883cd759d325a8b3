"""Distractors on the simulator: how often the servo would steer on a wrong point with and without the tracker.

Open loop: simulated sequences (`cfkit sim generate`, seeded, the target's LEDs on, rooms with LED-like point
lights) are run through a trained network frame by frame, and each frame's prediction is fed, at its capture time,
to two servo twins, one with `--tracker kalman`, one with `--tracker none`, on an observer that does not move.
Per twin: the share of the frames with the target in view on which it steers (TRACK), the share of all frames it
steers on on a point more than `--wrong-px` from the true one or with the target out of view (chasing something
else), and the median steering error in view. The
network's own confidently-wrong share is printed beside them. The closed loop is `benchmarks/fly_track.py`.

    python benchmarks/tracker_distractor.py --model RUN [--env office warehouse] [--sequences 4] [--duration 10]
        [--fps 21] [--seed 0] [--accel-psd Q]
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from cfkit.track.servo import Mode, ObserverState, Prediction, ServoController, ServoParams


def replay(servo: ServoController, times_s: np.ndarray, predictions: list) -> tuple[np.ndarray, np.ndarray]:
    """Feed the predictions to the servo at their times (observer fixed at 1 m, yaw 0); per frame whether it
    steered (TRACK) and the image point it steered on (px; NaN when not)."""
    servo.engage(ObserverState(float(times_s[0]) - 0.01, 0.0, 0.0, 1.0, 0.0))
    steered = np.zeros(len(times_s), bool)
    points = np.full((len(times_s), 2), np.nan)
    p = servo.params
    for i, (t, pred) in enumerate(zip(times_s, predictions, strict=True)):
        sp = servo.update(ObserverState(float(t), 0.0, 0.0, 1.0, 0.0),
                          Prediction(float(t), pred.u_px, pred.v_px, pred.confidence, pred.led_probability, i))
        if sp.mode == Mode.TRACK:
            steered[i] = True
            points[i] = (sp.err_u_px + p.target_u_px, sp.err_v_px + p.target_v_px)
    return steered, points


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", type=Path, required=True, help="run directory of the network (cfkit train)")
    parser.add_argument("--env", nargs="+", default=["mocap-lab", "office", "warehouse"])
    parser.add_argument("--sequences", type=int, default=6)
    parser.add_argument("--duration", type=float, default=10.0, help="per sequence, s")
    parser.add_argument("--fps", type=float, default=21.0, help="camera rate (the GAP8's is 21)")
    parser.add_argument("--distance", type=float, nargs=2, default=(0.35, 0.9), help="target distance range, m")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--wrong-px", type=float, default=30.0, help="a steering point this far off is wrong")
    parser.add_argument("--accel-psd", type=float, default=None,
                        help="the tracker's process noise, px^2/s^3 (default: TrackerParams')")
    args = parser.parse_args()

    from cfkit.dataset.labels import read_sequence
    from cfkit.record.generate import GenerateConfig, generate
    from cfkit.track.inference import held_out_residuals, make_predictor
    from cfkit.track.tracker import TrackerParams, noise_from_residuals

    params = ServoParams()
    totals = {name: {"visible": 0, "steered": 0, "steered_all": 0, "wrong": 0, "errors": []}
              for name in ("kalman", "none")}
    confident = confident_wrong = 0
    with tempfile.TemporaryDirectory() as tmp:
        generate(GenerateConfig(out=Path(tmp), sequences=args.sequences, duration_s=args.duration, fps=args.fps,
                                seed=args.seed, environments=tuple(args.env), led_mode="on",
                                distance_range_m=tuple(args.distance)))
        paths = sorted(Path(tmp).glob("*.mcap"))
        frame_size = read_sequence(paths[0], images=False).image_size
        predictor = make_predictor(args.model, frame_size)
        residuals = held_out_residuals(args.model, frame_size)  # as fly-track: the run's, else the default
        track = params.track if residuals is None else TrackerParams(meas_noise_px=noise_from_residuals(residuals))
        if args.accel_psd is not None:
            track = replace(track, accel_psd_px2_per_s3=args.accel_psd)
        twins = {"kalman": ServoController(replace(params, tracker=True, track=track)),
                 "none": ServoController(replace(params, tracker=False))}
        for path in paths:
            seq = read_sequence(path)
            truth = np.array([seq.ground_truth.get(int(f), (np.nan, np.nan, False, 0))[:3] for f in seq.frame_ids],
                             float)
            visible = truth[:, 2] > 0
            predictions = [predictor(image) for image in seq.images]
            times_s = seq.capture_ns / 1e9
            for pred, (u, v, seen) in zip(predictions, truth, strict=True):
                if pred.confidence >= params.min_confidence:
                    confident += 1
                    confident_wrong += not (seen and np.hypot(pred.u_px - u, pred.v_px - v) <= args.wrong_px)
            for name, servo in twins.items():
                steered, points = replay(servo, times_s, predictions)
                off = np.hypot(points[:, 0] - truth[:, 0], points[:, 1] - truth[:, 1])
                t = totals[name]
                t["visible"] += int(visible.sum())
                t["steered"] += int((steered & visible).sum())
                t["steered_all"] += int(steered.sum())
                t["wrong"] += int((steered & (~visible | ~(off <= args.wrong_px))).sum())
                t["errors"] += off[steered & visible].tolist()
    print(f"{args.sequences} sequences x {args.duration:g} s at {args.fps:g} fps in {', '.join(args.env)}, seed "
          f"{args.seed}; network {args.model}: {confident} confident predictions, "
          f"{100 * confident_wrong / max(confident, 1):.1f} % of them more than {args.wrong_px:g} px off; "
          f"tracker noise {track.meas_noise_px:.1f} px ({'default' if residuals is None else 'held-out residuals'})")
    print(f"{'tracker':8} {'steers (% of visible)':>22} {'on a wrong point (% of steered)':>32} {'median err px':>14}")
    for name, t in totals.items():
        print(f"{name:8} {100 * t['steered'] / max(t['visible'], 1):22.1f} "
              f"{100 * t['wrong'] / max(t['steered_all'], 1):32.1f} "
              f"{np.median(t['errors']) if t['errors'] else float('nan'):14.1f}")


if __name__ == "__main__":
    main()
