"""The flight's camera thread on fakes: frames of another size than the calibration's are skipped and counted, and
too many in a row end the flight (the thread's loop runs on the test's thread, in virtual time)."""

from __future__ import annotations

import numpy as np
import pytest

from cfkit.flight.safety import CAMERA_LOST, SafetyLimits, SafetyMonitor
from cfkit.flight.streams import WRONG_SIZE_LIMIT, Notifier, Streams
from cfkit.geometry.camera import CameraCalibration
from cfkit.geometry.frames import camera_extrinsics
from tests.fakes.flight import FENCE, fake_ports
from tests.fakes.ports import FakeClock, FakeRecorder

HUGE = (4096, 4096)


def camera_streams(sizes: dict[int, tuple[int, int]], gone_after: int):
    """Streams of a 320x320 camera whose frames `sizes` have another size, gone after `gone_after` frames; the
    recorder and the reasons to land it reported."""
    clock = FakeClock()
    ports = fake_ports(clock, camera=True)
    ports.camera.sizes, ports.camera.gone_after = sizes, gone_after
    problems, recorder = [], FakeRecorder()
    streams = Streams(
        camera=ports.camera, mocap=ports.mocap, links={"target": ports.target, "observer": ports.observer},
        bodies={"target": "target", "observer": "observer"}, recorder=recorder,
        monitor=SafetyMonitor(SafetyLimits(*FENCE), ("target", "observer")), calibration=CameraCalibration.aideck(),
        T_body_camera=camera_extrinsics(), notify=Notifier(None), lost={}, on_lost=lambda role, why: None,
        on_problem=problems.append, since_ns=0, clock=clock,
    )
    return streams, recorder, problems


def test_a_few_frames_of_another_size_are_skipped_and_counted_and_the_flight_goes_on():
    wrong = {3: HUGE, 4: HUGE, 9: (320, 240)}
    streams, recorder, problems = camera_streams(wrong, gone_after=20)
    streams._camera_loop()
    assert recorder.frame_ids == [i for i in range(20) if i not in wrong]
    assert streams.frames == 17 and streams.wrong_size_frames == 3
    assert [p.reason for p in problems] == [CAMERA_LOST] and "closed the connection" in problems[0].detail


def test_a_camera_that_changes_its_size_for_good_ends_the_flight():
    # The first frame (which the checks before flight saw) of the calibration's size, every later one 4096x4096.
    streams, recorder, problems = camera_streams({i: HUGE for i in range(1, 1000)}, gone_after=1000)
    streams._camera_loop()  # returns by itself
    assert recorder.frame_ids == [0] and streams.wrong_size_frames == WRONG_SIZE_LIMIT
    assert len(problems) == 1 and problems[0].reason == CAMERA_LOST
    assert problems[0].detail == (f"the camera sends 4096x4096 frames, not the calibration's 320x320 "
                                  f"({WRONG_SIZE_LIMIT} in a row)")


def test_each_frame_is_recorded_with_the_targets_point_projected_from_the_latest_poses():
    streams, recorder, _ = camera_streams({}, gone_after=2)
    streams._camera_loop()  # no poses yet: the point is not known
    assert recorder.truths == [None, None]
    identity = np.array([0.0, 0.0, 0.0, 1.0])  # the observer looks along the world's x
    streams.poses = {"observer": (np.zeros(3), identity, 0.0), "target": (np.array([1.0, 0.0, 0.0]), identity, 0.0)}
    streams.camera.gone_after = 3
    streams._camera_loop()
    u, v = recorder.truths[-1]
    # 1 m ahead of the body, 5 mm above the camera: on the image's centre column, a little above its centre row
    assert u == pytest.approx(160.0) and 158.0 < v < 160.0 and streams.visible == 1
