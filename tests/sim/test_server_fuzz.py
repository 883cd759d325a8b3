"""Hostile input to every simulated server, then a well-behaved client: never a dead thread, never a hang.

One `serve()` (both drones' CRTP over UDP, the AI-deck's CPX stream, the motion capture) and one `QtmServer` on
its world serve the whole module. Each fuzz test throws arbitrary datagrams or streams at one server (a cheap
probe checks after every example that it still answers), then a stock client must still be served. The last
tests make a serving thread fail on purpose: the server must stop loudly, not linger half alive.
"""

from __future__ import annotations

import contextlib
import logging
import socket

import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from cfkit.cli import main
from cfkit.errors import ServiceFailed
from cfkit.io.camera import CpxCamera
from cfkit.io.mocap import MotionCaptureMocap
from cfkit.io.mocap_stream import SimMocap
from cfkit.sim.crazyflie import SimCrazyflie
from cfkit.sim.crtp import build
from cfkit.sim.crtp_server import CrtpUdpServer
from cfkit.sim.qtm_server import QtmServer, packet
from cfkit.sim.runtime import SimRuntime
from cfkit.sim.serve import ServeConfig, serve
from cfkit.sim.world import SimWorld
from tests.sim.helpers import init_cflib, run_with_deadline, wait_until
from tests.sim.test_qtm_server import RawClient

FUZZ = settings(derandomize=True, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def sim():
    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0, fps=30.0, inprocess=False)) as endpoints:

        def poses() -> dict:
            with endpoints.runtime.lock:
                return {role: getattr(endpoints.world, role).pose for role in ("observer", "target")}

        with QtmServer(poses, rate_hz=100) as qtm:
            endpoints.qtm = qtm
            yield endpoints
        endpoints.check()  # nothing failed along the way


def udp_to(uri: str) -> socket.socket:
    host, port = uri.removeprefix("udp://").rsplit(":", 1)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(2.0)
    sock.connect((host, int(port)))
    return sock


def tcp_to(uri: str) -> socket.socket:
    host, port = uri.split("://", 1)[1].rsplit(":", 1)
    return socket.create_connection((host, int(port)), 2.0)


# -- CRTP over UDP -----------------------------------------------------------------------------------------------

DATAGRAMS = st.one_of(
    st.binary(max_size=64),
    # headers of the ports the firmware serves, with payloads of any length (30 is the most CRTP carries)
    st.tuples(st.sampled_from([0, 2, 3, 4, 5, 6, 7, 8, 9, 13, 15]), st.integers(0, 3), st.binary(max_size=40)).map(
        lambda t: build(t[0], t[1]) + t[2]
    ),
)


def test_arbitrary_datagrams_then_stock_cflib_is_served(sim, tmp_path):
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

    server = sim.service.servers["target"]

    @settings(FUZZ, max_examples=80)
    @given(st.lists(DATAGRAMS, min_size=1, max_size=12))
    @example([b"\x23\x00"])  # issue 20: a set-by-name without its NULs killed the UDP thread
    def fuzz(datagrams):
        with udp_to(server.uri) as hostile, udp_to(server.uri) as probe:
            for raw in datagrams:
                hostile.send(raw)
            # One thread serves the port in arrival order: the probe's answer comes after every datagram above.
            probe.send(b"\xfd\x00")
            assert probe.recv(64).startswith(b"\xf1Bitcraze Crazyflie")
        assert not server.health.failed

    before = server.malformed
    fuzz()
    assert server.malformed > before  # dropped and counted
    init_cflib()
    with SyncCrazyflie(server.uri, cf=Crazyflie(rw_cache=str(tmp_path))) as scf:
        run_with_deadline(scf.wait_for_params, 15)
        assert scf.cf.param.get_value("firmware.revision0") is not None


# -- the AI-deck's CPX stream -------------------------------------------------------------------------------------


