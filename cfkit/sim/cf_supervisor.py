"""The supervisor of the simulated Crazyflie and its CRTP port (9), as `supervisor.c` runs them.

`Supervisor` owns the state machine of `supervisor_state_machine.h` (pre-flight checks, arming, flying,
landed, the lock after a free fall), arming and disarming, emergency stops and the emergency-stop watchdog,
and the `supervisor.info` bitfield cflib's `Supervisor` reads: 9:0 answers bitfield queries, 9:1 takes the
arming, recovery and emergency-stop commands. The legacy arming request on the platform port comes here too.
"""

from __future__ import annotations

import logging
import struct
from enum import IntEnum
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie

logger = logging.getLogger(__name__)

ESTOP_WATCHDOG_S = 1.0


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

# supervisor.info / 9:0 bitfield
BIT_CAN_BE_ARMED, BIT_ARMED, BIT_AUTO_ARM, BIT_CAN_FLY, BIT_FLYING, BIT_TUMBLED = 0, 1, 2, 3, 4, 5
BIT_LOCKED, BIT_CRASHED, BIT_HL_FLYING, BIT_HL_FINISHED, BIT_HL_DISABLED, BIT_DECK_FAULT = 6, 7, 8, 9, 10, 11

SUPERVISOR_GET_STATE_BITFIELD = 0x0C
SUPERVISOR_ARM, SUPERVISOR_RECOVER, SUPERVISOR_ESTOP, SUPERVISOR_ESTOP_WATCHDOG = 1, 2, 3, 4


