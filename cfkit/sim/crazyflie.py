"""A simulated Crazyflie 2.1 at the CRTP level: what the firmware answers, for everything stock cflib uses.

`SimCrazyflie` is bound to one drone of a `SimWorld` (`observer` or `target`) and turns CRTP packets into
replies (`receive`) and, stepped by the runtime (`tick`), into motion of that drone's `DroneDynamics`,
periodic log data and the firmware's safety behaviour. Transports (the UDP server, the in-process cflib
driver) only move bytes; this class is the firmware. See `docs/crazyflie-sim.md` for what is implemented.

Threading: every public method takes `lock` (the runtime's world lock, re-entrant), so transports may call
`receive` from their own threads while the runtime steps the world.
"""

from __future__ import annotations

import errno
import logging
import math
import struct
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import ClassVar, Protocol

import numpy as np

from cfkit.angles import wrap_angle
from cfkit.exposure import EXPOSURES
from cfkit.geometry.transforms import quat_to_euler, quat_to_matrix
from cfkit.sim.cf_log import LogBlocks
from cfkit.sim.cf_params import ParamStore
from cfkit.sim.cf_planner import Segment
from cfkit.sim.cf_state import Battery, Estimator
from cfkit.sim.cf_toc import LogVar, ParamVar, Toc
from cfkit.sim.crtp import (
    LOG_FLOAT,
    LOG_INT8,
    LOG_UINT8,
    LOG_UINT16,
    MAX_PAYLOAD,
    PARAM_FLOAT,
    PARAM_UINT8,
    PARAM_UINT16,
    PARAM_UINT32,
    Port,
    build,
    decompress_quaternion,
    parse,
)
from cfkit.sim.dynamics import GRAVITY_M_S2, DroneDynamics
from cfkit.sim.world import SimWorld

logger = logging.getLogger(__name__)

EXPOSURE_PARAM = "camera.exposure"  # simulated observer only: index into cfkit.exposure.EXPOSURES
PROTOCOL_VERSION = 12  # firmware 2026.04 and 2026.08 (`crtp.h`); cflib uses the supervisor port from 12 on
FIRMWARE_TAG = "2026.08"
DEVICE_TYPE = "CF21"
LINK_SOURCE = b"Bitcraze Crazyflie".ljust(MAX_PAYLOAD, b"\0")

WDT_LEVEL_OUT_S = 0.5  # COMMANDER_WDT_TIMEOUT_STABILIZE
WDT_SHUTDOWN_S = 2.0  # COMMANDER_WDT_TIMEOUT_SHUTDOWN
IS_FLYING_HYSTERESIS_S = 2.0
ESTOP_WATCHDOG_S = 1.0
HOVER_THRUST = 38000.0  # a Crazyflie 2.1 with an AI-deck hovers around here (16-bit PWM)


class SupervisorState(IntEnum):
    """Firmware `supervisor_state_machine.h`."""

    NOT_INITIALIZED = 0
    PRE_FLIGHT_CHECKS_NOT_PASSED = 1
    PRE_FLIGHT_CHECKS_PASSED = 2
    ARMING = 3
    READY_TO_FLY = 4
    FLYING = 5
    LANDED = 6
    RESET = 7
    WARNING_LEVEL_OUT = 8
    EXCEPT_FREE_FALL = 9
    LOCKED = 10
    CRASHED = 11


MOTOR_STATES = {
    SupervisorState.READY_TO_FLY,
    SupervisorState.FLYING,
    SupervisorState.LANDED,
    SupervisorState.WARNING_LEVEL_OUT,
}


class HlState(IntEnum):
    """The high-level planner (`planner.h`): idle (stopped, no setpoints), flying, landing."""

    IDLE = 0
    FLYING = 1
    LANDING = 2


# supervisor.info / 9:0 bitfield
BIT_CAN_BE_ARMED, BIT_ARMED, BIT_AUTO_ARM, BIT_CAN_FLY, BIT_FLYING, BIT_TUMBLED = 0, 1, 2, 3, 4, 5
BIT_LOCKED, BIT_CRASHED, BIT_HL_FLYING, BIT_HL_FINISHED, BIT_HL_DISABLED, BIT_DECK_FAULT = 6, 7, 8, 9, 10, 11

SUPERVISOR_GET_STATE_BITFIELD = 0x0C
SUPERVISOR_ARM, SUPERVISOR_RECOVER, SUPERVISOR_ESTOP, SUPERVISOR_ESTOP_WATCHDOG = 1, 2, 3, 4

HL_SET_GROUP_MASK, HL_STOP, HL_GO_TO, HL_TAKEOFF_2, HL_LAND_2 = 0, 3, 4, 7, 8
HL_TAKEOFF_VEL, HL_LAND_VEL, HL_GO_TO_2 = 9, 10, 12

LOC_EMERGENCY_STOP, LOC_EMERGENCY_STOP_WATCHDOG, LOC_EXT_POSE, LOC_EXT_POSE_PACKED = 3, 4, 8, 9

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


