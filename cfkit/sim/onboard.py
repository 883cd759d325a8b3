"""The observer's onboard apps, simulated: what `firmware_app/` runs on a real AI-deck and Crazyflie.

- `Gap8App` stands for `firmware_app/gap8/app/main.c`: it captures a frame of the simulated camera (the world
  rendered at that instant, with its own sensor noise), feeds it to the integer network, decodes it with
  integers and sends the 16-byte result message to the STM32 app, as CPX APP packets do. A frame's result
  arrives one inference time (`1 / fps`, the GAP8's frame period) after its capture, and the next capture
  follows at once (the real app captures into a second buffer while the cluster works). Like the real app it
  prints a line every `REPORT_EVERY` frames (frames so far, time per frame) to its console, if it has one.
- `ServoApp` stands for `firmware_app/stm32/src/cfk_servo_app.c` inside the simulated Crazyflie firmware: the
  same `cfkservo.*` parameters and logs, a 100 Hz loop reading the state estimate, feeding the queued results
  to the **C servo core** (`firmware_app/stm32/core/cfk_servo.c`) and sending its setpoints to the commander
  at the streamed-setpoint priority; `enable = 0` disengages and relaxes the priority so that a high-level
  landing from the host takes over.

So a host drives the onboard path only through CRTP, exactly as on hardware: set `cfkservo.*` parameters,
`cfkservo.enable = 1`, read the `cfkservo` logs.

The network and the servo core are the deployed ones, taken through a port (`OnboardCores`) so that the
simulated world does not depend on the deploy stage: the deploy stage's `onboard_cores` module implements it,
and the command that serves the world passes it in.
"""

from __future__ import annotations

import copy
import logging
import queue
import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from cfkit.sim.cf_toc import LogVar, ParamVar
from cfkit.sim.crtp import LOG_FLOAT, LOG_UINT8, LOG_UINT32, PARAM_FLOAT, PARAM_UINT8, PARAM_UINT32

log = logging.getLogger(__name__)

CONTROL_PERIOD_S = 0.01  # the STM32 app's loop: 100 Hz
QUEUE_LENGTH = 4  # the app's FreeRTOS queue of results
GAP8_FPS = 21.0  # the paper's measured onboard rate
REPORT_EVERY = 64  # main.c's: a console line every so many frames

# Parameter name -> (field of cfk_servo_params_t, `track.` for its cfk_track_params_t, parameter type), as
# cfk_servo_app.c declares them
_PARAMS = {
    "klat": ("k_lateral", PARAM_FLOAT), "kvert": ("k_vertical", PARAM_FLOAT), "vmax": ("max_speed", PARAM_FLOAT),
    "tu": ("target_u", PARAM_FLOAT), "tv": ("target_v", PARAM_FLOAT), "minconf": ("min_confidence", PARAM_FLOAT),
    "hoverms": ("hover_after_ms", PARAM_UINT32), "landms": ("land_after_ms", PARAM_UINT32),
    "landv": ("land_speed", PARAM_FLOAT), "landz": ("landed_height", PARAM_FLOAT),
    "track": ("tracker", PARAM_UINT8), "trnoise": ("track.meas_noise", PARAM_FLOAT),
    "tracc": ("track.accel_psd", PARAM_FLOAT), "trvel": ("track.init_speed", PARAM_FLOAT),
    "trgate": ("track.gate", PARAM_FLOAT), "trmiss": ("track.max_misses", PARAM_UINT32),
    "trconf": ("track.confirm_frames", PARAM_UINT32),
}


def _field(params: dict, path: str) -> tuple[dict, str]:
    """The dict holding a `_PARAMS` field (`track.x` lives in the nested `track` dict) and its key."""
    *outer, key = path.split(".")
    for name in outer:
        params = params[name]
    return params, key


