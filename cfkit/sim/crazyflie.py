"""A simulated Crazyflie 2.1 at the CRTP level: what the firmware answers, for everything stock cflib uses.

`SimCrazyflie` is bound to one drone of a `SimWorld` (`observer` or `target`) and turns CRTP packets into
replies (`receive`) and, stepped by the runtime (`tick`), into motion of that drone's `DroneDynamics`,
periodic log data and the firmware's safety behaviour. Transports (the UDP server, the in-process cflib
driver) only move bytes; this class is the firmware. See `docs/crazyflie-sim.md` for what is implemented.

It owns the boot, the firmware cycle, the state estimate the logs show and a dispatch table from CRTP port to
service, one subsystem per module as the firmware has them: `cf_platform` (link control, platform, memory),
`cf_log` (5), `cf_params` (2), `cf_commander` (3, 7), `cf_high_level` (8), `cf_localization` (6) and
`cf_supervisor` (9); the flight state lives in `cf_setpoints` (priority, watchdog), `cf_supervisor`,
`cf_high_level` (planner) and `cf_motors` (motors, free fall), the TOC declarations in `cf_vars`.

Threading: every public method takes `lock` (the runtime's world lock, re-entrant), so transports may call
`receive` from their own threads while the runtime steps the world.
"""

from __future__ import annotations

import math
import struct
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from cfkit.exposure import EXPOSURES
from cfkit.geometry.transforms import quat_to_euler, quat_to_matrix
from cfkit.sim import cf_platform
from cfkit.sim.cf_commander import Commander
from cfkit.sim.cf_high_level import HighLevelCommander, HlState
from cfkit.sim.cf_localization import Localization
from cfkit.sim.cf_log import LogBlocks
from cfkit.sim.cf_motors import HOVER_THRUST, Motors
from cfkit.sim.cf_params import ParamStore
from cfkit.sim.cf_setpoints import Setpoints
from cfkit.sim.cf_state import Battery, Estimator
from cfkit.sim.cf_supervisor import Supervisor, SupervisorState
from cfkit.sim.cf_toc import LogVar, ParamVar, Toc
from cfkit.sim.cf_vars import EXPOSURE_PARAM, log_vars, param_vars
from cfkit.sim.crtp import MAX_PAYLOAD, Port, build, parse
from cfkit.sim.dynamics import GRAVITY_M_S2, DroneDynamics
from cfkit.sim.world import SimWorld

Service = Callable[[int, bytes], list[tuple[int, bytes]]]  # (channel, payload) -> replies on the same port


class FirmwareApp(Protocol):
    """An app in the simulated firmware (the Crazyflie app layer's `appMain`, its params and logs)."""

    def log_vars(self) -> list[LogVar]: ...

    def param_vars(self) -> list[ParamVar]: ...

    def bind(self, firmware: SimCrazyflie) -> None:
        """Called once the firmware is built."""
        ...

    def reset(self) -> None:
        """The firmware rebooted."""
        ...

    def tick(self, now_s: float) -> None:
        """Every firmware cycle, under the firmware's lock."""
        ...


@dataclass(frozen=True)
class SimCrazyflieConfig:
    """How a simulated Crazyflie is built.

    Attributes:
        require_arming: the motors need an arming request (as on a Crazyflie 2.1 Brushless); False: auto-arm,
            as on a Crazyflie 2.1.
        battery_charge: state of charge at boot, 0-1 (0.02 gives a low battery, `pm.vbat` under 3.2 V).
        battery_flight_time_s: flight time from full to empty, s.
        estimate_noise_m: standard deviation of the state estimate's position noise, m.
        radio_id: low byte of the radio address; packed external poses with this id are for this drone.
        seed: seeds the estimate noise.
    """

    require_arming: bool = False
    battery_charge: float = 0.9
    battery_flight_time_s: float = 420.0
    estimate_noise_m: float = 0.002
    radio_id: int = 0xE7
    seed: int = 0


