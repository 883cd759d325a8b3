"""The observer's drivers during a tracking flight, on fake ports and a fake clock: the ground loop steering on
predictions, hovering when they stop and giving up on a lost target, and the onboard app set up, recorded and
handed back. The closed loops over the simulator are in test_fly_track.py."""

from __future__ import annotations

import numpy as np
import pytest

from cfkit.flight.safety import FAILED, TARGET_LOST, AbortFlight
from cfkit.io import recording as rec
from cfkit.io.ports import CameraFrame
from cfkit.io.proto.cfkit.servo_state_pb2 import ServoState
from cfkit.track.ground import GroundLoop
from cfkit.track.inference import FramePrediction
from cfkit.track.onboard import APP_PARAM, SERVO_LOG_A, SERVO_LOG_B, OnboardApp
from cfkit.track.servo import Mode, ServoParams, SetpointKind
from cfkit.track.tracker import Outcome, Status
from tests.fakes.flight import fake_flight

TICK_S = 0.05  # the control loop's period at 20 Hz
EPS = 1e-6  # the fake clock's sums of ticks are not exact in binary


class Eyes:
    """A predictor that is never called here (the tests hand the loop its predictions); it only has a name."""

    name = "eyes"


def ground_loop(tracker: bool = False, **params):
    """A ground loop on a fake flight; without the tracker unless asked (these tests steer on single peaks)."""
    flight = fake_flight(height_m=1.0, airborne=True, tracking_timeout_s=100.0)
    loop = GroundLoop(flight, Eyes(), ServoParams(tracker=tracker, **params), yaw_rad=0.0, show=False)
    loop.engage()
    return flight, loop


def see(flight, loop, u: float, v: float, confidence: float = 0.9) -> None:
    """A frame captured 50 ms ago, predicted now."""
    now_ns = flight.clock.time_ns()
    frame = CameraFrame(np.zeros((4, 4), np.uint8), loop.predictions, now_ns - 50_000_000, now_ns - 40_000_000)
    loop.on_prediction(frame, FramePrediction(u, v, confidence, 0.9), now_ns)


def test_a_prediction_steers_at_once_and_is_recorded_with_its_latency():
    flight, loop = ground_loop(k_lateral_mps_per_px=0.01)
    see(flight, loop, 180.0, 160.0)
    name, (velocity, yaw_rate) = flight.links["observer"].calls[-1]
    assert name == "send_velocity_setpoint" and velocity[1] == pytest.approx(-0.2) and yaw_rate == 0.0
    assert loop.servo_mode == Mode.TRACK and (loop.predictions, loop.confident) == (1, 1)
    assert loop.latencies_ms == [pytest.approx(50.0)]
    writer = flight.recorder.writer
    assert len(writer.topic(rec.TOPIC_PREDICTION)) == len(writer.topic(rec.TOPIC_SERVO)) == 1
    see(flight, loop, 160.0, 160.0, confidence=0.1)  # not confident: counted, not steered on
    assert (loop.predictions, loop.confident) == (2, 1)


def test_without_detections_the_observer_holds_its_position_then_the_target_counts_as_lost():
    flight, loop = ground_loop(hover_after_s=0.75, land_after_s=2.0)
    see(flight, loop, 170.0, 150.0)
    last_seen = flight.clock.monotonic()
    modes = []
    with pytest.raises(AbortFlight) as raised:
        while True:
            flight.clock.advance(TICK_S)
            loop.tick()
            modes.append((flight.clock.monotonic() - last_seen, loop.servo_mode))
    assert raised.value.abort.reason == TARGET_LOST and raised.value.abort.drone == "observer"
    lost_after = flight.clock.monotonic() - last_seen
    assert 2.0 - EPS <= lost_after < 2.0 + TICK_S
    hover = next(t for t, mode in modes if mode == Mode.HOVER)
    assert 0.75 - EPS <= hover < 0.75 + TICK_S
    assert all(mode == Mode.TRACK for t, mode in modes if t < hover)
    held = [args for name, args in flight.links["observer"].calls if name == "send_position_setpoint"]
    assert len(held) == len([m for _, m in modes if m == Mode.HOVER])
    assert np.ptp(np.array([position for position, _ in held]), axis=0).max() < 1e-9  # one position, held
    servo = [message for message, _ in flight.recorder.writer.topic(rec.TOPIC_SERVO)]
    assert {message.kind for message in servo if message.mode == Mode.HOVER} == {SetpointKind.POSITION}


