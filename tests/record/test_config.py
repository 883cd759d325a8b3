"""RecordConfig and its option parsers: bad input is a one-line ConfigError before anything connects."""

import subprocess
import sys
from pathlib import Path

import pytest

from cfkit.errors import ConfigError
from cfkit.flight.config import parse_bodies, parse_geofence
from cfkit.record.config import RecordConfig

SIM = {"target": "udp://127.0.0.1:19851", "observer": "udp://127.0.0.1:19850", "camera": "tcp://127.0.0.1:5000",
       "mocap": "sim://127.0.0.1:19900"}


def config(**changes):
    return RecordConfig(**{**SIM, "out": Path("flight.mcap"), **changes})


def test_bodies_and_geofence_parse():
    assert parse_bodies("target=cf2,observer=cf1") == {"target": "cf2", "observer": "cf1"}
    assert parse_bodies("observer=cf9") == {"target": "target", "observer": "cf9"}
    assert parse_geofence("-1.5,-1,0.3,1.5,1,1.8") == (-1.5, -1.0, 0.3, 1.5, 1.0, 1.8)


@pytest.mark.parametrize(("parse", "text", "message"), [
    (parse_bodies, "drone=cf1", "expected target=NAME"),
    (parse_bodies, "target=", "expected target=NAME"),
    (parse_bodies, "target=cf1,observer=cf1", "different rigid bodies"),
    (parse_geofence, "1,2,3", "six numbers"),
    (parse_geofence, "0,0,0,1,1,nan", "six numbers"),
    (parse_geofence, "1,0,0,0,1,1", "below its maximum"),
])
def test_bad_options_name_what_is_wrong(parse, text, message):
    with pytest.raises(ConfigError, match=message):
        parse(text)


@pytest.mark.parametrize(("changes", "message"), [
    ({"out": Path("flight.bag")}, "ending in .mcap"),
    ({"duration_s": 0.0}, "--duration"),
    ({"led_mode": "disco"}, "unknown LED mode"),
    ({"exposure": "blinding"}, "unknown exposure"),
    ({"observer": SIM["target"]}, "same drone"),
    ({"mocap": "vicon://10.0.0.2"}, "--geofence .* is required with a real motion-capture system"),
    ({"camera": ""}, "--camera is required"),
    ({"setpoint_hz": 2.0}, "setpoint rate"),
])
def test_bad_configs_are_refused(changes, message):
    with pytest.raises(ConfigError, match=message):
        config(**changes)


def test_real_systems_need_a_geofence_and_are_not_marked_simulated():
    real = config(mocap="vicon://10.0.0.2", geofence=(-1, -1, 0.3, 1, 1, 1.8), target="radio://0/80/2M/E7E7E7E702",
                  observer="radio://0/80/2M/E7E7E7E701")
    assert not real.is_simulated
    assert config().is_simulated  # the simulator's sim:// motion capture
    assert config(mocap="qualisys://127.0.0.1", geofence=(-1, -1, 0.3, 1, 1, 1.8), simulated=True).is_simulated


def test_the_recording_loop_imports_neither_the_simulator_nor_cflib():
    code = (
        "import sys, cfkit.record.record, cfkit.cli.record\n"
        "bad = [m for m in sys.modules if m.startswith(('cfkit.sim', 'cflib'))]\n"
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
