"""The three worker threads of a flight: camera frames, motion capture, LED commands.

- camera: every frame is written as it arrives (`log_time` = host receive time, `publish_time` = capture time)
  and added to the coverage, projected from the latest motion-capture poses; a frame of another size than the
  calibration's is skipped and counted (`wrong_size_frames`), and `WRONG_SIZE_LIMIT` of them in a row end the
  flight (the camera changed its resolution: nothing it sends can be labelled any more);
- motion capture: every tracked body's pose is written (an untracked body leaves a gap, never an invented
  pose), handed to the safety monitor and fed to its drone's estimator as an external pose, at the mocap rate;
- LED commands: each is written at the time it is sent, then the `led.bitmask` write waits for the drone's
  echo on this thread, so a slow link never holds up the setpoint stream.

A failure in a thread (the camera gone, the disk full, a bug) is reported to the flight, which lands.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import deque
from collections.abc import Callable

import numpy as np

from cfkit.errors import LinkLost, LinkTimeout
from cfkit.flight.clock import SYSTEM_CLOCK, Clock
from cfkit.flight.coverage import Coverage
from cfkit.flight.safety import CAMERA_LOST, FAILED, LOST_TRACKING, Abort, SafetyMonitor
from cfkit.flight.session import SequenceRecorder
from cfkit.flight.status import FlightListener
from cfkit.geometry.camera import CameraCalibration, target_image_point
from cfkit.geometry.transforms import Transform
from cfkit.io.ports import Camera, CameraFrame, CrazyflieLink, Mocap
from cfkit.leds import shared_state

log = logging.getLogger(__name__)

RATE_WINDOW_S = 2.0
WRONG_SIZE_LIMIT = 10  # consecutive frames of another size than the calibration's that end the flight


class Notifier:
    """Calls a `FlightListener` safely: a listener that raises is logged once and then left out."""

    def __init__(self, listener: FlightListener | None):
        self.listener = listener

    def __call__(self, method: str, *args, **kwargs) -> None:
        listener = self.listener
        if listener is None:
            return
        try:
            getattr(listener, method)(*args, **kwargs)
        except Exception:  # the listener is someone else's code (a viewer): it must not end the recording
            log.exception("the recording listener failed in %s(); it gets nothing more", method)
            self.listener = None


class Streams:
    """Records what the camera, the motion capture and the LED commands produce, each on its own thread.

    Args:
        camera: the open camera.
        mocap: the open motion capture.
        links: role -> open drone link.
        bodies: role -> rigid-body name.
        recorder: the writer of the recording contract.
        monitor: the flight's safety monitor (gets every tracked position).
        calibration: the observer camera's calibration (for the coverage).
        T_body_camera: its extrinsics.
        notify: the listener.
        lost: role -> why, for links known dead (shared with the flight; no more sends to those).
        on_lost: called as `(role, why)` when a send finds a link dead.
        on_problem: called with the reason to land when a thread fails.
        since_ns: frames and poses received before this (queued while connecting) are not recorded.
        on_frame: gets every frame after it was recorded, on the camera thread (must return quickly).
        clock: the flight's time.

    `camera` may be None (a flight without a camera stream): then no camera thread runs.
    """

    def __init__(self, *, camera: Camera | None, mocap: Mocap, links: dict[str, CrazyflieLink], bodies: dict[str, str],
                 recorder: SequenceRecorder, monitor: SafetyMonitor, calibration: CameraCalibration,
                 T_body_camera: Transform, notify: Notifier, lost: dict[str, str],
                 on_lost: Callable[[str, str], None], on_problem: Callable[[Abort], None], since_ns: int,
                 on_frame: Callable[[CameraFrame], None] | None = None, clock: Clock = SYSTEM_CLOCK):
        self.camera = camera
        self.mocap = mocap
        self.links = links
        self.bodies = bodies
        self.recorder = recorder
        self.monitor = monitor
        self.calibration = calibration
        self.T_body_camera = T_body_camera
        self.notify = notify
        self.lost = lost
        self.on_lost = on_lost
        self.on_problem = on_problem
        self.since_ns = since_ns
        self.clock = clock
        self.on_frame = on_frame
        self.coverage = Coverage(calibration.width, calibration.height)
        self.frames = 0
        self.visible = 0
        self.wrong_size_frames = 0  # skipped: not of the calibration's size
        self._wrong_in_a_row = 0
        self.frame_times: deque[float] = deque(maxlen=512)
        self.pose_times: dict[str, deque[float]] = {role: deque(maxlen=1024) for role in links}
        self.poses: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}  # role -> position, quaternion, monotonic
        self.led_in_force: int | None = None  # the last LED command the target confirmed
        self.led_errors = 0
        self.feed = threading.Event()  # forward motion-capture poses to the estimators
        self._coverage_lock = threading.Lock()
        self._led_queue: queue.Queue[int | None] = queue.Queue()
        self._led_done = threading.Condition()
        self._led_applied = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        """Start the threads and feed the estimators."""
        loops = [("camera", self._camera_loop)] if self.camera is not None else []
        for name, loop in [*loops, ("mocap", self._mocap_loop), ("led", self._led_loop)]:
            thread = threading.Thread(target=self._guarded, args=(name, loop), name=f"cfkit-record-{name}",
                                      daemon=True)
            thread.start()
            self._threads.append(thread)
        self.feed.set()

    def stop(self) -> None:
        """Stop feeding the estimators, stop the threads (before the links close)."""
        self.feed.clear()
        self._stop.set()
        self._led_queue.put(None)
        for thread in self._threads:
            thread.join(5.0)
            if thread.is_alive():
                log.warning("%s did not stop within 5 s", thread.name)

    def led(self, bitmask: int) -> None:
        """Queue an LED command (recorded when sent)."""
        self._led_queue.put(int(bitmask))

    def wait_led(self, count: int, timeout_s: float) -> bool:
        """Wait until `count` LED commands were sent and answered (or failed)."""
        with self._led_done:
            return self._led_done.wait_for(lambda: self._led_applied >= count, timeout_s)

    def rate(self, times: deque[float], now: float) -> float:
        """Events per second over the last `RATE_WINDOW_S`."""
        return sum(1 for t in list(times) if now - t <= RATE_WINDOW_S) / RATE_WINDOW_S

    def coverage_summary(self) -> dict:
        with self._coverage_lock:
            return self.coverage.summary()

    def _guarded(self, name: str, loop: Callable[[], None]) -> None:
        try:
            loop()
        except BaseException as exc:
            # Any failure in a worker (the disk filling up, a bug) lands both drones instead of dying silently.
            log.exception("recording %s thread failed", name)
            self.on_problem(Abort(FAILED, f"{name}: {type(exc).__name__}: {exc}"))

    def _camera_loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.camera.read(0.2)
            except LinkTimeout:
                continue
            except LinkLost as exc:
                self.on_problem(Abort(CAMERA_LOST, str(exc)))
                return
            if frame.receive_time_ns < self.since_ns:
                continue  # queued before the recording began
            if not self._of_calibrated_size(frame):
                if self._wrong_in_a_row >= WRONG_SIZE_LIMIT:
                    return
                continue
            truth = self._cover(frame)
            self.recorder.frame(frame.image, frame.frame_id, frame.capture_time_ns, frame.receive_time_ns, truth)
            self.frames += 1
            self.frame_times.append(self.clock.monotonic())
            self.notify("frame", frame.image, frame.capture_time_ns, frame.frame_id, truth=truth)
            if self.on_frame is not None:
                self.on_frame(frame)

    def _of_calibrated_size(self, frame: CameraFrame) -> bool:
        """Whether the frame has the calibration's size; another is counted, and `WRONG_SIZE_LIMIT` in a row
        are reported as the camera lost."""
        height, width = frame.image.shape[:2]
        if (width, height) == (self.calibration.width, self.calibration.height):
            self._wrong_in_a_row = 0
            return True
        self.wrong_size_frames += 1
        self._wrong_in_a_row += 1
        calibrated = f"{self.calibration.width}x{self.calibration.height}"
        if self.wrong_size_frames == 1:
            log.warning("skipping camera frames of %dx%d: the calibration is for %s", width, height, calibrated)
        if self._wrong_in_a_row >= WRONG_SIZE_LIMIT:
            self.on_problem(Abort(CAMERA_LOST, f"the camera sends {width}x{height} frames, not the calibration's "
                                               f"{calibrated} ({self._wrong_in_a_row} in a row)"))
        return False

    def _cover(self, frame: CameraFrame) -> tuple[float, float] | None:
        """Add the frame to the coverage from the latest poses; the target's image point if in view."""
        observer, target = self.poses.get("observer"), self.poses.get("target")
        if observer is None or target is None:
            return None
        T_world_camera = Transform.from_pose(observer[0], observer[1]) @ self.T_body_camera
        uv, visible, distance = target_image_point(self.calibration, T_world_camera, target[0])
        led = shared_state(self.led_in_force) if self.led_in_force is not None else -1
        with self._coverage_lock:
            self.coverage.add(float(uv[0, 0]), float(uv[0, 1]), bool(visible[0]), float(distance[0]), led)
        if not visible[0]:
            return None
        self.visible += 1
        return float(uv[0, 0]), float(uv[0, 1])

    def _mocap_loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.mocap.read(0.2)
            except LinkTimeout:
                continue
            except LinkLost as exc:
                self.on_problem(Abort(LOST_TRACKING, f"the motion capture is gone ({exc})"))
                return
            if frame.capture_time_ns < self.since_ns:
                continue  # queued before the recording began: stale for the estimators too
            now = self.clock.monotonic()
            for role, name in self.bodies.items():
                body = frame.bodies.get(name)
                if body is None:
                    continue  # not tracked in this frame: a gap in the recording, never an invented pose
                self.recorder.pose(role, body.position, body.quaternion, frame.capture_time_ns,
                                   frame.receive_time_ns)
                self.poses[role] = (body.position, body.quaternion, now)
                self.pose_times[role].append(now)
                self.monitor.pose(role, body.position, now)
                if self.feed.is_set() and role not in self.lost:
                    try:
                        self.links[role].send_external_pose(body.position, body.quaternion)
                    except LinkLost as exc:
                        self.on_lost(role, exc.reason or str(exc))
                self.notify("pose", role, body.position, body.quaternion, frame.capture_time_ns)

    def _led_loop(self) -> None:
        link = self.links["target"]
        while True:
            bitmask = self._led_queue.get()
            if bitmask is None:
                return
            sent_ns = self.clock.time_ns()
            self.recorder.led(bitmask, sent_ns)
            self.notify("led", bitmask, sent_ns)
            if "target" not in self.lost:
                try:
                    link.set_led_bitmask(bitmask)
                    self.led_in_force = bitmask
                except LinkTimeout as exc:
                    self.led_errors += 1
                    log.warning("LED command 0x%02X not confirmed: %s", bitmask, exc)
                except LinkLost as exc:
                    self.on_lost("target", exc.reason or str(exc))
            with self._led_done:
                self._led_applied += 1
                self._led_done.notify_all()