@dataclass
class _Stream:
    """The latest streamed (port 3 / 7) setpoint."""

    kind: str  # "stop", "position", "velocity", "hover", "attitude"
    position: np.ndarray  # target position (hover: integrated), m
    velocity: np.ndarray  # m/s, world
    yaw: float  # rad (integrated for rate modes)
    yaw_rate: float = 0.0  # rad/s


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
        self.toc_item_requests = 0  # TOC entries fetched by clients (a client with a TOC cache fetches none)
        self.apps = list(apps)
        self.log_toc = Toc(self._log_vars() + [v for app in self.apps for v in app.log_vars()])
        self.param_toc = Toc(self._param_vars() + [v for app in self.apps for v in app.param_vars()])
        self.params = ParamStore(self.param_toc)
        self.log_blocks = LogBlocks(self.log_toc)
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
        self.armed = False
        self._auto_arm_pending = not cfg.require_arming
        self._last_thrust_s: float | None = None
        self._state_since_s = now
        self._falling_vz: float | None = None
        self._stream: _Stream | None = None
        self._stream_priority = False
        self._last_setpoint_s = now
        self._levelled = False
        self._segment: Segment | None = None
        self._hl_state = HlState.IDLE
        self._estop_wdt_s: float | None = None
        self.ext_position = np.full(3, np.nan)
        self.ext_quaternion = np.array([0.0, 0.0, 0.0, 1.0])
        self.ext_pose_count = 0
        self.state = SupervisorState.PRE_FLIGHT_CHECKS_NOT_PASSED
        self._ctrl_target = (self._est_position(), self.dynamics.state.yaw)
        if self.dynamics.state.flying:
            # A world built hovering: the firmware boots as if it had taken off and the planner holds position.
            self.armed = True
            self._auto_arm_pending = False
            self.state = SupervisorState.FLYING
            self._last_thrust_s = now
            p = self.dynamics.state.position.copy()
            self._plan(HlState.FLYING, p, self.dynamics.state.yaw, 0.0)
        self._refresh_estimate()

    def reboot(self) -> None:
        """Power-cycle: motors off, every parameter back to its default (or EEPROM value), supervisor reset.

        The only way out of Locked, as on the real drone.
        """
        with self.lock:
            self._cut_motors()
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

    # ------------------------------------------------------------------ the TOCs

    def _log_vars(self) -> list[LogVar]:
        def v(group: str, name: str, type_code: int, read: Callable[[], float]) -> LogVar:
            return LogVar(group, name, type_code, read)

        est = self._est_value
        f = LOG_FLOAT
        return [
            v("stateEstimate", "x", f, lambda: est("x")),
            v("stateEstimate", "y", f, lambda: est("y")),
            v("stateEstimate", "z", f, lambda: est("z")),
            v("stateEstimate", "vx", f, lambda: est("vx")),
            v("stateEstimate", "vy", f, lambda: est("vy")),
            v("stateEstimate", "vz", f, lambda: est("vz")),
            v("stateEstimate", "roll", f, lambda: est("roll")),
            v("stateEstimate", "pitch", f, lambda: est("pitch")),
            v("stateEstimate", "yaw", f, lambda: est("yaw")),
            v("stateEstimate", "qx", f, lambda: est("qx")),
            v("stateEstimate", "qy", f, lambda: est("qy")),
            v("stateEstimate", "qz", f, lambda: est("qz")),
            v("stateEstimate", "qw", f, lambda: est("qw")),
            v("stabilizer", "roll", f, lambda: est("roll")),
            v("stabilizer", "pitch", f, lambda: est("pitch")),
            v("stabilizer", "yaw", f, lambda: est("yaw")),
            v("stabilizer", "thrust", f, lambda: est("thrust")),
            v("kalman", "stateX", f, lambda: est("x")),
            v("kalman", "stateY", f, lambda: est("y")),
            v("kalman", "stateZ", f, lambda: est("z")),
            v("kalman", "varPX", f, lambda: float(self.estimator.variance[0])),
            v("kalman", "varPY", f, lambda: float(self.estimator.variance[1])),
            v("kalman", "varPZ", f, lambda: float(self.estimator.variance[2])),
            v("acc", "x", f, lambda: est("accx")),
            v("acc", "y", f, lambda: est("accy")),
            v("acc", "z", f, lambda: est("accz")),
            v("gyro", "x", f, lambda: 0.0),
            v("gyro", "y", f, lambda: 0.0),
            v("gyro", "z", f, lambda: math.degrees(self.dynamics.state.yaw_rate)),
            v("ctrltarget", "x", f, lambda: est("tx")),
            v("ctrltarget", "y", f, lambda: est("ty")),
            v("ctrltarget", "z", f, lambda: est("tz")),
            v("ctrltarget", "yaw", f, lambda: est("tyaw")),
            v("locSrv", "x", f, lambda: float(self.ext_position[0])),
            v("locSrv", "y", f, lambda: float(self.ext_position[1])),
            v("locSrv", "z", f, lambda: float(self.ext_position[2])),
            v("locSrv", "qx", f, lambda: float(self.ext_quaternion[0])),
            v("locSrv", "qy", f, lambda: float(self.ext_quaternion[1])),
            v("locSrv", "qz", f, lambda: float(self.ext_quaternion[2])),
            v("locSrv", "qw", f, lambda: float(self.ext_quaternion[3])),
            v("pm", "vbat", f, lambda: self.battery.voltage(self._motors_on)),
            v("pm", "vbatMV", LOG_UINT16, lambda: round(1000 * self.battery.voltage(self._motors_on))),
            v("pm", "state", LOG_INT8, lambda: self.battery.pm_state(self.world.time_s)),
            v("pm", "batteryLevel", LOG_UINT8, lambda: self.battery.level_percent()),
            v("supervisor", "info", LOG_UINT16, lambda: self.supervisor_info),
            v("sys", "canfly", LOG_UINT8, lambda: bool(self.supervisor_info & (1 << BIT_CAN_FLY))),
            v("sys", "isFlying", LOG_UINT8, lambda: bool(self.supervisor_info & (1 << BIT_FLYING))),
            v("sys", "isTumbled", LOG_UINT8, lambda: 0),
        ]

    def _param_vars(self) -> list[ParamVar]:
        u8, u16, u32, fl = PARAM_UINT8, PARAM_UINT16, PARAM_UINT32, PARAM_FLOAT
        # The stock AI-deck has no exposure parameter; the simulated observer's camera has one (an index into
        # `EXPOSURES`), so that `cfkit record --exposure` can set it over CRTP like any other parameter.
        camera = [ParamVar("camera", "exposure", u8, 1, on_write=self._on_exposure)] if self.role == "observer" else []
        return [
            *camera,
            ParamVar("led", "bitmask", u8, 0, on_write=self._on_led),
            ParamVar("stabilizer", "estimator", u8, 2, core=True),
            ParamVar("stabilizer", "controller", u8, 1, core=True),
            ParamVar("stabilizer", "stop", u8, 0, core=True, on_write=self._on_stop),
            ParamVar("kalman", "resetEstimation", u8, 0, core=True, on_write=self._on_reset_estimation),
            ParamVar("kalman", "initialX", fl, 0.0),
            ParamVar("kalman", "initialY", fl, 0.0),
            ParamVar("kalman", "initialZ", fl, 0.0),
            ParamVar("commander", "enHighLevel", u8, 0, core=True),  # deprecated no-op, as in the firmware
            ParamVar("hlCommander", "groupmask", u8, 0, core=True),
            ParamVar("locSrv", "extPosStdDev", fl, 0.01),
            ParamVar("locSrv", "extQuatStdDev", fl, 4.5e-3),
            ParamVar("supervisor", "prefltTimeout", u16, 30000, persistent=True),
            ParamVar("supervisor", "landedTimeout", u16, 3000, persistent=True),
            ParamVar("firmware", "revision0", u32, 0x5EED0C5F, readonly=True, core=True),
            ParamVar("firmware", "revision1", u16, 0, readonly=True, core=True),
            ParamVar("firmware", "modified", u8, 0, readonly=True, core=True),
            ParamVar("cpu", "flash", u16, 1024, readonly=True, core=True),
        ]

    def param(self, full_name: str) -> float:
        """Current value of a parameter (simulator-side inspection, e.g. in tests)."""
        with self.lock:
            return self.params[full_name]

    # ------------------------------------------------------------------ param side effects

    def _on_led(self, value: float) -> None:
        if self.role == "target":
            self.world.led_bitmask = int(value) & 0xFF

    def _on_exposure(self, value: float) -> None:
        self.world.exposure = min(int(value), len(EXPOSURES) - 1)  # larger values: the brightest setting

    def _on_stop(self, value: float) -> None:
        if value:
            self._emergency_stop("param stabilizer.stop")

    def _on_reset_estimation(self, value: float) -> None:
        if value:
            initial = np.array([self.params[f"kalman.initial{axis}"] for axis in "XYZ"])
            self.estimator.reset(self.dynamics.position, initial)
            # The Kalman task clears the flag itself (without telling the client), as `estimator_kalman.c` does.
            self.params.set_quietly("kalman.resetEstimation", 0)
            self._refresh_estimate()

    # ------------------------------------------------------------------ receive: bytes in, replies out

    def receive(self, raw: bytes) -> list[bytes]:
        """Handle one CRTP packet from the client; returns the packets the firmware sends back at once.

        Never raises on bad input: a packet too short for its command is dropped and counted in `malformed`.
        """
        packet = parse(raw)
        if packet is None or len(packet.payload) > MAX_PAYLOAD:
            self.malformed += packet is not None
            return []
        handler = self._handlers.get(packet.port)
        if handler is None:
            return []
        with self.lock:
            try:
                replies = handler(self, packet.channel, packet.payload)
            except (IndexError, struct.error):
                self.malformed += 1
                return []
        return [build(port, channel, payload) for port, channel, payload in replies]

    # Each handler returns [(port, channel, payload), ...].

    def _link(self, channel: int, data: bytes) -> list:
        if channel == 0:  # echo (cflib's latency pings)
            return [(Port.LINKCTRL, 0, data)]
        if channel == 1:  # source: cflib checks for "Bitcraze Crazyflie"
            return [(Port.LINKCTRL, 1, LINK_SOURCE)]
        return []  # 2 sink, 3 null

    def _platform(self, channel: int, data: bytes) -> list:
        if channel == 1:
            cmd = data[0]
            if cmd == 0:
                return [(Port.PLATFORM, 1, struct.pack("<Bi", 0, PROTOCOL_VERSION))]
            if cmd == 1:
                return [(Port.PLATFORM, 1, bytes([1]) + FIRMWARE_TAG.encode())]
            if cmd == 2:
                return [(Port.PLATFORM, 1, bytes([2]) + DEVICE_TYPE.encode())]
            return []
        if channel == 0:
            cmd = data[0]
            if cmd == 1:  # legacy arming request (protocol < 12 clients)
                self._request_arming(bool(data[1]))
            elif cmd == 2:
                pass  # legacy crash recovery: nothing crashes here
            elif cmd not in (0, 3):
                return []
            return [(Port.PLATFORM, 0, data)]
        return []

    def _mem(self, channel: int, data: bytes) -> list:
        if channel == 0 and data[0] == 1:
            return [(Port.MEM, 0, bytes([1, 0]))]  # no memories
        if channel in (1, 2):  # read / write of a memory that does not exist
            return [(Port.MEM, channel, data[:5] + bytes([errno.EIO]))] if len(data) >= 5 else []
        return []

    def _logging(self, channel: int, data: bytes) -> list:
        if channel == 0:
            return [(Port.LOGGING, 0, reply)] if (reply := self._toc_reply(self.log_toc, data, log=True)) else []
        if channel == 1:
            return [(Port.LOGGING, 1, self.log_blocks.control(data, self.world.time_s))]
        return []

    def _toc_reply(self, toc: Toc, data: bytes, log: bool) -> bytes | None:
        cmd = data[0]
        if cmd == 3:  # GET_INFO_V2
            if log:  # + max blocks, max operations
                return struct.pack("<BHIBB", 3, len(toc), toc.crc, 16, 128)
            return struct.pack("<BHI", 3, len(toc), toc.crc)
        if cmd == 2:  # GET_ITEM_V2
            self.toc_item_requests += 1
            ident = struct.unpack_from("<H", data, 1)[0]
            if toc.get(ident) is None:
                return bytes([2])
            return struct.pack("<BH", 2, ident) + toc.item(ident)
        return None  # v1 TOC commands were removed from current firmware

    def _param(self, channel: int, data: bytes) -> list:
        if channel == 0:
            return [(Port.PARAM, 0, reply)] if (reply := self._toc_reply(self.param_toc, data, log=False)) else []
        return [(Port.PARAM, ch, payload) for ch, payload in self.params.handle(channel, data)]

    # ------------------------------------------------------------------ setpoints

    def _commander_rpyt(self, channel: int, data: bytes) -> list:
        if channel == 0:
            roll, pitch, yaw_rate, thrust = struct.unpack("<fffH", data[:14])
            self._attitude_setpoint(roll, pitch, yaw_rate, thrust)
        return []

    def _commander_generic(self, channel: int, data: bytes) -> list:
        if channel == 1:
            if data[0] == 0:  # notify-setpoint-stop: hand control back to the high-level commander
                self._stream_priority = False
            return []
        if channel != 0:
            return []
        kind, body = data[0], data[1:]
        yaw_now = self.dynamics.state.yaw
        if kind == 0:
            self._set_stream(_Stream("stop", self._est_position(), np.zeros(3), yaw_now))
        elif kind in (1, 8):  # velocity world (1: legacy, yaw rate negated by the firmware)
            vx, vy, vz, rate = struct.unpack("<ffff", body[:16])
            rate = -rate if kind == 1 else rate
            self._rate_stream("velocity", np.array([vx, vy, vz]), rate)
        elif kind in (5, 10):  # hover: body-frame vx, vy, yaw rate, absolute height
            vx, vy, rate, z = struct.unpack("<ffff", body[:16])
            rate = -rate if kind == 5 else rate
            c, s = math.cos(yaw_now), math.sin(yaw_now)
            self._rate_stream("hover", np.array([c * vx - s * vy, s * vx + c * vy, 0.0]), rate, height=z)
        elif kind == 6:  # full state: mm, mm/s, mm/s^2, compressed quaternion, rates
            values = struct.unpack("<hhhhhhhhhIhhh", body[:28])
            q = decompress_quaternion(values[9])
            yaw = float(quat_to_euler(np.array(q))[2])
            pos = np.array(values[0:3]) / 1000.0
            vel = np.array(values[3:6]) / 1000.0
            self._set_stream(_Stream("position", pos, vel, yaw))
        elif kind == 7:  # position (yaw in degrees, absolute)
            x, y, z, yaw_deg = struct.unpack("<ffff", body[:16])
            self._set_stream(_Stream("position", np.array([x, y, z]), np.zeros(3), math.radians(yaw_deg)))
        elif kind in (2, 9):  # z distance: roll, pitch, yaw rate, height
            roll, pitch, rate, z = struct.unpack("<ffff", body[:16])
            self._attitude_setpoint(roll, pitch, -rate if kind == 2 else rate, None, height=z)
        elif kind == 4:  # altitude hold: roll, pitch, yaw rate, z velocity
            roll, pitch, rate, vz = struct.unpack("<ffff", body[:16])
            self._attitude_setpoint(roll, pitch, rate, None, vz=vz)
        elif kind == 11:  # manual: roll, pitch, yaw rate, thrust, rate flag
            roll, pitch, rate, thrust, _ = struct.unpack("<fffHB", body[:15])
            self._attitude_setpoint(roll, pitch, rate, thrust)
        else:  # the firmware zeroes the setpoint before decoding: an unknown type stops the motors
            self._set_stream(_Stream("stop", self._est_position(), np.zeros(3), yaw_now))
        return []

    def _rate_stream(self, kind: str, velocity: np.ndarray, rate_deg_s: float, height: float | None = None) -> None:
        """Velocity-like setpoints: the target position and yaw are integrated in `tick`."""
        prev = self._stream
        if prev is not None and prev.kind in ("velocity", "hover", "attitude") and not self._levelled:
            position, yaw = prev.position.copy(), prev.yaw
        else:
            position, yaw = self._est_position(), self.dynamics.state.yaw
        if height is not None:
            position[2] = height
        self._set_stream(_Stream(kind, position, velocity, yaw, math.radians(rate_deg_s)))

    def _attitude_setpoint(
        self, roll_deg: float, pitch_deg: float, rate_deg_s: float, thrust: float | None,
        height: float | None = None, vz: float | None = None,
    ) -> None:
        """Roll/pitch/thrust setpoints, approximated as velocity commands (there is no attitude model).

        Thrust under 1000 stops the motors: that is what cflib's `close_link` sends. Tilt maps to a horizontal
        velocity of `g tan(angle) * 0.5 s`, thrust to a climb rate of +-1 m/s around hover thrust.
        """
        if thrust is not None and thrust < 1000:
            self._set_stream(_Stream("stop", self._est_position(), np.zeros(3), self.dynamics.state.yaw))
            return
        yaw = self.dynamics.state.yaw
        # Firmware (legacy) axes: positive pitch is nose up, so forward flight is negative pitch.
        ax = -GRAVITY_M_S2 * math.tan(math.radians(max(-30.0, min(30.0, pitch_deg))))
        ay = -GRAVITY_M_S2 * math.tan(math.radians(max(-30.0, min(30.0, roll_deg))))
        c, s = math.cos(yaw), math.sin(yaw)
        v = 0.5 * np.array([c * ax - s * ay, s * ax + c * ay, 0.0])
        if vz is not None:
            v[2] = vz
        elif thrust is not None and height is None:
            v[2] = max(-1.0, min(1.0, (thrust - HOVER_THRUST) / 10000.0))
        self._rate_stream("hover" if height is not None else "attitude", v, rate_deg_s, height=height)

    def _set_stream(self, stream: _Stream) -> None:
        if not all(math.isfinite(x) for x in (*stream.position, *stream.velocity, stream.yaw, stream.yaw_rate)):
            self.malformed += 1
            return
        now = self.world.time_s
        self._stream = stream
        self._stream_priority = True
        self._last_setpoint_s = now
        # A streamed setpoint outranks the high-level commander, which forgets its plan (`commander.c`) but not
        # that it is flying: after notify-setpoint-stop, go_to and land start from where the drone is.
        self._segment = None
        if self._levelled:
            self._levelled = False
            if self.state == SupervisorState.WARNING_LEVEL_OUT:
                self._set_state(SupervisorState.FLYING)
        if stream.kind == "stop":
            self._cut_motors()
        else:
            self._start_motors()
        self._apply_stream(0.0)

    def _apply_stream(self, dt: float) -> None:
        st = self._stream
        if st is None or st.kind == "stop" or not self._motors_on:
            return
        st.yaw = wrap_angle(st.yaw + st.yaw_rate * dt)
        if st.kind == "velocity":
            self.dynamics.set_velocity_setpoint(st.velocity, yaw=st.yaw)
            st.position = self._est_position()
            self._ctrl_target = (st.position.copy(), st.yaw)
            return
        if st.kind in ("hover", "attitude"):
            st.position = st.position + st.velocity * dt
            st.position[2] = max(0.0, st.position[2])
        self._track(st.position, st.yaw, st.velocity)

    def _track(self, position: np.ndarray, yaw: float, velocity: np.ndarray) -> None:
        """Hand a setpoint in estimate coordinates to the dynamics (the controller acts on the estimate)."""
        self._ctrl_target = (np.asarray(position, dtype=float).copy(), float(yaw))
        target = self._ctrl_target[0] - self.estimator.offset
        target[2] = max(0.0, target[2])
        self.dynamics.set_position_setpoint(target, yaw=yaw, velocity=velocity)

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
            p, v = np.array(position, dtype=float), np.array(velocity, dtype=float)
            if kind == "velocity":
                self._set_stream(_Stream("velocity", self._est_position(), v, float(yaw)))
            elif kind == "position":
                self._set_stream(_Stream("position", p, np.zeros(3), float(yaw)))
            elif kind == "descend":
                # The position integrates the vertical speed in `tick`, as a hover setpoint's height does.
                prev = self._stream
                if prev is not None and prev.kind == "hover" and not self._levelled:
                    p[2] = prev.position[2]
                self._set_stream(_Stream("hover", p, np.array([0.0, 0.0, v[2]]), float(yaw)))
            elif kind == "stop":
                self._set_stream(_Stream("stop", self._est_position(), np.zeros(3), self.dynamics.state.yaw))
            else:
                raise ValueError(f"unknown app setpoint kind {kind!r}")

    def app_relax_priority(self) -> None:
        """`commanderRelaxPriority()`: the high-level commander may take over again."""
        with self.lock:
            self._stream_priority = False

    # ------------------------------------------------------------------ high-level commander

    def _high_level(self, channel: int, data: bytes) -> list:
        if channel != 0:
            return []
        cmd = data[0]
        err = self._hl_command(cmd, data)
        head = (data[:3] + b"\0\0")[:3]
        return [(Port.SETPOINT_HL, 0, head + bytes([err]))]

    def _in_group(self, mask: int) -> bool:
        return mask == 0 or bool(mask & int(self.params["hlCommander.groupmask"]))

    def _hl_command(self, cmd: int, data: bytes) -> int:
        if cmd == HL_SET_GROUP_MASK:
            self.params.set_quietly("hlCommander.groupmask", data[1])
            return 0
        known = (HL_STOP, HL_GO_TO, HL_TAKEOFF_2, HL_LAND_2, HL_TAKEOFF_VEL, HL_LAND_VEL, HL_GO_TO_2)
        if cmd not in known:
            return errno.ENOEXEC  # spiral and uploaded trajectories are not simulated
        if not self._in_group(data[1]):
            return 0
        if cmd == HL_STOP:
            self._hl_state = HlState.IDLE
            self._segment = None
            self._cut_motors()
            return 0
        if self._stream_priority:
            return errno.EBUSY  # streamed setpoints hold the priority until notify-setpoint-stop
        if cmd in (HL_TAKEOFF_2, HL_LAND_2):
            height, yaw, use_current, duration = struct.unpack("<ff?f", data[2:15])
            return self._takeoff_or_land(cmd == HL_TAKEOFF_2, height, None if use_current else yaw, duration)
        if cmd in (HL_TAKEOFF_VEL, HL_LAND_VEL):
            height, relative, yaw, use_current, speed = struct.unpack("<f?f?f", data[2:16])
            start_z = self._plan_position()[2]
            goal = start_z + height if relative else height
            duration = abs(goal - start_z) / speed if speed > 0 else float("nan")
            return self._takeoff_or_land(cmd == HL_TAKEOFF_VEL, goal, None if use_current else yaw, duration)
        if cmd == HL_GO_TO:
            relative, x, y, z, yaw, duration = struct.unpack("<?fffff", data[2:23])
            linear = False
        else:
            relative, linear, x, y, z, yaw, duration = struct.unpack("<??fffff", data[2:24])
        if self._hl_state == HlState.IDLE or not self._motors_on:
            return errno.EPERM  # the planner only moves a drone it is flying
        goal = np.array([x, y, z], dtype=float)
        if relative:
            goal = goal + self._plan_position()
            yaw = yaw + self._plan_yaw()
        if not (np.all(np.isfinite(goal)) and math.isfinite(yaw) and math.isfinite(duration)):
            return errno.EINVAL
        self._plan(HlState.FLYING, goal, yaw, duration, linear=linear)
        return 0

    def _takeoff_or_land(self, takeoff: bool, height: float, yaw: float | None, duration: float) -> int:
        if not (math.isfinite(height) and math.isfinite(duration) and (yaw is None or math.isfinite(yaw))):
            return errno.EINVAL
        if takeoff:
            if self._hl_state != HlState.IDLE and self._motors_on:
                return errno.EPERM  # already flying: `plan_takeoff` refuses
            if not self._start_motors():
                return errno.EPERM  # not armed, locked or crashed: the supervisor keeps the motors off
        elif self._hl_state == HlState.IDLE or not self._motors_on:
            return errno.EPERM
        goal = self._plan_position()
        goal[2] = height
        self._plan(HlState.FLYING if takeoff else HlState.LANDING, goal,
                   self._plan_yaw() if yaw is None else yaw, duration)
        return 0

    def _plan_position(self) -> np.ndarray:
        if self._segment is not None:
            return self._segment.evaluate(self.world.time_s).position.copy()
        return self._est_position()

    def _plan_yaw(self) -> float:
        if self._segment is not None:
            return self._segment.evaluate(self.world.time_s).yaw
        return self.dynamics.state.yaw

    def _plan(self, state: HlState, goal: np.ndarray, yaw: float, duration: float, linear: bool = False) -> None:
        s = self.dynamics.state
        if self._segment is not None:
            now_goal = self._segment.evaluate(self.world.time_s)
            start, velocity, start_yaw = now_goal.position, now_goal.velocity, now_goal.yaw
        else:
            start, velocity, start_yaw = self._est_position(), s.velocity.copy(), s.yaw
        acceleration = np.zeros(3) if linear else s.acceleration.copy()
        self._segment = Segment(self.world.time_s, duration, start, velocity, acceleration, start_yaw, goal, yaw,
                                linear=linear)
        self._hl_state = state
        self._last_setpoint_s = self.world.time_s
        self._stream = None
        if self._levelled:
            self._levelled = False
            if self.state == SupervisorState.WARNING_LEVEL_OUT:
                self._set_state(SupervisorState.FLYING)

    # ------------------------------------------------------------------ localization, supervisor

    def _localization(self, channel: int, data: bytes) -> list:
        if channel == 0:
            self._ext_pose(np.array(struct.unpack("<fff", data[:12])), None)
        elif channel == 1:
            kind = data[0]
            if kind == LOC_EXT_POSE:
                values = struct.unpack("<7f", data[1:29])
                self._ext_pose(np.array(values[:3]), np.array(values[3:]))
            elif kind == LOC_EXT_POSE_PACKED:
                for i in range(1, len(data) - 10, 11):
                    ident, x, y, z, q = struct.unpack_from("<BhhhI", data, i)
                    if ident == self.config.radio_id:
                        self._ext_pose(np.array([x, y, z]) / 1000.0, np.array(decompress_quaternion(q)))
            elif kind == LOC_EMERGENCY_STOP:
                self._emergency_stop("localization emergency stop")
            elif kind == LOC_EMERGENCY_STOP_WATCHDOG:
                self._estop_wdt_s = self.world.time_s
        elif channel == 2:  # packed positions
            for i in range(0, len(data) - 6, 7):
                ident, x, y, z = struct.unpack_from("<Bhhh", data, i)
                if ident == self.config.radio_id:
                    self._ext_pose(np.array([x, y, z]) / 1000.0, None)
        return []

    def _ext_pose(self, position: np.ndarray, quaternion: np.ndarray | None) -> None:
        if not np.all(np.isfinite(position)):
            self.malformed += 1
            return
        self.ext_position = position.astype(float)
        if quaternion is not None and np.all(np.isfinite(quaternion)) and np.linalg.norm(quaternion) > 0:
            self.ext_quaternion = quaternion / np.linalg.norm(quaternion)
        self.ext_pose_count += 1
        std = self.params["locSrv.extPosStdDev"]
        self.estimator.external_position(position, self.dynamics.position, std, self.world.time_s)

    def _supervisor(self, channel: int, data: bytes) -> list:
        cmd = data[0]
        if channel == 0:
            info = self.supervisor_info
            if cmd == SUPERVISOR_GET_STATE_BITFIELD:
                return [(Port.SUPERVISOR, 0, struct.pack("<BH", cmd | 0x80, info))]
            if 1 <= cmd <= 0x0B:
                return [(Port.SUPERVISOR, 0, bytes([cmd | 0x80, (info >> (cmd - 1)) & 1]))]
            return []
        if channel == 1:
            if cmd == SUPERVISOR_ARM:
                ok = self._request_arming(bool(data[1]))
                return [(Port.SUPERVISOR, 1, bytes([cmd | 0x80, ok, self.armed]))]
            if cmd == SUPERVISOR_RECOVER:
                return [(Port.SUPERVISOR, 1, bytes([cmd | 0x80, 0, 0]))]  # nothing is ever crashed here
            if cmd == SUPERVISOR_ESTOP:
                self._emergency_stop("supervisor emergency stop")
            elif cmd == SUPERVISOR_ESTOP_WATCHDOG:
                self._estop_wdt_s = self.world.time_s
        return []

    def _request_arming(self, arm: bool) -> bool:
        if arm == self.armed:
            return True
        if arm:
            if self.state != SupervisorState.PRE_FLIGHT_CHECKS_PASSED:
                return False
            self.armed = True
            self._auto_arm_pending = False
            self._set_state(SupervisorState.READY_TO_FLY)
            return True
        self.armed = False
        self._auto_arm_pending = False
        self._cut_motors()
        if self.state not in (SupervisorState.LOCKED, SupervisorState.CRASHED):
            self._set_state(SupervisorState.PRE_FLIGHT_CHECKS_PASSED)
        return True

    def _emergency_stop(self, why: str) -> None:
        logger.info("%s: %s", self.role, why)
        self._cut_motors()
        self._hl_state = HlState.IDLE
        self._segment = None
        self._set_state(SupervisorState.EXCEPT_FREE_FALL)

    def _set_state(self, state: SupervisorState) -> None:
        if state != self.state:
            self.state = state
            self._state_since_s = self.world.time_s

    @property
    def supervisor_info(self) -> int:
        """`supervisor.info`: the state bitfield cflib's `Supervisor` decodes."""
        s = self.state
        bits = 0
        if s == SupervisorState.PRE_FLIGHT_CHECKS_PASSED and not self.armed:
            bits |= 1 << BIT_CAN_BE_ARMED
        if self.armed:
            bits |= 1 << BIT_ARMED
        if not self.config.require_arming:
            bits |= 1 << BIT_AUTO_ARM
        if self.armed and s in MOTOR_STATES:
            bits |= 1 << BIT_CAN_FLY
        if self.is_flying:
            bits |= 1 << BIT_FLYING
        if s == SupervisorState.LOCKED:
            bits |= 1 << BIT_LOCKED
        if s == SupervisorState.CRASHED:
            bits |= 1 << BIT_CRASHED
        if self._segment is not None:
            bits |= 1 << BIT_HL_FLYING
            if self._segment is not None and self._segment.finished(self.world.time_s):
                bits |= 1 << BIT_HL_FINISHED
        else:
            bits |= 1 << BIT_HL_DISABLED
        return bits

    @property
    def is_flying(self) -> bool:
        """A motor above idle now or within the last 2 s (the firmware's hysteresis)."""
        if self._motors_on:
            return True
        return self._last_thrust_s is not None and self.world.time_s - self._last_thrust_s < IS_FLYING_HYSTERESIS_S

    # ------------------------------------------------------------------ motors

    @property
    def _motors_on(self) -> bool:
        return self.dynamics.state.flying

    def _start_motors(self) -> bool:
        if not (self.armed and self.state in MOTOR_STATES):
            return False
        if not self._motors_on:
            self.dynamics.start()
            self._falling_vz = None
        self._last_thrust_s = self.world.time_s
        return True

    def _cut_motors(self) -> None:
        s = self.dynamics.state
        self._hl_state = HlState.IDLE
        self._segment = None
        if s.flying:
            s.flying = False
            self._last_thrust_s = self.world.time_s
            # Motors off in the air: the drone falls (the dynamics only model powered flight).
            if s.position[2] > 0.0:
                self._falling_vz = float(min(s.velocity[2], 0.0))
            s.velocity[:] = 0.0
            s.acceleration[:] = 0.0

    # ------------------------------------------------------------------ the periodic work

    def tick(self, dt: float) -> None:
        """One firmware cycle after the world stepped by `dt`: safety, planner, estimator, battery, log data."""
        with self.lock:
            now = self.world.time_s
            s = self.dynamics.state
            self._fall(dt)
            for app in self.apps:
                app.tick(now)
            if self._motors_on:
                self._last_thrust_s = now
                if s.position[2] < 0.0:  # the floor
                    s.position[2] = 0.0
                    s.velocity[2] = max(0.0, s.velocity[2])
            if self._estop_wdt_s is not None and now - self._estop_wdt_s > ESTOP_WATCHDOG_S:
                self._estop_wdt_s = None
                self._emergency_stop("emergency-stop watchdog expired")
            if self._stream_priority and now - self._last_setpoint_s > WDT_LEVEL_OUT_S:
                # A stale stream gives the priority back, as the firmware's commander did up to 2023.02, so the
                # high-level commander can take over (e.g. after cflib's close_link sent its zero setpoint).
                self._stream_priority = False
            self._run_planner(now)
            if not self._levelled:
                self._apply_stream(dt)
            self._watchdog(now)
            self._supervise(now)
            self.battery.step(dt, self._motors_on, now)
            self.estimator.step(dt, now)
            self._refresh_estimate()
            packets = [build(Port.LOGGING, 2, p) for p in self.log_blocks.due(now, self.boot_s)]
            sinks = list(self._sinks)
        for packet in packets:
            for sink in sinks:
                sink(packet)

    def _fall(self, dt: float) -> None:
        if self._falling_vz is None:
            return
        s = self.dynamics.state
        self._falling_vz -= GRAVITY_M_S2 * dt
        s.position[2] += self._falling_vz * dt
        if s.position[2] <= 0.0:
            s.position[2] = 0.0
            self._falling_vz = None
            s.velocity[:] = 0.0
        else:
            s.velocity[:] = (0.0, 0.0, self._falling_vz)

    def _run_planner(self, now: float) -> None:
        if self._segment is None:
            return
        if not self._motors_on:
            self._hl_state = HlState.IDLE
            self._segment = None
            return
        # The stabilizer pulls a setpoint from the planner every cycle: no watchdog while it flies.
        self._last_setpoint_s = now
        goal = self._segment.evaluate(now)
        self._track(goal.position, goal.yaw, goal.velocity)
        if self._hl_state == HlState.LANDING and self._segment.finished(now):
            # A finished landing stops the planner and the motors (`crtp_commander_high_level.c`).
            self._hl_state = HlState.IDLE
            self._segment = None
            self._cut_motors()

    def _watchdog(self, now: float) -> None:
        if not self._motors_on or self._segment is not None:
            return
        age = now - self._last_setpoint_s
        if age > WDT_SHUTDOWN_S:
            logger.info("%s: setpoint watchdog: no setpoint for %.1f s, motors off", self.role, age)
            self._emergency_stop("setpoint watchdog")
        elif age > WDT_LEVEL_OUT_S and not self._levelled:
            # Level out: roll = pitch = 0 keeps the altitude and stops the horizontal motion.
            self._levelled = True
            hold = self._est_position()
            if self._stream is not None and self._stream.kind in ("position", "hover"):
                hold[2] = self._stream.position[2]
            self._track(hold, self.dynamics.state.yaw, np.zeros(3))
            if self.state == SupervisorState.FLYING:
                self._set_state(SupervisorState.WARNING_LEVEL_OUT)

    def _supervise(self, now: float) -> None:
        S = SupervisorState
        since = now - self._state_since_s
        if self.state == S.PRE_FLIGHT_CHECKS_NOT_PASSED:
            self._set_state(S.PRE_FLIGHT_CHECKS_PASSED)
        if self.state == S.PRE_FLIGHT_CHECKS_PASSED and self._auto_arm_pending:
            self._request_arming(True)
        if self.state == S.READY_TO_FLY:
            if self.is_flying:
                self._set_state(S.FLYING)
            elif self.config.require_arming and since * 1000 > self.params["supervisor.prefltTimeout"]:
                self._request_arming(False)  # armed but never took off: disarm, as the firmware does
        elif self.state == S.FLYING and not self.is_flying:
            self._set_state(S.LANDED)
        elif self.state == S.LANDED:
            if self.is_flying:
                self._set_state(S.FLYING)
            elif since * 1000 > self.params["supervisor.landedTimeout"]:
                # Reset: disarm; an auto-arming Crazyflie arms again once the checks pass.
                self.armed = False
                self._auto_arm_pending = not self.config.require_arming
                self._set_state(S.PRE_FLIGHT_CHECKS_NOT_PASSED)
        elif self.state == S.EXCEPT_FREE_FALL:
            self.armed = False
            self._set_state(S.LOCKED)

    # ------------------------------------------------------------------ the estimate

    def _est_position(self) -> np.ndarray:
        """The estimate without its noise: where the firmware believes it is (planner and setpoints use it)."""
        return self.dynamics.position + self.estimator.offset

    def _refresh_estimate(self) -> None:
        dyn = self.dynamics
        s = dyn.state
        q = dyn.quaternion
        roll, pitch, yaw = (math.degrees(a) for a in quat_to_euler(q))
        position = self._est_position() + self.estimator.noise
        body_force = quat_to_matrix(q).T @ (s.acceleration + np.array([0.0, 0.0, GRAVITY_M_S2]))
        if self._falling_vz is not None:
            body_force = np.zeros(3)  # an accelerometer in free fall reads nothing
        target, target_yaw = self._ctrl_target
        thrust = 0.0 if not s.flying else HOVER_THRUST * float(np.linalg.norm(body_force)) / GRAVITY_M_S2
        self._est = {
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

    def _est_value(self, key: str) -> float:
        return float(self._est[key])

    def state_estimate(self) -> tuple[np.ndarray, float]:
        """Position (m) and yaw (rad) as the drone reports them (simulator-side inspection)."""
        with self.lock:
            e = self._est
            return np.array([e["x"], e["y"], e["z"]]), math.radians(e["yaw"])

    _handlers: ClassVar[dict[int, Callable[[SimCrazyflie, int, bytes], list]]] = {
        Port.LINKCTRL: _link,
        Port.PLATFORM: _platform,
        Port.MEM: _mem,
        Port.LOGGING: _logging,
        Port.PARAM: _param,
        Port.COMMANDER: _commander_rpyt,
        Port.COMMANDER_GENERIC: _commander_generic,
        Port.SETPOINT_HL: _high_level,
        Port.LOCALIZATION: _localization,
        Port.SUPERVISOR: _supervisor,
    }
