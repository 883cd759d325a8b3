"""The flight runner's decisions on fake ports and a fake clock: what ends a flight, the moves, the one landing.

No simulator, no sockets, no threads, no wall time: each drone is a `FakeLink` that goes where it is told, and
time moves only when the flight waits. The end-to-end flights over the real protocols are in tests/record and
tests/track.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cfkit.errors import ConfigError, Interrupted, LinkTimeout
from cfkit.flight.moves import LAND_MARGIN_S, PHASE_MARGIN_S, approach, land, takeoff
from cfkit.flight.preflight import connect, first_poses
from cfkit.flight.safety import (
    CAMERA_LOST,
    COMPLETED,
    EMERGENCY,
    FAILED,
    GEOFENCE,
    INTERRUPTED,
    LINK_LOST,
    LOW_BATTERY,
    Abort,
    AbortFlight,
)
from cfkit.io.ports import LinkStats
from cfkit.io.recording_reader import open_recording
from tests.fakes.flight import StubMission, fake_config, fake_flight, fake_ports, run_on_fakes
from tests.fakes.ports import FakeClock

ROLES = ("target", "observer")


def landing(height_m: float = 1.0, **config):
    """A flight with both drones `height_m` up, ending for a completed plan."""
    flight = fake_flight(height_m=height_m, airborne=True, **config)
    flight.abort = Abort(COMPLETED)
    return flight, flight.links["target"], flight.links["observer"], flight.clock


def test_both_drones_land_under_control_and_are_handed_back_first():
    flight, target, observer, clock = landing(1.0, land_speed_m_s=0.4)
    land(flight)
    assert flight.landed == {"target": True, "observer": True}
    for link in (target, observer):
        assert link.commands() == ["send_notify_setpoint_stop", "land"]
        assert link.position[2] == 0.0
    assert flight.mission.handed_back == ["target", "observer"]
    assert [(role, mode) for role, mode, _ in flight.recorder.commands] == [("target", "LAND"), ("observer", "LAND")]
    duration = 1.0 / 0.4  # height over the landing speed
    assert duration + LAND_MARGIN_S <= clock.elapsed_s < duration + LAND_MARGIN_S + 0.1


def test_a_landing_lost_on_the_way_is_sent_again():
    flight, target, observer, _ = landing()
    target.lose_landings = 1
    land(flight)
    assert flight.landed == {"target": True, "observer": True}
    assert target.commands().count("land") == 2 and observer.commands().count("land") == 1


def test_a_drone_that_does_not_come_down_has_its_motors_stopped_at_the_deadline():
    flight, target, observer, clock = landing(1.0, land_speed_m_s=0.4, land_timeout_s=2.0)
    target.lose_landings = 2
    land(flight)
    assert flight.landed == {"target": False, "observer": True}
    assert target.commands()[-2:] == ["send_notify_setpoint_stop", "stop"]
    assert "stop" not in observer.commands()
    assert 2.5 + 2.0 <= clock.elapsed_s < 2.5 + 2.0 + 0.1  # the longest landing, then the timeout


def test_an_emergency_stops_the_motors_at_once_and_never_lands():
    flight, target, observer, clock = landing()
    flight.abort = Abort(EMERGENCY)
    land(flight)
    for link in (target, observer):
        assert link.commands() == ["send_notify_setpoint_stop", "stop"]
    assert flight.landed == {"target": False, "observer": False} and clock.elapsed_s == 0.0


def test_a_second_ctrl_c_while_landing_stops_the_motors_of_the_drones_still_up():
    flight, target, observer, clock = landing(1.0, land_speed_m_s=0.4)
    clock.at(1.0, flight.control.emergency_stop)
    land(flight)
    for link in (target, observer):
        assert link.commands() == ["send_notify_setpoint_stop", "land", "send_notify_setpoint_stop", "stop"]
    assert 1.0 <= clock.elapsed_s < 1.1


def test_a_drone_whose_link_is_lost_is_left_alone_and_the_other_lands():
    flight, target, observer, _ = landing()
    target.dead = True
    flight.mark_lost("target", "radio gone")
    land(flight)
    assert target.commands() == [] and observer.commands() == ["send_notify_setpoint_stop", "land"]
    assert flight.landed == {"target": False, "observer": True}


def test_the_file_is_finished_before_the_links_close(tmp_path):
    # Closing a dead link waits on its driver for seconds: the file must not wait with it, nor be cut off if it hangs.
    clock = FakeClock()
    ports = fake_ports(clock)
    out = tmp_path / "flight.mcap"
    finished = []
    ports.target.on_close = lambda: finished.append(open_recording(out).clean)
    run_on_fakes(fake_config(ports, out=out), StubMission(), ports, clock)
    assert finished == [True]


def test_nothing_lands_when_nothing_flew():
    flight = fake_flight()
    flight.abort = Abort(FAILED, "the checks")
    land(flight)
    assert flight.links["target"].commands() == [] and flight.phase == "landing"


@pytest.mark.parametrize("cause, reason", [
    (lambda flight: flight.control.emergency_stop(), EMERGENCY),
    (lambda flight: flight.control.interrupt("Ctrl-C"), INTERRUPTED),
    (lambda flight: setattr(flight.links["observer"], "dead", True), LINK_LOST),
    (lambda flight: flight.report(Abort(CAMERA_LOST, "no frame")), CAMERA_LOST),
    (lambda flight: flight.monitor.pose("target", np.array([2.5, 0.0, 1.0]), flight.clock.monotonic()), GEOFENCE),
])
def test_each_reason_to_land_ends_the_flight_at_the_next_check(cause, reason):
    flight = fake_flight(height_m=1.0, airborne=True, tracking_timeout_s=100.0)
    flight.check()  # nothing wrong yet
    cause(flight)
    with pytest.raises(AbortFlight) as raised:
        flight.check()
    assert raised.value.abort.reason == reason
    if reason == LINK_LOST:
        assert raised.value.abort.drone == "observer" and flight.lost == {"observer": "connection lost"}


def test_a_drone_that_sends_no_state_counts_as_lost_after_the_telemetry_timeout():
    flight = fake_flight(height_m=1.0, airborne=True, tracking_timeout_s=100.0, telemetry_timeout_s=1.5)
    flight.links["target"].silent = True
    flight.check()  # the silence starts
    flight.clock.advance(1.4)
    flight.check()
    flight.clock.advance(0.2)
    with pytest.raises(AbortFlight) as raised:
        flight.check()
    assert raised.value.abort.reason == LINK_LOST and raised.value.abort.drone == "target"


def test_a_battery_low_in_flight_for_long_enough_lands_both():
    flight = fake_flight(height_m=1.0, airborne=True, tracking_timeout_s=100.0, low_battery_v=3.5,
                         low_battery_for_s=1.0)
    flight.links["target"].battery_v = 3.4
    flight.check()
    flight.clock.advance(0.9)
    flight.check()  # a dip under load is not a low battery
    flight.clock.advance(0.2)
    with pytest.raises(AbortFlight) as raised:
        flight.check()
    assert raised.value.abort.reason == LOW_BATTERY and raised.value.abort.drone == "target"


def test_takeoff_waits_for_both_heights_and_fails_in_time_when_one_does_not_climb():
    flight = fake_flight(tracking_timeout_s=100.0, takeoff_speed_m_s=0.5)
    takeoff(flight, {"target": 1.0, "observer": 0.8})
    assert flight.clock.elapsed_s >= 2.0  # the highest over the takeoff speed
    assert [(r, m) for r, m, _ in flight.recorder.commands] == [("target", "TAKEOFF"), ("observer", "TAKEOFF")]
    assert flight.airborne == {"target": True, "observer": True}

    stuck = fake_flight(tracking_timeout_s=100.0, takeoff_speed_m_s=0.5)
    observer = stuck.links["observer"]
    stuck.clock.at(1.0, lambda: observer.go_to(observer.position.copy(), 0.0, 0.0))  # it stops climbing there
    with pytest.raises(AbortFlight, match="did not reach their takeoff height") as raised:
        takeoff(stuck, {"target": 1.0, "observer": 0.8})
    assert raised.value.abort.reason == FAILED
    paired = 2 * 0.1  # each drone's first 5 cm at 0.5 m/s, before the next one takes off
    assert paired + 2.0 + PHASE_MARGIN_S < stuck.clock.elapsed_s < paired + 2.0 + PHASE_MARGIN_S + 0.15
    assert stuck.airborne == {"target": True, "observer": True}  # so the landing brings both down


def test_a_drone_that_does_not_lift_its_body_fails_the_takeoff_in_time():
    flight = fake_flight(tracking_timeout_s=100.0, takeoff_speed_m_s=0.5)
    flight.links["observer"].frozen = True
    with pytest.raises(AbortFlight, match="the observer's takeoff did not lift its body 'observer'") as raised:
        takeoff(flight, {"target": 1.0, "observer": 0.8})
    assert raised.value.abort.reason == FAILED
    assert 2.0 + PHASE_MARGIN_S < flight.clock.elapsed_s < 2.0 + PHASE_MARGIN_S + 0.2
    assert flight.airborne == {"target": True, "observer": True}


@pytest.mark.parametrize("swap", ["uris", "bodies"])
def test_swapped_uris_or_bodies_stop_the_takeoff_at_once_naming_the_swap_and_the_drone_lands(swap):
    flight = fake_flight(tracking_timeout_s=100.0, takeoff_speed_m_s=0.5,
                         **({"bodies": {"target": "observer", "observer": "target"}} if swap == "bodies" else {}))
    target, observer = flight.links["target"], flight.links["observer"]
    if swap == "uris":  # --target names the drone that wears the 'observer' body, and the other way round
        flight.ports.mocap.bodies = {"target": observer, "observer": target}
    lifted, own = ("observer", "target") if swap == "uris" else ("target", "observer")  # the bodies' names
    swapped = (f"the takeoff of the target at fake://target lifted the body '{lifted}', not '{own}': --target and "
               "--observer are swapped, or --bodies is")
    with pytest.raises(AbortFlight, match=swapped) as raised:
        takeoff(flight, {"target": 1.0, "observer": 0.8})
    assert raised.value.abort.reason == FAILED and raised.value.abort.drone == "target"
    assert flight.clock.elapsed_s < 0.2  # at its first centimetres (5 cm at 0.5 m/s)
    assert target.position[2] < 0.15 and observer.commands() == []  # the other one never took off
    assert flight.airborne == {"target": True, "observer": False}
    flight.abort = raised.value.abort
    land(flight)
    assert flight.landed == {"target": True, "observer": False} and target.position[2] < 0.05
    assert observer.commands() == []


def test_the_approach_moves_one_stage_only_after_the_last_arrived():
    flight = fake_flight(height_m=1.0, airborne=True, tracking_timeout_s=100.0, approach_speed_m_s=0.5)
    goals = {"observer": (np.array([-1.5, 0.0, 1.0]), 0.0), "target": (np.array([1.5, 0.0, 1.0]), 0.0)}
    approach(flight, goals, [("observer",), ("target",)])
    sent = {role: time_ns for role, mode, time_ns in flight.recorder.commands if mode == "GO_TO"}
    assert (sent["target"] - sent["observer"]) / 1e9 >= 2.0  # 1 m at 0.5 m/s
    for role in ROLES:
        assert np.allclose(flight.links[role].position, goals[role][0])


def test_connect_names_the_link_that_does_not_answer_and_keeps_what_it_opened():
    flight = fake_flight()
    flight.links["observer"].open_error = LinkTimeout("Crazyflie", "fake://observer", 1.0)
    opened = []
    with pytest.raises(LinkTimeout, match="observer Crazyflie at fake://observer"):
        connect(flight.ports, flight.config, flight.control, opened)
    assert opened == [flight.links["target"]]  # for the caller to close

    flight.control.stop("Ctrl-C")
    with pytest.raises(Interrupted, match="nothing flew"):
        connect(flight.ports, flight.config, flight.control, [])


def test_first_poses_waits_for_both_bodies_and_names_those_it_never_sees():
    flight = fake_flight()
    poses = first_poses(flight.ports.mocap, flight.config, flight.control)
    assert np.allclose(poses["target"], [0.5, 0.0, 0.0]) and np.allclose(poses["observer"], [-0.5, 0.0, 0.0])

    wrong = fake_flight(bodies={"target": "cf2", "observer": "observer"}, connect_timeout_s=2.0)
    with pytest.raises(ConfigError, match=r"does not track 'cf2' \(target\); bodies seen: observer, target"):
        first_poses(wrong.ports.mocap, wrong.config, wrong.control)
    assert 2.0 <= wrong.clock.elapsed_s < 2.1


def test_the_platform_and_the_tracking_flight_import_nothing_of_record():
    code = ("import sys, cfkit.flight.flight, cfkit.track.fly_track\n"
            "bad = [m for m in sys.modules if m.startswith('cfkit.record')]\n"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_landing_samples_each_drones_telemetry_at_10_hz_and_a_lost_link_once_more():
    flight, target, observer, clock = landing(1.0, land_speed_m_s=0.4)
    observer.link = LinkStats(quality=81.0, latency_ms=12.0, pings_sent=40, pings_lost=8)
    clock.at(1.0, lambda: setattr(target, "dead", True))
    land(flight)
    samples = {role: [(link, state, t) for r, link, state, t in flight.recorder.telemetry_samples if r == role]
               for role in ("target", "observer")}
    times = np.array([t for _, _, t in samples["observer"]]) / 1e9
    assert len(times) >= 10 * 2.5 and np.allclose(np.diff(times), 0.1)
    link, state, _ = samples["observer"][-1]
    assert (link.quality, link.pings_lost, link.connected) == (81.0, 8, True) and state.battery_v == 4.0
    # The target's link died a second in: its last sample says so, and none follow.
    link, state, stamp = samples["target"][-1]
    assert not link.connected and state is None and abs(stamp / 1e9 - times[0] - 1.0) < 0.1
    assert all(s[0].connected for s in samples["target"][:-1])
