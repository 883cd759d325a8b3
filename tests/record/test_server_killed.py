"""`record()` against a `cfkit sim serve` process that is killed mid-flight: every run ends within the bound.

The simulator runs in a process of its own, reached over UDP and TCP as real hardware is, so that killing it is
what a drone or a base station going away looks like to cflib: sends refused, sockets closed. The logic of the
landing for a lost link is tested on fakes in tests/flight/test_flight.py, the send deadline in
tests/io/test_crazyflie.py.
"""

from __future__ import annotations

import random
import signal
import subprocess
import threading
import time
from types import SimpleNamespace

import pytest

from cfkit.cli.flying import raise_unless_completed
from cfkit.errors import FlightAborted
from cfkit.io.recording_reader import open_recording
from cfkit.record.record import record
from tests.record.helpers import quick_flight
from tests.sim.helpers import CFKIT, run_with_deadline

KILLS = 10
AHEAD = 1  # servers booting while one flies (a boot takes 2-4 s on a loaded machine, a run about 4 s)
BOUND_S = 10.0  # kill -> record() returned with the file finished; measured at most 2.3 s on 2 loaded cores
PHASES = ("preparing", "takeoff", "approach", "scripted", "landing")
# A kill comes this long after the first status of one of these phases (or of a later one: a flight that fails its
# approach on a loaded machine lands), while the drones' links carry parameters, poses, commands and the landing.
KILL_PHASES = ("preparing", "takeoff", "approach")
KILL_WINDOW_S = (0.0, 1.0)


def start_server() -> subprocess.Popen:
    """`cfkit sim serve` on free ports (its URIs are read by `endpoints`)."""
    return subprocess.Popen([*CFKIT, "sim", "serve", "--base-port", "0", "--camera-port", "0", "--mocap-port", "0",
                             "--env", "office", "--fps", "10"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                            text=True)


def endpoints(server: subprocess.Popen) -> SimpleNamespace:
    """The URIs a server prints, once it says it is ready."""
    uris = {}
    for line in server.stdout:
        if line.strip() == "ready":
            return SimpleNamespace(crazyflies={role: uris[role] for role in ("target", "observer")}, simlink={},
                                   camera=uris["camera"], mocap=uris["mocap"])
        name, _, uri = line.strip().partition(" ")
        if "://" in uri:
            uris[name] = uri
    raise AssertionError(f"the simulator ended before it was ready (exit code {server.wait()})")


def test_killing_the_simulator_mid_flight_ends_every_run_within_the_bound_with_a_valid_file(tmp_path):
    rng = random.Random(20)
    servers = [start_server() for _ in range(AHEAD + 1)]
    worst = 0.0
    try:
        for run in range(KILLS):
            sim = endpoints(servers[run])
            server = servers[run]
            if len(servers) < KILLS:
                servers.append(start_server())  # the next ones boot while this one flies
            out = tmp_path / f"run{run}.mcap"
            phase, kill_at = rng.choice(KILL_PHASES), rng.uniform(*KILL_WINDOW_S)
            how = rng.choice((signal.SIGTERM, signal.SIGKILL))
            killed: list[float] = []

            def kill(server=server, how=how, killed=killed) -> None:
                server.send_signal(how)
                killed.append(time.monotonic())

            killer = threading.Timer(kill_at, kill)

            armed: list[bool] = []

            def on_status(status, killer=killer, armed=armed, phase=phase) -> None:
                if not armed and status.phase in PHASES and PHASES.index(status.phase) >= PHASES.index(phase):
                    armed.append(True)
                    killer.start()

            config = quick_flight(sim, out, transport="udp", duration_s=6.0, seed=run)
            try:
                # Unfixed, a run hung here for good (cflib deadlocked on its send lock while landing).
                result = run_with_deadline(lambda c=config, s=on_status: record(c, on_status=s), 30 + 3 * BOUND_S)
            finally:
                if armed:
                    killer.join()
            assert killed, (run, "the flight ended before the kill", result)
            took = time.monotonic() - killed[0]
            worst = max(worst, took)
            assert took <= BOUND_S, (run, phase, kill_at, how, took)
            assert not result.completed and result.clean and open_recording(out).clean, (run, result)
            with pytest.raises(FlightAborted) as aborted:  # what the command prints, with exit code 1
                raise_unless_completed(result)
            assert aborted.value.exit_code == 1 and "the file is valid" in str(aborted.value)
    finally:
        for server in servers:
            server.kill()
            server.wait()
    print(f"worst time from the kill to a clean end over {KILLS} kills: {worst:.2f} s")
