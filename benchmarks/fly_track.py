"""Closed-loop tracking on the simulator: the tracking error of LED-P-30 against BAS-30 on the same trajectory
and seeds (the paper: 4.2 cm vs 11.9 cm), and the ground loop's latency from frame capture to setpoint (target:
under 50 ms).

Each run flies `cfkit fly-track` (the library call, ground mode, float network) against `cfkit sim serve` in
this process (the mocap lab unless `--env` names another room, 15 fps, over UDP, TCP and sim://), once per seed,
then `cfkit track-report`'s figures of every flight (with `--tracker kalman`, what the tracker did). Give the
two trained run directories (`cfkit train` on a dataset of the mocap lab, e.g. the
sim-mini recipe, with `--labeled-fraction 0.3`):

    python benchmarks/fly_track.py --ledp runs/led-p-30 --bas runs/bas-30 [--seeds 0 1 2] [--duration 30]
        [--distance 0.8] [--tracker kalman|none] [--track-accel PSD] [--env mocap-lab|office|warehouse]
        [--decoy LATERAL_M UP_M]

`--decoy` is the stress case of a distractor placed on purpose: when the tracking begins, a second Crazyflie
with its four LEDs lit stands still beside the target's start (offset along the observer's plane and up, m),
in every camera frame from then on and never labelled; a network that finds lit drones puts a peak on it too.

The figures are medians over the seeds of each run's mean error; the ratio is BAS-30 / LED-P-30 (the paper:
2.8). Nothing here trains: the comparison is only as good as the two networks given.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
from pathlib import Path

from cfkit.track.config import TRACKERS, TrackConfig


def fly(run: Path, out: Path, seed: int, duration_s: float, trajectory: str, distance_m: float, tracker: str,
        env: str = "mocap-lab", track_accel_psd: float = TrackConfig.track_accel_psd,
        decoy_m: tuple[float, float] | None = None):
    """One tracking flight on a fresh simulator in room `env` (with a lit decoy placed when the tracking begins,
    `decoy_m` from the target); its `TrackResult`."""
    from cfkit.sim.serve import ServeConfig, serve
    from cfkit.track.fly_track import fly_track

    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, env=env, seed=seed, fps=15.0,
                           inprocess=False)) as sim:
        config = TrackConfig(target=sim.crazyflies["target"], observer=sim.crazyflies["observer"],
                             camera=sim.camera, mocap=sim.mocap, out=out, model=run, trajectory=trajectory,
                             duration_s=duration_s, distance_m=distance_m, seed=seed, tracker=tracker,
                             track_accel_psd=track_accel_psd, fsync=False)

        def on_status(status) -> None:
            if decoy_m is not None and status.phase == "tracking" and not sim.world.decoys:
                with sim.runtime.lock:
                    sim.world.place_decoy(*decoy_m)

        return fly_track(config, on_status=on_status)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ledp", type=Path, required=True, help="LED-P-30 run directory")
    parser.add_argument("--bas", type=Path, required=True, help="BAS-30 run directory")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--duration", type=float, default=30.0, help="trajectory length, s")
    parser.add_argument("--trajectory", default="sweep")
    parser.add_argument("--tracker", default=TrackConfig.tracker, choices=TRACKERS,
                        help="what the servo steers on (fly-track --tracker)")
    parser.add_argument("--distance", type=float, default=TrackConfig.distance_m,
                        help="the target's distance from the camera at the start, m (keep it within the distances "
                             "the networks were trained on: sim-mini's are 0.15-0.6 m)")
    parser.add_argument("--track-accel", type=float, default=TrackConfig.track_accel_psd,
                        help="the tracker's process noise, px^2/s^3 (fly-track --track-accel)")
    parser.add_argument("--env", default="mocap-lab", help="the simulated room (office and warehouse have lamps "
                                                             "and screens that draw a network's peak away)")
    parser.add_argument("--decoy", type=float, nargs=2, default=None, metavar=("LATERAL_M", "UP_M"),
                        help="a lit decoy drone this far from the target's start when the tracking begins")
    parser.add_argument("--out", type=Path, default=None, help="keep the recordings here (default: a temp dir)")
    args = parser.parse_args()

    from cfkit.track.report import describe, format_table, load_run

    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        figures: dict[str, list] = {}
        paths = []
        for name, run in (("led-p-30", args.ledp), ("bas-30", args.bas)):
            for seed in args.seeds:
                path = out / f"{name}-seed{seed}.mcap"
                result = fly(run, path, seed, args.duration, args.trajectory, args.distance, args.tracker, args.env,
                             args.track_accel, args.decoy)
                paths.append(path)
                figures.setdefault(name, []).append(result)
                print(f"{name} seed {seed}: {result.reason}; error mean {result.error_mean_m * 100:.1f} cm, std "
                      f"{result.error_std_m * 100:.1f} cm; latency median {result.latency_ms(50):.1f} ms, p95 "
                      f"{result.latency_ms(95):.1f} ms; {result.confident}/{result.predictions} confident",
                      flush=True)
        runs = [load_run(p) for p in paths]
        decoy = "" if args.decoy is None else f", a lit decoy at {args.decoy[0]:g} m beside, {args.decoy[1]:g} m up"
        print(f"\n{args.env}, --tracker {args.tracker}{decoy}:")
        print("\n".join(describe(run) for run in runs))
        print()
        print(format_table(runs))
        print()
        medians = {name: statistics.median(r.error_mean_m for r in results) for name, results in figures.items()}
        latencies = [lat for results in figures.values() for r in results for lat in r.latencies_ms]
        print(f"tracking error, median over {len(args.seeds)} seeds of the mean: LED-P-30 "
              f"{medians['led-p-30'] * 100:.1f} cm, BAS-30 {medians['bas-30'] * 100:.1f} cm, ratio BAS/LED-P "
              f"{medians['bas-30'] / medians['led-p-30']:.2f} (paper: 11.9 / 4.2 = 2.83; target: LED-P-30 lower)")
        latencies.sort()
        median = latencies[len(latencies) // 2]
        p95 = latencies[int(0.95 * (len(latencies) - 1))]
        print(f"ground loop latency capture -> setpoint over {len(latencies)} frames: median {median:.1f} ms, p95 "
              f"{p95:.1f} ms (target under 50 ms: {'met' if median < 50 else 'NOT met'})")


if __name__ == "__main__":
    main()
