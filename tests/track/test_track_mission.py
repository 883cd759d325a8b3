"""The tracking mission's logic in virtual time: whole `Flight.run()`s of `TrackMission` (onboard mode) on fake
ports, the real recorder writing the file. The closed loops over the simulator are in test_fly_track.py."""

from __future__ import annotations

import numpy as np
import pytest

from cfkit.flight.safety import COMPLETED, TARGET_LOST
from cfkit.io import recording as rec
from cfkit.io.recording_reader import open_recording
from cfkit.track.config import TrackConfig
from cfkit.track.mission import TrackMission
from cfkit.track.onboard import APP_PARAM
from cfkit.track.servo import Mode
from cfkit.track.tracker import TrackerParams
from tests.fakes.flight import fake_config, fake_ports, run_on_fakes
from tests.fakes.ports import FakeClock
from tests.track.test_inference import evaluated_run
from tests.track.test_observer_drivers import APP_PARAMS, sample


def onboard_flight(tmp_path, **changes):
    clock = FakeClock()
    ports = fake_ports(clock, observer_params=APP_PARAMS)
    settings = {"out": tmp_path / "track.mcap", "mode": "onboard", "camera": "", "duration_s": 3.0, "settle_s": 1.0,
                "setpoint_hz": 20.0, "distance_m": 0.8, "height_m": 1.0, "amplitude_y_m": 0.2,
                "amplitude_z_m": 0.1, "margin_m": 0.2, **changes}
    config = fake_config(ports, TrackConfig, **settings)
    return clock, ports, config, TrackMission(config)


def test_the_trajectory_is_flown_after_the_settling_and_the_app_is_handed_back(tmp_path):
    clock, ports, config, mission = onboard_flight(tmp_path)
    flight = run_on_fakes(config, mission, ports, clock)
    result = mission.result(flight)
    assert result.reason == COMPLETED and result.clean and result.landed == {"target": True, "observer": True}
    # One sample a tick; whether the tick at a boundary (t = 0, t = duration) falls on either side is float rounding.
    ticks = (1.0 + 3.0) * 20
    assert result.tracked_s == 3.0 and 3.0 * 20 <= result.error_samples <= 3.0 * 20 + 1
    assert result.servo_time_s == {"HOVER": pytest.approx(3.0, abs=0.06)}  # the app sent no logs: it holds
    assert ports.observer.params[APP_PARAM] == 0  # disengaged before the landing
    recording = open_recording(config.out)
    track = recording.metadata()["cfkit.track"]
    assert track["mode"] == "onboard" and track["network"] == "onboard"
    assert recording.metadata()["cfkit.flight"]["tracked_s"] == "3.000"
    errors = [m.decode() for m in recording.messages(rec.TOPIC_TRACKING_ERROR)]
    assert ticks <= len(errors) <= ticks + 1  # every tick, the settling's too (at trajectory time < 0)
    streamed = [m for m in recording.messages(rec.setpoint_topic("target")) if m.decode().mode == 1]
    assert len(streamed) == len(errors)
    assert mission.plan.target_position(0.0) == pytest.approx(
        [streamed[0].decode().x, streamed[0].decode().y, streamed[0].decode().z])


def test_an_app_that_lands_on_a_lost_target_ends_the_flight_and_both_land(tmp_path):
    clock, ports, config, mission = onboard_flight(tmp_path, duration_s=10.0)
    started = {}

    def lose() -> None:  # the app's log, one second into the trajectory
        ports.observer.logs["cfkit-servo-a"](0, sample(Mode.LAND, 3))

    def when_tracking() -> None:
        if mission.trajectory_started is not None and not started:
            started["at"] = clock.monotonic()
            clock.at(clock.elapsed_s + 1.0, lose)
        elif not started:
            clock.at(clock.elapsed_s + 0.05, when_tracking)

    clock.at(0.05, when_tracking)
    flight = run_on_fakes(config, mission, ports, clock)
    result = mission.result(flight)
    assert result.reason == TARGET_LOST and result.landed == {"target": True, "observer": True} and result.clean
    assert 1.0 <= result.tracked_s < 1.0 + 0.06
    assert ports.observer.params[APP_PARAM] == 0


@pytest.mark.parametrize("evaluated", [True, False])
def test_the_tracker_takes_its_noise_from_the_runs_held_out_residuals_when_there_are_some(tmp_path, evaluated):
    rng = np.random.default_rng(1)
    u = rng.uniform(0, 96, 500)
    table = {"u": u, "v": u, "u_hat": u + rng.normal(0, 2.4, 500), "v_hat": u + rng.normal(0, 2.4, 500),
             "visible": np.ones(500, bool)} if evaluated else {}
    run = evaluated_run(tmp_path / "run", **table)
    clock, ports, config, mission = onboard_flight(tmp_path, tracker="kalman", model=run, duration_s=1.0)
    run_on_fakes(config, mission, ports, clock)
    noise = ports.observer.params["cfkservo.trnoise"]
    assert ports.observer.params["cfkservo.track"] == 1
    if evaluated:  # 2.4 px of a 96-px network on the 320-px frame: 8 px
        assert noise == pytest.approx(2.4 * 320 / 96, rel=0.1) and noise != TrackerParams().meas_noise_px
    else:
        assert noise == TrackerParams().meas_noise_px
    track = open_recording(config.out).metadata()["cfkit.track"]
    assert track["tracker"] == "kalman" and track["track_meas_noise_from"] == ("run" if evaluated else "default")
