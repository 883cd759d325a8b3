"""Fakes of a flight's ports: a clock that moves only when waited on, Crazyflie links that fly a straight-line
model of the high-level commander, a motion capture and a camera that answer at once, and a recorder that keeps
what it is given.

Every fake is deterministic and single-threaded: time is `FakeClock.now`, and a drone's position is computed from
its last command and that time.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from cfkit.errors import ConfigError, LinkLost, LinkTimeout
from cfkit.flight.session import SequenceRecorder
from cfkit.io.ports import CameraFrame, DroneState, LinkStats, MocapFrame, RigidBodyPose

WALL_EPOCH_NS = 1_704_067_200 * 10**9  # the wall clock's reading at the fake clock's start


class FakeClock:
    """`cfkit.flight.clock.Clock` in virtual time: `wait` returns at once, moving the time on by its timeout
    (unless the event is set already)."""

    def __init__(self, start_s: float = 100.0):
        self.start_s = start_s
        self.now = start_s
        self.waits = 0
        self._due: list[tuple[float, Callable[[], None]]] = []

    def monotonic(self) -> float:
        return self.now

    def time_ns(self) -> int:
        return WALL_EPOCH_NS + round((self.now - self.start_s) * 1e9)

    def wait(self, event: threading.Event, timeout_s: float) -> bool:
        self.waits += 1
        if event.is_set():
            return True
        self.advance(timeout_s)
        return event.is_set()

    def advance(self, seconds: float) -> None:
        """Move the time on, running what `at` scheduled for the time passed."""
        self.now += max(0.0, seconds)
        due = [action for when, action in self._due if when <= self.now]
        self._due = [(when, action) for when, action in self._due if when > self.now]
        for action in due:
            action()

    def at(self, elapsed_s: float, action: Callable[[], None]) -> None:
        """Run `action` once the time is `elapsed_s` past the start (as another thread would, at that time)."""
        self._due.append((self.start_s + elapsed_s, action))

    @property
    def elapsed_s(self) -> float:
        return self.now - self.start_s


@dataclass
class _Move:
    start: np.ndarray
    goal: np.ndarray
    began_s: float
    duration_s: float

    def at(self, t: float) -> np.ndarray:
        share = 1.0 if self.duration_s <= 0 else min(1.0, max(0.0, (t - self.began_s) / self.duration_s))
        return self.start + share * (self.goal - self.start)


class FakeLink:
    """`cfkit.io.ports.CrazyflieLink` of one drone that goes where it is told in a straight line.

    Args:
        clock: the time its moves follow.
        position: where it stands, m.
        uri: its address, for messages.
        battery_v: what `state()` reports.
        params: the parameters it has (`get_param` of another raises `ConfigError`, as on a real firmware).

    Attributes:
        calls: every method called, in order, as `(name, args)`.
        lose_landings: that many `land` commands are dropped on the way (the drone stays up).
        dead: every call raises `LinkLost`.
        silent: `state()` raises `LinkTimeout` (no log packets).
        open_error: raised by `open`.
        frozen: it takes commands but does not move.
        link: what `stats()` reports (`connected` follows `dead`).
        on_close: called by `close` (to look at the world as the link closes).
        log_vars: the variables it logs (None: any); `start_log` of another raises `ConfigError`, as
            `CflibLink.start_log` does.
    """

    def __init__(self, clock: FakeClock, position: Sequence[float] = (0.0, 0.0, 0.0), uri: str = "fake://cf",
                 battery_v: float = 4.0, params: dict[str, float] | None = None):
        self.clock = clock
        self.uri = uri
        self.battery_v = battery_v
        self.params: dict[str, float] = dict(params or {})
        self.yaw = 0.0
        self.supervisor = 0
        self.calls: list[tuple[str, tuple]] = []
        self.lose_landings = 0
        self.dead = False
        self.silent = False
        self.open_error: Exception | None = None
        self.frozen = False
        self.link = LinkStats()
        self.on_close: Callable[[], None] | None = None
        here = np.asarray(position, float)
        self._move = _Move(here, here, clock.now, 0.0)
        self.logs: dict[str, Callable[[int, dict], None]] = {}
        self.log_vars: set[str] | None = None

    # ---------------------------------------------------------------- the model

    @property
    def position(self) -> np.ndarray:
        return self._move.at(self.clock.now)

    def _go(self, goal: np.ndarray, duration_s: float) -> None:
        if self.frozen:
            return
        self._move = _Move(self.position, np.asarray(goal, float), self.clock.now, duration_s)

    def _call(self, name: str, *args) -> None:
        if self.dead:
            raise LinkLost("Crazyflie", self.uri, "connection lost")
        self.calls.append((name, args))

    def commands(self) -> list[str]:
        """The names of the calls that move the drone or hand its control over, in order."""
        moving = {"takeoff", "go_to", "land", "stop", "send_notify_setpoint_stop", "send_position_setpoint",
                  "send_velocity_setpoint"}
        return [name for name, _ in self.calls if name in moving]

    # ---------------------------------------------------------------- the port

    def open(self, timeout_s: float = 10.0) -> None:
        if self.open_error is not None:
            raise self.open_error
        self._call("open", timeout_s)

    def close(self) -> None:
        self.calls.append(("close", ()))
        if self.on_close is not None:
            self.on_close()

    def set_param(self, name: str, value: float | int, timeout_s: float = 2.0) -> None:
        self._call("set_param", name, value)
        if name not in self.params:
            raise ConfigError(f"no parameter {name}")
        self.params[name] = value

    def get_param(self, name: str) -> str:
        self._call("get_param", name)
        if name not in self.params:
            raise ConfigError(f"no parameter {name}")
        return str(self.params[name])

    def set_led_bitmask(self, bitmask: int) -> None:
        self._call("set_led_bitmask", bitmask)

    def reset_estimator(self, timeout_s: float = 5.0) -> None:
        self._call("reset_estimator")

    def arm(self, armed: bool = True) -> None:
        self._call("arm", armed)

    def takeoff(self, height_m: float, duration_s: float) -> None:
        self._call("takeoff", height_m, duration_s)
        self._go(np.array([*self.position[:2], height_m]), duration_s)

    def land(self, duration_s: float, height_m: float = 0.0) -> None:
        self._call("land", duration_s, height_m)
        if self.lose_landings > 0:
            self.lose_landings -= 1
            return
        self._go(np.array([*self.position[:2], height_m]), duration_s)

    def go_to(self, position: np.ndarray, yaw: float, duration_s: float, relative: bool = False) -> None:
        self._call("go_to", np.asarray(position, float), yaw, duration_s)
        self.yaw = yaw
        self._go(position, duration_s)

    def stop(self) -> None:
        self._call("stop")
        self._go(np.array([*self.position[:2], 0.0]), 0.0)  # the motors off: it drops

    def send_position_setpoint(self, position: np.ndarray, yaw: float) -> None:
        self._call("send_position_setpoint", np.asarray(position, float), yaw)
        self.yaw = yaw
        self._go(position, 0.0)

    def send_velocity_setpoint(self, velocity: np.ndarray, yaw_rate: float) -> None:
        self._call("send_velocity_setpoint", np.asarray(velocity, float), yaw_rate)

    def send_notify_setpoint_stop(self) -> None:
        self._call("send_notify_setpoint_stop")

    def send_external_pose(self, position: np.ndarray, quaternion: np.ndarray) -> None:
        if self.dead:
            raise LinkLost("Crazyflie", self.uri, "connection lost")

    def state(self) -> DroneState:
        if self.dead:
            raise LinkLost("Crazyflie", self.uri, "connection lost")
        if self.silent:
            raise LinkTimeout("Crazyflie", self.uri, 0.1)
        return DroneState(self.position.copy(), self.yaw, self.battery_v, self.supervisor, self.clock.time_ns())

    def start_log(self, name: str, variables: Sequence[tuple[str, str]], period_ms: int,
                  on_data: Callable[[int, dict], None]) -> None:
        self._call("start_log", name)
        missing = [v for v, _ in variables if self.log_vars is not None and v not in self.log_vars]
        if missing:
            raise ConfigError(f"the Crazyflie at {self.uri} does not log what {name} needs: {missing[0]}")
        self.logs[name] = on_data

    def stats(self) -> LinkStats:
        return replace(self.link, connected=not self.dead)

    def __enter__(self) -> FakeLink:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FakeMocap:
    """`cfkit.io.ports.Mocap` that sees the given bodies where their drones are, at every read.

    Args:
        clock: the time of its frames.
        bodies: rigid-body name -> the link whose position it reports.
        info: what a simulated motion capture says in its hello (`flight_min`, `flight_max`, `environment`).
        rate_hz: its frame rate (a read waits one frame period).
    """

    def __init__(self, clock: FakeClock, bodies: dict[str, FakeLink], info: dict | None = None,
                 uri: str = "sim://fake", rate_hz: float = 100.0):
        self.clock = clock
        self.rate_hz = rate_hz
        self.bodies = bodies
        self.info = dict(info or {})
        self.uri = uri
        self.opened = False

    def open(self, timeout_s: float = 5.0) -> None:
        self.opened = True

    def read(self, timeout_s: float = 1.0) -> MocapFrame:
        if not self.bodies:
            self.clock.advance(timeout_s)
            raise LinkTimeout("motion capture", self.uri, timeout_s)
        self.clock.advance(1.0 / self.rate_hz)
        stamp = self.clock.time_ns()
        poses = {name: RigidBodyPose(name, link.position.copy(), np.array([0.0, 0.0, 0.0, 1.0]))
                 for name, link in self.bodies.items()}
        return MocapFrame(poses, stamp, stamp)

    def close(self) -> None:
        self.opened = False

    def __enter__(self) -> FakeMocap:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class FakeCamera:
    """`cfkit.io.ports.Camera` that returns black frames of one size, numbered from 0, at `fps` (a read waits one
    frame period).

    Attributes:
        sizes: frame id -> `(width, height)` of the frames that have another size.
        gone_after: after this many frames, reads raise `LinkLost` (None: never).
    """

    def __init__(self, clock: FakeClock, width: int = 324, height: int = 324, uri: str = "tcp://fake",
                 fps: float = 15.0):
        self.clock = clock
        self.fps = fps
        self.width, self.height = width, height
        self.uri = uri
        self.frame_id = 0
        self.sizes: dict[int, tuple[int, int]] = {}
        self.gone_after: int | None = None

    def open(self, timeout_s: float = 5.0) -> None:
        pass

    def read(self, timeout_s: float = 1.0) -> CameraFrame:
        if self.gone_after is not None and self.frame_id >= self.gone_after:
            raise LinkLost("camera", self.uri, "the server closed the connection")
        self.clock.advance(1.0 / self.fps)
        stamp = self.clock.time_ns()
        width, height = self.sizes.get(self.frame_id, (self.width, self.height))
        frame = CameraFrame(np.zeros((height, width), np.uint8), self.frame_id, stamp, stamp)
        self.frame_id += 1
        return frame

    @property
    def dropped_frames(self) -> int:
        return 0

    def close(self) -> None:
        pass

    def __enter__(self) -> FakeCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        pass


@dataclass
class FakeWriter:
    """What a `RecordingWriter` was given: `(topic, message, log_time_ns)` in order."""

    messages: list[tuple[str, object, int]] = field(default_factory=list)

    def write(self, topic: str, message: object, log_time_ns: int, publish_time_ns: int, sequence: int = 0) -> None:
        self.messages.append((topic, message, log_time_ns))

    def topic(self, topic: str) -> list[tuple[object, int]]:
        """The messages of one topic with their log times."""
        return [(message, stamp) for t, message, stamp in self.messages if t == topic]


@dataclass
class FakeRecorder:
    """`cfkit.flight.session.SequenceRecorder`'s calls a flight makes, kept in order."""

    writer: FakeWriter = field(default_factory=FakeWriter)
    commands: list[tuple[str, str, int]] = field(default_factory=list)  # (role, mode, time_ns)
    setpoints: list[tuple[str, object, int]] = field(default_factory=list)
    telemetry_samples: list[tuple[str, LinkStats, DroneState | None, int]] = field(default_factory=list)
    frame_ids: list[int] = field(default_factory=list)  # of the frames recorded
    truths: list[tuple[float, float] | None] = field(default_factory=list)  # the image point of each frame

    def command(self, drone: str, mode: str, time_ns: int, position=None, yaw: float = 0.0,
                duration_s: float = 0.0) -> None:
        self.commands.append((drone, mode, time_ns))

    def setpoint(self, drone: str, setpoint: object, time_ns: int, mode: str = "POSITION") -> None:
        self.setpoints.append((drone, setpoint, time_ns))

    def telemetry(self, drone: str, link: LinkStats, state: DroneState | None, time_ns: int) -> None:
        self.telemetry_samples.append((drone, link, state, time_ns))

    def frame(self, image: np.ndarray, frame_id: int, capture_time_ns: int, receive_time_ns: int,
              truth: tuple[float, float] | None = None) -> None:
        self.frame_ids.append(frame_id)
        self.truths.append(truth)

    # A prediction's real writes (its message and its image annotations) onto the fake writer.
    prediction = SequenceRecorder.prediction
