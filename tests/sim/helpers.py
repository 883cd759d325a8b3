"""Shared by the tests that run the simulator in real time: a running world, waiting, cflib threads."""

from __future__ import annotations

import itertools
import sys
import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

from cfkit.sim.crtp_server import CrazyflieService
from cfkit.sim.runtime import SimRuntime
from cfkit.sim.world import SimWorld

# Threads cflib starts for a connection (named in cflib 0.1.34), and those CflibLink starts for one.
CFLIB_THREADS = {
    "IncomingPacketHandlerThread",
    "UdpReceiveThread",
    "ParamUpdaterThread",
    "ExtendedTypeFetcherThread",
    "ping_thread",
    "cfkit-cflib-open",
    "cfkit-cflib-close",
    "cfkit-cflib-send",
    "cfkit-cflib-link-error",
}
_names = itertools.count()
# The cfkit process of the Ctrl-C tests starts with SIGINT ignored, as a background job of a shell script does
# (`cfkit train ... &`, or these tests under `pytest &`): cfkit.cli.main must let Ctrl-C through all the same.
AS_A_BACKGROUND_JOB = "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); "
CFKIT = [sys.executable, "-c", AS_A_BACKGROUND_JOB + "from cfkit.cli import main; main()"]


@dataclass(frozen=True)
class SimRig:
    world: SimWorld
    runtime: SimRuntime
    service: CrazyflieService


@contextmanager
def running_sim(faults=None, configs=None, udp=True, roles=("observer", "target")):
    """A world stepped in real time with its Crazyflies served on free UDP ports and `simlink://<ns>-<role>`."""
    world = SimWorld(flying=False, seed=0)
    runtime = SimRuntime(world)
    service = CrazyflieService(
        runtime, base_port=0, roles=roles, faults=faults, configs=configs, udp=udp, namespace=f"t{next(_names)}"
    )
    runtime.start()
    try:
        yield SimRig(world, runtime, service)
    finally:
        service.close()
        runtime.stop()


def wait_until(predicate: Callable[[], bool], timeout_s: float, interval_s: float = 0.02) -> bool:
    """Poll `predicate` until it holds or `timeout_s` passes; returns whether it held."""
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() > deadline:
            return False
        time.sleep(interval_s)


def cflib_threads() -> list[str]:
    """Names of the live threads cflib (or CflibLink) starts for a connection, resend timers included."""
    return sorted(t.name for t in threading.enumerate() if t.name in CFLIB_THREADS or isinstance(t, threading.Timer))


def run_with_deadline(fn: Callable[[], object], timeout_s: float) -> object:
    """Run `fn` on a thread and fail the test if it does not finish in time (stock cflib calls can block forever)."""
    result: dict = {}

    def target() -> None:
        try:
            result["value"] = fn()
        except BaseException as e:  # re-raised on the test's thread
            result["error"] = e

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        raise AssertionError(f"did not finish within {timeout_s} s")
    if "error" in result:
        raise result["error"]
    return result.get("value")


def init_cflib() -> None:
    """Stock cflib's drivers plus the in-process one, each once."""
    import cflib.crtp
    from cflib.crtp.udpdriver import UdpDriver

    from cfkit.sim import cflib_driver

    if UdpDriver not in cflib.crtp.CLASSES:
        cflib.crtp.init_drivers()
    cflib_driver.register_driver()


def stock_cflib_flight(uri: str, cache_dir: str, world: SimWorld | None = None) -> dict:
    """What the issue asks of stock cflib against a simulated Crazyflie, with cflib's own classes only.

    Connect, check the TOCs, write `led.bitmask` and read it back, run a log block, take off to 0.5 m and land.
    Checks against the world too when it is in this process. Returns figures for the caller to assert on.
    """
    from cflib.crazyflie import Crazyflie
    from cflib.crazyflie.log import LogConfig
    from cflib.crazyflie.syncCrazyflie import SyncCrazyflie
    from cflib.crazyflie.syncLogger import SyncLogger

    init_cflib()
    figures: dict = {}
    started = time.monotonic()
    with SyncCrazyflie(uri, cf=Crazyflie(rw_cache=cache_dir)) as scf:
        scf.wait_for_params()
        figures["connect_s"] = time.monotonic() - started
        cf = scf.cf
        assert cf.platform.get_protocol_version() == 12
        assert cf.log.toc.get_element_by_complete_name("stateEstimate.z") is not None
        assert cf.param.toc.get_element_by_complete_name("led.bitmask") is not None
        assert cf.param.get_value("stabilizer.estimator") == "2"

        echoed = threading.Event()
        cf.param.add_update_callback(group="led", name="bitmask", cb=lambda name, value: echoed.set())
        cf.param.set_value("led.bitmask", 0x9B)
        assert echoed.wait(2.0)
        assert cf.param.get_value("led.bitmask") == str(0x9B)
        read_back = threading.Event()
        cf.param.add_update_callback(group="led", name="bitmask", cb=lambda name, value: read_back.set())
        cf.param.request_param_update("led.bitmask")  # a fresh 2:1 read from the drone, not cflib's cached echo
        assert read_back.wait(2.0) and cf.param.get_value("led.bitmask") == str(0x9B)
        if world is not None:
            assert world.led_bitmask == 0x9B

        conf = LogConfig(name="flight", period_in_ms=20)
        for name in ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z", "pm.vbat", "supervisor.info"):
            conf.add_variable(name)
        samples: list = []
        latest: dict = {}
        conf.data_received_cb.add_callback(lambda ts, data, lc: (samples.append((ts, data)), latest.update(data)))
        once = LogConfig(name="once", period_in_ms=10)
        once.add_variable("stateEstimate.x", "float")
        # SyncLogger adds, starts, stops and deletes its config: cflib's whole log-block life cycle.
        with SyncLogger(scf, once) as logger:
            _, first, _ = next(iter(logger))
        if world is not None:
            assert abs(first["stateEstimate.x"] - world.target.state.position[0]) < 0.02
        cf.log.add_config(conf)
        conf.start()
        assert wait_until(lambda: len(samples) >= 5, 2.0)
        assert 3.0 < latest["pm.vbat"] < 4.3
        assert latest["supervisor.info"] & 0b1010  # armed, can fly (auto-armed)

        cf.high_level_commander.takeoff(0.5, 0.7)
        assert wait_until(lambda: abs(latest["stateEstimate.z"] - 0.5) < 0.03 and latest["supervisor.info"] & 16, 4.0)
        if world is not None:
            assert abs(world.target.state.position[2] - 0.5) < 0.05
        assert cf.supervisor.is_flying
        figures["hover_z"] = latest["stateEstimate.z"]
        cf.high_level_commander.land(0.0, 0.7)
        assert wait_until(lambda: latest["stateEstimate.z"] < 0.02, 4.0)
        if world is not None:
            assert wait_until(lambda: not world.target.state.flying, 4.0)
        conf.stop()
        figures["log_stamps"] = [ts for ts, _ in samples]
    return figures
