"""The Crazyflie port through stock cflib: `radio://`, `udp://`, `usb://`, `serial://`, any cflib URI, `simlink://`.

`CflibLink` implements `cfkit.io.ports.CrazyflieLink` with cflib's own `Crazyflie` class. What cflib does not
give, it adds: a connect that cannot hang the caller (cflib's `SyncCrazyflie.open_link` waits forever when the
drone never answers), sends that cannot hang it either (see below), timeouts on parameter writes and on the
estimator reset, link loss turned into `LinkLost` on the next call, and a TOC cache in the user's cache directory
so that reconnects are fast.

A link that goes away must never hang the caller. cflib sends while holding its send lock and runs its link-error
handler on whichever thread met the error; that handler stops the link statistics and waits for the ping thread,
which waits for the send lock: a deadlock for good when the send came from our thread. So cflib's handler runs on a
thread of its own, and every call that sends goes through the link's `DeadlineWorker`, which gives it
`send_timeout_s` to return and declares the link lost when it does not.

cflib is imported when a link opens, not with this module.

Over 400 lines: one `CflibLink` whose timeouts, link-loss handling and TOC cache all wrap the same cflib object.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import queue
import struct
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Self

import numpy as np

from cfkit.errors import ConfigError, DroneRefused, LinkLost, LinkTimeout
from cfkit.io.link_quality import PingLedger
from cfkit.io.ports import DroneState, LinkStats

logger = logging.getLogger(__name__)

WHAT = "Crazyflie"

# URI scheme -> module whose `register_driver()` adds a cflib link driver for it. Imported only when a URI of
# that scheme is opened, so library code never imports the simulator unless the URI asks for it.
EXTRA_DRIVERS = {"simlink": "cfkit.sim.cflib_driver", "serial": "cfkit.io.serial_link"}

# The background log block behind `state()`: 4 + 4 + 4 + 4 + 4 + 2 = 22 of the 26 bytes a block may carry.
STATE_VARIABLES = (
    ("stateEstimate.x", "float"),
    ("stateEstimate.y", "float"),
    ("stateEstimate.z", "float"),
    ("stateEstimate.yaw", "float"),
    ("pm.vbat", "float"),
    ("supervisor.info", "uint16_t"),
)
ARMED_BIT = 1 << 1
# cflib's link pings (`cflib.crazyflie.link_statistics`): port 15 (link control), channel 0 (echo), a header
# byte 0 and the send time as a double.
PING_PORT, PING_CHANNEL = 15, 0
PING_SIZE = 9


def _is_ping(data: bytes) -> bool:
    return len(data) == PING_SIZE and data[0] == 0

_drivers_lock = threading.Lock()


def default_cache_dir() -> Path:
    """Where cflib's TOC cache lives: `$XDG_CACHE_HOME/cfkit/cflib`, else `~/.cache/cfkit/cflib`."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "cfkit" / "cflib"


def ensure_drivers(uri: str) -> None:
    """Initialise cflib's link drivers once, plus the extra driver the URI's scheme needs (if any)."""
    import cflib.crtp
    from cflib.crtp.udpdriver import UdpDriver

    with _drivers_lock:
        # init_drivers() appends to a module-global list: a second call would duplicate every driver.
        if UdpDriver not in cflib.crtp.CLASSES:
            cflib.crtp.init_drivers()
        module = EXTRA_DRIVERS.get(uri.split("://", 1)[0])
        if module is not None:
            importlib.import_module(module).register_driver()


def _first_line(message: str) -> str:
    return next((line.strip() for line in str(message).splitlines() if line.strip()), "")


def _one_line(message: str) -> str:
    """A driver's error message without the traceback some drivers append (cflib logs it as a warning)."""
    return " ".join(str(message).split("Traceback (most recent call last)")[0].split())


