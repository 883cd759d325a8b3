"""UDP CRTP servers: each simulated Crazyflie answers stock cflib on `udp://127.0.0.1:<base_port + i>`.

The wire format is cflib's UDP driver's (0.1.32+) and CrazySim's: one datagram is one CRTP packet, replies
come from the address cflib sent to, and a bare null packet (`0xFF`, cflib's scan probe) is answered so that
`cflib.crtp.scan_interfaces()` finds the drone. Ports follow CrazySim: drone i at `base_port + i` (19850+).

`CrazyflieService` puts it together on a running `SimRuntime`: one firmware per drone, its UDP server, its
in-process `simlink://` endpoint and, on request, a pseudo-terminal for cflib's serial driver (`serial_server.py`).
`python -m cfkit.sim.crtp_server` runs one from the command line.
"""

from __future__ import annotations

import argparse
import logging
import random
import signal
import socket
import threading
import time
from collections.abc import Sequence

from cfkit.errors import CfkitError, ConfigError
from cfkit.sim import cflib_driver
from cfkit.sim.crazyflie import SimCrazyflie, SimCrazyflieConfig
from cfkit.sim.crtp import Port, is_null
from cfkit.sim.health import ServiceHealth
from cfkit.sim.link_faults import DelayLine, LinkFaults, OrderedDelay
from cfkit.sim.runtime import SimRuntime
from cfkit.sim.serial_server import CrtpSerialServer

logger = logging.getLogger(__name__)

BASE_PORT = 19850  # CrazySim's: drone i answers on 19850 + i
ROLES = ("observer", "target")


def is_stream_uplink(raw: bytes) -> bool:
    """Client-to-drone packets nobody waits for: setpoints, external poses, link pings."""
    port, channel = raw[0] >> 4, raw[0] & 3
    if port == Port.COMMANDER or (port == Port.COMMANDER_GENERIC and channel == 0):
        return True
    if port == Port.LOCALIZATION:
        return channel in (0, 2) or (channel == 1 and len(raw) > 1 and raw[1] in (8, 9))
    return port == Port.LINKCTRL and channel == 0


def is_stream_downlink(raw: bytes) -> bool:
    """Drone-to-client packets nobody waits for: log data, ping echoes."""
    port, channel = raw[0] >> 4, raw[0] & 3
    return (port == Port.LOGGING and channel == 2) or (port == Port.LINKCTRL and channel == 0)