@pytest.mark.parametrize("tracker", [True, False])
def test_a_confident_jump_beyond_the_gate_holds_the_observer_instead_of_chasing(tracker):
    flight, loop = ground_loop(tracker=tracker, k_lateral_mps_per_px=0.01)
    link = flight.links["observer"]
    for _ in range(5):  # the target, a little right of centre: acquired, and followed
        flight.clock.advance(TICK_S)
        see(flight, loop, 170.0, 160.0)
    name, (velocity, _) = link.calls[-1]
    assert name == "send_velocity_setpoint" and velocity[1] < 0 and loop.servo_mode == Mode.TRACK
    held_at = link.position.copy()
    flight.clock.advance(TICK_S)
    see(flight, loop, 20.0, 300.0, confidence=0.95)  # a confident peak 140 px left and 140 px down
    flight.clock.advance(TICK_S)
    loop.tick()
    name, args = link.calls[-1]
    if tracker:
        assert loop.servo_mode == Mode.HOVER and name == "send_position_setpoint"
        assert np.allclose(args[0], held_at)  # holds where it was
    else:  # the raw servo chases it: left (+y, up to the speed bound) and down
        assert loop.servo_mode == Mode.TRACK and name == "send_velocity_setpoint"
        assert args[0][1] > 0.4 and args[0][2] < 0
    flight.clock.advance(TICK_S)
    see(flight, loop, 170.0, 160.0)
    assert loop.servo_mode == Mode.TRACK and link.calls[-1][0] == "send_velocity_setpoint"


def test_with_the_tracker_each_servo_message_says_what_its_prediction_did_to_the_track():
    flight, loop = ground_loop(tracker=True)
    for u in (170.0, 170.0, 170.0, 171.0):  # acquired over N = 3 frames, then followed
        flight.clock.advance(TICK_S)
        see(flight, loop, u, 160.0)
    flight.clock.advance(TICK_S)
    see(flight, loop, 20.0, 300.0, confidence=0.95)  # beyond the gate
    flight.clock.advance(TICK_S)
    loop.tick()  # a timer update: no prediction, so no outcome
    servo = [message for message, _ in flight.recorder.writer.topic(rec.TOPIC_SERVO)]
    outcomes = [ServoState.TrackOutcome.Name(m.track_outcome) for m in servo]
    assert outcomes == ["OUTCOME_ACQUIRING", "OUTCOME_ACQUIRING", "OUTCOME_ACCEPTED", "OUTCOME_ACCEPTED",
                        "OUTCOME_REJECTED", "NO_OUTCOME"]
    statuses = [ServoState.TrackStatus.Name(m.track_status) for m in servo]
    assert statuses == ["TENTATIVE", "TENTATIVE", "CONFIRMED", "CONFIRMED", "CONFIRMED", "CONFIRMED"]
    assert 169.0 < servo[3].track_u < 172.0 and 159.0 < servo[3].track_v < 161.0  # the filter, not the jump
    assert (servo[-1].track_u, servo[-1].track_v) == pytest.approx(loop.servo.tracker.position)
    flight, loop = ground_loop()  # without the tracker the fields stay unset
    see(flight, loop, 170.0, 160.0)
    (message, _), = flight.recorder.writer.topic(rec.TOPIC_SERVO)
    assert (message.track_status, message.track_outcome, message.track_u) == (0, 0, 0.0)


def test_no_state_from_the_observer_ends_the_flight():
    flight, loop = ground_loop()
    flight.links["observer"].dead = True
    flight.states.pop("observer")
    with pytest.raises(AbortFlight, match="no state estimate from the observer") as raised:
        loop.tick()
    assert raised.value.abort.reason == FAILED


TRACKER_PARAMS = {f"cfkservo.{name}": 0.0 for name in ("trnoise", "tracc", "trvel", "trgate", "trmiss", "trconf")}
APP_PARAMS = {**{f"cfkservo.{name}": 0.0 for name in ("klat", "kvert", "vmax", "tu", "tv", "minconf", "hoverms",
                                                      "landms", "landv", "landz", "track", "enable")},
              **TRACKER_PARAMS}


def onboard_app(params: dict | None = None, tracker: bool = False):
    flight = fake_flight(height_m=1.0, airborne=True, tracking_timeout_s=100.0)
    flight.links["observer"].params.update(APP_PARAMS if params is None else params)
    app = OnboardApp(flight, ServoParams(min_confidence=0.3, land_after_s=2.0, tracker=tracker), yaw_rad=0.5,
                     log_ms=50)
    return flight, app


def test_the_tracker_params_are_written_only_with_the_tracker_so_an_older_app_still_flies():
    flight, app = onboard_app(tracker=True)
    app.start()
    written = [args[0] for name, args in flight.links["observer"].calls if name == "set_param"]
    assert set(written) == set(APP_PARAMS) and flight.links["observer"].params["cfkservo.track"] == 1
    # An app built before the tracker: no cfkservo.track nor tr* parameters. Without the tracker it engages.
    older = {k: v for k, v in APP_PARAMS.items() if k != "cfkservo.track" and k not in TRACKER_PARAMS}
    flight, app = onboard_app(params=older)
    app.start()
    assert flight.links["observer"].params[APP_PARAM] == 1 and app.servo_mode == Mode.HOVER


