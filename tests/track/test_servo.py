"""The visual-servo controller: behaviour of the Python twin, by hand, and the C core agreeing with it on the
shared test vectors."""

import json
import math
import subprocess
from dataclasses import fields

import pytest

from cfkit.deploy import ccore
from cfkit.deploy.message import ResultMessage
from cfkit.track.servo import Mode, ObserverState, Prediction, ServoController, ServoParams, SetpointKind
from cfkit.track.tracker import Outcome, TrackerParams
from tests.track import cworkers
from tests.track.servo_scenarios import VECTORS, build_vectors, run_python
from tests.track.track_scenarios import c_params


def _at(t, x=0.0, y=0.0, z=1.0, yaw=0.0):
    return ObserverState(t, x, y, z, yaw)


def test_image_error_moves_the_observer_towards_the_target_at_constant_yaw():
    servo = ServoController(ServoParams(k_lateral_mps_per_px=0.01, k_vertical_mps_per_px=0.02, max_speed_mps=5,
                                        tracker=False))
    servo.engage(_at(0.0))
    # target 20 px right of and 10 px below the centre, observer facing world +x
    sp = servo.update(_at(0.01), Prediction(0.01, 180, 170, 0.9))
    assert sp.mode == Mode.TRACK and sp.kind == SetpointKind.VELOCITY
    assert (sp.err_u_px, sp.err_v_px) == (20, 10)
    assert sp.vy_mps == pytest.approx(-0.2)  # right = -y when facing +x
    assert sp.vz_mps == pytest.approx(-0.2)  # target below: descend
    assert sp.vx_mps == pytest.approx(0.0) and sp.yaw_rad == 0.0
    turned = ServoController(servo.params)
    turned.engage(_at(0.0, yaw=math.pi / 2))  # facing +y: "right" is world +x
    sp = turned.update(_at(0.01, yaw=0.3), Prediction(0.01, 180, 160, 0.9))
    assert sp.vx_mps == pytest.approx(0.2) and sp.vy_mps == pytest.approx(0.0, abs=1e-12)
    assert sp.yaw_rad == pytest.approx(math.pi / 2)  # the yaw held since engage, not the current one


def test_speed_is_clamped_as_a_vector():
    servo = ServoController(ServoParams(k_lateral_mps_per_px=0.1, k_vertical_mps_per_px=0.1, max_speed_mps=0.5,
                                        tracker=False))
    servo.engage(_at(0.0))
    sp = servo.update(_at(0.01), Prediction(0.0, 0, 0, 1.0))  # top-left corner: equal components
    assert math.hypot(sp.vy_mps, sp.vz_mps) == pytest.approx(0.5)
    assert sp.vy_mps == pytest.approx(0.5 / math.sqrt(2)) and sp.vz_mps == pytest.approx(0.5 / math.sqrt(2))


def test_hover_after_750_ms_without_a_prediction_then_resume():
    servo = ServoController(ServoParams(tracker=False))
    servo.engage(_at(0.0))
    assert servo.update(_at(0.0)).kind == SetpointKind.POSITION  # nothing seen yet: hold
    assert servo.update(_at(0.1), Prediction(0.1, 100, 160, 0.9)).mode == Mode.TRACK
    assert servo.update(_at(0.85, x=0.2)).mode == Mode.TRACK  # 750 ms old: still fresh
    hover = servo.update(_at(0.86, x=0.3, y=0.1, z=1.2))
    assert hover.mode == Mode.HOVER and hover.kind == SetpointKind.POSITION
    assert (hover.x_m, hover.y_m, hover.z_m) == (0.3, 0.1, 1.2)  # where it was when the predictions stopped
    assert servo.update(_at(2.0, x=0.5)).x_m == 0.3  # keeps that position
    assert servo.update(_at(2.01), Prediction(2.0, 160, 160, 0.9)).mode == Mode.TRACK


def test_low_confidence_means_lost_and_lost_for_long_means_land_then_stop():
    servo = ServoController(ServoParams(land_after_s=2.0, land_speed_mps=0.25))
    servo.engage(_at(0.0, x=1.0, y=2.0, z=1.0))
    for t in (0.1, 0.5, 1.0, 1.9):
        sp = servo.update(_at(t, x=1.0, y=2.0), Prediction(t, 100, 100, 0.1))  # predictions, but not confident
    assert sp.mode == Mode.HOVER
    land = servo.update(_at(2.1, x=1.1, y=2.1, z=0.9), Prediction(2.1, 100, 100, 0.1))
    assert land.mode == Mode.LAND and land.kind == SetpointKind.DESCEND
    assert (land.x_m, land.y_m, land.vz_mps) == (1.1, 2.1, -0.25)
    # a confident prediction no longer brings it back: landing is final
    assert servo.update(_at(2.2, z=0.5), Prediction(2.2, 160, 160, 0.99)).mode == Mode.LAND
    assert servo.update(_at(3.0, z=0.09)).kind == SetpointKind.STOP
    assert servo.update(_at(3.1, z=0.5)).kind == SetpointKind.STOP
    servo.disengage()
    assert servo.update(_at(3.2)).kind == SetpointKind.NONE