def test_arbitrary_streams_to_the_camera_then_cfkits_cpx_client_gets_frames(sim):
    @settings(FUZZ, max_examples=12)
    @given(st.binary(max_size=3000), st.booleans())
    def fuzz(garbage, half_close):
        with tcp_to(sim.camera) as hostile:
            hostile.sendall(garbage)
            if half_close:
                hostile.shutdown(socket.SHUT_WR)
        with CpxCamera(sim.camera) as camera:
            assert camera.read(5.0).image.shape == (320, 320)
        assert not sim.camera_server.health.failed

    fuzz()


# -- the motion capture's stream ----------------------------------------------------------------------------------


def test_arbitrary_streams_to_the_mocap_then_cfkits_mocap_client_gets_both_bodies(sim):
    @settings(FUZZ, max_examples=25)
    @given(st.lists(st.binary(min_size=1, max_size=5000), max_size=4), st.booleans())
    def fuzz(chunks, keep_open):
        hostile = tcp_to(sim.mocap)
        try:
            for chunk in chunks:
                hostile.sendall(chunk)
            if not keep_open:
                hostile.close()
            with SimMocap(sim.mocap) as mocap:
                assert set(mocap.read(2.0).bodies) == {"observer", "target"}
        finally:
            hostile.close()
        assert not sim.mocap_server.health.failed

    fuzz()


# -- QTM's real-time protocol -------------------------------------------------------------------------------------

NUMBERS = st.one_of(st.integers(-5, 70000), st.just(10**40), st.just("9" * 5000), st.just("\u0663"))  # Arabic 3
COMMANDS = st.one_of(
    st.tuples(st.sampled_from(["AllFrames", "Frequency:", "FrequencyDivisor:"]), NUMBERS,
              st.sampled_from(["", " UDP:", " UDP:127.0.0.1:", " UDP:256.0.0.1:", " UDP:localhost:"]), NUMBERS,
              st.sampled_from(["", " 6DEuler", " 3D 6D"])).map(
        lambda t: f"StreamFrames {t[0]}{t[1] if t[0] != 'AllFrames' else ''}{t[2]}{t[3] if t[2] else ''}{t[4]}"
    ),
    st.tuples(st.sampled_from(["Version", "GetParameters", "GetCurrentFrame", "StreamFrames", "GetState",
                               "QTMVersion", "ByteOrder", "Frobnicate", ""]), st.text(max_size=20)).map(" ".join),
)
RT_PACKETS = st.one_of(
    st.binary(max_size=40),  # bogus headers too: sizes beyond the limit, sizes that never arrive
    st.tuples(st.sampled_from([0, 1, 2, 3, 6, 99]), COMMANDS).map(lambda t: packet(t[0], t[1].encode() + b"\0")),
    COMMANDS.map(lambda c: packet(1, c.encode())),  # no NUL
)


def probe_qtm(address) -> None:
    """Greeted, a command answered, and a TCP frame streamed (the stream thread is alive)."""
    client = RawClient(address)
    try:
        assert client.receive() == (1, b"QTM RT Interface connected\0")
        assert client.command("Version 1.19") == (1, b"Version set to 1.19\0")
        client.sock.sendall(packet(1, b"StreamFrames AllFrames 6DEuler\0"))
        assert client.receive()[0] == 3
    finally:
        client.sock.close()


def test_arbitrary_rt_packets_then_the_stock_qualisys_client_is_served(sim):
    qtm = sim.qtm

    @settings(FUZZ, max_examples=30)
    @given(st.lists(RT_PACKETS, min_size=1, max_size=6))
    @example([packet(1, b"StreamFrames AllFrames UDP:99999 6DEuler\0")])  # a port beyond 16 bits
    @example([packet(1, b"StreamFrames Frequency:" + b"9" * 5000 + b"\0")])  # too many digits for int()
    def fuzz(packets):
        hostile = socket.create_connection((qtm.address[0], qtm.address[1] + 1), 2.0)
        try:
            with contextlib.suppress(OSError):  # the server may close a connection that sends nonsense
                for raw in packets:
                    hostile.sendall(raw)
            probe_qtm(qtm.address)
        finally:
            hostile.close()
        assert not qtm.health.failed

    fuzz()
    assert qtm.malformed > 0
    with MotionCaptureMocap(qtm.uri) as mocap:
        assert set(mocap.read(5.0).bodies) == {"observer", "target"}


