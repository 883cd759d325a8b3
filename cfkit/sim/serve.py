"""`cfkit sim serve`: the simulated world in real time, behind the same wire protocols as the lab.

One `SimWorld` (both drones on the floor of a room), stepped in real time by a `SimRuntime`, and around it:

- a simulated Crazyflie firmware per drone answering CRTP on `udp://HOST:<base_port + i>` (0 observer,
  1 target, the CrazySim port scheme), in this process on `simlink://<name>` through the cflib driver and,
  with `serial`, on a pseudo-terminal for cflib's serial driver (`serial:///dev/pts/N`);
- with an onboard model and `gap8_uart`, the GAP8's UART (its result messages and printf lines) on a
  pseudo-terminal, for `cfkit console`;
- the observer's AI-deck streaming CPX frames on `tcp://HOST:<camera_port>`: each frame is rendered from the
  world at the instant it is sent, with the LEDs the target really shows (`led.bitmask` written over CRTP)
  and the exposure of the observer's `camera.exposure` parameter;
- motion capture streaming both drones' poses on `sim://HOST:<mocap_port>` (the hello line names the room
  and its flight volume, which `cfkit record` takes as the default geofence);
- fault injection: datagram loss and latency on the CRTP links, camera connections cut mid-frame, motion-capture
  dropouts and lost frames.

Everything binds 127.0.0.1 unless `host` says otherwise; port 0 picks a free port.

Example:
    with serve(ServeConfig(base_port=0, camera_port=0, mocap_port=0)) as sim:
        print(sim.describe())     # copy-pasteable URIs
        ...                       # until done; leaving the block stops every server
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cfkit.errors import ConfigError
from cfkit.exposure import exposure_index
from cfkit.sim.aideck_server import AideckServer
from cfkit.sim.crazyflie import SimCrazyflie, SimCrazyflieConfig
from cfkit.sim.crtp_server import BASE_PORT, ROLES, CrazyflieService
from cfkit.sim.link_faults import LinkFaults
from cfkit.sim.mocap_server import MocapDropouts, MocapServer
from cfkit.sim.onboard import Gap8App, OnboardCores, ServoApp
from cfkit.sim.pty_port import PtyPort
from cfkit.sim.runtime import SimRuntime
from cfkit.sim.world import SimWorld

log = logging.getLogger(__name__)

CAMERA_PORT = 5000  # the ESP32's CPX port on a real AI-deck
MOCAP_PORT = 19900
MAX_CAMERA_FPS = 100.0

OnboardLoader = Callable[[Path], OnboardCores]  # `--onboard-model PATH` -> the deployed cores


@dataclass(frozen=True, kw_only=True)
class ServeConfig:
    """What `cfkit sim serve` runs.

    Attributes:
        drones: 2 (observer and target) or 1 (the observer alone).
        host: address every server binds (127.0.0.1: this machine only).
        base_port: drone i answers CRTP on `base_port + i`; 0 gives each a free port.
        camera_port: the AI-deck's CPX port; 0: a free one.
        mocap_port: the motion capture's port; 0: a free one.
        env: room (`cfkit sim envs`).
        seed: seeds the world (drone wobble, camera noise) and the fault draws.
        fps: camera frame rate, Hz (the AI-deck streams at most about 46 fps at 320x320).
        camera_jpeg: stream JPEG frames instead of raw.
        exposure: the observer camera's exposure at start (name or index of `cfkit.exposure.EXPOSURES`).
        loss: probability that a datagram of the CRTP streams is lost, 0-1.
        latency_ms: one-way latency added to every CRTP packet, ms.
        camera_drop_every_s: cut the camera connection mid-frame after every so many seconds (None: never).
        mocap_hz: motion-capture rate, Hz.
        mocap_dropout_every_s: a tracking dropout of one body starts every so many seconds (None: never).
        mocap_dropout_s: length of each dropout, s.
        mocap_whole_frames: a dropout loses every body (no frame at all) instead of one.
        mocap_frame_loss: probability that any single motion-capture frame is lost.
        battery: both drones' state of charge at boot, 0-1.
        battery_flight_time_s: flight time from full to empty, s.
        inprocess: also register the drones as `simlink://<name>` for cflib in this process.
        namespace: prefix of the in-process names (`simlink://<namespace>-<role>`), to run several in one process.
        rate_hz: physics and firmware rate, Hz.
        onboard_model: the observer runs the onboard tracking apps (`cfkit.sim.onboard`) with this integer
            network (`model_int8.bin`, or a `cfkit export` directory); None: a stock observer. `serve` needs
            an `onboard` loader to run it.
        gap8_fps: the simulated GAP8's inference rate, Hz.
        serial: also serve each drone on a pseudo-terminal (`serial:///dev/pts/N`, cflib's serial driver).
        gap8_uart: offer the GAP8's UART byte stream on a pseudo-terminal (needs `onboard_model`).
    """

    drones: int = 2
    host: str = "127.0.0.1"
    base_port: int = BASE_PORT
    camera_port: int = CAMERA_PORT
    mocap_port: int = MOCAP_PORT
    env: str = "mocap-lab"
    seed: int = 0
    fps: float = 30.0
    camera_jpeg: bool = False
    exposure: str = "normal"
    loss: float = 0.0
    latency_ms: float = 0.0
    camera_drop_every_s: float | None = None
    mocap_hz: float = 100.0
    mocap_dropout_every_s: float | None = None
    mocap_dropout_s: float = 0.3
    mocap_whole_frames: bool = False
    mocap_frame_loss: float = 0.0
    battery: float = 0.9
    battery_flight_time_s: float = 420.0
    inprocess: bool = True
    namespace: str = ""
    rate_hz: float = 100.0
    onboard_model: Path | None = None
    gap8_fps: float = 21.0
    serial: bool = False
    gap8_uart: bool = False

    def __post_init__(self) -> None:
        from cfkit.sim.environments import environment_names

        if self.drones not in (1, 2):
            raise ConfigError(f"--drones must be 1 (observer) or 2 (observer and target), got {self.drones}")
        if self.env not in environment_names():
            raise ConfigError(f"unknown environment {self.env!r}; choose from {', '.join(environment_names())}")
        for name, port in (("--base-port", self.base_port), ("--camera-port", self.camera_port),
                           ("--mocap-port", self.mocap_port)):
            if not 0 <= port <= 65535 - (self.drones if name == "--base-port" else 0):
                raise ConfigError(f"{name} must be a port number (0: a free one), got {port}")
        if not 0 < self.fps <= MAX_CAMERA_FPS:
            raise ConfigError(f"--fps must be within 0-{MAX_CAMERA_FPS:g}, got {self.fps}")
        exposure_index(self.exposure)  # raises ConfigError naming the choices
        if not 0.0 <= self.loss <= 1.0:
            raise ConfigError(f"--loss must be a probability in [0, 1], got {self.loss}")
        if not 0.0 <= self.latency_ms <= 1000.0:
            raise ConfigError(f"--latency must be within 0-1000 ms, got {self.latency_ms}")
        if self.camera_drop_every_s is not None and not self.camera_drop_every_s > 0:
            raise ConfigError(f"--camera-drop-every must be positive, got {self.camera_drop_every_s}")
        if not 0 < self.mocap_hz <= 500:
            raise ConfigError(f"--mocap-hz must be within 0-500, got {self.mocap_hz}")
        if self.mocap_dropout_every_s is not None and not self.mocap_dropout_every_s > 0:
            raise ConfigError(f"--mocap-dropout-every must be positive, got {self.mocap_dropout_every_s}")
        if not self.mocap_dropout_s >= 0 or not 0.0 <= self.mocap_frame_loss < 1.0:
            raise ConfigError("--mocap-dropout-duration must be >= 0 and --mocap-frame-loss within [0, 1)")
        if not 0.0 <= self.battery <= 1.0 or not self.battery_flight_time_s > 0:
            raise ConfigError(f"--battery must be a state of charge within 0-1, got {self.battery}")
        if self.onboard_model is not None:
            object.__setattr__(self, "onboard_model", Path(self.onboard_model))
        if not 0 < self.gap8_fps <= 100:
            raise ConfigError(f"--gap8-fps must be within 0-100, got {self.gap8_fps}")
        if self.gap8_uart and self.onboard_model is None:
            raise ConfigError("--gap8-uart needs --onboard-model: the GAP8 app it carries runs only with one")

    @property
    def roles(self) -> tuple[str, ...]:
        """Served drones, in port order."""
        return ROLES[: self.drones]


@dataclass
class SimEndpoints:
    """A running simulator: its URIs, and its parts for inspection (tests, the demo).

    Attributes:
        crazyflies: role -> `udp://host:port`.
        simlink: role -> `simlink://name` (this process only; empty without `inprocess`).
        serial: role -> `serial:///dev/pts/N` (empty without `serial`).
        gap8_uart: the pseudo-terminal carrying the GAP8's UART (`/dev/pts/N`; empty without `gap8_uart`).
        camera: `tcp://host:port` of the observer's AI-deck.
        mocap: `sim://host:port` of the motion capture.
        config: what runs.
        world: the simulated world (read it under `runtime.lock`).
        runtime: steps the world.
        service: the CRTP servers.
        camera_server: the AI-deck server.
        mocap_server: the motion-capture server.
        firmware: role -> the simulated firmware.
        gap8: the observer's simulated GAP8 app (with `onboard_model`).
        servo_app: the observer's simulated STM32 servo app (with `onboard_model`).
    """

    crazyflies: dict[str, str]
    simlink: dict[str, str]
    camera: str
    mocap: str
    config: ServeConfig
    world: SimWorld
    runtime: SimRuntime
    service: CrazyflieService
    camera_server: AideckServer
    mocap_server: MocapServer
    firmware: dict[str, SimCrazyflie] = field(default_factory=dict)
    gap8: Gap8App | None = None
    servo_app: ServoApp | None = None
    serial: dict[str, str] = field(default_factory=dict)
    gap8_uart: str = ""

    def check(self) -> None:
        """Raise `ServiceFailed` if any part stopped on an unexpected error (the caller then stops them all)."""
        self.runtime.check()
        self.service.check()
        self.camera_server.check()
        self.mocap_server.check()

    def describe(self) -> list[str]:
        """One `name uri` line per endpoint, copy-pasteable."""
        lines = [f"{role} {uri}" for role, uri in self.crazyflies.items()]
        lines += [f"{role}-serial {uri}" for role, uri in self.serial.items()]
        lines += [f"gap8-uart {self.gap8_uart}"] if self.gap8_uart else []
        lines += [f"camera {self.camera}", f"mocap {self.mocap}"]
        return lines

    def record_command(self, out: str = "flight.mcap") -> str:
        """The `cfkit record` command line that flies these drones."""
        if "target" not in self.crazyflies:
            return ""
        return (f"cfkit record --target {self.crazyflies['target']} --observer {self.crazyflies['observer']} "
                f"--camera {self.camera} --mocap {self.mocap} --out {out}")


def _bind_error(what: str, host: str, port: int, exc: OSError) -> ConfigError:
    hint = " (is another cfkit sim serve running? port 0 picks a free one)" if port else ""
    return ConfigError(f"cannot serve the simulated {what} on {host}:{port}: {exc.strerror or exc}{hint}")


@contextlib.contextmanager
def serve(config: ServeConfig, onboard: OnboardLoader | None = None) -> Iterator[SimEndpoints]:
    """Run the simulated world and its servers until the block ends.

    Args:
        config: what to run.
        onboard: loads `config.onboard_model`'s cores (the deploy stage's `load_cores`, passed in by the
            command); needed only with an onboard model.

    Yields:
        The endpoints (URIs) and the running parts.

    Raises:
        ConfigError: a port is taken or the address cannot be bound.
    """
    world = SimWorld(config.env, seed=config.seed, exposure=exposure_index(config.exposure), flying=False)
    runtime = SimRuntime(world, rate_hz=config.rate_hz)
    faults = LinkFaults(loss=config.loss, latency_s=config.latency_ms / 1000.0, seed=config.seed)
    firmware = SimCrazyflieConfig(battery_charge=config.battery, battery_flight_time_s=config.battery_flight_time_s,
                                  seed=config.seed)
    roles = config.roles
    env = world.scene_renderer.environment

    def frame_source() -> np.ndarray:
        # Copy the instant under the lock, render outside it: the runtime keeps stepping meanwhile.
        with runtime.lock:
            scene = world.scene()
        return world.render(scene)

    def pose_source() -> dict:
        with runtime.lock:
            return {role: getattr(world, role).pose for role in roles}

    gap8, servo_app, uart = None, None, None
    if config.onboard_model is not None:
        if onboard is None:
            raise ConfigError("--onboard-model needs the onboard cores: pass serve() a loader (onboard=)")
        uart = PtyPort() if config.gap8_uart else None
        try:
            gap8, servo_app = _onboard_apps(onboard(config.onboard_model), config, world, runtime, firmware, uart)
        except BaseException:
            if uart is not None:
                uart.close()
            raise
    info = {"environment": env.name, "flight_min": [float(v) for v in env.flight_min],
            "flight_max": [float(v) for v in env.flight_max], "simulated": True}
    dropouts = MocapDropouts(every_s=config.mocap_dropout_every_s, duration_s=config.mocap_dropout_s,
                             whole_frames=config.mocap_whole_frames, frame_loss=config.mocap_frame_loss,
                             seed=config.seed)
    with contextlib.ExitStack() as stack:
        if uart is not None:
            stack.callback(uart.close)
        service = CrazyflieService(runtime, config.host, config.base_port, roles=roles, faults=faults,
                                   configs=dict.fromkeys(roles, firmware), inprocess=config.inprocess,
                                   namespace=config.namespace, serial=config.serial)
        stack.callback(service.close)
        camera = AideckServer(frame_source, host=config.host, port=config.camera_port, fps=config.fps,
                              jpeg=config.camera_jpeg, drop_every_s=config.camera_drop_every_s)
        try:
            camera.start()
        except OSError as exc:
            raise _bind_error("camera", config.host, config.camera_port, exc) from None
        stack.callback(camera.stop)
        mocap = MocapServer(pose_source, host=config.host, port=config.mocap_port, rate_hz=config.mocap_hz,
                            dropouts=dropouts, info=info)
        try:
            mocap.start()
        except OSError as exc:
            raise _bind_error("mocap", config.host, config.mocap_port, exc) from None
        stack.callback(mocap.stop)
        runtime.start()
        stack.callback(runtime.stop)
        if gap8 is not None:
            gap8.start()
            stack.callback(gap8.stop)
        log.info("simulated world %s running (seed %d)", env.name, config.seed)
        yield SimEndpoints(
            crazyflies=service.endpoints(), simlink=dict(service.simlink_uris), camera=camera.uri, mocap=mocap.uri,
            config=config, world=world, runtime=runtime, service=service, camera_server=camera, mocap_server=mocap,
            firmware=dict(service.crazyflies), gap8=gap8, servo_app=servo_app,
            serial=service.serial_endpoints(), gap8_uart=uart.path if uart is not None else "",
        )


def _onboard_apps(cores: OnboardCores, config: ServeConfig, world: SimWorld, runtime: SimRuntime,
                  firmware: SimCrazyflieConfig, uart: PtyPort | None) -> tuple[Gap8App, ServoApp]:
    """The observer's GAP8 and STM32 apps: its firmware is built here, with the servo app in it.

    With `uart`, the GAP8's UART is on it too: every result message and printf line, as a sniffer sees them.

    Raises:
        ConfigError: the network does not fit the camera.
        BuildError: the C servo core does not build.
    """
    calibration = world.calibration
    height, width = cores.in_size
    if calibration.height * width != calibration.width * height:
        raise ConfigError(f"--onboard-model takes {width}x{height} images, the camera sends "
                          f"{calibration.width}x{calibration.height}: another aspect ratio")
    servo_app = ServoApp(cores)
    runtime.add_crazyflie("observer", firmware, apps=[servo_app])
    rng = np.random.default_rng(np.random.SeedSequence([config.seed, 21]))

    def capture() -> np.ndarray:
        # Like the AI-deck server: the instant copied under the lock, rendered outside it (own sensor noise).
        with runtime.lock:
            scene = world.scene()
        return world.scene_renderer.render(scene, rng)

    send, console = servo_app.receive, None
    if uart is not None:
        def send(message: bytes) -> None:
            servo_app.receive(message)
            uart.write(message)

        def console(line: str) -> None:
            uart.write(line.encode())

        console(f"cfkit: {cores.name} net\n")  # main.c's first line (lost unless a listener is there already)
    gap8 = Gap8App(cores.infer, capture, send, fps=config.gap8_fps, clock=lambda: runtime.now_ns() / 1e9,
                   console=console)
    log.info("observer runs the onboard apps: %s network, GAP8 at %g fps", cores.name, config.gap8_fps)
    return gap8, servo_app
