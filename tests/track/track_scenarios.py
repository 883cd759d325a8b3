"""The tracker's shared test vectors: frames (inputs) and the Python twin's state after each (outputs), written to
`firmware_app/stm32/test_vectors/track.json`, which the C core must reproduce bit for bit (both are float32 in
the same order of operations).

Regenerate after changing the filter: `python -m tests.track.track_scenarios`.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from cfkit.track.tracker import TargetTracker, TrackerParams

VECTORS = Path(__file__).resolve().parents[2] / "firmware_app/stm32/test_vectors/track.json"
FORMAT_VERSION = 1

# TrackerParams field -> cfk_track_params_t field
C_NAMES = {"meas_noise_px": "meas_noise", "accel_psd_px2_per_s3": "accel_psd", "init_speed_px_per_s": "init_speed",
           "gate_chi2": "gate", "max_misses": "max_misses", "confirm_frames": "confirm_frames"}


def c_params(params: TrackerParams) -> dict:
    """`params` as `cfk_track_params_t` fields."""
    return {C_NAMES[name]: value for name, value in asdict(params).items()}


def _frame(t_ms: int, u: float, v: float, confident: bool = True) -> dict:
    return {"time_ms": t_ms, "u": round(float(u), 3), "v": round(float(v), 3), "confident": confident}


def _scenarios() -> list[dict]:
    rng = np.random.default_rng(24)
    out = []

    # A target crossing the image at constant velocity, peaks with 3 px noise, 48 ms apart; four unconfident
    # frames in the middle (coasting), then more of the same.
    frames = []
    for i in range(50):
        t = 30 + 48 * i
        u, v = 60 + 0.08 * (t - 30), 200 - 0.04 * (t - 30)
        frames.append(_frame(t, u + rng.normal(0, 3), v + rng.normal(0, 3), not 20 <= i < 24))
    out.append({"name": "constant-velocity", "params": TrackerParams(), "frames": frames})

    # Hovering target: a one-frame jump far beyond the gate (rejected), then a peak that stays elsewhere: K
    # rejections drop the track, and N frames there acquire it again.
    frames = [_frame(20 * i, 160 + rng.normal(0, 2), 150 + rng.normal(0, 2)) for i in range(15)]
    frames.append(_frame(300, 260, 40))
    frames += [_frame(320 + 20 * i, 160 + rng.normal(0, 2), 150 + rng.normal(0, 2)) for i in range(5)]
    frames += [_frame(420 + 20 * i, 40 + rng.normal(0, 2), 280 + rng.normal(0, 2)) for i in range(12)]
    out.append({"name": "jump-drop-reacquire", "params": TrackerParams(), "frames": frames})

    # Acquisition broken: peaks that hop, an unconfident frame; then N that persist. Tighter r, N = 4, K = 2.
    params = TrackerParams(meas_noise_px=4.0, accel_psd_px2_per_s3=2000.0, confirm_frames=4, max_misses=2)
    hops = [(100, 100), (220, 90), (222, 92), (224, 93), (60, 250), (61, 251)]
    frames = [_frame(50 * i, u, v) for i, (u, v) in enumerate(hops)]
    frames.append(_frame(300, 0, 0, confident=False))
    frames += [_frame(350 + 50 * i, 62 + 2 * i, 252 + i) for i in range(6)]
    frames += [_frame(650 + 50 * i, 0, 0, confident=False) for i in range(3)]
    out.append({"name": "acquisition-needs-persistence", "params": params, "frames": frames})

    # Across the wrap of the millisecond clock; N = 1 confirms on the first peak.
    start = 2**32 - 130
    frames = [_frame((start + 40 * i) % 2**32, 100 + 2.0 * i, 120 - 1.0 * i) for i in range(8)]
    out.append({"name": "clock-wrap", "params": TrackerParams(confirm_frames=1, gate_chi2=9.21), "frames": frames})
    return out


def run_python(scenario: dict) -> list[dict]:
    """The Python twin's outcome and state after every frame."""
    tracker = TargetTracker(scenario["params"])
    rows = []
    for f in scenario["frames"]:
        outcome = tracker.step(f["time_ms"], f["u"], f["v"], f["confident"])
        rows.append(state_row(int(outcome), tracker))
    return rows


def state_row(outcome: int, tracker: TargetTracker) -> dict:
    """The fields of `cfk_track_t` the C test compares, from the twin."""
    (pu, pv), (vu, vv) = tracker.position, tracker.velocity
    cu, cv = tracker.covariance()
    return {"outcome": outcome, "status": int(tracker.status), "hits": tracker.hits, "misses": tracker.misses,
            "last_ms": tracker.last_ms, "d2": float(tracker.d2),
            "axis": [{"p": pu, "v": vu, "p00": cu[0], "p01": cu[1], "p11": cu[2]},
                     {"p": pv, "v": vv, "p00": cv[0], "p01": cv[1], "p11": cv[2]}]}


def build_vectors() -> dict:
    scenarios = []
    for scenario in _scenarios():
        expected = run_python(scenario)
        scenarios.append({"name": scenario["name"], "params": c_params(scenario["params"]),
                          "frames": scenario["frames"], "expected": expected})
    return {"format_version": FORMAT_VERSION, "units": "ms, px, px/s; float32 values", "scenarios": scenarios}


def main() -> None:
    VECTORS.write_text(json.dumps(build_vectors(), indent=1) + "\n")


if __name__ == "__main__":
    main()
