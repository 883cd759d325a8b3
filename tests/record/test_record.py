"""`record()` flying the simulator in real time: a whole flight, the landings for a lost link, lost tracking and
an emergency stop, the checks before flight. The landing logic for every reason is tested on fakes in
tests/flight/test_flight.py.

The simulator runs in this process (`cfkit.sim.serve`), its drones reached through the in-process cflib driver
(radio-like links), the camera over CPX/TCP and the motion capture over its TCP stream: the real adapters, with
nothing mocked. What the drones did is checked in the simulated world itself.
"""

from __future__ import annotations

import dataclasses
import socket
import threading

import numpy as np
import pytest

from cfkit.errors import ConfigError, DroneRefused, Interrupted, LinkTimeout
from cfkit.flight.control import FlightControl
from cfkit.flight.preflight import make_ports
from cfkit.flight.streams import WRONG_SIZE_LIMIT
from cfkit.io import recording as rec
from cfkit.io.proto.cfkit.setpoint_pb2 import Setpoint
from cfkit.io.recording_reader import open_recording
from cfkit.leds import led_states
from cfkit.record.record import record
from cfkit.record.script import sequence_script
from cfkit.sim.cflib_driver import set_faults
from cfkit.sim.link_faults import LinkFaults
from tests.record.helpers import down, landed, quick_flight, simulator, when_phase
from tests.sim.helpers import cflib_threads, wait_until

ROLES = ("target", "observer")


def messages(path, topic):
    return [(m.log_time_ns, m.publish_time_ns, m.sequence, m.decode()) for m in open_recording(path).messages(topic)]