def sample(mode: Mode, frames: int, confidence: float = 0.9) -> dict:
    values = dict.fromkeys((name for name, _ in SERVO_LOG_A), 0.0)
    values.update({"cfkservo.mode": int(mode), "cfkservo.frames": frames, "cfkservo.conf": confidence,
                   "cfkservo.erru": 4.0, "cfkservo.errv": -2.0})
    return values


def test_the_onboard_app_is_set_up_then_engaged_and_its_logs_are_recorded():
    flight, app = onboard_app()
    app.start()
    link = flight.links["observer"]
    set_params = [args[0] for name, args in link.calls if name == "set_param"]
    assert set_params[-1] == APP_PARAM and link.params[APP_PARAM] == 1
    assert set(set_params) == set(APP_PARAMS) - set(TRACKER_PARAMS)  # the tracker off: cfkservo.track = 0 only
    assert app.servo_mode == Mode.HOVER
    on_a = link.logs["cfkit-servo-a"]
    on_a(0, sample(Mode.TRACK, 2**32 - 2))
    on_a(50, sample(Mode.TRACK, 1))  # the counter wrapped: three new results
    on_a(100, sample(Mode.TRACK, 1))  # nothing new
    on_a(150, sample(Mode.HOVER, 2, confidence=0.1))
    app.tick()
    assert (app.predictions, app.confident) == (4, 3) and app.servo_mode == Mode.HOVER
    writer = flight.recorder.writer
    assert len(writer.topic(rec.TOPIC_SERVO)) == 4
    predictions = [message for message, _ in writer.topic(rec.TOPIC_PREDICTION)]
    assert len(predictions) == 2 and predictions[0].u == pytest.approx(164.0) and np.isnan(predictions[1].u)
    # Drawn for Foxglove: the point it steers on, and none while it is not tracking (the confidence in a corner).
    tracking, hovering = (message for message, _ in writer.topic(rec.TOPIC_PREDICTION_ANNOTATIONS))
    assert tracking.points[0].points[0].x == pytest.approx(164.0) and not hovering.points
    assert hovering.texts[0].text.startswith("conf 0.10") and hovering.texts[0].position.x < 10


def test_with_the_tracker_the_apps_track_is_recorded_and_an_app_without_its_logs_still_flies(caplog):
    flight, app = onboard_app(tracker=True)
    app.start()
    link = flight.links["observer"]
    on_a, on_track = link.logs["cfkit-servo-a"], link.logs["cfkit-servo-track"]
    on_a(0, sample(Mode.TRACK, 7))
    app.tick()  # before the tracker's first sample: no track fields
    on_track(10, {"cfkservo.tstat": 2, "cfkservo.tout": int(Outcome.ACCEPTED), "cfkservo.tru": 171.5,
                  "cfkservo.trv": 158.0})
    on_a(50, sample(Mode.TRACK, 8))  # a new result: its outcome
    on_a(100, sample(Mode.TRACK, 8))  # nothing new: the track, no outcome
    app.tick()
    servo = [message for message, _ in flight.recorder.writer.topic(rec.TOPIC_SERVO)]
    assert [(m.track_status, m.track_outcome) for m in servo] == [
        (0, 0), (Status.CONFIRMED + 1, Outcome.ACCEPTED + 1), (Status.CONFIRMED + 1, 0)]
    assert (servo[1].track_u, servo[1].track_v) == (171.5, 158.0)
    # An app built before these logs: a warning, and it flies with the tracker all the same.
    flight, app = onboard_app(tracker=True)
    flight.links["observer"].log_vars = {name for name, _ in SERVO_LOG_A + SERVO_LOG_B}
    app.start()
    assert "does not log its tracker" in caplog.text and app.servo_mode == Mode.HOVER
    assert flight.links["observer"].params["cfkservo.track"] == 1 and "cfkit-servo-track" not in flight.links[
        "observer"].logs


def test_a_landing_app_ends_the_flight_and_the_app_is_handed_back_before_the_landing():
    flight, app = onboard_app()
    app.start()
    flight.links["observer"].logs["cfkit-servo-a"](0, sample(Mode.LAND, 7))
    with pytest.raises(AbortFlight) as raised:
        app.tick()
    assert raised.value.abort.reason == TARGET_LOST
    app.before_land("target")
    assert flight.links["observer"].params[APP_PARAM] == 1
    app.before_land("observer")
    assert flight.links["observer"].params[APP_PARAM] == 0


def test_an_observer_without_the_app_ends_the_flight_before_it_engages():
    _, app = onboard_app(params={})
    with pytest.raises(AbortFlight, match="observer servo app") as raised:
        app.start()
    assert raised.value.abort.reason == FAILED
    app.before_land("observer")  # never engaged: nothing to hand back, and no error