class ServoCore(Protocol):
    """The STM32 servo core as its app calls it (`cfk_servo.h`); dicts hold the C structs' fields."""

    def set_params(self, params: dict) -> None: ...

    def engage(self, state: dict) -> None: ...

    def disengage(self) -> None: ...

    def on_message(self, data: bytes, arrival_ms: int) -> dict | None:
        """A 16-byte GAP8 result: the prediction it carries, or None for one that does not decode."""
        ...

    def update(self, state: dict) -> dict:
        """One control step: the setpoint (`kind`, `mode`, velocities, position, yaw, image errors)."""
        ...

    def age_ms(self, now_ms: int) -> int:
        """ms since the newest prediction the servo counts as seeing the target (or since engage)."""
        ...


class OnboardCores(Protocol):
    """What the onboard apps run: the deployed network and servo core (the deploy stage's `DeployedCores`).

    Attributes:
        name: the network's name, for the log.
        in_size: the network's input, (height, width) px.
    """

    name: str
    in_size: tuple[int, int]

    def servo_defaults(self) -> dict:
        """The servo core's default parameters (`cfk_servo_params_t` fields)."""
        ...

    def new_servo(self) -> ServoCore:
        """A servo core in its power-on state."""
        ...

    def infer(self, frame: np.ndarray, frame_id: int) -> bytes:
        """One camera frame's 16-byte result message, as the GAP8 computes it."""
        ...


class ServoApp:
    """The STM32 servo app in a simulated Crazyflie (see the module docstring).

    Args:
        cores: provides the servo core.
    """

    def __init__(self, cores: OnboardCores):
        self.cores = cores
        self.defaults = cores.servo_defaults()
        self.firmware = None  # the SimCrazyflie, once bound
        self._inbox: queue.Queue[tuple[bytes, int]] = queue.Queue()
        self.reset()

    def reset(self) -> None:
        """Power-on state (the firmware's reboot)."""
        self.params = copy.deepcopy(self.defaults)
        self.enable = 0
        self.engaged = False
        self.next_tick_s: float | None = None
        self.logs = {"mode": 0, "erru": 0.0, "errv": 0.0, "vx": 0.0, "vy": 0.0, "vz": 0.0, "conf": 0.0, "led": 0.0,
                     "age": 0, "frames": 0, "badcrc": 0, "tstat": 0, "tout": 0, "tru": 0.0, "trv": 0.0}
        self.core = self.cores.new_servo()
        while not self._inbox.empty():
            self._inbox.get_nowait()

    # ------------------------------------------------------------------ the TOC entries

    def log_vars(self) -> list[LogVar]:
        types = {"mode": LOG_UINT8, "age": LOG_UINT32, "frames": LOG_UINT32, "badcrc": LOG_UINT32,
                 "tstat": LOG_UINT8, "tout": LOG_UINT8}
        return [LogVar("cfkservo", name, types.get(name, LOG_FLOAT), lambda name=name: float(self.logs[name]))
                for name in self.logs]

    def param_vars(self) -> list[ParamVar]:
        entries = [ParamVar("cfkservo", "enable", PARAM_UINT8, 0, on_write=self._on_enable)]
        for name, (field, kind) in _PARAMS.items():
            holder, key = _field(self.defaults, field)
            entries.append(ParamVar("cfkservo", name, kind, holder[key],
                                    on_write=lambda value, field=field: self._on_param(field, value)))
        return entries

    def _on_enable(self, value: float) -> None:
        self.enable = int(value)

    def _on_param(self, field: str, value: float) -> None:
        holder, key = _field(self.params, field)
        holder[key] = value

    # ------------------------------------------------------------------ wiring

    def bind(self, firmware) -> None:
        """Run inside `firmware` (a `SimCrazyflie`, which calls `tick`)."""
        self.firmware = firmware

    def receive(self, data: bytes) -> None:
        """A CPX APP packet from the GAP8 (any thread): queued with its arrival time, as the CPX callback does."""
        arrival_ms = round(self.firmware.world.time_s * 1000) if self.firmware is not None else 0
        if self._inbox.qsize() < QUEUE_LENGTH:  # xQueueSend with no wait drops what does not fit
            self._inbox.put((bytes(data), arrival_ms))

    # ------------------------------------------------------------------ the 100 Hz loop

    def tick(self, now_s: float) -> None:
        """Called by the firmware every cycle (under its lock); runs the app's loop at 100 Hz."""
        if self.next_tick_s is not None and now_s + 1e-9 < self.next_tick_s:
            return
        self.next_tick_s = now_s + CONTROL_PERIOD_S
        cf = self.firmware
        position, yaw = cf.state_estimate()
        now_ms = round(now_s * 1000) & 0xFFFFFFFF
        state = {"time_ms": now_ms, "x": float(position[0]), "y": float(position[1]), "z": float(position[2]),
                 "yaw": float(yaw)}
        self.core.set_params(self.params)
        if self.enable and not self.engaged:
            self.core.engage(state)
            self.engaged = True
        elif not self.enable and self.engaged:
            self.core.disengage()
            cf.app_relax_priority()
            self.engaged = False
        while not self._inbox.empty():
            data, arrival_ms = self._inbox.get_nowait()
            prediction = self.core.on_message(data, arrival_ms)
            if prediction is None:
                self.logs["badcrc"] += 1
                continue
            self.logs["frames"] = (self.logs["frames"] + 1) & 0xFFFFFFFF
            self.logs["conf"], self.logs["led"] = prediction["confidence"], prediction["led"]
        command = self.core.update(state)
        kind = command["kind"]
        if kind == 1:
            cf.app_setpoint("velocity", velocity=(command["vx"], command["vy"], command["vz"]), yaw=command["yaw"])
        elif kind == 2:
            cf.app_setpoint("position", position=(command["x"], command["y"], command["z"]), yaw=command["yaw"])
        elif kind == 3:
            cf.app_setpoint("descend", position=(command["x"], command["y"], float(position[2])),
                            velocity=(0.0, 0.0, command["vz"]), yaw=command["yaw"])
        elif kind == 4:
            cf.app_setpoint("stop")
        self.logs.update(mode=command["mode"], erru=command["err_u"], errv=command["err_v"], vx=command["vx"],
                         vy=command["vy"], vz=command["vz"])
        self.logs["age"] = self.core.age_ms(now_ms)
        track = self.core.track_state()
        self.logs.update(tstat=track["status"], tout=track["outcome"], tru=track["u"], trv=track["v"])


