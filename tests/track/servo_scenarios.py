"""The servo controller's shared test vectors: scenarios (inputs) and the Python twin's setpoints (outputs),
written to `firmware_app/stm32/test_vectors/servo.json`, which the C core must reproduce to float tolerance.

Regenerate after changing the controller: `python -m tests.track.servo_scenarios`.

Times are integer milliseconds (the C core's clock; the Python twin gets seconds). Inputs keep clear of every
decision boundary (ages within 1 ms of a timeout, heights at the landing height, confidences at the
threshold), so single and double precision take the same branches.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, fields
from pathlib import Path

from cfkit.track.servo import ObserverState, Prediction, ServoController, ServoParams
from cfkit.track.tracker import TrackerParams
from tests.track.track_scenarios import C_NAMES, c_params

VECTORS = Path(__file__).resolve().parents[2] / "firmware_app/stm32/test_vectors/servo.json"
FORMAT_VERSION = 1


def _params(**overrides) -> dict:
    """Params in the C core's units (ms); `track` a `TrackerParams`."""
    p = {f.name: getattr(ServoParams(), f.name) for f in fields(ServoParams)}
    p.update(overrides)
    return {
        "k_lateral": p["k_lateral_mps_per_px"], "k_vertical": p["k_vertical_mps_per_px"],
        "max_speed": p["max_speed_mps"], "target_u": p["target_u_px"], "target_v": p["target_v_px"],
        "min_confidence": p["min_confidence"], "hover_after_ms": round(p["hover_after_s"] * 1000),
        "land_after_ms": round(p["land_after_s"] * 1000), "land_speed": p["land_speed_mps"],
        "landed_height": p["landed_height_m"], "tracker": int(p["tracker"]), "track": c_params(p["track"]),
    }


def _to_python(params: dict) -> ServoParams:
    return ServoParams(k_lateral_mps_per_px=params["k_lateral"], k_vertical_mps_per_px=params["k_vertical"],
                       max_speed_mps=params["max_speed"], target_u_px=params["target_u"],
                       target_v_px=params["target_v"], min_confidence=params["min_confidence"],
                       hover_after_s=params["hover_after_ms"] / 1000, land_after_s=params["land_after_ms"] / 1000,
                       land_speed_mps=params["land_speed"], landed_height_m=params["landed_height"],
                       tracker=bool(params["tracker"]),
                       track=TrackerParams(**{name: params["track"][c] for name, c in C_NAMES.items()}))


def _state(t_ms: int, x: float, y: float, z: float, yaw: float) -> dict:
    return {"time_ms": t_ms, "x": round(x, 4), "y": round(y, 4), "z": round(z, 4), "yaw": round(yaw, 4)}


def _pred(t_ms: int, u: float, v: float, confidence: float, frame: int) -> dict:
    return {"time_ms": t_ms, "u": round(u, 3), "v": round(v, 3), "confidence": confidence, "led": 0.75,
            "frame_id": frame}


