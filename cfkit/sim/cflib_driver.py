"""An in-process cflib link driver: stock cflib talks to simulated Crazyflies without sockets.

URIs are `simlink://<name>`, where `<name>` is a simulated Crazyflie registered in this process with
`register_endpoint` (`CrazyflieService` registers `simlink://observer` and `simlink://target`). After
`cflib.crtp.init_drivers()`, `register_driver()` appends the driver to `cflib.crtp.CLASSES` (once, however
often it is called), and then `SyncCrazyflie("simlink://target")` connects as it would over a radio.

The driver emulates a Crazyradio link, loss and latency included (`cfkit.sim.link_faults`).
"""

from __future__ import annotations

import queue
import random
import threading
import time

import cflib.crtp
from cflib.crtp.crtpdriver import CRTPDriver
from cflib.crtp.crtpstack import CRTPPacket
from cflib.crtp.exceptions import WrongUriType

from cfkit.sim.crazyflie import SimCrazyflie
from cfkit.sim.link_faults import DelayLine, LinkFaults, OrderedDelay

SCHEME = "simlink://"


class _Endpoint:
    def __init__(self, name: str, crazyflie: SimCrazyflie, faults: LinkFaults):
        self.name = name
        self.crazyflie = crazyflie
        self.faults = faults
        self.drivers: set[SimLinkDriver] = set()


_registry: dict[str, _Endpoint] = {}
_registry_lock = threading.Lock()


def _name_of(name_or_uri: str) -> str:
    return name_or_uri[len(SCHEME):].strip("/") if name_or_uri.startswith(SCHEME) else name_or_uri


def register_endpoint(name: str, crazyflie: SimCrazyflie, faults: LinkFaults | None = None) -> str:
    """Make `crazyflie` reachable as `simlink://<name>`; returns the URI.

    Raises:
        ValueError: the name is taken or not a plain name.
    """
    if not name or "/" in name or ":" in name:
        raise ValueError(f"bad simulated Crazyflie name {name!r}")
    with _registry_lock:
        if name in _registry:
            raise ValueError(f"a simulated Crazyflie named {name!r} is already registered")
        _registry[name] = _Endpoint(name, crazyflie, faults or LinkFaults())
    return SCHEME + name


def unregister_endpoint(name_or_uri: str) -> None:
    """Remove an endpoint; cflib links connected to it get a link error ("connection lost")."""
    with _registry_lock:
        endpoint = _registry.pop(_name_of(name_or_uri), None)
    if endpoint is None:
        return
    for driver in list(endpoint.drivers):
        driver._fail(f"simulated Crazyflie {endpoint.name} stopped")


def set_faults(name_or_uri: str, faults: LinkFaults) -> None:
    """Change loss and latency of an endpoint, for the links open now and later."""
    with _registry_lock:
        endpoint = _registry[_name_of(name_or_uri)]
        endpoint.faults = faults
        drivers = list(endpoint.drivers)
    for driver in drivers:
        driver._set_faults(faults)


def registered() -> list[str]:
    """URIs of the simulated Crazyflies reachable in this process."""
    with _registry_lock:
        return [SCHEME + name for name in _registry]


def register_driver() -> None:
    """Append `SimLinkDriver` to `cflib.crtp.CLASSES` if it is not there yet (call after `init_drivers()`)."""
    if SimLinkDriver not in cflib.crtp.CLASSES:
        cflib.crtp.CLASSES.append(SimLinkDriver)


