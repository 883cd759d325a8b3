"""The child process behind `MotionCaptureMocap`: runs the `motioncapture` library and pipes frames back.

Kept apart (stdlib and motioncapture only) so that the spawned interpreter imports as little as possible.
The parent runs it in its own process because the library's vicon and optitrack `connect()` block without
releasing the GIL when no server answers, which would freeze the parent interpreter, every thread included.

Messages to the parent (pickled tuples over a `multiprocessing` pipe):
    ("ready",)                           connect() returned
    ("error", message)                   connect() or waitForNextFrame() raised
    ("frame", time_ns, bodies)           bodies = [(name, x, y, z, qx, qy, qz, qw), ...] (maybe empty)
"""

from __future__ import annotations

import contextlib
import time
from multiprocessing.connection import Connection


def run(kind: str, config: dict[str, str], conn: Connection) -> None:
    """Connect and stream until the parent closes its end of the pipe."""
    try:
        import motioncapture

        mc = motioncapture.connect(kind, config)
        conn.send(("ready",))
        while True:
            mc.waitForNextFrame()
            time_ns = time.time_ns()  # the Python binding exposes no mocap timestamp: stamp on receipt
            bodies = []
            for name, body in mc.rigidBodies.items():
                p, q = body.position, body.rotation
                bodies.append((str(name), float(p[0]), float(p[1]), float(p[2]), q.x, q.y, q.z, q.w))
            conn.send(("frame", time_ns, bodies))
    except (BrokenPipeError, EOFError, ConnectionResetError):
        return  # the parent is gone or closed the pipe
    except Exception as exc:  # whatever the C++ library raised: report it to the parent, which decides
        with contextlib.suppress(OSError):
            conn.send(("error", str(exc) or type(exc).__name__))
