import threading
import time

import pytest

from cfkit.sim.runtime import SimRuntime
from cfkit.sim.world import SimWorld


def test_runs_in_real_time_and_stops_cleanly():
    world = SimWorld(flying=False)
    runtime = SimRuntime(world, rate_hz=100)
    cf = runtime.add_crazyflie("target")
    steps = []
    done = threading.Event()
    runtime.add_step_callback(lambda t: (steps.append(t), len(steps) >= 30 and done.set()))
    start_ns = runtime.now_ns()
    wall = time.monotonic()
    with runtime:
        thread = runtime._thread
        assert done.wait(2.0)
        with runtime.lock:
            sim_s = world.time_s
            clock_s = runtime.now_ns() / 1e9
        elapsed = time.monotonic() - wall
    assert not runtime.running and not thread.is_alive()  # stopped means stopped
    # Paced by the wall clock: never ahead of it (behind it on a loaded machine, which is allowed).
    assert 0.29 < sim_s <= elapsed + 0.01
    assert clock_s - sim_s >= 0  # now_ns() is world.time_s plus the time since the last step
    assert steps == sorted(steps) and steps[1] - steps[0] == pytest.approx(0.01)
    assert start_ns <= runtime.now_ns()
    assert cf.state.name == "READY_TO_FLY"  # the firmware cycle ran
    runtime.stop()  # idempotent


def test_one_firmware_per_drone_and_a_sane_rate():
    runtime = SimRuntime(SimWorld(flying=False))
    runtime.add_crazyflie("observer")
    with pytest.raises(ValueError, match="already"):
        runtime.add_crazyflie("observer")
    with pytest.raises(ValueError, match="role"):
        runtime.add_crazyflie("chaser")
    with pytest.raises(ValueError, match="rate"):
        SimRuntime(SimWorld(flying=False), rate_hz=5)
