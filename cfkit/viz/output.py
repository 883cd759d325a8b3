"""Where a visualization goes: a `.rrd` file, Rerun's web viewer on 127.0.0.1, or both.

Each command logs to its own `rr.RecordingStream` (never the global one). The file is written under a
temporary name and renamed when complete, so a failed or interrupted run never leaves a half-written `.rrd`
where a complete one is expected.
"""

from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

from cfkit.errors import OutputError
from cfkit.files import check_parent_writable
from cfkit.viz import APPLICATION_ID, import_rerun
from cfkit.viz.server import DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, ViewerServer


def check_rrd_path(path: Path) -> Path:
    """A writable `.rrd` path (an existing file is replaced).

    Raises:
        OutputError: another suffix, a directory, a missing or read-only parent.
    """
    if path.suffix.lower() != ".rrd":
        raise OutputError(path, "expected a file ending in .rrd")
    if path.is_dir():
        raise OutputError(path, "it is a directory")
    check_parent_writable(path)
    return path


class ViewerOutput:
    """A recording stream with its sinks; a context manager.

    Args:
        save: `.rrd` file to write (overwritten if it exists), or None.
        serve: also host the web viewer on 127.0.0.1 (`ViewerServer`).
        blueprint: the default layout.
        web_port: web-viewer port when serving (0: any free port).
        grpc_port: gRPC port when serving (0: any free port).
        memory_limit: what the server keeps for late viewers.
        recording_id: Rerun recording id (default: a random UUID).
        connect: also stream to a running viewer or server at this gRPC URL (`rerun+http://HOST:PORT/proxy`).
    """

    def __init__(self, save: Path | None, serve: bool = False, blueprint=None, web_port: int = DEFAULT_WEB_PORT,
                 grpc_port: int = DEFAULT_GRPC_PORT, memory_limit: str = "1GiB", recording_id: str | None = None,
                 connect: str | None = None):
        if save is None and not serve and connect is None:
            raise ValueError("ViewerOutput needs a file to save, serve=True or a URL to connect to")
        self.connect = connect
        self.path = check_rrd_path(Path(save)) if save is not None else None
        self.server = ViewerServer(web_port, grpc_port, memory_limit) if serve else None
        self.blueprint = blueprint
        self.recording_id = recording_id or str(uuid.uuid4())
        self.rec = None
        self._partial = self.path.with_name(self.path.name + ".partial") if self.path else None
        self._finished = False

    def __enter__(self) -> ViewerOutput:
        rr = import_rerun()
        if self.server is not None:
            self.server.start()
        self.rec = rr.RecordingStream(APPLICATION_ID, recording_id=self.recording_id)
        self.rec.set_log_time_enabled(False)  # only the data's own timelines
        sinks = []
        if self._partial is not None:
            sinks.append(rr.FileSink(str(self._partial)))
        if self.server is not None:
            sinks.append(rr.GrpcSink(self.server.grpc_url))
        if self.connect is not None:
            sinks.append(rr.GrpcSink(self.connect))
        self.rec.set_sinks(*sinks, default_blueprint=self.blueprint)
        return self

    def finish(self) -> None:
        """Flush everything; the file is complete (and renamed into place) when this returns."""
        self.rec.flush()
        self.rec.disconnect()
        if self._partial is not None:
            self._partial.replace(self.path)
        self._finished = True

    @property
    def url(self) -> str | None:
        """The web viewer's address when serving."""
        return self.server.url if self.server is not None else None

    def wait(self) -> None:
        """When serving: block until Ctrl-C."""
        if self.server is not None:
            self.server.wait()

    def close(self) -> None:
        """Finish (if not done) and stop the server."""
        self.__exit__(None, None, None)

    def __exit__(self, exc_type, *exc: object) -> None:
        try:
            if exc_type is None and not self._finished:
                self.finish()
        finally:
            if not self._finished and self.rec is not None:
                with contextlib.suppress(Exception):
                    self.rec.disconnect()
            if self._partial is not None:
                self._partial.unlink(missing_ok=True)
            if self.server is not None:
                self.server.stop()