class CrtpUdpServer:
    """One simulated Crazyflie on one UDP port.

    A malformed packet is dropped and counted (`malformed`); an exception the firmware did not expect stops the
    server (`health`: logged with its traceback, the socket closed, `check()` raises `ServiceFailed`).

    Args:
        crazyflie: the firmware that answers.
        host: address to bind (127.0.0.1 unless the drone must be reachable from other machines).
        port: UDP port; 0 picks a free one.
        faults: loss (streams only, see `cfkit.sim.link_faults`) and latency.
    """

    def __init__(self, crazyflie: SimCrazyflie, host: str = "127.0.0.1", port: int = BASE_PORT,
                 faults: LinkFaults | None = None):
        self.crazyflie = crazyflie
        self.host = host
        self.requested_port = port
        self.faults = faults or LinkFaults()
        self._rng = random.Random(self.faults.seed)
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._peer: tuple[str, int] | None = None
        self._stop = threading.Event()
        self._line = DelayLine("cfkit-sim-udp-delay")
        self._up = OrderedDelay(self._line)
        self._down = OrderedDelay(self._line)
        self.received = 0
        self.sent = 0
        self.dropped = 0
        self.health = ServiceHealth(f"the simulated {crazyflie.role} Crazyflie's UDP server", self.stop)
        self._stopping = threading.Lock()

    @property
    def port(self) -> int:
        if self._sock is None:
            raise RuntimeError("server not started")
        return self._sock.getsockname()[1]

    @property
    def uri(self) -> str:
        return f"udp://{self.host}:{self.port}"

    @property
    def malformed(self) -> int:
        """Packets the firmware dropped as malformed (on every transport of this drone)."""
        return self.crazyflie.malformed

    def check(self) -> None:
        """Raise `ServiceFailed` if the server stopped on an unexpected error."""
        self.health.check()

    def set_faults(self, faults: LinkFaults) -> None:
        """Change loss and latency while running (e.g. to cut the link: `LinkFaults(loss=1.0)`)."""
        self.faults = faults
        self._rng = random.Random(faults.seed)

    def start(self) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((self.host, self.requested_port))
        except OSError as e:
            sock.close()
            raise ConfigError(f"cannot serve a simulated Crazyflie on udp://{self.host}:{self.requested_port}: "
                              f"{e.strerror or e}") from e
        sock.settimeout(0.2)
        self._sock = sock
        self._stop.clear()
        self.crazyflie.attach(self._send_unsolicited)
        self._thread = self.health.thread(self._serve, f"cfkit-sim-udp-{self.port}")

    def stop(self) -> None:
        """Close the socket (idempotent): a connected cflib sees the port go away and reports the link lost."""
        with self._stopping:  # the owner and a failure may stop it at once
            self.crazyflie.detach(self._send_unsolicited)
            self._stop.set()
            if self._thread is not None and self._thread is not threading.current_thread():
                self._thread.join(2.0)
            self._thread = None
            self._line.close()
            if self._sock is not None:
                self._sock.close()
                self._sock = None

    def __enter__(self) -> CrtpUdpServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _lost(self, raw: bytes, stream: bool) -> bool:
        if stream and self.faults.loss > 0 and self._rng.random() < self.faults.loss:
            self.dropped += 1
            return True
        return False

    def _serve(self) -> None:
        sock = self._sock
        assert sock is not None
        while not self._stop.is_set():
            try:
                raw, addr = sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:  # ICMP from a client that went away, or the socket closed under us
                if self._stop.is_set():
                    return
                continue
            if not raw:
                continue
            self.received += 1
            self._peer = addr
            if is_null(raw) and len(raw) == 1:
                self._transmit(b"\xff", addr)  # answer the scan probe; the firmware itself ignores null packets
                continue
            if self._lost(raw, is_stream_uplink(raw)):
                continue
            if self.faults.latency_s > 0:
                # On the delay line's thread: a failure there stops this server too.
                self._up.send(self.faults.latency_s,
                              lambda raw=raw, addr=addr: self.health.run(self._handle, raw, addr))
            else:
                self._handle(raw, addr)

    def _handle(self, raw: bytes, addr: tuple[str, int]) -> None:
        for reply in self.crazyflie.receive(raw):  # never raises on a malformed packet: drops and counts it
            self._send(reply, addr)

    def _send_unsolicited(self, raw: bytes) -> None:
        if self._peer is not None:
            self._send(raw, self._peer)

    def _send(self, raw: bytes, addr: tuple[str, int]) -> None:
        if self._lost(raw, is_stream_downlink(raw)):
            return
        if self.faults.latency_s > 0:
            self._down.send(self.faults.latency_s, lambda: self._transmit(raw, addr))
        else:
            self._transmit(raw, addr)

    def _transmit(self, raw: bytes, addr: tuple[str, int]) -> None:
        sock = self._sock
        if sock is None:
            return
        try:
            sock.sendto(raw, addr)
            self.sent += 1
        except OSError:
            pass  # the client is gone; the firmware keeps logging into the void, as on the radio