class DeadlineWorker:
    """Runs calls one at a time on a daemon thread of its own and waits at most `timeout_s` for each.

    A call that does not return in time is left to its thread (Python cannot stop one), and every later call is
    refused at once: whatever holds it up holds up the calls behind it too. The thread is a daemon, and so are
    the threads cflib starts from it (its resend timers), so none of them holds up the process's exit.

    Args:
        name: the thread's name.
        timeout_s: how long a call may take, s.
    """

    def __init__(self, name: str, timeout_s: float):
        self.name = name
        self.timeout_s = timeout_s
        self.stuck = False
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def call(self, fn: Callable, *args: object) -> object:
        """`fn(*args)` on the worker's thread; its result, or the exception it raised.

        Raises:
            TimeoutError: it did not return within `timeout_s`, or an earlier call did not.
        """
        if threading.current_thread() is self._thread:
            return fn(*args)  # from a callback of an earlier call: queueing it would wait for itself
        if self.stuck:
            raise TimeoutError(f"{self.name}: an earlier call did not return within {self.timeout_s:g} s")
        done = threading.Event()
        outcome: list = []
        self._jobs.put((fn, args, done, outcome))
        if not done.wait(self.timeout_s):
            self.stuck = True
            raise TimeoutError(f"{self.name}: no return within {self.timeout_s:g} s")
        result, error = outcome
        if error is not None:
            raise error
        return result

    def later(self, fn: Callable, *args: object) -> None:
        """`fn(*args)` on the worker's thread after the calls queued before (a stuck one first), not waited for."""
        self._jobs.put((fn, args, threading.Event(), []))

    def close(self) -> None:
        """Let the thread end once the calls queued before are done (a stuck one keeps it, as a daemon)."""
        self._jobs.put(None)

    def _run(self) -> None:
        while (job := self._jobs.get()) is not None:
            fn, args, done, outcome = job
            try:
                outcome[:] = [fn(*args), None]
            except BaseException as exc:  # handed to the caller, whatever it is
                outcome[:] = [None, exc]
            done.set()


class _Opening:
    """cflib's `open_link` on a thread of its own (a radio driver may block in USB), and who closes the link.

    Of the open and the teardown that gives it up, the one that ends last closes: the teardown if `open_link` has
    returned (`abandon()` is True), else the opening thread once it returns, as the driver and cflib's incoming
    thread it starts would otherwise outlive the connection.
    """

    def __init__(self, cf, uri: str, close: Callable[[], None]):
        self._cf = cf
        self._close = close
        self._lock = threading.Lock()
        self._returned = False
        self._abandoned = False
        threading.Thread(target=self._run, args=(uri,), name="cfkit-cflib-open", daemon=True).start()

    def _run(self, uri: str) -> None:
        try:
            self._cf.open_link(uri)
        finally:
            with self._lock:
                self._returned = True
                late = self._abandoned
            if late:
                self._close()

    def abandon(self) -> bool:
        """Give the connection up; True: `open_link` has returned and the caller closes the link."""
        with self._lock:
            self._abandoned = True
            return self._returned