class SimLinkDriver(CRTPDriver):
    """cflib link driver for `simlink://<name>` (instantiated by cflib for every connect, scan and status)."""

    def __init__(self) -> None:
        super().__init__()
        self.uri = ""
        self.needs_resending = False
        self._endpoint: _Endpoint | None = None
        self._in: queue.Queue[CRTPPacket] = queue.Queue()
        self._error_cb = None
        self._faults = LinkFaults()
        self._rng = random.Random(0)
        self._rng_lock = threading.Lock()
        self._line: DelayLine | None = None
        self._up: OrderedDelay | None = None
        self._down: OrderedDelay | None = None
        self._closed = False
        self._failed = False

    # -- cflib's CRTPDriver interface

    def connect(self, uri, radio_link_statistics_callback, link_error_callback):
        if not isinstance(uri, str) or not uri.startswith(SCHEME):
            raise WrongUriType("Not a simlink URI")
        name = _name_of(uri)
        with _registry_lock:
            endpoint = _registry.get(name)
            if endpoint is None:
                known = ", ".join(sorted(_registry)) or "none"
                # cflib turns this into connection_failed with the message.
                raise ConnectionError(f"no simulated Crazyflie named {name!r} in this process (registered: {known})")
            endpoint.drivers.add(self)
        self.uri = uri
        self._endpoint = endpoint
        self._error_cb = link_error_callback
        self._line = DelayLine(f"cfkit-simlink-{name}")
        self._up = OrderedDelay(self._line)
        self._down = OrderedDelay(self._line)
        self._set_faults(endpoint.faults)
        endpoint.crazyflie.attach(self._downlink)

    def send_packet(self, pk):
        if self._closed or self._endpoint is None:
            return
        raw = bytes([pk.header]) + bytes(pk.data)
        self._carry(raw, self._up, self._uplink)

    def receive_packet(self, wait=0):
        if self._closed:
            # cflib's incoming thread polls a closed link until close_link stops it: answer at once (a short
            # pause, not a busy loop) so that close_link does not wait out a 1 s receive timeout.
            time.sleep(0.005)
            return None
        try:
            if wait == 0:
                return self._in.get(False)
            if wait < 0:
                return self._in.get(True)
            return self._in.get(True, wait)
        except queue.Empty:
            return None

    def get_status(self):
        return "simulated Crazyflie (in-process)"

    def get_name(self):
        return "simlink"

    def scan_interface(self, address=None):
        return [[uri, "simulated Crazyflie"] for uri in registered()]

    def enum(self):
        return self.scan_interface()

    def get_help(self):
        return "simlink://<name>: a simulated Crazyflie of this process"

    def close(self):
        if self._closed:
            return
        self._closed = True
        endpoint = self._endpoint
        if endpoint is not None:
            endpoint.crazyflie.detach(self._downlink)
            with _registry_lock:
                endpoint.drivers.discard(self)
        if self._line is not None:
            self._line.close()
        self._error_cb = None
        self._in.put(CRTPPacket(0xFF))  # wake a reader blocked in receive_packet; a null packet is ignored

    # -- the emulated radio

    def _set_faults(self, faults: LinkFaults) -> None:
        with self._rng_lock:
            self._faults = faults
            self._rng = random.Random(faults.seed)
            # A radio without safelink cannot tell a lost packet from a late one: cflib resends.
            self.needs_resending = not faults.arq

    def _carry(self, raw: bytes, direction: OrderedDelay | None, deliver) -> None:
        """Move one packet across the emulated radio, in order, with the configured loss and latency."""
        faults = self._faults
        if not faults.active:
            deliver(raw)
            return
        with self._rng_lock:
            if faults.arq:
                lost = 0
                while faults.loss > 0 and self._rng.random() < faults.loss:
                    lost += 1
                    if lost >= faults.max_retries:
                        break
            else:
                lost = 1 if self._rng.random() < faults.loss else 0
        if faults.arq and lost >= faults.max_retries:
            # cflib's radio driver gives up after 100 unacknowledged attempts in a row. Not from this thread: it
            # may be cflib's ping thread, which cflib joins while tearing the link down.
            threading.Thread(target=self._fail, args=("Too many packets lost",), daemon=True).start()
            return
        if not faults.arq and lost:
            return
        delay = faults.latency_s + lost * faults.retry_s
        assert direction is not None
        direction.send(delay, lambda: deliver(raw))

    def _uplink(self, raw: bytes) -> None:
        endpoint = self._endpoint
        if self._closed or endpoint is None:
            return
        for reply in endpoint.crazyflie.receive(raw):
            self._carry(reply, self._down, self._enqueue)

    def _downlink(self, raw: bytes) -> None:
        if not self._closed:
            self._carry(raw, self._down, self._enqueue)

    def _enqueue(self, raw: bytes) -> None:
        if not self._closed:
            self._in.put(CRTPPacket(raw[0], raw[1:]))

    def _fail(self, message: str) -> None:
        with self._rng_lock:
            callback = None if self._failed or self._closed else self._error_cb
            self._failed = True
        if callback is not None:
            callback(message)  # cflib closes this driver and reports connection_failed / connection_lost