def test_with_the_tracker_a_confident_jump_beyond_the_gate_holds_the_position_instead_of_chasing():
    servo = ServoController(ServoParams(k_lateral_mps_per_px=0.01, tracker=True,
                                        track=TrackerParams(confirm_frames=3, max_misses=3)))
    servo.engage(_at(0.0))
    modes = [servo.update(_at(0.05 * i + 0.01), Prediction(0.05 * i, 180, 160, 0.9)).mode for i in range(1, 4)]
    assert modes == [Mode.HOVER, Mode.HOVER, Mode.TRACK]  # acquired on the third persistent peak
    sp = servo.update(_at(0.21, x=0.05), Prediction(0.2, 181, 160, 0.9))
    assert sp.mode == Mode.TRACK and sp.err_u_px == pytest.approx(servo.tracker.position[0] - 160.0)
    assert 20.0 < sp.err_u_px < 21.0  # the filter's point, not the raw 21 px
    jump = servo.update(_at(0.26, x=0.06), Prediction(0.25, 20, 300, 0.95))  # confident, far off
    assert servo.last_outcome == Outcome.REJECTED
    assert jump.mode == Mode.HOVER and jump.kind == SetpointKind.POSITION and jump.x_m == 0.06  # held here
    assert servo.update(_at(0.3, x=0.07)).x_m == 0.06
    back = servo.update(_at(0.31, x=0.07), Prediction(0.3, 181, 160, 0.9))
    assert back.mode == Mode.TRACK and back.vy_mps < 0  # the target again: tracking resumes at once
    # A jump that stays: K rejections drop the track; it is followed only after N peaks there.
    t, modes = 0.3, []
    for _ in range(3 + 3):
        t += 0.05
        modes.append(servo.update(_at(t + 0.01), Prediction(t, 20, 300, 0.95)).mode)
    assert modes == [Mode.HOVER] * 5 + [Mode.TRACK]
    assert servo.update(_at(t + 0.02)).err_u_px == pytest.approx(-140.0, abs=0.5)


def test_with_the_tracker_a_brighter_decoy_does_not_hide_the_targets_peak():
    params = ServoParams(tracker=True, track=TrackerParams(confirm_frames=2, max_misses=2))
    for peaks_given in (True, False):
        servo = ServoController(params)
        servo.engage(_at(0.0))
        for i in range(1, 5):
            servo.update(_at(0.05 * i), Prediction(0.05 * i, 180, 160, 0.9))
        # A lit drone 100 px left has the frame's highest peak; the target's is the second, unconfident one third.
        peaks = ((80.0, 160.0, 0.95), (181.0, 161.0, 0.8), (300.0, 300.0, 0.1)) if peaks_given else ()
        modes = [servo.update(_at(0.25 + 0.05 * i), Prediction(0.25 + 0.05 * i, 80, 160, 0.95, peaks=peaks)).mode
                 for i in range(3)]
        if peaks_given:  # the track takes the target's peak: tracking goes on, on the target
            assert servo.last_outcome == Outcome.ACCEPTED and modes == [Mode.TRACK] * 3
            assert servo.tracker.position[0] == pytest.approx(180.5, abs=1.0)
        else:  # the argmax alone: rejected, held, and after K misses the track is gone
            assert modes[:2] == [Mode.HOVER] * 2 and servo.last_outcome == Outcome.ACQUIRING


def test_with_the_tracker_unconfident_frames_coast_on_the_filter_then_land_as_before():
    servo = ServoController(ServoParams(land_after_s=1.0, tracker=True,
                                        track=TrackerParams(confirm_frames=1, max_misses=4)))
    servo.engage(_at(0.0))
    for i in range(1, 11):  # moving right at 100 px/s
        servo.update(_at(0.05 * i), Prediction(0.05 * i, 160 + 5 * i, 160, 0.9))
    coast = servo.update(_at(0.55), Prediction(0.55, 0, 0, 0.05))
    assert servo.last_outcome == Outcome.COASTED and coast.mode == Mode.TRACK
    assert coast.err_u_px == pytest.approx(55.0, abs=1.5)  # predicted on, not the stale 50 px
    modes = [servo.update(_at(0.55 + 0.05 * i), Prediction(0.55 + 0.05 * i, 0, 0, 0.05)).mode for i in range(1, 4)]
    assert servo.last_outcome == Outcome.DROPPED and modes[-1] == Mode.HOVER
    assert servo.update(_at(1.6)).mode == Mode.LAND  # 1 s after the last accepted peak


def test_predictions_from_gap8_messages():
    msg = ResultMessage(frame_id=9, u_q4=2600, v_q4=1400, led_q16=65535, confidence_q16=32768)
    p = Prediction.from_message(msg, 12.5)
    assert (p.time_s, p.u_px, p.v_px, p.frame_id) == (12.5, 162.5, 87.5, 9)
    assert p.led_probability == 1.0 and p.confidence == pytest.approx(0.5, abs=1e-4)


