"""What both motion-capture clients share (`MotionCaptureMocap`, `SimMocap`): the context manager and `read`.

`MocapClient.read` returns the next frame with at least one body before a deadline: frames without bodies are
counted in `empty_frames` and skipped, frames with one in `frames`, and a deadline passing raises `LinkTimeout`.
A client says how it gets its next frame (`_next_frame`), whether it is open, and how to word the timeout.
"""

from __future__ import annotations

import time
from typing import Self

from cfkit.errors import LinkTimeout
from cfkit.io.ports import MocapFrame


class MocapClient:
    """The read loop and context manager of a motion-capture client (the `Mocap` port).

    Args:
        uri: what the user gave, for messages.
    """

    what = "motion capture"  # names the link in errors

    def __init__(self, uri: str):
        self.uri = uri
        self.frames = 0
        self.empty_frames = 0

    @property
    def is_open(self) -> bool:
        raise NotImplementedError

    def open(self, timeout_s: float = 5.0) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def read(self, timeout_s: float = 1.0) -> MocapFrame:
        """The next frame with at least one body.

        Raises:
            LinkTimeout: none within `timeout_s` (frames without bodies do not count).
            LinkLost: the link failed (how is the client's).
        """
        if not self.is_open:
            raise RuntimeError(f"{self.uri} is not open")
        deadline = time.monotonic() + timeout_s
        empty_before = self.empty_frames
        while True:
            frame = self._next_frame(deadline)
            if frame is None:
                raise LinkTimeout(self.what, self.uri, timeout_s, self._timeout_hint(self.empty_frames > empty_before))
            if self._counted(frame):
                return frame

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _counted(self, frame: MocapFrame) -> bool:
        """Count `frame`; whether it has a body."""
        if not frame.bodies:
            self.empty_frames += 1
            return False
        self.frames += 1
        return True

    def _next_frame(self, deadline: float) -> MocapFrame | None:
        """The next frame (bodies or not), None at the `time.monotonic()` deadline; raises `LinkLost`."""
        raise NotImplementedError

    def _timeout_hint(self, empty_frames_arrived: bool) -> str:
        """Why `read` timed out, for its `LinkTimeout`."""
        return "frames arrive but contain no rigid bodies" if empty_frames_arrived else "no frame"