class Gap8App:
    """The GAP8 inference app on the simulated AI-deck (see the module docstring): a thread.

    Args:
        infer: a frame and its id -> the 16-byte result message (`OnboardCores.infer`).
        capture: returns the camera frame of the current instant (uint8) and its world time (s).
        send: takes each 16-byte result (the CPX link to the STM32 app).
        fps: the GAP8's frame rate, Hz (its inference time is `1 / fps`).
        clock: world time now, s.
        console: takes each line the app prints (its UART's printf), newline included; None: no console.
    """

    def __init__(self, infer: Callable[[np.ndarray, int], bytes], capture: Callable[[], np.ndarray],
                 send: Callable[[bytes], None], fps: float = GAP8_FPS, clock: Callable[[], float] = time.monotonic,
                 console: Callable[[str], None] | None = None):
        if not 0 < fps <= 100:
            raise ValueError(f"the GAP8 frame rate must be within 0-100 fps, got {fps}")
        self.infer = infer
        self.capture = capture
        self.send = send
        self.period_s = 1.0 / fps
        self.clock = clock
        self.console = console
        self.frames = 0
        self.late = 0  # frames whose inference took longer on this host than on the GAP8
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="cfkit-sim-gap8", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def _run(self) -> None:
        next_capture = report_start = self.clock()
        while not self._stop.is_set():
            wait = next_capture - self.clock()
            if wait > 0 and self._stop.wait(wait):
                return
            began = self.clock()
            try:
                message = self.infer(self.capture(), self.frames)
            except Exception:  # a simulated deck that fails must not take the simulator down: it goes silent
                log.exception("simulated GAP8 app failed; it stops")
                return
            self.frames += 1
            done = began + self.period_s
            if self.clock() > done:
                self.late += 1
            elif self._stop.wait(max(0.0, done - self.clock())):
                return
            self.send(message)
            next_capture = max(done, self.clock())
            if self.console is not None and self.frames % REPORT_EVERY == 0:
                us = round((next_capture - report_start) / REPORT_EVERY * 1e6)
                self.console(f"cfkit: {self.frames} frames, {us} us/frame\n")
                report_start = next_capture

