"""The motors of the simulated Crazyflie: spinning up, cutting, the free fall that follows, the floor.

`Motors` owns whether the drone's `DroneDynamics` is powered, when a motor last ran above idle (the firmware's
2 s `isFlying` hysteresis) and the vertical speed of a drone falling after its motors stopped in the air (the
dynamics only model powered flight). Whether the motors may start is the supervisor's decision; cutting them
also ends the high-level planner's plan.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cfkit.sim.dynamics import GRAVITY_M_S2

if TYPE_CHECKING:
    from cfkit.sim.crazyflie import SimCrazyflie

IS_FLYING_HYSTERESIS_S = 2.0
HOVER_THRUST = 38000.0  # a Crazyflie 2.1 with an AI-deck hovers around here (16-bit PWM)


class Motors:
    """The four motors of one simulated Crazyflie.

    `boot()` sets the power-on state; the firmware calls it at every (re)boot.

    Args:
        firmware: the firmware they belong to.
    """

    def __init__(self, firmware: SimCrazyflie):
        self.fw = firmware

    def boot(self) -> None:
        """Power-on: nothing has run, nothing falls."""
        self.last_thrust_s: float | None = None
        self.falling_vz: float | None = None  # m/s while falling with the motors off, else None

    @property
    def on(self) -> bool:
        """The motors run (the dynamics fly)."""
        return self.fw.dynamics.state.flying

    @property
    def falling(self) -> bool:
        """The motors stopped in the air and the drone has not reached the floor yet."""
        return self.falling_vz is not None

    def is_flying(self, now_s: float) -> bool:
        """A motor above idle now or within the last 2 s (the firmware's hysteresis)."""
        if self.on:
            return True
        return self.last_thrust_s is not None and now_s - self.last_thrust_s < IS_FLYING_HYSTERESIS_S

    def start(self) -> bool:
        """Spin up if the supervisor allows it; returns whether the motors run."""
        if not self.fw.supervisor.motors_allowed:
            return False
        if not self.on:
            self.fw.dynamics.start()
            self.falling_vz = None
        self.last_thrust_s = self.fw.world.time_s
        return True

    def cut(self) -> None:
        """Motors off; the planner stops with them. In the air the drone starts to fall."""
        self.fw.planner.stop()
        s = self.fw.dynamics.state
        if s.flying:
            s.flying = False
            self.last_thrust_s = self.fw.world.time_s
            if s.position[2] > 0.0:
                self.falling_vz = float(min(s.velocity[2], 0.0))
            s.velocity[:] = 0.0
            s.acceleration[:] = 0.0

    def fall(self, dt: float) -> None:
        """Integrate a free fall by `dt`, ending on the floor."""
        if self.falling_vz is None:
            return
        s = self.fw.dynamics.state
        self.falling_vz -= GRAVITY_M_S2 * dt
        s.position[2] += self.falling_vz * dt
        if s.position[2] <= 0.0:
            s.position[2] = 0.0
            self.falling_vz = None
            s.velocity[:] = 0.0
        else:
            s.velocity[:] = (0.0, 0.0, self.falling_vz)

    def run(self, now_s: float) -> None:
        """Every cycle: running motors count as thrust, and the floor stops a powered drone."""
        if not self.on:
            return
        s = self.fw.dynamics.state
        self.last_thrust_s = now_s
        if s.position[2] < 0.0:
            s.position[2] = 0.0
            s.velocity[2] = max(0.0, s.velocity[2])