class Supervisor:
    """The supervisor of one simulated Crazyflie (see the module docstring).

    `boot()` sets the power-on state; the firmware calls it at every (re)boot.

    Args:
        firmware: the firmware it supervises.
    """

    def __init__(self, firmware: SimCrazyflie):
        self.fw = firmware

    def boot(self) -> None:
        """Power-on: disarmed (an auto-arming Crazyflie arms once the checks pass), checks not passed yet."""
        self.armed = False
        self.auto_arm_pending = not self.fw.config.require_arming
        self.state = SupervisorState.PRE_FLIGHT_CHECKS_NOT_PASSED
        self.state_since_s = self.fw.world.time_s
        self.estop_watchdog_s: float | None = None

    def boot_flying(self) -> None:
        """A world built hovering: the firmware boots as if it had been armed and taken off."""
        self.armed = True
        self.auto_arm_pending = False
        self.state = SupervisorState.FLYING

    @property
    def motors_allowed(self) -> bool:
        """Armed and in a state whose motors may run."""
        return self.armed and self.state in MOTOR_STATES

    def set_state(self, state: SupervisorState) -> None:
        if state != self.state:
            self.state = state
            self.state_since_s = self.fw.world.time_s

    def request_arming(self, arm: bool) -> bool:
        """Arm (only once the pre-flight checks passed) or disarm (motors off); returns whether it was done."""
        if arm == self.armed:
            return True
        if arm:
            if self.state != SupervisorState.PRE_FLIGHT_CHECKS_PASSED:
                return False
            self.armed = True
            self.auto_arm_pending = False
            self.set_state(SupervisorState.READY_TO_FLY)
            return True
        self.armed = False
        self.auto_arm_pending = False
        self.fw.motors.cut()
        if self.state not in (SupervisorState.LOCKED, SupervisorState.CRASHED):
            self.set_state(SupervisorState.PRE_FLIGHT_CHECKS_PASSED)
        return True

    def emergency_stop(self, why: str) -> None:
        """Motors off at once, wherever the drone is: it falls, and the supervisor locks it."""
        logger.info("%s: %s", self.fw.role, why)
        self.fw.motors.cut()
        self.set_state(SupervisorState.EXCEPT_FREE_FALL)

    def kick_estop_watchdog(self) -> None:
        """An emergency-stop watchdog request: without another within 1 s, the motors stop."""
        self.estop_watchdog_s = self.fw.world.time_s

    def check_estop_watchdog(self, now_s: float) -> None:
        if self.estop_watchdog_s is not None and now_s - self.estop_watchdog_s > ESTOP_WATCHDOG_S:
            self.estop_watchdog_s = None
            self.emergency_stop("emergency-stop watchdog expired")

    def supervise(self, now_s: float) -> None:
        """One cycle of the state machine."""
        S = SupervisorState
        since = now_s - self.state_since_s
        cfg, params = self.fw.config, self.fw.params
        if self.state == S.PRE_FLIGHT_CHECKS_NOT_PASSED:
            self.set_state(S.PRE_FLIGHT_CHECKS_PASSED)
        if self.state == S.PRE_FLIGHT_CHECKS_PASSED and self.auto_arm_pending:
            self.request_arming(True)
        flying = self.fw.motors.is_flying(now_s)
        if self.state == S.READY_TO_FLY:
            if flying:
                self.set_state(S.FLYING)
            elif cfg.require_arming and since * 1000 > params["supervisor.prefltTimeout"]:
                self.request_arming(False)  # armed but never took off: disarm, as the firmware does
        elif self.state == S.FLYING and not flying:
            self.set_state(S.LANDED)
        elif self.state == S.LANDED:
            if flying:
                self.set_state(S.FLYING)
            elif since * 1000 > params["supervisor.landedTimeout"]:
                # Reset: disarm; an auto-arming Crazyflie arms again once the checks pass.
                self.armed = False
                self.auto_arm_pending = not cfg.require_arming
                self.set_state(S.PRE_FLIGHT_CHECKS_NOT_PASSED)
        elif self.state == S.EXCEPT_FREE_FALL:
            self.armed = False
            self.set_state(S.LOCKED)

    @property
    def info(self) -> int:
        """`supervisor.info`: the state bitfield cflib's `Supervisor` decodes."""
        s, now = self.state, self.fw.world.time_s
        bits = 0
        if s == SupervisorState.PRE_FLIGHT_CHECKS_PASSED and not self.armed:
            bits |= 1 << BIT_CAN_BE_ARMED
        if self.armed:
            bits |= 1 << BIT_ARMED
        if not self.fw.config.require_arming:
            bits |= 1 << BIT_AUTO_ARM
        if self.armed and s in MOTOR_STATES:
            bits |= 1 << BIT_CAN_FLY
        if self.fw.motors.is_flying(now):
            bits |= 1 << BIT_FLYING
        if s == SupervisorState.LOCKED:
            bits |= 1 << BIT_LOCKED
        if s == SupervisorState.CRASHED:
            bits |= 1 << BIT_CRASHED
        segment = self.fw.planner.segment
        if segment is not None:
            bits |= 1 << BIT_HL_FLYING
            if segment.finished(now):
                bits |= 1 << BIT_HL_FINISHED
        else:
            bits |= 1 << BIT_HL_DISABLED
        return bits

    def handle(self, channel: int, data: bytes) -> list[tuple[int, bytes]]:
        """A request on port 9; returns `(channel, payload)` replies."""
        cmd = data[0]
        if channel == 0:
            info = self.info
            if cmd == SUPERVISOR_GET_STATE_BITFIELD:
                return [(0, struct.pack("<BH", cmd | 0x80, info))]
            if 1 <= cmd <= 0x0B:
                return [(0, bytes([cmd | 0x80, (info >> (cmd - 1)) & 1]))]
            return []
        if channel == 1:
            if cmd == SUPERVISOR_ARM:
                ok = self.request_arming(bool(data[1]))
                return [(1, bytes([cmd | 0x80, ok, self.armed]))]
            if cmd == SUPERVISOR_RECOVER:
                return [(1, bytes([cmd | 0x80, 0, 0]))]  # nothing is ever crashed here
            if cmd == SUPERVISOR_ESTOP:
                self.emergency_stop("supervisor emergency stop")
            elif cmd == SUPERVISOR_ESTOP_WATCHDOG:
                self.kick_estop_watchdog()
        return []
