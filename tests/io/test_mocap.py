import math
import os
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cfkit.errors import ConfigError, LinkTimeout
from cfkit.io.mocap import MotionCaptureMocap, parse_mocap_spec
from cfkit.io.ports import Mocap


def child_pids():
    """Live children of this process (Linux /proc), except multiprocessing's shared resource tracker (one per
    parent, started with the first spawned process and kept for the parent's lifetime)."""
    me, pids = str(os.getpid()), []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                status = (entry / "status").read_text()
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if b"resource_tracker" in cmdline:
                continue
            fields = dict(line.split(":\t", 1) for line in status.splitlines() if ":\t" in line)
            if fields.get("PPid", "").strip() == me and not fields.get("State", "").startswith("Z"):
                pids.append(int(entry.name))
    return pids


def test_mock_through_the_child_process():
    spec = "mock:cf1(1,2,3,0.7071068,0,0,0.7071068);cf2(0,0,1,1,0,0,0)?frequency=100"
    before = set(child_pids())
    with MotionCaptureMocap(spec) as mocap:
        assert isinstance(mocap, Mocap)
        assert mocap.pid in child_pids()
        frames = [mocap.read(1.0) for _ in range(20)]
    assert set(child_pids()) <= before
    first = frames[0]
    assert set(first.bodies) == {"cf1", "cf2"}
    cf1 = first.bodies["cf1"]
    np.testing.assert_allclose(cf1.position, [1, 2, 3], atol=1e-6)
    # The library's w, x, y, z become cfkit's (x, y, z, w): a 90-degree yaw.
    np.testing.assert_allclose(cf1.quaternion, [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-6)
    np.testing.assert_allclose(first.bodies["cf2"].quaternion, [0, 0, 0, 1])
    times = np.array([f.capture_time_ns for f in frames], dtype=np.int64)
    assert all(f.capture_time_ns == f.receive_time_ns for f in frames)
    assert np.all(np.diff(times) > 0)
    assert np.median(np.diff(times)) / 1e9 == pytest.approx(0.01, rel=0.3)  # the mock's 100 Hz


def test_default_mock_has_both_drones():
    with MotionCaptureMocap("mock") as mocap:
        bodies = mocap.read(1.0).bodies
    assert set(bodies) == {"target", "observer"}
    np.testing.assert_allclose(bodies["target"].position, [0.6, 0, 1], atol=1e-6)
    np.testing.assert_allclose(bodies["target"].quaternion, [0, 0, 1, 0])  # yaw pi: facing the observer


@pytest.mark.parametrize("kind", ["vicon", "optitrack"])
def test_blocking_backends_time_out_without_freezing_the_parent_and_leave_no_process(kind):
    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.wait(0.01):
            ticks.append(time.monotonic())

    before = set(child_pids())
    ticker = threading.Thread(target=tick)
    ticker.start()
    mocap = MotionCaptureMocap(f"{kind}://127.0.0.1")
    start = time.monotonic()
    try:
        with pytest.raises(LinkTimeout, match=rf"{kind}://127.0.0.1 did not answer within 0.6 s \(no server"):
            mocap.open(timeout_s=0.6)
        elapsed = time.monotonic() - start
    finally:
        stop.set()
        ticker.join()
    assert elapsed < 1.6
    # The library blocked its own interpreter, not ours: the parent's thread kept running throughout.
    assert len(ticks) > 30
    assert mocap.pid is None and set(child_pids()) <= before


def test_vrpn_empty_frames_count_as_no_data():
    start = time.monotonic()
    with pytest.raises(LinkTimeout, match="no rigid bodies"):
        MotionCaptureMocap("vrpn://127.0.0.1").open(timeout_s=1.6)  # vrpn's connect itself takes ~1 s
    assert time.monotonic() - start < 3.0


def test_qualisys_refusal_is_reported_at_once():
    start = time.monotonic()
    with pytest.raises(LinkTimeout, match="QTM"):
        MotionCaptureMocap("qualisys://127.0.0.1:1").open(timeout_s=5.0)
    assert time.monotonic() - start < 2.0


def test_untracked_bodies_are_dropped_not_passed_on():
    mocap = MotionCaptureMocap("mock")
    nan = float("nan")
    frame = mocap._frame(("frame", 5, [("a", nan, nan, nan, 0, 0, 0, 1), ("b", 1, 2, 3, 0, 0, 0, 1)]))
    assert set(frame.bodies) == {"b"} and frame.capture_time_ns == 5
    empty = mocap._frame(("frame", 6, [("a", nan, 0, 0, 0, 0, 0, 1)]))
    assert empty.bodies == {} and not mocap._counted(empty) and mocap.empty_frames == 1


def test_spec_parsing():
    assert parse_mocap_spec("vicon://10.0.0.5") == ("vicon", {"hostname": "10.0.0.5"})
    assert parse_mocap_spec("qualisys://qtm.local:22223") == ("qualisys", {"hostname": "qtm.local", "port": "22223"})
    assert parse_mocap_spec("vrpn://host:3883") == ("vrpn", {"hostname": "host:3883"})
    assert parse_mocap_spec("optitrack://10.0.0.2?interface_ip=10.0.0.5") == (
        "optitrack", {"hostname": "10.0.0.2", "interface_ip": "10.0.0.5"})
    kind, config = parse_mocap_spec("mock:a(1,2,3,1,0,0,0)?frequency=200")
    assert kind == "mock" and config == {"rigid_bodies": "a(1,2,3,1,0,0,0)", "frequency": "200"}
    for bad, message in [("vicon://", "malformed"), ("vicon://h:801", "no port"), ("kinect://h", "unknown backend"),
                         ("mock:a(1,2)", "NAME"), ("vicon://h?colour=red", "unknown option"),
                         ("optitrack://h/path", "malformed")]:
        with pytest.raises(ConfigError, match=message):
            MotionCaptureMocap(bad)


def test_read_before_open_and_double_close():
    mocap = MotionCaptureMocap("mock")
    with pytest.raises(RuntimeError):
        mocap.read(0.01)
    mocap.close()
    mocap.close()