class SimCrazyflie:
    """The firmware of one simulated Crazyflie.

    Args:
        world: the world the drone lives in.
        role: `"observer"` or `"target"`: which of the world's drones this firmware flies. The target's
            `led.bitmask` drives `world.led_bitmask`.
        config: build options (arming, battery, noise).
        lock: the lock that guards `world` (the runtime's); a private one when the firmware is used alone.
        apps: onboard apps (`FirmwareApp`, e.g. `cfkit.sim.onboard.ServoApp`): their parameters and log
            variables join the TOCs, and they run every firmware cycle.
    """

    def __init__(
        self,
        world: SimWorld,
        role: str = "target",
        config: SimCrazyflieConfig | None = None,
        lock: threading.RLock | None = None,
        apps: Sequence[FirmwareApp] = (),
    ):
        if role not in ("observer", "target"):
            raise ValueError(f"role must be 'observer' or 'target', got {role!r}")
        self.world = world
        self.role = role
        self.config = config or SimCrazyflieConfig()
        self.lock = lock or threading.RLock()
        self.dynamics: DroneDynamics = getattr(world, role)
        self._sinks: list[Callable[[bytes], None]] = []
        self.malformed = 0  # packets the firmware could not decode (dropped, as its ASSERTs would reset it)
        self.apps = list(apps)
        self.motors = Motors(self)
        self.supervisor = Supervisor(self)
        self.setpoints = Setpoints(self)
        self.planner = HighLevelCommander(self)
        self.localization = Localization(self)
        self.log_toc = Toc(log_vars(self) + [v for app in self.apps for v in app.log_vars()])
        self.param_toc = Toc(param_vars(self) + [v for app in self.apps for v in app.param_vars()])
        self.params = ParamStore(self.param_toc)
        self.log_blocks = LogBlocks(self.log_toc)
        commander = Commander(self)
        self._services: dict[int, Service] = {
            Port.LINKCTRL: cf_platform.link,
            Port.PLATFORM: cf_platform.Platform(self).handle,
            Port.MEM: cf_platform.memory,
            Port.LOGGING: lambda channel, data: self.log_blocks.handle(channel, data, self.world.time_s),
            Port.PARAM: self.params.handle,
            Port.COMMANDER: commander.rpyt,
            Port.COMMANDER_GENERIC: commander.generic,
            Port.SETPOINT_HL: self.planner.handle,
            Port.LOCALIZATION: self.localization.handle,
            Port.SUPERVISOR: self.supervisor.handle,
        }
        with self.lock:
            self._boot()
            for app in self.apps:
                app.bind(self)

    # ------------------------------------------------------------------ boot and wiring

    def _boot(self) -> None:
        cfg = self.config
        now = self.world.time_s
        self.boot_s = now
        self._rng = np.random.default_rng(cfg.seed)
        self.battery = Battery(charge=float(np.clip(cfg.battery_charge, 0.0, 1.0)),
                               flight_time_s=cfg.battery_flight_time_s)
        self.estimator = Estimator(self._rng, cfg.estimate_noise_m)
        # The target's led.bitmask starts as the world's LEDs, the observer's camera.exposure as the world's
        # exposure, so that the two always agree.
        if self.role == "target":
            self.params.boot({"led.bitmask": self.world.led_bitmask})
        else:
            self.params.boot({EXPOSURE_PARAM: min(int(self.world.exposure), len(EXPOSURES) - 1)})
        self.log_blocks.reset()
        for part in (self.motors, self.supervisor, self.setpoints, self.planner, self.localization):
            part.boot()
        if self.dynamics.state.flying:
            # A world built hovering: the firmware boots as if it had taken off and the planner holds position.
            self.supervisor.boot_flying()
            self.motors.last_thrust_s = now
            self.planner.plan(HlState.FLYING, self.dynamics.state.position.copy(), self.dynamics.state.yaw, 0.0)
        self.refresh_estimate()

    def reboot(self) -> None:
        """Power-cycle: motors off, every parameter back to its default (or EEPROM value), supervisor reset.

        The only way out of Locked, as on the real drone.
        """
        with self.lock:
            self.motors.cut()
            self._boot()
            for app in self.apps:
                app.reset()

    def attach(self, sink: Callable[[bytes], None]) -> None:
        """Send this firmware's unsolicited packets (log data) to `sink` (a transport), from the runtime thread."""
        with self.lock:
            if sink not in self._sinks:
                self._sinks.append(sink)

    def detach(self, sink: Callable[[bytes], None]) -> None:
        with self.lock:
            if sink in self._sinks:
                self._sinks.remove(sink)

    # ------------------------------------------------------------------ receive: bytes in, replies out

    def receive(self, raw: bytes) -> list[bytes]:
        """Handle one CRTP packet from the client; returns the packets the firmware sends back at once.

        Never raises on bad input: a packet too short for its command is dropped and counted in `malformed`.
        """
        packet = parse(raw)
        if packet is None or len(packet.payload) > MAX_PAYLOAD:
            self.malformed += packet is not None
            return []
        service = self._services.get(packet.port)
        if service is None:
            return []
        with self.lock:
            try:
                replies = service(packet.channel, packet.payload)
            except (IndexError, struct.error):
                self.malformed += 1
                return []
        return [build(packet.port, channel, payload) for channel, payload in replies]

    # ------------------------------------------------------------------ the periodic work

    def tick(self, dt: float) -> None:
        """One firmware cycle after the world stepped by `dt`: safety, planner, estimator, battery, log data."""
        with self.lock:
            now = self.world.time_s
            self.motors.fall(dt)
            for app in self.apps:
                app.tick(now)
            self.motors.run(now)
            self.supervisor.check_estop_watchdog(now)
            self.setpoints.expire_priority(now)
            self.planner.run(now)
            self.setpoints.follow(dt)
            self.setpoints.watchdog(now)
            self.supervisor.supervise(now)
            self.battery.step(dt, self.motors.on, now)
            self.estimator.step(dt, now)
            self.refresh_estimate()
            packets = [build(Port.LOGGING, 2, p) for p in self.log_blocks.due(now, self.boot_s)]
            sinks = list(self._sinks)
        for packet in packets:
            for sink in sinks:
                sink(packet)

    # ------------------------------------------------------------------ the estimate

    def estimated_position(self) -> np.ndarray:
        """The estimate without its noise: where the firmware believes it is (planner and setpoints use it)."""
        return self.dynamics.position + self.estimator.offset

    def refresh_estimate(self) -> None:
        """Recompute what the estimate's logs read (`logged`) from the drone's state, once per cycle."""
        dyn = self.dynamics
        s = dyn.state
        q = dyn.quaternion
        roll, pitch, yaw = (math.degrees(a) for a in quat_to_euler(q))
        position = self.estimated_position() + self.estimator.noise
        body_force = quat_to_matrix(q).T @ (s.acceleration + np.array([0.0, 0.0, GRAVITY_M_S2]))
        if self.motors.falling:
            body_force = np.zeros(3)  # an accelerometer in free fall reads nothing
        target, target_yaw = self.setpoints.target
        thrust = 0.0 if not s.flying else HOVER_THRUST * float(np.linalg.norm(body_force)) / GRAVITY_M_S2
        self.logged: dict[str, float] = {
            "x": position[0], "y": position[1], "z": position[2],
            "vx": s.velocity[0], "vy": s.velocity[1], "vz": s.velocity[2],
            # The firmware logs pitch in its legacy convention: positive is nose down (`estimator_kalman.c`).
            "roll": roll, "pitch": -pitch, "yaw": yaw,
            "qx": q[0], "qy": q[1], "qz": q[2], "qw": q[3],
            "thrust": thrust,
            "accx": body_force[0] / GRAVITY_M_S2, "accy": body_force[1] / GRAVITY_M_S2,
            "accz": body_force[2] / GRAVITY_M_S2,
            "tx": target[0], "ty": target[1], "tz": target[2], "tyaw": math.degrees(target_yaw),
        }  # fmt: skip

    def state_estimate(self) -> tuple[np.ndarray, float]:
        """Position (m) and yaw (rad) as the drone reports them (simulator-side inspection)."""
        with self.lock:
            e = self.logged
            return np.array([e["x"], e["y"], e["z"]]), math.radians(e["yaw"])

    # ------------------------------------------------------------------ inspection

    def param(self, full_name: str) -> float:
        """Current value of a parameter (simulator-side inspection, e.g. in tests)."""
        with self.lock:
            return self.params[full_name]

    @property
    def state(self) -> SupervisorState:
        """The supervisor's state."""
        return self.supervisor.state

    @property
    def armed(self) -> bool:
        """The supervisor armed the motors."""
        return self.supervisor.armed

    @property
    def supervisor_info(self) -> int:
        """`supervisor.info`: the state bitfield cflib's `Supervisor` decodes."""
        return self.supervisor.info

    @property
    def is_flying(self) -> bool:
        """A motor above idle now or within the last 2 s (the firmware's hysteresis)."""
        return self.motors.is_flying(self.world.time_s)

    @property
    def ext_position(self) -> np.ndarray:
        """The latest external position (NaN before the first), m."""
        return self.localization.position

    @property
    def ext_quaternion(self) -> np.ndarray:
        """The latest external orientation, `[x, y, z, w]`."""
        return self.localization.quaternion

    @property
    def ext_pose_count(self) -> int:
        """External poses received since boot."""
        return self.localization.count

    @property
    def toc_item_requests(self) -> int:
        """TOC entries fetched by clients (a client with a TOC cache fetches none)."""
        return self.log_toc.item_requests + self.param_toc.item_requests

    # ------------------------------------------------------------------ onboard apps' commander

    def app_setpoint(self, kind: str, position: Sequence[float] = (0.0, 0.0, 0.0),
                     velocity: Sequence[float] = (0.0, 0.0, 0.0), yaw: float = 0.0) -> None:
        """A setpoint from an onboard app, as `commanderSetSetpoint(..., COMMANDER_PRIORITY_CRTP)` gives it: the
        priority of streamed setpoints (the high-level planner stops), refreshed every call (no watchdog).

        Args:
            kind: `velocity` (world velocity, absolute yaw), `position` (world position, yaw), `descend` (hold x,
                y of `position`, vertical speed `velocity[2]`) or `stop` (motors off).
            position: m, world.
            velocity: m/s, world.
            yaw: absolute, rad.
        """
        with self.lock:
            self.setpoints.app(kind, position, velocity, yaw)

    def app_relax_priority(self) -> None:
        """`commanderRelaxPriority()`: the high-level commander may take over again."""
        with self.lock:
            self.setpoints.relax_priority()