class CflibLink:
    """One Crazyflie through stock cflib.

    Args:
        uri: any cflib URI (`radio://0/80/2M/E7E7E7E7E7`, `udp://127.0.0.1:19850`, `serial://ttyUSB0`,
            `simlink://target`, ...).
        cache_dir: cflib's TOC cache (default `default_cache_dir()`); created on open.
        state_period_ms: period of the background log block (state estimate, battery, supervisor), ms.
        stale_after_s: `state()` raises `LinkTimeout` when the latest log packet is older than this, s.
        send_timeout_s: a send into cflib that does not return within this declares the link lost, s (a
            Crazyradio's driver may wait 2 s for room in its queue before it reports an error).
    """

    def __init__(
        self,
        uri: str,
        cache_dir: str | Path | None = None,
        state_period_ms: int = 50,
        stale_after_s: float = 0.5,
        send_timeout_s: float = 2.5,
    ):
        if "://" not in uri:
            raise ConfigError(f"not a Crazyflie URI: {uri!r} (e.g. radio://0/80/2M/E7E7E7E7E7 or udp://127.0.0.1:19850)")
        if not 10 <= state_period_ms <= 2540:
            raise ConfigError(f"state_period_ms must be within 10-2540 (cflib's log periods), got {state_period_ms}")
        self.uri = uri
        self.cache_dir = Path(cache_dir) if cache_dir is not None else default_cache_dir()
        self.state_period_ms = state_period_ms
        self.stale_after_s = stale_after_s
        self.send_timeout_s = send_timeout_s
        self._cf = None
        self._sender: DeadlineWorker | None = None
        self._opening: _Opening | None = None  # cflib's open_link of the present connection
        self._error_handler: threading.Thread | None = None
        self._lost: str | None = None
        self._closing = False
        self._state: DroneState | None = None
        self._state_mono = 0.0
        self._state_cond = threading.Condition()
        self._pings = PingLedger()
        self._radio_quality: float | None = None  # only radio drivers report one

    # ------------------------------------------------------------------ connect / close

    def open(self, timeout_s: float = 10.0) -> None:
        """Connect, fetch the TOCs and parameter values, start the state log block; all within `timeout_s`.

        Raises:
            LinkTimeout: nothing answered, or the connection did not complete in time (no cflib thread is left).
            ConfigError: no cflib driver takes this URI, or the driver refused it (no Crazyradio, no such
                simulated drone).
        """
        if self._cf is not None:
            return
        ensure_drivers(self.uri)
        from cflib.crazyflie import Crazyflie

        self.cache_dir.mkdir(parents=True, exist_ok=True)
        cf = Crazyflie(rw_cache=str(self.cache_dir))
        progress = threading.Event()
        stage = {"reached": "no answer", "failed": None}

        def on_established(uri: str) -> None:
            stage["reached"] = "answered, but the table of contents did not come"

        def on_connected(uri: str) -> None:
            stage["reached"] = "connected, but the parameter values did not come"

        def on_failed(uri: str, message: str) -> None:
            stage["failed"] = message
            progress.set()

        cf.link_established.add_callback(on_established)
        cf.connected.add_callback(on_connected)
        cf.fully_connected.add_callback(lambda uri: progress.set())
        cf.connection_failed.add_callback(on_failed)
        cf.connection_lost.add_callback(lambda uri, message: progress.set())  # lost after its first answer
        cf.connection_lost.add_callback(self._on_lost)
        cf.disconnected.add_callback(self._on_disconnected)
        cf.link_statistics.link_quality_updated.add_callback(self._on_quality)
        # cflib's own link pings, counted both ways: the link's quality on drivers that report none (UDP).
        cf.packet_sent.add_callback(self._on_packet_sent)
        cf.add_header_callback(self._on_echo, PING_PORT, PING_CHANNEL)
        self._pings = PingLedger()
        self._radio_quality = None
        # An attribute of the instance: `open_link` hands `self._link_error_cb` to the driver.
        cf._link_error_cb = self._link_error_handler(cf._link_error_cb)
        self._cf = cf
        self._sender = DeadlineWorker("cfkit-cflib-send", self.send_timeout_s)
        self._error_handler = None
        self._lost = None
        self._closing = False
        self._state = None
        deadline = time.monotonic() + timeout_s
        # cflib's open_link returns at once over UDP, but a radio driver may block in USB: never on our thread.
        self._opening = _Opening(cf, self.uri, lambda: self._close_link(cf, time.monotonic() + 5.0))
        progress.wait(max(0.0, deadline - time.monotonic()))
        if stage["failed"] is not None or not progress.is_set():
            self._teardown()
            message = stage["failed"]
            if message is not None and "No driver found" in message:
                raise ConfigError(f"{self.uri}: no cflib link driver takes this URI")
            if message is not None and message.startswith("Couldn't load link driver"):
                # The driver refused in connect(): no dongle, no such simulated drone, a malformed address.
                reason = _first_line(message).removeprefix("Couldn't load link driver:").strip()
                raise ConfigError(f"cannot open {self.uri}: {reason}")
            hint = stage["reached"] if message is None else _first_line(message)
            if message is not None and "refused" in message.lower():
                hint = "connection refused: nothing listens there"
            raise LinkTimeout(WHAT, self.uri, timeout_s, hint)
        if self._lost is not None:
            lost = self._lost
            self._teardown()
            raise LinkLost(WHAT, self.uri, lost)
        try:
            self._start_state_log()
        except (KeyError, AttributeError) as e:
            self._teardown()
            raise ConfigError(f"{self.uri} does not log what cfkit needs: {e}") from e
        except LinkLost:
            self._teardown()
            raise
        with self._state_cond:
            self._state_cond.wait_for(lambda: self._state is not None or self._lost is not None,
                                      max(0.0, deadline - time.monotonic()))
        if self._state is None:
            lost = self._lost
            self._teardown()
            if lost is not None:
                raise LinkLost(WHAT, self.uri, lost)
            raise LinkTimeout(WHAT, self.uri, timeout_s, "connected, but no log data came")

    def start_log(self, name: str, variables: Sequence[tuple[str, str]], period_ms: int,
                  on_data: Callable[[int, dict], None]) -> None:
        """Stream a further log block in the background (until the link closes).

        Args:
            name: the block's name (for cflib's messages).
            variables: `(full name, cflib type)` pairs, e.g. `("cfkservo.mode", "uint8_t")`; at most 26 bytes.
            period_ms: period, ms (10-2540).
            on_data: called as `on_data(timestamp_ms, {name: value})` from cflib's thread, for every packet.

        Raises:
            ConfigError: the drone does not log one of the variables, the block is too large or the period bad.
        """
        from cflib.crazyflie.log import LogConfig

        if not 10 <= period_ms <= 2540:
            raise ConfigError(f"log period must be within 10-2540 ms, got {period_ms}")
        cf = self._live()
        conf = LogConfig(name=name, period_in_ms=int(period_ms))
        for variable, ctype in variables:
            conf.add_variable(variable, ctype)
        try:
            cf.log.add_config(conf)
        except KeyError as exc:
            raise ConfigError(f"the Crazyflie at {self.uri} does not log what {name} needs: {exc.args[0]}") from None
        except AttributeError as exc:
            raise ConfigError(f"log block {name} is larger than a log packet holds: {exc}") from None
        conf.data_received_cb.add_callback(lambda timestamp, data, logconf: on_data(int(timestamp), dict(data)))
        self._send(conf.start)

    def _start_state_log(self) -> None:
        from cflib.crazyflie.log import LogConfig

        conf = LogConfig(name="cfkit-state", period_in_ms=self.state_period_ms)
        for name, ctype in STATE_VARIABLES:
            conf.add_variable(name, ctype)
        self._cf.log.add_config(conf)
        conf.data_received_cb.add_callback(self._on_state)
        self._send(conf.start)

    def close(self) -> None:
        """Close the link (idempotent). cflib's close sends a zero setpoint, which stops the motors: land first."""
        if self._cf is not None:
            self._teardown()

    def _teardown(self) -> None:
        """Close cflib's link and make sure none of its threads for this connection outlives it."""
        cf = self._cf
        self._cf = None
        if cf is None:
            return
        self._closing = True
        sender, self._sender = self._sender, None
        if sender is not None:
            if sender.stuck:
                # cflib's close waits for the send lock the stuck send holds: queued behind that send, it closes
                # the link (and ends cflib's threads) if the driver ever returns.
                sender.later(cf.close_link)
            sender.close()
        # Resend timers of unanswered requests would fire into a closed link; cancel them first.
        for timer in list(getattr(cf, "_answer_patterns", {}).values()):
            timer.cancel()
        deadline = time.monotonic() + 5.0
        handler = self._error_handler
        if handler is not None:
            # cflib's own handler of a link error first: closing the link under it would race it for the driver.
            handler.join(2.0)
        if sender is not None and sender.stuck:
            # cflib's close sends (a stop setpoint) under the send lock that the stuck send holds: it would wait
            # for good. Its threads are daemons (see `DeadlineWorker`), so they cannot hold up the exit either.
            logger.warning("cflib's send to %s is stuck: leaving the link without closing it", self.uri)
        elif self._opening is None or self._opening.abandon():
            self._close_link(cf, deadline)
        # else: a connect given up on while cflib's open_link still runs (a slow machine, a driver blocked in USB);
        # it starts the driver and cflib's incoming thread only now, so it closes the link itself when it returns.
        from cflib.crazyflie.param import _ExtendedTypeFetcher

        # A connect cut short while fetching extended parameter types leaves cflib's fetcher thread waiting on
        # its queue forever; it has no public way to stop.
        for thread in threading.enumerate():
            if isinstance(thread, _ExtendedTypeFetcher) and thread._cf is cf:
                thread._close()
                thread.join(1.0)

    def _close_link(self, cf, deadline: float) -> None:
        """cflib's `close_link`, on a thread of its own, waited for until `deadline` (monotonic s)."""
        from cflib.crtp.crtpstack import CRTPPacket

        # close_link joins cflib's incoming thread, which sits up to 1 s in the driver's receive queue once the
        # drone falls silent. Null packets (ignored by every handler) in that queue let it see the stop at once.
        wake = getattr(cf.link, "in_queue", None)
        closer = threading.Thread(target=cf.close_link, name="cfkit-cflib-close", daemon=True)
        closer.start()
        while closer.is_alive() and time.monotonic() < deadline:
            if wake is not None:
                wake.put(CRTPPacket(0xFF))
            closer.join(0.02)
        if closer.is_alive():
            logger.warning("cflib did not close the link to %s within 5 s", self.uri)

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        # Leaving on an error while flying: land before cflib's close cuts the motors in the air.
        if exc_type is not None and self._cf is not None and self._lost is None:
            try:
                state = self.state()
                if state.is_flying:
                    duration = float(np.clip(state.position[2] / 0.5, 1.0, 4.0))  # about 0.5 m/s down
                    self.land(duration)
                    # The firmware times the landing from when the command arrives: allow for the link's delay.
                    landed_at = time.monotonic() + duration + 0.3
                    deadline = landed_at + 1.0
                    # `is_flying` stays set 2 s after the motors stop: a drone within 5 cm of the floor whose landing
                    # has run its course is down (closing earlier would cut the motors a few mm up).
                    while time.monotonic() < deadline and (self.state().position[2] > 0.05
                                                           or time.monotonic() < landed_at):
                        with self._state_cond:
                            self._state_cond.wait(0.1)
            except (LinkLost, LinkTimeout) as e:
                logger.warning("could not land %s before closing: %s", self.uri, e)
        self.close()

    # ------------------------------------------------------------------ callbacks (cflib's threads)

    def _on_state(self, timestamp_ms: int, data: dict, logconf: object) -> None:
        state = DroneState(
            position=np.array([data["stateEstimate.x"], data["stateEstimate.y"], data["stateEstimate.z"]]),
            yaw=math.radians(data["stateEstimate.yaw"]),
            battery_v=float(data["pm.vbat"]),
            supervisor=int(data["supervisor.info"]),
            time_ns=time.time_ns(),
        )
        with self._state_cond:
            self._state = state
            self._state_mono = time.monotonic()
            self._state_cond.notify_all()

    def _link_error_handler(self, cflib_handler: Callable[[str], None]) -> Callable[[str], None]:
        """What the driver calls on a link error (from any thread): the loss noted at once, and cflib's own
        handler (close the driver, stop the link statistics, tell the callbacks) run once, on a thread of its own,
        never on the sending thread that holds cflib's send lock."""
        once = threading.Lock()

        def on_link_error(message: str) -> None:
            if self._lost is None:
                self._lost = _first_line(message) or "link error"
            if not once.acquire(blocking=False):
                return  # cflib's handler runs once per connection: a second error (the receive thread's) adds nothing
            handler = threading.Thread(target=cflib_handler, args=(_one_line(message),),
                                       name="cfkit-cflib-link-error", daemon=True)
            self._error_handler = handler
            handler.start()
            with self._state_cond:
                self._state_cond.notify_all()

        return on_link_error

    def _on_lost(self, uri: str, message: str) -> None:
        self._lost = self._lost or _first_line(message) or "connection lost"
        with self._state_cond:
            self._state_cond.notify_all()

    def _on_disconnected(self, uri: str) -> None:
        if not self._closing and self._lost is None:
            self._lost = "disconnected"
            with self._state_cond:
                self._state_cond.notify_all()

    def _on_quality(self, quality: float) -> None:
        self._radio_quality = float(quality)

    def _on_packet_sent(self, packet) -> None:
        # On the sending thread, inside cflib's send lock: note the ping and return, nothing more.
        if packet.port == PING_PORT and packet.channel == PING_CHANNEL and _is_ping(packet.data):
            self._pings.sent(bytes(packet.data), time.monotonic())

    def _on_echo(self, packet) -> None:
        data = bytes(packet.data)
        if _is_ping(data):
            (sent,) = struct.unpack_from("<d", data, 1)  # cflib's time.time() at sending
            self._pings.answered(data, time.monotonic(), time.time() - sent)

    # ------------------------------------------------------------------ helpers

    def _live(self):
        """The cflib `Crazyflie`, or `LinkLost` if the link died."""
        if self._lost is not None:
            raise LinkLost(WHAT, self.uri, self._lost)
        if self._cf is None:
            raise RuntimeError(f"the link to {self.uri} is not open")
        return self._cf

    def _send(self, fn, *args) -> None:
        """`fn(*args)`, a call into cflib that sends, on the link's `DeadlineWorker`.

        Raises:
            LinkLost: the link was dead, died while sending, or the send did not return within `send_timeout_s`.
        """
        self._live()
        try:
            self._sender.call(fn, *args)
        except TimeoutError:
            self._lost = self._lost or f"cflib did not return from a send within {self.send_timeout_s:g} s"
            raise LinkLost(WHAT, self.uri, self._lost) from None
        except AttributeError as e:
            # cflib's send_packet reads `self.link` twice; a link error in between leaves it None.
            raise LinkLost(WHAT, self.uri, self._lost or "link closed while sending") from e
        self._live()  # the send met a link error (the driver reports it from inside the send)

    @staticmethod
    def _finite(*values: float) -> None:
        if not all(math.isfinite(float(v)) for v in values):
            raise ConfigError(f"setpoint values must be finite, got {values}")

    # ------------------------------------------------------------------ parameters

    def _param_element(self, name: str):
        cf = self._live()
        element = cf.param.toc.get_element_by_complete_name(name)
        if element is None:
            raise ConfigError(f"the Crazyflie at {self.uri} has no parameter {name!r}")
        return element

    def set_param(self, name: str, value: float | int, timeout_s: float = 2.0) -> None:
        """Write a parameter and wait for the firmware's echo.

        Raises:
            ConfigError: no such parameter, or it is read-only.
            LinkTimeout: no echo within `timeout_s`.
            LinkLost: the link died.
        """
        element = self._param_element(name)
        if element.get_readable_access() == "RO":
            raise ConfigError(f"parameter {name} of the Crazyflie at {self.uri} is read-only")
        cf = self._live()
        group, short = name.split(".", 1)
        echoed = threading.Event()

        def on_update(full_name: str, value_str: str) -> None:
            echoed.set()

        cf.param.add_update_callback(group=group, name=short, cb=on_update)
        try:
            self._send(cf.param.set_value, name, value)
            if not echoed.wait(timeout_s):
                self._live()
                raise LinkTimeout(f"{WHAT} (parameter {name})", self.uri, timeout_s)
        finally:
            cf.param.remove_update_callback(group=group, name=short, cb=on_update)

    def get_param(self, name: str) -> str:
        """The last known value of a parameter, as cflib keeps it: a string."""
        self._param_element(name)
        return self._live().param.get_value(name)

    def set_led_bitmask(self, bitmask: int) -> None:
        """Write `led.bitmask` (bit 7 is the override; see `cfkit.leds`)."""
        if not 0 <= int(bitmask) <= 0xFF:
            raise ConfigError(f"led.bitmask is a uint8, got {bitmask}")
        self.set_param("led.bitmask", int(bitmask))

    def reset_estimator(self, timeout_s: float = 5.0, period_ms: int = 100, samples: int = 10) -> None:
        """Reset the Kalman filter and wait until it converged, the way cflib's `reset_estimator` does.

        Convergence: `samples` consecutive `kalman.varPX/PY/PZ` readings (every `period_ms`) spanning less than
        0.001 each. cflib uses 500 ms periods; a shorter one answers sooner with the same criterion.

        Raises:
            LinkTimeout: not converged within `timeout_s`.
        """
        from cflib.crazyflie.log import LogConfig

        deadline = time.monotonic() + timeout_s
        self.set_param("kalman.resetEstimation", 1)
        # The estimator task must see the 1 before the 0 (cflib waits the same 0.1 s).
        time.sleep(0.1)
        self.set_param("kalman.resetEstimation", 0)
        conf = LogConfig(name="cfkit-kalman-variance", period_in_ms=period_ms)
        for axis in ("X", "Y", "Z"):
            conf.add_variable(f"kalman.varP{axis}", "float")
        readings: queue.Queue = queue.Queue()
        conf.data_received_cb.add_callback(lambda ts, data, lc: readings.put(data))
        cf = self._live()
        cf.log.add_config(conf)
        history: list[tuple[float, float, float]] = []
        try:
            self._send(conf.start)
            while True:
                remaining = deadline - time.monotonic()
                try:
                    data = readings.get(timeout=max(0.0, min(remaining, 0.5)))
                except queue.Empty:
                    self._live()
                    if remaining <= 0:
                        raise LinkTimeout(f"{WHAT} (estimator reset)", self.uri, timeout_s) from None
                    continue
                history = [*history[-(samples - 1):], (data["kalman.varPX"], data["kalman.varPY"],
                                                        data["kalman.varPZ"])]
                spread = np.ptp(np.array(history), axis=0) if len(history) == samples else None
                if spread is not None and np.all(spread < 0.001):
                    return
                if time.monotonic() > deadline:
                    raise LinkTimeout(f"{WHAT} (estimator reset)", self.uri, timeout_s, "did not converge")
        finally:
            if self._lost is None and self._cf is not None:
                self._send(conf.delete)

    # ------------------------------------------------------------------ supervisor and high-level commander

    def arm(self, armed: bool = True, timeout_s: float = 1.0) -> None:
        """Arm (or disarm) through the supervisor and wait until `supervisor.info` says so.

        A Crazyflie 2.1 arms itself; a Brushless needs this before it flies.

        Raises:
            DroneRefused: the drone is locked or crashed (restart it) and stays unarmed.
            LinkTimeout: the armed bit did not follow within `timeout_s`.
        """
        self._send(self._live().supervisor.send_arming_request, bool(armed))
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.state()
            if bool(state.supervisor & ARMED_BIT) == bool(armed):
                return
            if state.is_locked_or_crashed:
                raise DroneRefused(WHAT, self.uri, "arm" if armed else "disarm", "it is locked or crashed (restart it)")
            if time.monotonic() > deadline:
                raise LinkTimeout(f"{WHAT} (arming)", self.uri, timeout_s)
            with self._state_cond:
                self._state_cond.wait(0.05)

    def takeoff(self, height_m: float, duration_s: float) -> None:
        """High-level takeoff to `height_m` (m, absolute) over `duration_s`, keeping the current yaw."""
        self._finite(height_m, duration_s)
        self._send(self._live().high_level_commander.takeoff, float(height_m), float(duration_s), 0, None)

    def land(self, duration_s: float, height_m: float = 0.0) -> None:
        """High-level landing to `height_m` over `duration_s`; the motors stop when it is done."""
        self._finite(height_m, duration_s)
        self._send(self._live().high_level_commander.land, float(height_m), float(duration_s), 0, None)

    def go_to(self, position: np.ndarray, yaw: float, duration_s: float, relative: bool = False) -> None:
        """High-level move to `position` (m, world) and `yaw` (rad) over `duration_s`."""
        x, y, z = (float(v) for v in position)
        self._finite(x, y, z, yaw, duration_s)
        self._send(self._live().high_level_commander.go_to, x, y, z, float(yaw), float(duration_s), bool(relative))

    def stop(self) -> None:
        """High-level stop: motors off at once (emergency)."""
        self._send(self._live().high_level_commander.stop)

    # ------------------------------------------------------------------ streamed setpoints, external pose

    def send_position_setpoint(self, position: np.ndarray, yaw: float) -> None:
        """Generic-commander position setpoint (m, world; yaw rad). Stream it: the watchdog levels out after 0.5 s."""
        x, y, z = (float(v) for v in position)
        self._finite(x, y, z, yaw)
        self._send(self._live().commander.send_position_setpoint, x, y, z, math.degrees(yaw))

    def send_velocity_setpoint(self, velocity: np.ndarray, yaw_rate: float) -> None:
        """Generic-commander world velocity setpoint (m/s; yaw rate rad/s)."""
        vx, vy, vz = (float(v) for v in velocity)
        self._finite(vx, vy, vz, yaw_rate)
        self._send(self._live().commander.send_velocity_world_setpoint, vx, vy, vz, math.degrees(yaw_rate))

    def send_notify_setpoint_stop(self) -> None:
        """Hand control back to the high-level commander after streaming setpoints."""
        self._send(self._live().commander.send_notify_setpoint_stop)

    def send_external_pose(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        """Feed a motion-capture pose (m, world; quaternion x, y, z, w) to the onboard estimator."""
        x, y, z = (float(v) for v in position)
        qx, qy, qz, qw = (float(v) for v in quaternion)
        self._finite(x, y, z, qx, qy, qz, qw)
        self._send(self._live().extpos.send_extpose, x, y, z, qx, qy, qz, qw)

    # ------------------------------------------------------------------ state

    def state(self) -> DroneState:
        """The latest state from the background log block.

        Raises:
            LinkLost: the link died.
            LinkTimeout: no log packet within `stale_after_s`.
        """
        self._live()
        with self._state_cond:
            state, received = self._state, self._state_mono
        if state is None or time.monotonic() - received > self.stale_after_s:
            self._live()
            raise LinkTimeout(f"{WHAT} (state estimate)", self.uri, self.stale_after_s)
        return state

    def stats(self) -> LinkStats:
        """Link quality (the radio's, else the pings'), the latest ping's round trip, pings sent and lost."""
        pings = self._pings.figures(time.monotonic())
        quality = self._radio_quality if self._radio_quality is not None else pings.quality
        return LinkStats(quality=quality, latency_ms=pings.latency_ms,
                         connected=self._cf is not None and self._lost is None, pings_sent=pings.sent,
                         pings_lost=pings.lost)


def open_crazyflie(uri: str, timeout_s: float = 10.0, cache_dir: str | Path | None = None, **options) -> CflibLink:
    """Open a Crazyflie link for any cflib URI (and `simlink://` for the in-process simulator).

    Args:
        uri: the drone's URI.
        timeout_s: connect deadline, s.
        cache_dir: cflib TOC cache directory (default `default_cache_dir()`).
        **options: further `CflibLink` options (`state_period_ms`, `stale_after_s`).

    Returns:
        An open `CflibLink`; close it (or use it as a context manager).
    """
    link = CflibLink(uri, cache_dir=cache_dir, **options)
    link.open(timeout_s)
    return link