def test_test_vectors_are_up_to_date():
    assert json.loads(VECTORS.read_text()) == build_vectors(), "run: python -m tests.track.servo_scenarios"


def test_c_core_reproduces_the_test_vectors(stm32_asan, sanitized_stm32):
    vectors = json.loads(VECTORS.read_text())
    assert len(vectors["scenarios"]) >= 5
    for scenario in vectors["scenarios"]:
        got = sanitized_stm32.submit(cworkers.run_scenario, stm32_asan, scenario).result(timeout=60)
        assert len(got) == len(scenario["expected"])
        for i, (c, py) in enumerate(zip(got, scenario["expected"], strict=True)):
            where = f"{scenario['name']} update {i}"
            assert (c["mode"], c["kind"]) == (py["mode"], py["kind"]), where
            for c_name, py_name in (("vx", "vx_mps"), ("vy", "vy_mps"), ("vz", "vz_mps"), ("x", "x_m"), ("y", "y_m"),
                                    ("z", "z_m"), ("yaw", "yaw_rad"), ("err_u", "err_u_px"), ("err_v", "err_v_px")):
                assert c[c_name] == pytest.approx(py[py_name], rel=1e-5, abs=1e-5), f"{where}: {c_name}"


def test_c_core_reports_the_track_as_the_python_twin_does(stm32_asan, sanitized_stm32):
    """`cfk_servo_track_state` (the app's tstat, tout, tru, trv logs) against the Python servo's tracker, every update
    of the tracker's scenarios."""
    scenarios = [s for s in json.loads(VECTORS.read_text())["scenarios"] if s["params"]["tracker"]]
    assert len(scenarios) >= 2
    seen = set()
    for scenario in scenarios:
        got = sanitized_stm32.submit(cworkers.run_scenario, stm32_asan, scenario, True).result(timeout=60)
        for i, (c, py) in enumerate(zip(got, run_python(scenario, with_track=True), strict=True)):
            c, py = c["track"], py["track"]
            where = f"{scenario['name']} update {i}"
            assert (c["status"], c["outcome"]) == (py["status"], py["outcome"]), where
            assert (c["u"], c["v"]) == pytest.approx((py["u"], py["v"]), rel=1e-5, abs=1e-4), where
            seen.add(Outcome(c["outcome"]))
    assert {Outcome.ACQUIRING, Outcome.ACCEPTED, Outcome.REJECTED} <= seen


def test_c_and_python_defaults_agree(stm32_asan, sanitized_stm32):
    c = sanitized_stm32.submit(cworkers.default_params, stm32_asan).result(timeout=60)
    py = {f.name: getattr(ServoParams(), f.name) for f in fields(ServoParams)}
    assert c["hover_after_ms"] == 750 and c["hover_after_ms"] == round(1000 * py["hover_after_s"])
    assert c["land_after_ms"] == round(1000 * py["land_after_s"])
    for c_name, py_name in (("k_lateral", "k_lateral_mps_per_px"), ("k_vertical", "k_vertical_mps_per_px"),
                            ("max_speed", "max_speed_mps"), ("target_u", "target_u_px"), ("target_v", "target_v_px"),
                            ("min_confidence", "min_confidence"), ("land_speed", "land_speed_mps"),
                            ("landed_height", "landed_height_m")):
        assert c[c_name] == pytest.approx(py[py_name], rel=1e-6), c_name
    assert c["tracker"] == int(py["tracker"])
    assert c["track"] == pytest.approx(c_params(py["track"]), rel=1e-6)


def test_c_core_survives_the_millisecond_clock_wrap(stm32_asan, sanitized_stm32):
    before_wrap = 2**32 - 200

    def state(t):
        return {"time_ms": t % 2**32, "x": 0.0, "y": 0.0, "z": 1.0, "yaw": 0.0}

    ops = [("engage", state(before_wrap), None),
           ("update", state(before_wrap + 100), {"time_ms": before_wrap + 100, "u": 170.0, "v": 160.0,
                                                 "confidence": 0.9, "led": 0.5, "frame_id": 1}),
           ("update", state(before_wrap + 700), None),  # 600 ms later, after the wrap: still tracking
           ("update", state(before_wrap + 900), None)]  # 800 ms: hover
    got = sanitized_stm32.submit(cworkers.run_ops, stm32_asan, {"tracker": 0}, ops).result(timeout=60)
    assert [g["mode"] for g in got] == [Mode.TRACK, Mode.TRACK, Mode.HOVER]


def test_stm32_api_check_runs_clean_with_sanitizers(tmp_path):
    exe = ccore.build("stm32", tmp_path, sanitize=True, shared=False, name="api_check",
                      extra_sources=(ccore.firmware_dir() / ccore.API_CHECKS["stm32"],))
    result = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