def _scenarios() -> list[dict]:
    out = []

    # Target moving on a circle around the image centre, predictions every 48 ms (21 fps), yaw 0.6 rad.
    ops = [{"op": "update", "state": _state(0, 0, 0, 1, 0.6)}, {"op": "engage", "state": _state(0, 0, 0, 1, 0.6)}]
    for i in range(60):
        t = 10 + 50 * i
        pred = _pred(t - 3, 160 + 90 * math.cos(i / 6), 160 + 60 * math.sin(i / 5), 0.9, i) if i % 2 == 0 else None
        ops.append({"op": "update", "state": _state(t, 0.01 * i, -0.02 * i, 1 + 0.005 * i, 0.6), "prediction": pred})
    out.append({"name": "track-moving-target", "params": _params(tracker=False), "ops": ops})

    # Far off-centre: the speed saturates; yaw pi/2 maps lateral motion onto world x.
    ops = [{"op": "engage", "state": _state(0, 1, 2, 1.2, math.pi / 2)}]
    for i, (u, v) in enumerate([(319, 5), (0, 319), (160, 160), (200, 160), (160, 100)]):
        t = 100 + 100 * i
        pred = _pred(t - 7, u, v, 0.95, i)
        ops.append({"op": "update", "state": _state(t, 1, 2, 1.2, math.pi / 2), "prediction": pred})
    out.append({"name": "saturation-and-yaw", "params": _params(max_speed_mps=0.4, tracker=False), "ops": ops})

    # Predictions stop for about 2.3 s: track, hover after 750 ms (holding where it was), track again.
    ops = [{"op": "engage", "state": _state(0, 0, 0, 1, -0.3)}]
    for i in range(70):
        t = 20 * i + 5
        gap = 20 <= i < 85
        pred = None if gap or i % 3 else _pred(t - 2, 130, 190, 0.8, i)
        ops.append({"op": "update", "state": _state(t, 0.002 * i, 0.003 * i, 1.0, -0.3), "prediction": pred})
    for i in range(70, 100):
        t = 20 * i + 5 + 1300
        pred = _pred(t - 2, 170, 150, 0.8, i) if i % 3 == 0 else None
        ops.append({"op": "update", "state": _state(t, 0.5, 0.4, 1.1, -0.3), "prediction": pred})
    out.append({"name": "dropout-hover-resume", "params": _params(tracker=False), "ops": ops})

    # Predictions keep coming but with low confidence: the target is lost -> hover -> land -> stop.
    ops = [{"op": "engage", "state": _state(0, 0.2, 0.1, 0.8, 0.0)}]
    z = 0.8
    for i in range(60):
        t = 50 * i + 7
        if i > 40:
            z -= 0.047
        pred = _pred(t - 4, 200, 120, 0.9 if i < 5 else 0.3, i)
        ops.append({"op": "update", "state": _state(t, 0.2, 0.1, z, 0.0), "prediction": pred})
    out.append({"name": "target-lost-lands", "params": _params(land_after_s=1.5, tracker=False), "ops": ops})

    # Disengage mid-track and engage again (fresh state: no stale prediction carried over).
    ops = [{"op": "engage", "state": _state(0, 0, 0, 1, 1.0)}]
    for i in range(10):  # confidence exactly at the threshold counts
        pred = _pred(10 * i, 100, 220, 0.5, i)
        ops.append({"op": "update", "state": _state(10 * i + 1, 0, 0, 1, 1.0), "prediction": pred})
    ops.append({"op": "disengage"})
    ops.append({"op": "update", "state": _state(120, 0, 0, 1, 1.0), "prediction": _pred(119, 100, 220, 0.9, 99)})
    ops.append({"op": "engage", "state": _state(130, 0.3, 0.3, 1.4, -1.0)})
    ops.append({"op": "update", "state": _state(140, 0.3, 0.3, 1.4, -1.0)})
    ops.append({"op": "update", "state": _state(150, 0.3, 0.3, 1.4, -1.0), "prediction": _pred(149, 300, 10, 0.9, 100)})
    out.append({"name": "disengage-and-engage-again", "params": _params(min_confidence=0.5, tracker=False), "ops": ops})

    # The tracker on: the same circling target, steered on the filter's point (acquired after N frames).
    moving = out[0]["ops"]
    out.append({"name": "tracker-moving-target", "params": _params(tracker=True), "ops": moving})

    # The tracker on: a hovering target; a one-frame confident jump holds the position instead of chasing it,
    # the next peak on the target resumes; a jump that stays drops the track after K rejections, and N peaks
    # there acquire it again; unconfident frames coast; engaging again starts with no track.
    ops = [{"op": "engage", "state": _state(0, 0.0, 0.0, 1.0, 0.2)}]
    spots = [(170, 150)] * 12 + [(300, 40)] + [(171, 151)] * 4 + [(40, 280)] * 10 + [(41, 281)] * 2
    for i, (u, v) in enumerate(spots):
        t = 40 * i + 10
        confidence = 0.1 if 25 <= i < 27 else 0.9
        ops.append({"op": "update", "state": _state(t + 3, 0.01 * i, -0.005 * i, 1.0, 0.2),
                    "prediction": {**_pred(t, u + 0.5 * (i % 3), v - 0.3 * (i % 2), 0.9, i),
                                   "confidence": confidence}})
        ops.append({"op": "update", "state": _state(t + 20, 0.01 * i, -0.005 * i, 1.0, 0.2)})
    ops.append({"op": "engage", "state": _state(2000, 0.1, 0.1, 1.2, 0.2)})
    ops.append({"op": "update", "state": _state(2010, 0.1, 0.1, 1.2, 0.2), "prediction": _pred(2005, 40, 280, 0.9,
                                                                                              99)})
    out.append({"name": "tracker-jump-holds-then-reacquires",
                "params": _params(tracker=True, track=TrackerParams(max_misses=4, confirm_frames=3)), "ops": ops})
    return out


def _check_clear_of_boundaries(scenario: dict) -> None:
    params = scenario["params"]
    last_valid = engage = None
    for op in scenario["ops"]:
        if op["op"] == "engage":
            engage, last_valid = op["state"]["time_ms"], None
        if op["op"] != "update" or engage is None:
            continue
        pred = op.get("prediction")
        if pred is not None:
            assert abs(pred["confidence"] - params["min_confidence"]) > 1e-3 or \
                pred["confidence"] == params["min_confidence"]
            if pred["confidence"] >= params["min_confidence"]:
                last_valid = pred["time_ms"]
        age = op["state"]["time_ms"] - (last_valid if last_valid is not None else engage)
        assert age not in (params["hover_after_ms"], params["land_after_ms"]), scenario["name"]
        assert abs(op["state"]["z"] - params["landed_height"]) > 1e-3, scenario["name"]


def run_python(scenario: dict, with_track: bool = False) -> list[dict]:
    """The Python twin's setpoint after every update op (`with_track`: and under "track" the tracker's status,
    the newest prediction's outcome and the filter's point, as `cfk_servo_track_state` gives them)."""
    controller = ServoController(_to_python(scenario["params"]))
    results = []
    for op in scenario["ops"]:
        if op["op"] == "engage":
            s = op["state"]
            controller.engage(ObserverState(s["time_ms"] / 1000, s["x"], s["y"], s["z"], s["yaw"]))
        elif op["op"] == "disengage":
            controller.disengage()
        else:
            s, p = op["state"], op.get("prediction")
            prediction = None if p is None else Prediction(p["time_ms"] / 1000, p["u"], p["v"], p["confidence"],
                                                           p["led"], p["frame_id"])
            sp = controller.update(ObserverState(s["time_ms"] / 1000, s["x"], s["y"], s["z"], s["yaw"]), prediction)
            row = asdict(sp)
            row["mode"], row["kind"] = int(sp.mode), int(sp.kind)
            if with_track:
                track = controller.track_state()
                row["track"] = {"status": int(track.status), "outcome": int(track.outcome), "u": track.u_px,
                                "v": track.v_px}
            results.append(row)
    return results


def build_vectors() -> dict:
    scenarios = _scenarios()
    for scenario in scenarios:
        _check_clear_of_boundaries(scenario)
        scenario["expected"] = run_python(scenario)
    return {"format_version": FORMAT_VERSION, "units": "ms, px, m, m/s, rad; world frame", "scenarios": scenarios}


def main() -> None:
    VECTORS.write_text(json.dumps(build_vectors(), indent=1) + "\n")


if __name__ == "__main__":
    main()
