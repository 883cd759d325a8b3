"""Rerun's web viewer and gRPC server, bound to 127.0.0.1 only.

`rr.serve_grpc` and `rr.serve_web_viewer` always listen on 0.0.0.0, so the server is the `rerun` binary of
the rerun-sdk wheel run as `rerun --serve-web --bind 127.0.0.1 --port GRPC --web-viewer-port WEB`; the
SDK connects to it as a client. A browser needs both ports (tunnel both to reach it from another machine:
`ssh -L 9090:127.0.0.1:9090 -L 9876:127.0.0.1:9876 host`).
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import quote

from cfkit.errors import CfkitError, ConfigError

BIND = "127.0.0.1"
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876
STARTUP_TIMEOUT_S = 30.0


class ViewerServerError(CfkitError):
    """The Rerun viewer server could not be started or stopped working (the run failed: exit code 1)."""

    exit_code = 1


def rerun_binary() -> Path:
    """The `rerun` executable shipped in the rerun-sdk wheel (or `$RERUN_CLI_PATH`)."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return Path(override)
    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        from cfkit.viz import RerunMissing

        raise RerunMissing()
    binary = Path(spec.origin).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    if not binary.is_file():
        raise ViewerServerError(f"the rerun-sdk installation has no viewer binary at {binary}")
    return binary


def free_port() -> int:
    """A TCP port that nothing on 127.0.0.1 listens on right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((BIND, 0))
        return s.getsockname()[1]


def _check_port_free(port: int, option: str) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((BIND, port))
        except OSError as exc:
            raise ConfigError(f"port {port} on {BIND} is in use ({exc.strerror}); choose another with {option}") \
                from exc


def _accepts(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(0.5)
        return s.connect_ex((BIND, port)) == 0


def _alive(pid: int) -> bool:
    """Whether the child `pid` has not exited yet; it is left for Popen to reap."""
    try:
        return os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT) is None
    except ChildProcessError:  # reaped already
        return False


def _die_with_parent() -> None:  # pragma: no cover - runs in the child between fork and exec
    # Linux: the server goes when cfkit goes, even after kill -9, instead of listening on forever.
    with contextlib.suppress(Exception):
        import ctypes
        import signal

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class ViewerServer:
    """Rerun's web viewer and gRPC proxy in a child process, listening on 127.0.0.1 only.

    Args:
        web_port: port of the web viewer (the page the browser opens); 0 picks a free one.
        grpc_port: port of the gRPC proxy the SDK and the viewer connect to; 0 picks a free one.
        memory_limit: how much logged data the server keeps for viewers that connect later (Rerun syntax,
            `1GiB`, `25%`); beyond it the oldest data is dropped.
    """

    def __init__(self, web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT,
                 memory_limit: str = "1GiB"):
        self.web_port = web_port
        self.grpc_port = grpc_port
        self.memory_limit = memory_limit
        self.process: subprocess.Popen | None = None
        self._log = None

    @property
    def grpc_url(self) -> str:
        """Where the SDK sends data (`rerun+http://127.0.0.1:PORT/proxy`)."""
        return f"rerun+http://{BIND}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The address to open in a browser."""
        return f"http://{BIND}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def __enter__(self) -> ViewerServer:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def start(self, timeout_s: float = STARTUP_TIMEOUT_S) -> None:
        """Start the server and wait until both ports accept connections.

        Raises:
            ConfigError: a requested port is in use.
            ViewerServerError: the server exited or did not come up in time.
        """
        self.web_port = self.web_port or free_port()
        self.grpc_port = self.grpc_port or free_port()
        if self.web_port == self.grpc_port:
            raise ConfigError(f"the web viewer and gRPC ports must differ, both are {self.web_port}")
        _check_port_free(self.web_port, "--port")
        _check_port_free(self.grpc_port, "--grpc-port")
        command = [str(rerun_binary()), "--serve-web", "--bind", BIND, "--port", str(self.grpc_port),
                   "--web-viewer-port", str(self.web_port), "--server-memory-limit", self.memory_limit]
        self._log = tempfile.TemporaryFile()  # noqa: SIM115 - closed in stop(); a file, so the child never blocks
        self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=self._log, stderr=subprocess.STDOUT,
                                        preexec_fn=_die_with_parent if sys.platform.startswith("linux") else None)
        deadline = time.monotonic() + timeout_s
        while True:
            if self.process.poll() is not None:
                tail = self._log_tail()
                self.stop()
                raise ViewerServerError(f"the Rerun viewer server exited at start (code {self.process.returncode})"
                                        f"{': ' + tail if tail else ''}")
            if _accepts(self.grpc_port) and _accepts(self.web_port):
                return
            if time.monotonic() > deadline:
                self.stop()
                raise ViewerServerError(f"the Rerun viewer server did not listen on {BIND}:{self.web_port} and "
                                        f":{self.grpc_port} within {timeout_s:g} s")
            time.sleep(0.05)

    def _log_tail(self) -> str:
        if self._log is None:
            return ""
        self._log.seek(0)
        lines = [line.strip() for line in self._log.read().decode(errors="replace").splitlines() if line.strip()]
        return lines[-1][-200:] if lines else ""

    @property
    def running(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def wait(self) -> None:
        """Block until Ctrl-C (or until the server exits by itself)."""
        # Sleep and look at the child without reaping it, rather than Popen.wait or poll: a Ctrl-C that lands
        # between their taking and their releasing of Popen's internal lock leaves it taken, and stop() can then
        # never reap the server (a traceback after Ctrl-C, seen on a loaded 2-core machine).
        try:
            while self.process is not None and self.process.returncode is None and _alive(self.process.pid):
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass

    def stop(self) -> None:
        """Stop the server (idempotent)."""
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=5)
        if self._log is not None:
            self._log.close()
            self._log = None
