"""Run a `SimWorld` in real time, for servers that stand in for hardware (`cfkit sim serve`).

A thread steps the world's physics at a fixed rate (100 Hz by default), then each simulated Crazyflie's
firmware cycle (planner, watchdog, estimator, log blocks), then any step callbacks.

Reading the world from another thread (a camera or motion-capture server) goes through the lock:

    with runtime.lock:
        scene = runtime.world.scene()          # a consistent snapshot of both drones and the LEDs
        stamp_ns = runtime.now_ns()            # the simulation clock at that snapshot

Hold the lock only to copy what you need (rendering a frame can happen outside it, from the `Scene`). The
lock is re-entrant. `now_ns()` is the simulation clock in nanoseconds; it runs at wall-clock speed, is
continuous between steps, and equals `world.time_s` at each step.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence

from cfkit.sim.crazyflie import SimCrazyflie, SimCrazyflieConfig
from cfkit.sim.health import ServiceHealth
from cfkit.sim.world import SimWorld

logger = logging.getLogger(__name__)

# Falling further behind than this (a stalled machine) resynchronises the clock instead of replaying steps.
MAX_LAG_S = 0.25


class SimRuntime:
    """Steps a `SimWorld` in real time.

    Args:
        world: the world to run (its drones usually built landed: `SimWorld(flying=False)`).
        rate_hz: physics and firmware rate, Hz.
    """

    def __init__(self, world: SimWorld, rate_hz: float = 100.0):
        if not 10.0 <= rate_hz <= 1000.0:
            raise ValueError(f"rate_hz must be within 10-1000, got {rate_hz}")
        self.world = world
        self.dt = 1.0 / rate_hz
        self.lock = threading.RLock()
        self.crazyflies: dict[str, SimCrazyflie] = {}
        self._callbacks: list[Callable[[float], None]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._anchor_ns = time.monotonic_ns()
        self._anchor_world_ns = round(world.time_s * 1e9)
        self.steps = 0
        self.resyncs = 0
        # A step that raises stops the world (rather than leave servers answering for a frozen one).
        self.health = ServiceHealth("the simulated world's runtime", self._stop.set)

    def add_crazyflie(self, role: str, config: SimCrazyflieConfig | None = None, apps: Sequence = ()) -> SimCrazyflie:
        """Give the world's `role` drone (`"observer"` or `"target"`) its firmware (with onboard `apps`), stepped
        by this runtime."""
        with self.lock:
            if role in self.crazyflies:
                raise ValueError(f"{role} already has a simulated Crazyflie")
            cf = SimCrazyflie(self.world, role, config, lock=self.lock, apps=apps)
            self.crazyflies[role] = cf
            return cf

    def add_step_callback(self, callback: Callable[[float], None]) -> None:
        """Call `callback(world_time_s)` after every step, from the runtime thread, without the lock held."""
        self._callbacks.append(callback)

    def now_ns(self) -> int:
        """The simulation clock, ns (wall-clock speed, `world.time_s` at each step)."""
        return self._anchor_world_ns + (time.monotonic_ns() - self._anchor_ns)

    def step(self) -> None:
        """One step: physics, then each firmware's cycle, then the callbacks (the thread calls this)."""
        with self.lock:
            self.world.step(self.dt)
            self.steps += 1
            world_time = self.world.time_s
        for cf in list(self.crazyflies.values()):
            cf.tick(self.dt)
        for callback in list(self._callbacks):
            callback(world_time)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self.running:
            return
        self._stop.clear()
        self._thread = self.health.thread(self._run, "cfkit-sim-runtime")

    def check(self) -> None:
        """Raise `ServiceFailed` if a step raised and the world stopped."""
        self.health.check()

    def stop(self, timeout_s: float = 2.0) -> None:
        """Stop stepping (idempotent); the world keeps its last state."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> SimRuntime:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        with self.lock:
            self._anchor_ns = time.monotonic_ns()
            self._anchor_world_ns = round(self.world.time_s * 1e9)
        next_ns = self._anchor_ns
        dt_ns = round(self.dt * 1e9)
        while not self._stop.is_set():
            next_ns += dt_ns
            wait_ns = next_ns - time.monotonic_ns()
            if wait_ns > 0:
                if self._stop.wait(wait_ns / 1e9):
                    break
            elif -wait_ns > MAX_LAG_S * 1e9:
                self.resyncs += 1
                logger.warning("simulation fell %.0f ms behind real time; skipping ahead", -wait_ns / 1e6)
                with self.lock:
                    next_ns = time.monotonic_ns()
                    self._anchor_ns = next_ns
                    self._anchor_world_ns = round(self.world.time_s * 1e9)
            self.step()
