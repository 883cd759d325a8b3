"""The recording mission's logic in virtual time: a whole `Flight.run()` of `RecordMission` on fake ports, with
the real recorder writing the file. The same flight over the simulator's protocols is in test_record.py."""

from __future__ import annotations

import numpy as np

from cfkit.flight.safety import COMPLETED
from cfkit.io import recording as rec
from cfkit.io.proto.cfkit.setpoint_pb2 import Setpoint
from cfkit.io.recording_reader import open_recording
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
