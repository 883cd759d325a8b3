"""`LiveViewer`: what `cfkit record --rerun` and `cfkit fly-track --rerun` stream to Rerun while they run.

The recording loop calls the viewer from its hot path; the viewer must never slow it down or make it drop
anything. So every method only decides (rate limit), copies what it must and puts one item on a bounded
queue without waiting; a background thread does the Rerun work. When the queue is full the update is
dropped and counted (`dropped`): viewer updates are expendable, recording data never goes through here.

Rate limits, on the caller's clock (`time.monotonic` unless injected): camera frames at most `image_hz`
(10 Hz), poses at most `pose_hz` per drone (30 Hz); LED commands, setpoints and scalars are few and always
go through. The entities and blueprint are those of `cfkit replay` (`cfkit.viz.entities`), so a live
session and a replay of its recording look the same; live frames are numbered by the camera's frame id.

Usage:

```python
viewer = LiveViewer.open(serve=True)            # web viewer on 127.0.0.1; prints nothing, see viewer.url
viewer.camera(calibration, T_body_camera)        # once, before the loop: the frustum
while recording:
    viewer.frame(image, capture_ns, frame_id, truth=(u, v))   # returns at once
    viewer.pose("target", position, quaternion, capture_ns)
    viewer.led(bitmask, time_ns)
    viewer.setpoint("observer", position, time_ns)
    viewer.scalar("link/rssi", rssi, time_ns)
viewer.close()
```

Thread safety: the methods may be called from several threads. The rate limits are not locked (a lock
could make the caller wait); under a race an extra update may pass.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cfkit.errors import ConfigError
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.leds import shared_state
from cfkit.viz import entities as E
from cfkit.viz import import_rerun

log = logging.getLogger(__name__)

IMAGE_HZ = 10.0
POSE_HZ = 30.0
QUEUE_SIZE = 256
_STOP = object()


@dataclass(frozen=True)
class ViewerTarget:
    """Where a live view goes (the arguments of `LiveViewer.open`): a `.rrd` file, a served web viewer, or a
    running viewer's gRPC URL."""

    save: Path | None = None
    serve: bool = False
    connect: str | None = None

    @classmethod
    def parse(cls, text: str) -> ViewerTarget:
        """`--rerun`'s value: `serve` (web viewer on 127.0.0.1), a `FILE.rrd` to write, or a running viewer's
        `rerun+http://HOST:PORT/proxy` URL.

        Raises:
            ConfigError: anything else.
        """
        if text == "serve":
            return cls(serve=True)
        if text.startswith("rerun+http://"):
            return cls(connect=text)
        if text.endswith(".rrd"):
            return cls(save=Path(text))
        raise ConfigError(f"--rerun {text!r}: expected serve, a FILE.rrd or a rerun+http://HOST:PORT/proxy URL")