class CrazyflieService:
    """Simulated Crazyflies of a runtime, served over UDP and in-process.

    For each role the world's drone gets a `SimCrazyflie` (stepped by `runtime`), a UDP server on
    `base_port + i` and the in-process URI `simlink://<name>` (name = role, or `<namespace>-<role>`).

    Args:
        runtime: the running (or soon started) world.
        host: address the UDP servers bind.
        base_port: drone i listens on `base_port + i`; 0 gives every drone a free port.
        roles: which drones to serve, in port order.
        faults: loss and latency, on both transports.
        configs: per-role firmware options.
        udp: serve over UDP.
        inprocess: register the `simlink://` endpoints.
        namespace: prefix of the in-process names, so several services can live in one process.
        serial: also serve each drone on a pseudo-terminal (`serial:///dev/pts/N`).
    """

    def __init__(
        self,
        runtime: SimRuntime,
        host: str = "127.0.0.1",
        base_port: int = BASE_PORT,
        roles: Sequence[str] = ROLES,
        faults: LinkFaults | None = None,
        configs: dict[str, SimCrazyflieConfig] | None = None,
        udp: bool = True,
        inprocess: bool = True,
        namespace: str = "",
        serial: bool = False,
    ):
        self.runtime = runtime
        self.crazyflies: dict[str, SimCrazyflie] = {}
        self.servers: dict[str, CrtpUdpServer] = {}
        self.serial_servers: dict[str, CrtpSerialServer] = {}
        self.simlink_uris: dict[str, str] = {}
        configs = configs or {}
        try:
            for i, role in enumerate(roles):
                cf = runtime.crazyflies.get(role) or runtime.add_crazyflie(role, configs.get(role))
                self.crazyflies[role] = cf
                if udp:
                    server = CrtpUdpServer(cf, host, base_port + i if base_port else 0, faults)
                    server.start()
                    self.servers[role] = server
                if serial:
                    serial_server = CrtpSerialServer(cf)
                    serial_server.start()
                    self.serial_servers[role] = serial_server
                if inprocess:
                    name = f"{namespace}-{role}" if namespace else role
                    self.simlink_uris[role] = cflib_driver.register_endpoint(name, cf, faults)
        except BaseException:
            self.close()
            raise

    def endpoints(self) -> dict[str, str]:
        """Role -> `udp://host:port`."""
        return {role: server.uri for role, server in self.servers.items()}

    def serial_endpoints(self) -> dict[str, str]:
        """Role -> `serial:///dev/pts/N` (empty unless served over serial)."""
        return {role: server.uri for role, server in self.serial_servers.items()}

    def check(self) -> None:
        """Raise `ServiceFailed` if a UDP or serial server stopped on an unexpected error."""
        for server in (*self.servers.values(), *self.serial_servers.values()):
            server.check()

    def close(self) -> None:
        """Stop the servers and unregister the in-process endpoints (connected clients see the link lost)."""
        for server in (*self.servers.values(), *self.serial_servers.values()):
            server.stop()
        self.serial_servers = {}
        for uri in self.simlink_uris.values():
            cflib_driver.unregister_endpoint(uri)
        self.servers = {}
        self.simlink_uris = {}

    def __enter__(self) -> CrazyflieService:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: Sequence[str] | None = None) -> int:
    """Serve simulated Crazyflies until Ctrl-C (or SIGTERM): prints one `role uri` line per drone, then `ready`."""
    from cfkit.sim.world import SimWorld

    parser = argparse.ArgumentParser(prog="python -m cfkit.sim.crtp_server", description=main.__doc__)
    parser.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    parser.add_argument("--base-port", type=int, default=BASE_PORT, help="drone i on base-port + i; 0: free ports")
    parser.add_argument("--env", default="mocap-lab", help="environment of the world")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--loss", type=float, default=0.0, help="datagram loss probability of the streams")
    parser.add_argument("--latency-ms", type=float, default=0.0, help="added one-way latency, ms")
    parser.add_argument("--battery", type=float, default=0.9, help="state of charge at boot, 0-1")
    parser.add_argument("--seconds", type=float, default=0.0, help="stop after this long (0: until Ctrl-C)")
    args = parser.parse_args(argv)
    try:
        faults = LinkFaults(loss=args.loss, latency_s=args.latency_ms / 1000.0, seed=args.seed)
        world = SimWorld(args.env, seed=args.seed, flying=False)
        config = SimCrazyflieConfig(battery_charge=args.battery, seed=args.seed)
        stop = threading.Event()
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        signal.signal(signal.SIGTERM, lambda *_: stop.set())
        with SimRuntime(world) as runtime, CrazyflieService(
            runtime, args.host, args.base_port, faults=faults, configs={r: config for r in ROLES}, inprocess=False
        ) as service:
            for role, uri in service.endpoints().items():
                print(f"{role} {uri}", flush=True)
            print("ready", flush=True)
            deadline = time.monotonic() + args.seconds if args.seconds > 0 else None
            while not stop.wait(0.2):
                runtime.check()
                service.check()
                if deadline is not None and time.monotonic() > deadline:
                    break
    except CfkitError as e:
        print(f"error: {e}", flush=True)
        return e.exit_code
    print("stopped", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
