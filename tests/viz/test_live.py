"""`LiveViewer`: never blocks the caller, drops when the viewer falls behind, throttles images."""

import threading
import time
from pathlib import Path

import numpy as np
import pytest

from cfkit.errors import ConfigError
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.transforms import Transform
from cfkit.viz import entities as E
from cfkit.viz.live import LiveViewer, ViewerTarget
from tests.viz.rrd import Rrd

IMAGE = np.arange(320 * 320, dtype=np.uint32).astype(np.uint8).reshape(320, 320)
Q = np.array([0.0, 0.0, 0.0, 1.0])


class StuckStream:
    """A recording stream whose viewer has stopped reading: every log waits until released."""

    def __init__(self):
        self.release = threading.Event()
        self.entered = threading.Event()
        self.logged = []

    def set_time(self, *args, **kwargs):
        pass

    def disable_timeline(self, *args):
        pass

    def log(self, path, *args, **kwargs):
        self.entered.set()
        assert self.release.wait(10)
        self.logged.append(path)

    def flush(self):
        pass


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_a_burst_never_waits_for_a_stuck_viewer():
    stream, clock = StuckStream(), FakeClock()
    viewer = LiveViewer(stream, queue_size=32, clock=clock)
    try:
        durations = []
        for i in range(3000):
            clock.now += 0.2  # slower than every rate limit: nothing is throttled, so the queue must fill
            start = time.perf_counter()
            viewer.frame(IMAGE, i * 200_000_000, i)
            viewer.pose("target", [i, 0, 0], Q, i)
            viewer.setpoint("observer", [0, 0, 1], i)
            durations.append(time.perf_counter() - start)
        assert stream.entered.wait(5)
        durations = np.array(durations) / 3  # per call
        # A blocking put would hang here for good; a non-blocking one returns in microseconds.
        assert np.percentile(durations, 99) < 1e-3 and durations.max() < 0.02, durations.max()
        assert viewer.dropped > 3 * 3000 - 32 - 10  # everything beyond the queue (and the one being logged)
        assert viewer.throttled == 0
    finally:
        stream.release.set()
        viewer.close()
    assert len(stream.logged) < 3 * 40  # only what fit in the queue was ever logged


def test_images_are_throttled_to_10_hz_and_poses_to_30_hz(tmp_path):
    clock = FakeClock()
    out = tmp_path / "live.rrd"
    viewer = LiveViewer.open(save=out, clock=clock)
    viewer.camera(CameraCalibration.aideck(), Transform.identity())
    sent_images = []
    for i in range(300):  # 3 s at 100 Hz
        clock.now = i / 100
        t = 1_704_067_200_000_000_000 + i * 10_000_000
        if viewer.frame(IMAGE, t, i, truth=(160.0, 100.0)):
            sent_images.append(clock.now)
        viewer.pose("target", [i / 100, 0, 1], Q, t)
        viewer.pose("observer", [0, 0, 1], Q, t)
    viewer.led(0x80 | 0x3F, 1_704_067_200_000_000_000)
    viewer.led(0x80 | 0x3F, 1_704_067_201_000_000_000)
    viewer.led(0x80, 1_704_067_202_000_000_000)
    viewer.setpoint("target", [1.0, 0, 1], 1_704_067_202_500_000_000)
    viewer.scalar("link/rssi", -40.0, 1_704_067_202_500_000_000)
    viewer.close()
    assert viewer.dropped == 0 and viewer.errors == 0
    gaps = np.diff(sent_images)
    assert 28 <= len(sent_images) <= 31 and gaps.min() >= 0.1 - 1e-9
    rrd = Rrd(out)
    assert rrd.rows(E.IMAGE) == len(sent_images)
    assert rrd.rows(E.TRUTH) == len(sent_images)
    np.testing.assert_array_equal(rrd.times(E.IMAGE, E.TIMELINE_FRAME)[:3], [0, 10, 20])
    for body in E.DRONES:
        times = rrd.times(E.body(body), E.TIMELINE_TIME)
        assert 60 <= len(times) <= 91 and np.diff(times).min() >= 1e9 / 30  # at most 30 Hz of a 100 Hz stream
        assert E.TIMELINE_FRAME not in rrd.table(E.body(body)).column_names  # poses are not frames
    assert rrd.rows(E.LED_COMMAND) == 3 and rrd.rows(E.LED_SWITCH) == 2  # the repeated command is no switch
    last_pose = np.array(rrd.column(E.body("target"), "Transform3D:translation", E.TIMELINE_TIME)[-1][0])
    np.testing.assert_allclose(rrd.scalars(E.tracking_error("target"), E.TIMELINE_TIME).ravel(),
                               [np.linalg.norm(last_pose - [1.0, 0, 1])])  # against the latest pose
    assert rrd.rows("/scalars/link/rssi") == 1
    assert rrd.static(E.CAMERA, "Pinhole:resolution") == [[320, 320]]


def test_with_a_real_stream_calls_stay_fast(tmp_path):
    viewer = LiveViewer.open(save=tmp_path / "fast.rrd")
    durations = []
    try:
        for i in range(2000):
            start = time.perf_counter()
            viewer.frame(IMAGE, i * 1_000_000, i)
            viewer.pose("target", [i, 0, 0], Q, i * 1_000_000)
            durations.append(time.perf_counter() - start)
            time.sleep(0.0002)  # a recording loop waits on its devices most of the time
    finally:
        viewer.close()
    assert np.median(durations) < 2e-4 and np.percentile(durations, 99) < 2e-3


def test_close_is_idempotent_and_later_calls_are_ignored(tmp_path):
    viewer = LiveViewer.open(save=tmp_path / "x.rrd")
    viewer.close()
    viewer.close()
    assert viewer.frame(IMAGE, 0) is False and viewer.led(1, 0) is False
    assert (tmp_path / "x.rrd").is_file()


def test_open_needs_a_destination():
    with pytest.raises(ValueError):
        LiveViewer.open()


@pytest.mark.parametrize(
    ("text", "target"),
    [
        ("serve", ViewerTarget(serve=True)),
        ("out/live.rrd", ViewerTarget(save=Path("out/live.rrd"))),
        ("rerun+http://127.0.0.1:9876/proxy", ViewerTarget(connect="rerun+http://127.0.0.1:9876/proxy")),
    ],
)
def test_a_rerun_target_is_a_served_viewer_a_file_or_a_running_viewer(text, target):
    assert ViewerTarget.parse(text) == target


def test_any_other_rerun_target_is_refused_with_the_choices():
    with pytest.raises(ConfigError, match=r"expected serve, a FILE\.rrd or a rerun"):
        ViewerTarget.parse("live.png")
