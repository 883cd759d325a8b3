"""Shared by the recording-flight tests: a simulator on free ports, a quick flight's config, waiting."""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path

from cfkit.deploy.onboard_cores import load_cores
from cfkit.record.config import RecordConfig
from cfkit.sim.serve import ServeConfig, SimEndpoints, serve
from tests.sim.helpers import CFKIT, wait_until

_names = itertools.count()


@contextmanager
def simulator(**options):
    """`cfkit sim serve` in this process: the small office room, 15 fps, every port free."""
    settings = {"base_port": 0, "camera_port": 0, "mocap_port": 0, "env": "office", "fps": 15.0,
                "namespace": f"rec{next(_names)}", **options}
    with serve(ServeConfig(**settings), onboard=load_cores) as sim:
        yield sim


def quick_flight(sim: SimEndpoints, out: Path, transport: str = "simlink", **changes) -> RecordConfig:
    """A short flight with brisk moves (the tests' bound), through the in-process driver or over UDP."""
    links = sim.simlink if transport == "simlink" else sim.crazyflies
    settings = {"target": links["target"], "observer": links["observer"], "camera": sim.camera, "mocap": sim.mocap,
                "out": out, "duration_s": 3.0, "seed": 1, "takeoff_speed_m_s": 1.0, "approach_speed_m_s": 1.0,
                "land_speed_m_s": 0.8, "connect_timeout_s": 5.0, "coverage_png": False, "fsync": False, **changes}
    return RecordConfig(**settings)


def when_phase(phase: str, action: Callable[[], None]) -> Callable:
    """An `on_status` callback that runs `action` once, at the first status of `phase`."""
    done = []

    def on_status(status) -> None:
        if status.phase == phase and not done:
            done.append(status)
            action()

    on_status.fired = done
    return on_status


def down(sim: SimEndpoints, role: str) -> bool:
    """The drone stands on the floor with its motors off (as the simulator, not the links, sees it)."""
    with sim.runtime.lock:
        state = getattr(sim.world, role).state
        return state.position[2] < 0.01 and not state.flying


def landed(sim: SimEndpoints, role: str) -> bool:
    """Down, and brought down by a landing: not dropped (motors cut in the air), not locked by a watchdog."""
    with sim.runtime.lock:
        firmware = sim.firmware[role]
        return down(sim, role) and not firmware.motors.falling and firmware.state.name not in ("LOCKED",
                                                                                               "EXCEPT_FREE_FALL")


def interrupt_cli(args: list[str], ready: Callable[[], bool], timeout_s: float) -> tuple[int, str, str]:
    """Run `cfkit ARGS` in a subprocess, press Ctrl-C (SIGINT) once `ready()` holds, and return its exit code,
    stdout and stderr; fails if it ends on its own first. The process is killed if anything goes wrong."""
    proc = subprocess.Popen([*CFKIT, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        assert wait_until(lambda: proc.poll() is not None or ready(), timeout_s, 0.05)
        assert proc.poll() is None, proc.communicate()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, stdout, stderr