def test_a_whole_flight_records_the_contract_and_mocap_dropouts_as_gaps(tmp_path):
    out = tmp_path / "flight.mcap"
    with simulator(mocap_dropout_every_s=1.0, mocap_dropout_s=0.3) as sim:
        config = quick_flight(sim, out, exposure="bright", tracking_timeout_s=1.0, coverage_png=True)
        result = record(config)
        assert result.completed and result.landed == {"target": True, "observer": True} and result.clean
        assert all(landed(sim, role) for role in ROLES)
        with sim.runtime.lock:
            assert sim.world.exposure == 2  # set over CRTP: the simulated observer's camera.exposure parameter
            final_leds = sim.world.led_bitmask
        history = list(sim.mocap_server.history)
        env = sim.world.scene_renderer.environment

    recording = open_recording(out)
    assert recording.clean
    meta = recording.metadata()
    sequence, flight = meta[rec.METADATA_NAME], meta["cfkit.flight"]
    assert (sequence["simulated"], sequence["exposure"], sequence["environment"], sequence["seed"]) == (
        "true", "bright", "office", "1")
    assert sequence["target_uri"].startswith("simlink://") and sequence["mocap_uri"].startswith("sim://")
    assert flight["reason"] == "completed" and flight["landed_target"] == flight["landed_observer"] == "true"
    assert result.coverage_png.is_file()

    # Frames: consecutive ids, capture before receive.
    frames = messages(out, rec.TOPIC_IMAGE)
    assert len(frames) == result.frames > 3 * 15 and result.dropped_frames == 0
    assert [f[2] for f in frames] == list(range(frames[0][2], frames[0][2] + len(frames)))
    assert all(publish <= log for log, publish, _, _ in frames)

    # The same plan and LED schedule as `cfkit sim generate --seed 1` sequence 0 in this room.
    script = sequence_script(1, 0, config.duration_s, tuple(env.flight_min), tuple(env.flight_max),
                             recording_calibration(recording), recording_extrinsics(recording), "toggle")
    for role, planned in (("target", script.plan.target_setpoint), ("observer", script.plan.observer_setpoint)):
        setpoints = messages(out, rec.setpoint_topic(role))
        modes = [Setpoint.Mode.Name(s[3].mode) for s in setpoints]
        assert modes[0] == "TAKEOFF" and "GO_TO" in modes and modes[-1] == "LAND"
        streamed = [s for s in setpoints if s[3].mode == Setpoint.Mode.Value("POSITION")]
        assert abs(len(streamed) - config.duration_s * config.setpoint_hz) <= 3
        t0 = streamed[0][0]
        for log_time, _, _, message in streamed[:: len(streamed) // 5]:
            expected = planned((log_time - t0) / 1e9).position
            assert np.allclose([message.x, message.y, message.z], expected, atol=0.03)
    leds = messages(out, rec.TOPIC_LED)
    expected_leds = [script.schedule.events[0][1]] + [b for t, b in script.schedule.events[1:] if t < config.duration_s]
    assert [m[3].bitmask for m in leds] == expected_leds
    assert final_leds == expected_leds[-1]
    assert [m[3].front_left for m in leds] == [led_states(b)[0] for b in expected_leds]

    # Motion capture: every recorded pose is one the simulated system sent; a dropout is a gap, never filled in.
    gaps = 0
    for role in ROLES:
        stamps = [m[1] for m in messages(out, rec.pose_topic(role))]
        sent = {t for _, t, names in history if names is not None and role in names}
        untracked = {t for _, t, names in history if names is not None and role not in names
                     and stamps[0] < t < stamps[-1]}
        assert set(stamps) <= sent
        assert not untracked & set(stamps)
        assert len(stamps) == len({t for t in sent if stamps[0] <= t <= stamps[-1]})  # nothing else was lost
        if untracked:
            gaps += 1
            assert max(np.diff(stamps)) >= 0.25e9
    assert gaps >= 1  # the dropouts (one body at a time, every second) hit the recording


def recording_calibration(recording):
    import json

    from cfkit.geometry.camera import CameraCalibration

    return CameraCalibration.from_dict(json.loads(recording.metadata()[rec.METADATA_NAME]["calibration"]))


def recording_extrinsics(recording):
    import json

    from cfkit.geometry.transforms import Transform

    data = json.loads(recording.metadata()[rec.METADATA_NAME]["T_body_camera"])
    return Transform.from_pose(data["translation"], data["quaternion_xyzw"])


def test_link_loss_of_one_drone_lands_the_other(tmp_path):
    out = tmp_path / "flight.mcap"
    with simulator() as sim:
        cut = when_phase("scripted", lambda: set_faults(sim.simlink["target"], LinkFaults(loss=1.0)))  # out of range
        result = record(quick_flight(sim, out, duration_s=6.0), on_status=cut)
        assert result.reason == "link lost" and result.detail.startswith("target")
        assert result.landed == {"target": False, "observer": True}
        assert landed(sim, "observer")
        # The target, without setpoints, is stopped by its own firmware's watchdog (2 s) and falls.
        assert wait_until(lambda: down(sim, "target"), 5.0)
    assert open_recording(out).clean
    assert open_recording(out).metadata()["cfkit.flight"]["links_lost"] == "target"


def test_swapped_uris_land_at_the_first_centimetres_naming_the_swap(tmp_path):
    # Issue 20: --target and --observer exchanged flew the observer up to the geofence (2.2 m) on a body that did
    # not move. Now the target's takeoff lifts the 'observer' body: the flight ends there and the drone lands.
    out = tmp_path / "flight.mcap"
    with simulator() as sim:
        highest = {"observer": 0.0}

        def watch(world_time_s: float) -> None:  # every step of the world
            with sim.runtime.lock:
                highest["observer"] = max(highest["observer"], float(sim.world.observer.state.position[2]))

        sim.runtime.add_step_callback(watch)
        swapped = quick_flight(sim, out, target=sim.simlink["observer"], observer=sim.simlink["target"],
                               takeoff_speed_m_s=0.4)  # the default climb rate
        result = record(swapped)
        assert result.reason == "failed" and "--target and --observer are swapped" in result.detail
        assert f"the target at {sim.simlink['observer']} lifted the body 'observer', not 'target'" in result.detail
        assert result.landed == {"target": True, "observer": False}  # the other one never took off
        assert landed(sim, "observer") and down(sim, "target")
        assert 0.05 < highest["observer"] < 0.5  # it took off, and came down long before the geofence
    assert open_recording(out).clean


def test_lost_tracking_lands_both(tmp_path):
    out = tmp_path / "flight.mcap"
    with simulator() as sim:
        source = sim.mocap_server.pose_source

        def without_observer():
            poses = source()
            poses.pop("observer")
            return poses

        lose = when_phase("approach", lambda: setattr(sim.mocap_server, "pose_source", without_observer))
        result = record(quick_flight(sim, out, duration_s=6.0), on_status=lose)
        assert result.reason == "lost tracking" and result.detail.startswith("observer")
        assert result.landed == {"target": True, "observer": True}
        assert all(landed(sim, role) for role in ROLES)
    assert open_recording(out).clean


class SwitchingCamera:
    """The real camera port, whose frames are 4096x4096 once `switched` is set (a camera reconfigured in flight)."""

    def __init__(self, camera):
        self.camera = camera
        self.switched = threading.Event()
        self.huge = np.zeros((4096, 4096), np.uint8)

    def __getattr__(self, name):
        return getattr(self.camera, name)

    def read(self, timeout_s: float = 1.0):
        frame = self.camera.read(timeout_s)
        return dataclasses.replace(frame, image=self.huge) if self.switched.is_set() else frame


def test_a_camera_that_changes_its_frame_size_in_flight_lands_both(tmp_path):
    out = tmp_path / "flight.mcap"
    with simulator() as sim:
        config = quick_flight(sim, out, duration_s=6.0)
        ports = make_ports(config)
        camera = SwitchingCamera(ports.camera)
        result = record(config, dataclasses.replace(ports, camera=camera),
                        on_status=when_phase("approach", camera.switched.set))
        assert result.reason == "camera lost" and "4096x4096 frames, not the calibration's 320x320" in result.detail
        assert result.landed == {"target": True, "observer": True}
        assert all(landed(sim, role) for role in ROLES)
    recording = open_recording(out)
    assert recording.clean
    assert recording.metadata()["cfkit.flight"]["wrong_size_frames"] == str(WRONG_SIZE_LIMIT)
    assert {m.decode().height for m in recording.messages(rec.TOPIC_IMAGE)} == {320}  # none of the huge ones


def test_a_second_interrupt_stops_the_motors_at_once_and_the_file_is_valid(tmp_path):
    out = tmp_path / "flight.mcap"
    control = FlightControl()
    with simulator() as sim:

        def twice():
            control.interrupt()
            control.interrupt()

        result = record(quick_flight(sim, out, duration_s=6.0), on_status=when_phase("scripted", twice),
                        control=control)
        assert result.reason == "emergency stop" and result.landed == {"target": False, "observer": False}
        with sim.runtime.lock:
            assert not sim.world.target.state.flying and not sim.world.observer.state.flying  # motors off now
        assert wait_until(lambda: all(down(sim, role) for role in ROLES), 2.0)  # they fell
    recording = open_recording(out)
    assert recording.clean
    stops = [m for m in recording.messages(rec.setpoint_topic("target"))
             if m.decode().mode == Setpoint.Mode.Value("STOP")]
    assert len(stops) == 1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_checks_before_flight_name_what_fails_and_nothing_flies_or_is_written(tmp_path):
    out = tmp_path / "flight.mcap"
    with simulator() as sim:
        nowhere = f"tcp://127.0.0.1:{free_port()}"
        with pytest.raises(LinkTimeout, match=f"AI-deck camera at {nowhere}"):
            record(quick_flight(sim, out, camera=nowhere, connect_timeout_s=1.0))
        with pytest.raises(LinkTimeout, match="target Crazyflie at udp://"):
            record(quick_flight(sim, out, transport="udp", target=f"udp://127.0.0.1:{free_port()}",
                                connect_timeout_s=1.0))
        with pytest.raises(ConfigError, match=r"does not track 'cf2' \(target\); bodies seen: observer, target"):
            record(quick_flight(sim, out, bodies={"target": "cf2", "observer": "observer"}, connect_timeout_s=1.0))
        # The observer stands at x = -0.6 m: outside a geofence that starts at x = 0 (0.2 m tolerance).
        with pytest.raises(ConfigError, match=r"observer stands at .* outside the geofence"):
            record(quick_flight(sim, out, geofence=(0.0, -1.8, 0.3, 2.3, 1.8, 1.9)))
        stopped = FlightControl()
        stopped.stop("Ctrl-C")
        with pytest.raises(Interrupted, match="nothing flew"):
            record(quick_flight(sim, out), control=stopped)
        assert not out.exists()
        assert all(down(sim, role) for role in ROLES)
        assert wait_until(lambda: not cflib_threads(), 10.0), cflib_threads()  # every link closed again


def test_a_low_battery_on_the_ground_refuses_takeoff(tmp_path):
    with simulator(battery=0.2) as sim:  # 3.44 V at rest
        with pytest.raises(DroneRefused, match=r"target Crazyflie .* refused to take off: its battery is at 3\.4"):
            record(quick_flight(sim, tmp_path / "flight.mcap"))
        assert not (tmp_path / "flight.mcap").exists()