class LiveViewer:
    """Streams frames, poses, LED state, setpoints and scalars to Rerun from a background thread.

    Args:
        rec: where to log: an `rr.RecordingStream` with its sinks set (or any object with its `set_time`
            and `log` methods).
        image_hz: most camera frames per second.
        pose_hz: most poses per second and drone.
        queue_size: updates waiting for the background thread before new ones are dropped.
        clock: seconds, monotonic (injectable for tests).
        on_close: called after the thread stopped (closes the sinks of `open`).
    """

    def __init__(self, rec, image_hz: float = IMAGE_HZ, pose_hz: float = POSE_HZ, queue_size: int = QUEUE_SIZE,
                 clock: Callable[[], float] = time.monotonic, on_close: Callable[[], None] | None = None):
        self.rec = rec
        self.image_period_s = 1.0 / image_hz
        self.pose_period_s = 1.0 / pose_hz
        self.clock = clock
        self.dropped = 0  # updates lost because the queue was full
        self.throttled = 0  # updates skipped by the rate limits
        self.logged = 0  # updates the background thread logged
        self.errors = 0  # updates Rerun refused (logged once, then counted)
        self.url: str | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=queue_size)
        self._last_image = -float("inf")
        self._last_pose: dict[str, float] = {}
        self._last_led: int | None = None
        self._positions: dict[str, np.ndarray] = {}
        self._on_close = on_close
        self._output = None
        self._frames = 0
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="cfkit-live-viewer", daemon=True)
        self._thread.start()

    @classmethod
    def open(cls, save: str | Path | None = None, serve: bool = False, connect: str | None = None,
             web_port: int = 9090, grpc_port: int = 9876, **kwargs) -> LiveViewer:
        """A viewer with its own recording stream, sinks and the recording layout.

        Args:
            save: write everything to this `.rrd` file (complete once `close` returns).
            serve: host Rerun's web viewer on 127.0.0.1 (`url` says where; `close` stops it).
            connect: stream to a running viewer or server at this gRPC URL
                (`rerun+http://127.0.0.1:9876/proxy`, what `rerun` started without arguments listens on).
            web_port: web-viewer port when serving (0: any free port).
            grpc_port: gRPC port when serving (0: any free port).
            **kwargs: the constructor's rate-limit and queue options.
        """
        from cfkit.viz.blueprint import recording_blueprint
        from cfkit.viz.output import ViewerOutput

        output = ViewerOutput(Path(save) if save is not None else None, serve=serve, connect=connect,
                              blueprint=recording_blueprint(), web_port=web_port, grpc_port=grpc_port)
        output.__enter__()
        viewer = cls(output.rec, on_close=output.close, **kwargs)
        viewer.url = output.url
        viewer._output = output
        return viewer

    def wait(self) -> None:
        """After the loop, when serving: keep the web viewer up until Ctrl-C (then `close`)."""
        if self._output is not None:
            self._queue_drain()
            self._output.wait()

    # -- called from the recording loop: never blocks ------------------------------------------------------

    def camera(self, calibration: CameraCalibration, T_body_camera: Transform) -> None:
        """The static scene and the camera frustum; call once before the loop (logged at once)."""
        E.log_scene(self.rec, calibration, T_body_camera, model=True)

    def frame(self, image: np.ndarray, capture_ns: int, frame_id: int | None = None,
              truth: tuple[float, float] | None = None, prediction: E.FramePrediction | None = None) -> bool:
        """A camera frame (uint8 `(H, W)`), with the true and/or predicted target point, px.

        Returns:
            whether it was queued (False: rate-limited or queue full).
        """
        now = self.clock()
        if now - self._last_image < self.image_period_s:
            self.throttled += 1
            return False
        if self._queue.full():
            self.dropped += 1
            return False
        self._last_image = now
        # The caller may reuse its buffer: copy the frames that are sent (about 20 us for 320x320).
        return self._put(("frame", int(capture_ns), frame_id, np.array(image, dtype=np.uint8, copy=True), truth,
                          prediction))

    def pose(self, body: str, position: np.ndarray, quaternion: np.ndarray, time_ns: int) -> bool:
        """A drone's motion-capture pose (`target` or `observer`): position, m; quaternion `(x, y, z, w)`."""
        now = self.clock()
        if now - self._last_pose.get(body, -float("inf")) < self.pose_period_s:
            self.throttled += 1
            return False
        self._last_pose[body] = now
        return self._put(("pose", int(time_ns), body, np.array(position, float), np.array(quaternion, float)))

    def led(self, bitmask: int, time_ns: int) -> bool:
        """An `led.bitmask` command as sent."""
        return self._put(("led", int(time_ns), int(bitmask)))

    def setpoint(self, drone: str, position: np.ndarray, time_ns: int) -> bool:
        """A position setpoint (world frame, m)."""
        return self._put(("setpoint", int(time_ns), drone, np.array(position, float)))

    def scalar(self, name: str, value: float, time_ns: int) -> bool:
        """Any number as a time series under `/scalars/<name>`."""
        return self._put(("scalar", int(time_ns), name, float(value)))

    def _put(self, item: tuple) -> bool:
        if self._closed:
            return False
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            return False
        return True

    # -- background thread ---------------------------------------------------------------------------------

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            try:
                if item is _STOP:
                    return
                self._log(item)
                self.logged += 1
            except Exception:  # a viewer problem must never reach the recording loop
                if self.errors == 0:
                    log.exception("live viewer: could not log a %s update; viewer updates continue", item[0])
                self.errors += 1
            finally:
                self._queue.task_done()

    def _log(self, item: tuple) -> None:
        rr = import_rerun()
        kind, time_ns = item[0], item[1]
        if kind == "frame":
            _, _, frame_id, image, truth, prediction = item
            E.log_frame(self.rec, frame_id if frame_id is not None else self._frames, time_ns, image, truth, prediction)
            self._frames += 1
            return
        E.set_frame_time(self.rec, time_ns)
        if kind == "pose":
            _, _, body, position, quaternion = item
            E.log_pose(self.rec, body, position, quaternion)
            self._positions[body] = position
        elif kind == "led":
            bitmask = item[2]
            state = float(shared_state(bitmask))
            self.rec.log(E.LED_COMMAND, rr.Scalars(state))
            if bitmask != self._last_led:
                self.rec.log(E.LED_SWITCH, rr.Scalars(state))
            self._last_led = bitmask
        elif kind == "setpoint":
            _, _, drone, position = item
            self.rec.log(E.setpoint(drone), rr.Scalars(position))
            if drone in self._positions:
                self.rec.log(E.tracking_error(drone), rr.Scalars(float(np.linalg.norm(self._positions[drone] -
                                                                                       position))))
        elif kind == "scalar":
            self.rec.log(f"/scalars/{item[2]}", rr.Scalars(item[3]))

    def _queue_drain(self, timeout_s: float = 10.0) -> None:
        """Wait until the background thread has logged what is queued, then flush."""
        deadline = time.monotonic() + timeout_s
        while self._queue.unfinished_tasks and time.monotonic() < deadline:
            time.sleep(0.01)
        with contextlib.suppress(Exception):
            self.rec.flush()

    def close(self, timeout_s: float = 10.0) -> None:
        """Log what is queued (up to `timeout_s`), stop the thread, flush and close the sinks. Idempotent."""
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._queue.put(_STOP, timeout=0.1)
                break
            except queue.Full:
                if time.monotonic() > deadline:
                    break
        self._thread.join(max(0.0, deadline - time.monotonic()))
        with contextlib.suppress(Exception):
            self.rec.flush()
        if self._on_close is not None:
            self._on_close()

    def __enter__(self) -> LiveViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
