import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.errors import ConfigError, InputError
from cfkit.geometry import CameraCalibration, Transform, camera_extrinsics, target_image_point
from cfkit.geometry.frames import R_BODY_OPTICAL

CAL = CameraCalibration.aideck()


def test_aideck_defaults():
    assert (CAL.width, CAL.height, CAL.fx, CAL.fy, CAL.cx, CAL.cy) == (320, 320, 184.0, 184.0, 160.0, 160.0)
    assert CAL.dist[:2] == (-0.096, 0.021)


def plumb_bob(cal, p):
    """The plumb-bob model written out, independent of OpenCV."""
    x, y = p[:, 0] / p[:, 2], p[:, 1] / p[:, 2]
    k1, k2, p1, p2, k3 = cal.dist
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([cal.fx * xd + cal.cx, cal.fy * yd + cal.cy], axis=1)


def test_projection_matches_opencv_and_the_model_written_out():
    rng = np.random.default_rng(0)
    cal = CameraCalibration(320, 320, 184.0, 183.0, 161.0, 158.5, (-0.096, 0.021, 0.001, -0.0005, 0.002))
    p = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200), rng.uniform(0.5, 3, 200)])
    ours = cal.project(p)
    opencv, _ = cv2.projectPoints(p.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), cal.K, cal.dist_coeffs)
    np.testing.assert_allclose(ours, opencv.reshape(-1, 2), atol=1e-9)
    np.testing.assert_allclose(ours, plumb_bob(cal, p), atol=1e-6)


def test_points_behind_the_camera_do_not_project():
    uv = CAL.project(np.array([[0.1, 0.0, -1.0], [0.0, 0.0, 1.0]]))
    assert np.isnan(uv[0]).all()
    np.testing.assert_allclose(uv[1], [160.0, 160.0])


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 319), st.floats(0, 319), st.floats(0.2, 5.0))
def test_unproject_then_project_round_trips(u, v, depth):
    p = CAL.unproject(np.array([[u, v]]), depth)
    assert np.isclose(p[0, 2], depth)
    np.testing.assert_allclose(CAL.project(p)[0], [u, v], atol=1e-6)


def test_scaled_calibration_matches_resizing_the_image():
    # A point lands on the same spot of the content whether we project at 320 and resize, or project at 160.
    half = CAL.scaled(160, 160)
    p = np.array([[0.3, -0.2, 1.5], [-0.5, 0.4, 2.0]])
    uv320, uv160 = CAL.project(p), half.project(p)
    np.testing.assert_allclose(uv160, (uv320 + 0.5) * 0.5 - 0.5, atol=1e-9)
    # and with a real image: a bright dot rendered at 320 and resized lands where the scaled model says
    img = np.zeros((320, 320), np.float32)
    img[100:104, 200:204] = 1.0  # centre (201.5, 101.5)
    small = cv2.resize(img, (160, 160), interpolation=cv2.INTER_AREA)
    yy, xx = np.mgrid[:160, :160]
    centre = ((xx * small).sum() / small.sum(), (yy * small).sum() / small.sum())
    np.testing.assert_allclose(centre, ((201.5 + 0.5) / 2 - 0.5, (101.5 + 0.5) / 2 - 0.5), atol=1e-6)
    assert CameraCalibration.aideck(160) == half


def test_pixel_rays_agree_with_unproject():
    rays = CAL.pixel_rays
    assert rays.shape == (320, 320, 2)
    np.testing.assert_allclose(rays[10, 300], CAL.unproject(np.array([[300.0, 10.0]]))[0, :2])


def test_calibration_files_round_trip_and_bad_files_fail_clearly(tmp_path):
    for name in ("cal.yaml", "cal.json"):
        CAL.save(tmp_path / name)
        assert CameraCalibration.load(tmp_path / name) == CAL
    (tmp_path / "k.yaml").write_text(
        "width: 320\nheight: 320\nK: [184, 0, 160, 0, 184, 160, 0, 0, 1]\nD: [-0.1, 0.02]\n"
    )
    loaded = CameraCalibration.load(tmp_path / "k.yaml")
    assert loaded.fx == 184 and loaded.dist == (-0.1, 0.02, 0.0, 0.0, 0.0)
    (tmp_path / "bad.yaml").write_text("width: 320\nfocal: 3\n")
    with pytest.raises(InputError, match="unknown camera calibration keys"):
        CameraCalibration.load(tmp_path / "bad.yaml")
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(InputError, match="not a valid calibration file"):
        CameraCalibration.load(tmp_path / "broken.json")
    with pytest.raises(InputError, match="cannot read"):
        CameraCalibration.load(tmp_path / "missing.yaml")
    (tmp_path / "latin1.yaml").write_bytes(b"# cam\xe9ra\nwidth: 320\n")  # UnicodeDecodeError before
    with pytest.raises(InputError, match="not UTF-8 text"):
        CameraCalibration.load(tmp_path / "latin1.yaml")
    good = (tmp_path / "cal.yaml").read_text()
    # NaN was accepted, inf raised OverflowError, 320.5 was read as 320, a short K a ValueError on reshape.
    for last, message in [("fx: .nan", "must be finite"), ("width: 1.0e+999", "must be numbers"),
                          ("width: 320.5", "width is not a whole number"), ("dist: [a, b]", "distortion must be "
                          "numbers"), ("K: [1, 2]", "K must be 3x3")]:
        (tmp_path / "bad.yaml").write_text(f"{good}{last}\n")  # the last of a repeated key wins
        with pytest.raises(InputError, match=message):
            CameraCalibration.load(tmp_path / "bad.yaml")
    with pytest.raises(ConfigError):
        CameraCalibration(0, 320, 184, 184, 160, 160)


def test_extrinsics_put_the_optical_axis_along_body_x():
    T = camera_extrinsics(forward_m=0.025, up_m=-0.005)
    np.testing.assert_allclose(T.rotation @ [0, 0, 1], [1, 0, 0])  # optical z = body forward
    np.testing.assert_allclose(T.rotation @ [1, 0, 0], [0, -1, 0])  # optical x (right) = -body y (left)
    np.testing.assert_allclose(T.rotation @ [0, 1, 0], [0, 0, -1])  # optical y (down) = -body z (up)
    np.testing.assert_allclose(T.translation, [0.025, 0, -0.005])
    tilted = camera_extrinsics(pitch_down_deg=10)
    axis = tilted.rotation @ [0, 0, 1]
    assert axis[2] < 0 and np.isclose(np.rad2deg(np.arcsin(-axis[2])), 10)
    assert np.allclose(R_BODY_OPTICAL, camera_extrinsics().rotation)


def test_label_point_and_visibility():
    T_world_camera = Transform(R_BODY_OPTICAL, [0, 0, 1.0])  # looking along world +x
    targets = np.array([[1.0, 0, 1.0], [-1.0, 0, 1.0], [1.0, 5.0, 1.0], [0.05, 0, 1.0], [10.0, 0, 1.0]])
    uv, visible, distance = target_image_point(CAL, T_world_camera, targets, 0.1, 4.0)
    np.testing.assert_allclose(uv[0], [160, 160])
    assert visible.tolist() == [True, False, False, False, False]  # ahead; behind; off-image; too close; too far
    np.testing.assert_allclose(distance[[0, 3, 4]], [1.0, 0.05, 10.0])
