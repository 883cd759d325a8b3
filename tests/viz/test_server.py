"""Rerun's web viewer is served on 127.0.0.1 only, starts, answers and stops."""

import os
import signal
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlparse

import psutil
import pytest

from cfkit.errors import ConfigError
from cfkit.viz.server import ViewerServer, free_port
from tests.sim.helpers import AS_A_BACKGROUND_JOB

ROOT = Path(__file__).resolve().parents[2]


def listening(pid: int) -> set[tuple[str, int]]:
    return {(c.laddr.ip, c.laddr.port) for c in psutil.Process(pid).net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN}


def test_the_server_binds_only_loopback_answers_and_stops():
    with ViewerServer(web_port=0, grpc_port=0) as server:
        pid = server.process.pid
        assert listening(pid) == {("127.0.0.1", server.web_port), ("127.0.0.1", server.grpc_port)}
        with urllib.request.urlopen(f"http://127.0.0.1:{server.web_port}/", timeout=10) as page:
            assert page.status == 200 and b"<html" in page.read(4096).lower()
        assert server.url.startswith(f"http://127.0.0.1:{server.web_port}/?url=")
        assert unquote(server.url.split("url=")[1]) == f"rerun+http://127.0.0.1:{server.grpc_port}/proxy"
    assert not server.running and not psutil.pid_exists(pid)  # stopped and reaped


def test_a_port_in_use_is_a_one_line_error():
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ConfigError, match=f"port {port}"):
            ViewerServer(web_port=port, grpc_port=0).start()


_CLI = (AS_A_BACKGROUND_JOB + "import sys; import tests.viz.conftest; "  # the conftest registers replay
        "from cfkit.cli import main; sys.exit(main(sys.argv[1:]))")


def _serve_replay(recording: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", _CLI, "replay", str(recording), "--serve", "--port", "0",
                             "--grpc-port", "0"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "CI": "1"})


def test_replay_serve_prints_the_url_binds_loopback_and_stops_on_ctrl_c(recording):
    process = _serve_replay(recording)
    url = None
    lines: list[str] = []
    found = threading.Event()

    def read():
        nonlocal url
        for line in process.stdout:
            lines.append(line)
            if "serving the Rerun web viewer at" in line:
                url = line.split(" at ", 1)[1].strip()
                found.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        assert found.wait(90), (lines, process.stderr.read() if process.poll() is not None else "")
        web_port = urlparse(url).port
        grpc_port = urlparse(parse_qs(urlparse(url).query)["url"][0]).port
        servers = psutil.Process(process.pid).children(recursive=True)
        sockets = set().union(*(listening(child.pid) for child in servers))
        assert sockets == {("127.0.0.1", web_port), ("127.0.0.1", grpc_port)}
        with urllib.request.urlopen(f"http://127.0.0.1:{web_port}/", timeout=10) as page:
            assert page.status == 200
        process.send_signal(signal.SIGINT)
        assert process.wait(30) == 0, process.stderr.read()
        reader.join(10)
        assert any("stopped the viewer" in line for line in lines)
        for child in servers:
            assert not child.is_running() or child.status() == psutil.STATUS_ZOMBIE
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_ctrl_c_the_moment_the_url_is_printed_still_stops_the_viewer_cleanly(recording):
    # The interrupt lands while the URL lines are printed or as the wait begins: before the fix, a loaded machine
    # saw "interrupted" (130), or a traceback from a server Popen could no longer reap (1).
    process = _serve_replay(recording)
    try:
        for line in process.stdout:
            if "serving the Rerun web viewer at" in line:
                process.send_signal(signal.SIGINT)
                break
        assert process.wait(30) == 0, process.stderr.read()
        assert "stopped the viewer" in process.stdout.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()


def test_free_port_is_free():
    import socket

    port = free_port()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))
