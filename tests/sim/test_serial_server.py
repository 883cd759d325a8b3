"""Stock cflib's serial driver and pyserial against a simulated Crazyflie on a pseudo-terminal."""

import os
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.errors import ConfigError
from cfkit.io.crazyflie import CflibLink
from cfkit.io.serial_link import register_driver
from cfkit.sim.crtp_server import CrazyflieService
from cfkit.sim.serial_server import MTU, SYNC, UartDeframer, crtp_frame, frame
from tests.sim.helpers import run_with_deadline, running_sim, stock_cflib_flight, wait_until

PAYLOADS = st.binary(min_size=1, max_size=MTU)


@given(st.lists(st.tuples(PAYLOADS, st.binary(max_size=40).map(lambda b: b.replace(b"\xff", b"\x00"))),
                max_size=12),
       st.integers(1, 64))
@settings(max_examples=150, deadline=None, derandomize=True)
def test_frames_between_noise_are_all_recovered_in_any_chunking(items, chunk):
    # Noise without a start byte costs nothing but itself, however the bytes are split into reads.
    stream = b"".join(noise + frame(payload) for payload, noise in items)
    deframer = UartDeframer()
    out = []
    for i in range(0, len(stream), chunk):
        out += deframer.feed(stream[i : i + chunk])
    assert out == [payload for payload, _ in items]
    assert deframer.counters.skipped_bytes == sum(len(noise) for _, noise in items)


@given(st.binary(max_size=400))
@settings(max_examples=200, deadline=None, derandomize=True)
def test_any_bytes_are_dropped_and_counted_and_the_next_frame_still_arrives(noise):
    deframer = UartDeframer()
    deframer.feed(noise)
    # A sync and a frame whose length byte exceeds any partial frame in the noise end it: the frame arrives.
    out = deframer.feed(SYNC * (MTU + 3) + frame(b"\x1f\x03ok"))
    assert out[-1] == b"\x1f\x03ok"


def test_a_bad_checksum_is_counted_and_the_frame_after_it_arrives():
    deframer = UartDeframer()
    bad = bytearray(crtp_frame(b"\x2e\x00\x01"))
    bad[-1] ^= 0x55
    stm32_to_host_crtp = b"\x0b\x03"
    out = deframer.feed(bytes(bad) + SYNC + crtp_frame(b"\x2e\x00\x02"))
    assert out == [None, stm32_to_host_crtp + b"\x2e\x00\x02"]
    assert deframer.counters.bad_checksum == 1 and deframer.counters.syncs == 1


@pytest.fixture
def serial_sim():
    with running_sim(roles=("target",), udp=False) as sim:
        service = CrazyflieService(sim.runtime, roles=("target",), udp=False, inprocess=False, serial=True)
        try:
            yield sim, service
        finally:
            service.close()


def test_stock_cflib_flies_a_drone_on_a_pseudo_terminal(serial_sim, tmp_path):
    sim, service = serial_sim
    uri = service.serial_endpoints()["target"]
    assert uri.startswith("serial:///dev/")
    register_driver()
    # cflib's own classes end to end: its serial driver, CPX over its UART transport, pyserial on the pty.
    figures = run_with_deadline(lambda: stock_cflib_flight(uri, str(tmp_path), sim.world), 30)
    assert abs(figures["hover_z"] - 0.5) < 0.03
    assert service.serial_servers["target"].malformed == 0


def test_noise_on_the_port_is_dropped_and_counted_and_the_drone_still_answers(serial_sim, tmp_path, capsys):
    _, service = serial_sim
    server = service.serial_servers["target"]
    path = server.uri.removeprefix("serial://")
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    try:
        rng = random.Random(3)
        noise = bytes(rng.randrange(256) for _ in range(2000))
        os.write(fd, noise + bytes([0xFF, MTU + 1]) + frame(b"\x00\x3f"))  # noise, an oversized and a foreign frame
        assert wait_until(lambda: server.foreign >= 1, 5.0)
    finally:
        os.close(fd)
    assert server.deframer.counters.skipped_bytes > 0 and server.health.failure is None
    with CflibLink(server.uri, cache_dir=tmp_path) as link:
        link.set_param("led.bitmask", 5)
        assert link.get_param("led.bitmask") == "5"
    server.check()
    # cflib's serial path prints its connect steps and, as the port closes, a traceback: not on our stdout.
    out = capsys.readouterr().out
    assert "Connecting to UART" not in out and "Traceback" not in out and "Driver closed" not in out


def test_a_path_that_is_no_serial_port_is_refused_by_name(tmp_path):
    link = CflibLink(f"serial://{tmp_path}/nothing", cache_dir=tmp_path)
    with pytest.raises(ConfigError, match=f"no serial port at {tmp_path}/nothing"):
        link.open(timeout_s=5.0)
