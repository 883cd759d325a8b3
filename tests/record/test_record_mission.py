"""The recording mission's logic in virtual time: a whole `Flight.run()` of `RecordMission` on fake ports, with
the real recorder writing the file. The same flight over the simulator's protocols is in test_record.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cfkit.cli import main
from cfkit.flight.safety import COMPLETED
from cfkit.io import recording as rec
from cfkit.io.ports import LinkStats
from cfkit.io.proto.cfkit.setpoint_pb2 import Setpoint
from cfkit.io.recording_reader import open_recording, recording_info
from cfkit.record.config import RecordConfig
from cfkit.record.record import RecordMission
from tests.fakes.flight import FENCE, fake_config, fake_ports, run_on_fakes
from tests.fakes.ports import FakeClock

POSITION = Setpoint.Mode.Value("POSITION")


def test_the_plan_is_streamed_at_the_setpoint_rate_with_its_led_switches_and_both_land(tmp_path):
    clock = FakeClock()
    ports = fake_ports(clock, camera=True)
    config = fake_config(ports, RecordConfig, out=tmp_path / "flight.mcap", duration_s=4.0, seed=1,
                         setpoint_hz=20.0, coverage_png=False)
    mission = RecordMission(config)
    flight = run_on_fakes(config, mission, ports, clock)
    result = mission.result(flight)

    assert result.reason == COMPLETED and result.clean and result.landed == {"target": True, "observer": True}
    assert result.scripted_s == 4.0
    recording = open_recording(config.out)
    assert recording.metadata()["cfkit.flight"]["reason"] == COMPLETED
    assert recording.metadata()[rec.METADATA_NAME]["environment"] == "fake room"
    plan, schedule = mission.script.plan, mission.script.schedule
    for role, planned in (("target", plan.target_setpoint), ("observer", plan.observer_setpoint)):
        setpoints = [(m.log_time_ns, m.decode()) for m in recording.messages(rec.setpoint_topic(role))]
        modes = [Setpoint.Mode.Name(s.mode) for _, s in setpoints]
        assert modes[0] == "TAKEOFF" and "GO_TO" in modes and modes[-1] == "LAND"
        streamed = [(t, s) for t, s in setpoints if s.mode == POSITION]
        assert len(streamed) == 4.0 * 20.0  # one per tick, none lost or doubled
        t0 = streamed[0][0]
        for t, s in streamed:
            assert np.allclose([s.x, s.y, s.z], planned((t - t0) / 1e9).position, atol=1e-6)
        assert np.allclose(ports.link(role).position[2], 0.0)
    began = flight.plan_started
    switched = [bitmask for _, bitmask in flight.streams.leds]
    assert switched == [schedule.events[0][1]] + [b for t, b in schedule.events[1:] if t < 4.0]
    assert all(t >= began for t, _ in flight.streams.leds[1:])  # the switches come during the plan
    for role in ("target", "observer"):
        assert all(FENCE[0][i] <= v <= FENCE[1][i] for i, v in enumerate(ports.link(role).position))


def test_each_drones_telemetry_is_in_the_file_at_10_hz_and_info_sums_it_up(tmp_path, capsys):
    clock = FakeClock()
    ports = fake_ports(clock, camera=True)
    target = ports.link("target")
    target.link = LinkStats(quality=81.0, latency_ms=12.0, pings_sent=40, pings_lost=8)
    target.supervisor = 0b1011  # can arm, armed, can fly
    clock.at(3.0, lambda: setattr(target, "supervisor", 0b11011))  # ... and flying
    clock.at(5.0, lambda: setattr(target, "battery_v", 3.7))
    config = fake_config(ports, RecordConfig, out=tmp_path / "flight.mcap", duration_s=2.0, seed=1,
                         coverage_png=False)
    run_on_fakes(config, RecordMission(config), ports, clock)

    recording = open_recording(config.out)
    for role in ("target", "observer"):
        messages = list(recording.messages(rec.telemetry_topic(role)))
        assert messages[0].schema_name == "cfkit.Telemetry"
        times = np.array([m.log_time_ns for m in messages]) / 1e9
        assert len(times) > 50 and np.median(np.diff(times)) == pytest.approx(0.1)  # from the file's opening on
    info = recording_info(config.out)
    assert set(info.telemetry) == {"target", "observer"}
    t = info.telemetry["target"]
    assert (t.quality_min, t.quality_median, t.pings_sent, t.pings_lost) == (81.0, 81.0, 40, 8)
    assert t.latency_median_ms == pytest.approx(12.0) and t.latency_p95_ms == pytest.approx(12.0)
    assert (t.battery_start_v, t.battery_end_v) == (4.0, 3.7) and t.supervisor_states == (0b1011, 0b11011)
    assert not t.ended_disconnected and t.samples == len(list(recording.messages(rec.telemetry_topic("target"))))
    o = info.telemetry["observer"]
    assert o.quality_min == 100.0 and o.pings_lost == 0 and math.isnan(o.latency_median_ms)
    assert main(["info", str(config.out)]) == 0
    stdout = capsys.readouterr().out
    assert (f"telemetry target: {t.samples} samples, link quality min 81 % / median 81 %, 8 of 40 pings lost, latency "
            "median 12.0 / p95 12.0 ms, battery 4.00 -> 3.70 V, supervisor states seen: can arm+armed+can fly, "
            "can arm+armed+can fly+flying") in stdout
    assert "telemetry observer:" in stdout and "latency median - / p95 -," in stdout
