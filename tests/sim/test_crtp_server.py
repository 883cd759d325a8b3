"""Stock cflib against the UDP CRTP servers: in a thread of this process and in a subprocess."""

import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from cflib.crazyflie import Crazyflie
from cflib.crazyflie.syncCrazyflie import SyncCrazyflie

from cfkit.errors import ConfigError
from cfkit.io.crazyflie import CflibLink
from cfkit.sim.crtp_server import CrtpUdpServer, is_stream_downlink, is_stream_uplink
from cfkit.sim.link_faults import LinkFaults
from tests.sim.helpers import init_cflib, run_with_deadline, running_sim, stock_cflib_flight, wait_until


def test_the_scan_probe_is_answered_and_replies_come_from_the_port_asked():
    with running_sim(roles=("target",)) as sim:
        port = sim.service.servers["target"].port
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(1.0)
            s.connect(("127.0.0.1", port))  # connected, as cflib's socket: only replies from that address arrive
            s.send(b"\xff")  # what cflib's scan_interface sends to 19850-19859
            assert s.recv(64) == b"\xff"
            s.send(b"\xfd\x00")  # link source
            assert s.recv(64).startswith(b"\xf1Bitcraze Crazyflie")


def test_a_taken_port_is_a_config_error():
    with running_sim(roles=("target",)) as sim:
        taken = sim.service.servers["target"].port
        with pytest.raises(ConfigError, match=f"udp://127.0.0.1:{taken}"):
            CrtpUdpServer(sim.service.crazyflies["target"], port=taken).start()


def test_loss_applies_to_streams_only():
    assert is_stream_uplink(bytes([0x7C, 7]) + bytes(16))  # position setpoint
    assert is_stream_uplink(bytes([0x6D, 8]) + bytes(28))  # external pose
    assert not is_stream_uplink(bytes([0x8C, 7]) + bytes(14))  # high-level takeoff
    assert not is_stream_uplink(bytes([0x2E, 0, 0, 1]))  # param write
    assert not is_stream_uplink(bytes([0x7D, 0]) + bytes(4))  # notify-setpoint-stop
    assert is_stream_downlink(bytes([0x52, 1, 0, 0, 0]))  # log data
    assert not is_stream_downlink(bytes([0x51, 3, 1, 0]))  # log control reply


def test_stock_cflib_flies_over_udp_with_ten_percent_datagram_loss(tmp_path):
    # What a recording session needs of the link: connect, parameters, a log stream, takeoff and landing.
    with running_sim(faults=LinkFaults(loss=0.1, seed=7)) as sim:
        assert set(sim.service.endpoints()) == {"observer", "target"}
        assert all(uri.startswith("udp://127.0.0.1:") for uri in sim.service.endpoints().values())
        figures = run_with_deadline(
            lambda: stock_cflib_flight(sim.service.endpoints()["target"], str(tmp_path), sim.world), 25
        )
        assert sim.service.servers["target"].dropped > 0
    assert figures["connect_s"] < 2.0 and abs(figures["hover_z"] - 0.5) < 0.03
    stamps = figures["log_stamps"]
    expected = (stamps[-1] - stamps[0]) / 20 + 1  # the firmware's timestamps show the gaps
    assert 0.8 < len(stamps) / expected < 0.97


def test_streamed_setpoints_survive_ten_percent_loss_and_the_watchdog_acts_when_they_stop(tmp_path):
    with running_sim(faults=LinkFaults(loss=0.1, seed=2), roles=("target",)) as sim:
        cf = sim.service.crazyflies["target"]
        with CflibLink(sim.service.endpoints()["target"], cache_dir=tmp_path) as link:
            for _ in range(20):  # 1 s at 20 Hz, like a tracking controller
                link.send_position_setpoint([0.6, 0.0, 0.5], 0.0)
                time.sleep(0.05)
            assert cf.state.name == "FLYING" and abs(sim.world.target.state.position[2] - 0.5) < 0.1
            stopped = time.monotonic()
            # The watchdog's timing is test_crazyflie's (virtual time); here: it acts over a lossy link, in order,
            # and not before its timeouts (0.5 s, 2 s) after the last setpoint that arrived (one may have been
            # lost, 50 ms earlier).
            assert wait_until(lambda: cf.state.name == "WARNING_LEVEL_OUT", 5.0)
            assert time.monotonic() - stopped > 0.35 and sim.world.target.state.flying
            assert wait_until(lambda: not sim.world.target.state.flying, 5.0)
            assert time.monotonic() - stopped > 1.85
            assert wait_until(
                lambda: sim.world.target.state.position[2] == 0.0 and link.state().is_locked_or_crashed, 2.0
            )


def test_latency_shows_in_cflibs_link_statistics(tmp_path):
    with (
        running_sim(faults=LinkFaults(latency_s=0.005), roles=("target",)) as sim,
        CflibLink(sim.service.endpoints()["target"], cache_dir=tmp_path) as link,
    ):
        assert wait_until(lambda: link.stats().latency_ms == link.stats().latency_ms, 3.0)  # not NaN
        assert 9.5 < link.stats().latency_ms < 60  # two ways of 5 ms (a p95: scheduling jitter shows)


def test_stopping_the_server_loses_the_connection(tmp_path):
    init_cflib()
    with running_sim(roles=("target",)) as sim:
        cf = Crazyflie(rw_cache=str(tmp_path))
        lost = threading.Event()
        cf.connection_lost.add_callback(lambda uri, message: lost.set())
        scf = SyncCrazyflie(sim.service.endpoints()["target"], cf=cf)
        run_with_deadline(scf.open_link, 5)
        sim.service.servers["target"].stop()
        assert lost.wait(3.0)  # cflib's pings meet a closed port (ICMP): link error


def _read_lines(stream, lines: queue.Queue):
    for line in stream:
        lines.put(line.strip())


def test_the_server_in_a_subprocess_answers_and_stops_on_ctrl_c():
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "cfkit.sim.crtp_server", "--base-port", "0", "--seconds", "60"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    lines: queue.Queue = queue.Queue()
    threading.Thread(target=_read_lines, args=(proc.stdout, lines), daemon=True).start()
    try:
        endpoints = {}
        while True:
            line = lines.get(timeout=30)
            if line == "ready":
                break
            role, _, uri = line.partition(" ")
            endpoints[role] = uri
        assert set(endpoints) == {"observer", "target"} and endpoints["target"].startswith("udp://127.0.0.1:")
        # Both drones answer CRTP (stock cflib flying over UDP is the in-thread server's test above).
        for uri in endpoints.values():
            host, port = uri.removeprefix("udp://").rsplit(":", 1)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.settimeout(5.0)
                s.connect((host, int(port)))
                s.send(b"\xfd\x00")  # link source
                assert s.recv(64).startswith(b"\xf1Bitcraze Crazyflie")
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        assert proc.wait(10) == 0
        rest = []
        while not lines.empty():
            rest.append(lines.get())
        assert rest[-1] == "stopped"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