# -- a thread that fails stops its server, loudly -----------------------------------------------------------------


def test_an_unexpected_error_in_the_udp_thread_stops_the_server_loudly(caplog):
    cf = SimCrazyflie(SimWorld(flying=False))
    receive = cf.receive

    def buggy(raw: bytes) -> list[bytes]:
        if raw == b"\x2f\x00":
            raise RuntimeError("a bug in the firmware")
        return receive(raw)

    cf.receive = buggy
    with caplog.at_level(logging.CRITICAL), CrtpUdpServer(cf, port=0) as server, udp_to(server.uri) as client:
        client.send(b"\xfd\x00")
        assert client.recv(64).startswith(b"\xf1")
        client.send(b"\x2f\x00")
        assert wait_until(lambda: server._sock is None, 3.0)  # stopped: the port is closed
        with pytest.raises(ServiceFailed, match="target Crazyflie's UDP server failed and stopped: RuntimeError"):
            server.check()
    assert any("a bug in the firmware" in r.getMessage() for r in caplog.records if r.levelno == logging.CRITICAL)


def test_an_unexpected_error_in_a_qtm_client_thread_stops_the_whole_server():
    def poses() -> dict:
        raise RuntimeError("a bug in the pose source")

    with QtmServer(poses, rate_hz=50) as server:
        client = RawClient(server.address)
        client.receive()
        client.sock.sendall(packet(1, b"GetParameters 6D\0"))
        assert wait_until(lambda: server.health.failed, 3.0)
        with pytest.raises(ServiceFailed, match="QTM server failed"):
            server.check()
        assert wait_until(lambda: server._listener.fileno() == -1, 3.0)  # no new client is let in
        client.sock.close()


class BuggyRuntime(SimRuntime):
    def step(self) -> None:
        raise ZeroDivisionError("a bug in a step")


def test_sim_serve_exits_1_with_one_line_when_the_world_stops_stepping(monkeypatch, capsys):
    monkeypatch.setattr("cfkit.sim.serve.SimRuntime", BuggyRuntime)  # the command's world only, not the module's
    code = main(["sim", "serve", "--base-port", "0", "--camera-port", "0", "--mocap-port", "0", "--seconds", "30"])
    err = capsys.readouterr().err
    assert code == 1
    assert "cfkit: error: the simulated world's runtime failed and stopped: ZeroDivisionError: a bug in a step" in err


def test_issue_20_datagram_is_counted_as_malformed(sim):
    server = sim.service.servers["observer"]
    before = server.malformed
    with udp_to(server.uri) as client:
        client.send(b"\x23\x00")
        client.send(b"\xfd\x00")
        assert client.recv(64).startswith(b"\xf1")
    assert server.malformed == before + 1 and not server.health.failed


def test_a_flood_of_mocap_clients_is_capped_and_served_again_once_it_goes(sim):
    server = sim.mocap_server
    before = server.refused
    flood = [tcp_to(sim.mocap) for _ in range(70)]
    try:
        assert wait_until(lambda: server.refused == before + 6, 3.0)  # 64 kept, the rest closed at once
    finally:
        for sock in flood:
            sock.close()
    assert wait_until(lambda: not server.client_connected.is_set(), 3.0)
    with SimMocap(sim.mocap) as mocap:
        assert set(mocap.read(2.0).bodies) == {"observer", "target"}
    assert not server.health.failed
