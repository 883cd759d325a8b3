from dataclasses import replace

import numpy as np
import pytest

from cfkit.geometry import Transform, quat_from_euler, quat_to_matrix
from cfkit.geometry.frames import R_BODY_OPTICAL
from cfkit.sim.renderer import TargetView
from cfkit.sim.scene import SceneRenderer, place_in_view, sample_scene


@pytest.fixture(scope="module")
def office():
    return SceneRenderer("office")


def random_camera(rng):
    q = quat_from_euler(rng.normal(0, 0.05), rng.normal(0, 0.05), rng.uniform(-np.pi, np.pi))
    return Transform(quat_to_matrix(q) @ R_BODY_OPTICAL, [0.0, 0.0, 1.0])


def centroid_error(sr, rng, distance):
    T_world_camera = random_camera(rng)
    position = place_in_view(sr.calibration, T_world_camera, rng.uniform(50, 270), rng.uniform(50, 270), distance)
    attitude = quat_from_euler(*rng.normal(0, 0.2, 2), rng.uniform(-np.pi, np.pi))
    result = sr.renderer.render(T_world_camera, [TargetView(Transform(quat_to_matrix(attitude), position))],
                                background=False, with_coverage=True)
    c = result.coverage
    yy, xx = np.mgrid[: c.shape[0], : c.shape[1]]
    centroid = np.array([(xx * c).sum(), (yy * c).sum()]) / c.sum()
    projected = sr.calibration.project(T_world_camera.inverse().apply(position)[None])[0]
    return float(np.hypot(*(centroid - projected)))


def test_rendered_target_centre_is_the_projected_origin(office):
    # Through the lens distortion, at 0.6-2 m: the drone's silhouette is centred on its projected origin.
    rng = np.random.default_rng(0)
    errors = [centroid_error(office, rng, rng.uniform(0.6, 2.0)) for _ in range(120)]
    assert max(errors) < 1.5, max(errors)
    assert np.median(errors) < 0.5


def test_close_up_the_silhouette_shifts_only_by_perspective(office):
    # Closer, the near half of the drone looks bigger (as on a real one) but stays within its own size.
    rng = np.random.default_rng(1)
    for _ in range(30):
        distance = rng.uniform(0.2, 0.6)
        apparent_px = office.calibration.fx * 0.12 / distance
        assert centroid_error(office, rng, distance) < 0.15 * apparent_px


def test_switching_leds_changes_pixels_only_near_the_target(office):
    rng = np.random.default_rng(3)
    for _ in range(8):
        scene = sample_scene(office, rng, distance_range_m=(0.4, 2.0), out_of_frame_margin=0.0)
        on = office.render(replace(scene, leds=(True,) * 4), np.random.default_rng(9))
        off = office.render(replace(scene, leds=(False,) * 4), np.random.default_rng(9))
        changed = np.argwhere(on != off)
        truth = office.ground_truth(scene)
        if not truth.visible:
            continue
        assert len(changed) > 0, "lit LEDs must show"
        radius_px = office.calibration.fx * 0.06 / truth.distance_m + 12  # drone half-size + glow
        distances = np.hypot(changed[:, 1] - truth.u, changed[:, 0] - truth.v)
        assert distances.max() < radius_px
        assert on.astype(int).sum() > off.astype(int).sum()  # lit LEDs add light


def test_same_seed_same_frames_different_seed_different_frames(office):
    def frames(seed):
        rng = np.random.default_rng(seed)
        return [office.render(sample_scene(office, rng), rng) for _ in range(3)]

    a, b, c = frames(5), frames(5), frames(6)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not np.array_equal(a[0], c[0])


def test_frames_are_uint8_320_and_lamps_clip(office):
    rng = np.random.default_rng(2)
    frames = [office.render(sample_scene(office, rng), rng) for _ in range(10)]
    assert all(f.dtype == np.uint8 and f.shape == (320, 320) for f in frames)
    assert max(int(f.max()) for f in frames) == 255  # lamps and windows saturate
    assert min(int(f.min()) for f in frames) < 40  # shadows stay dark


def test_exposure_settings_order_brightness(office):
    rng = np.random.default_rng(4)
    scene = sample_scene(office, rng)
    means = [office.render(replace(scene, exposure=e), np.random.default_rng(0)).mean()
             for e in range(3)]
    assert means[0] < means[1] < means[2]


def test_vignetting_darkens_the_corners(office):
    flat = np.full((320, 320), 0.5, np.float32)
    frame = office.sensor.capture(flat, 1, np.random.default_rng(0))
    assert frame[150:170, 150:170].mean() > 2 * frame[:20, :20].mean()


def test_motion_blur_smears_the_target_by_its_image_motion(office):
    rng = np.random.default_rng(8)
    T_world_camera = random_camera(rng)
    distance, speed, exposure_s = 0.8, 2.0, 0.02
    position = place_in_view(office.calibration, T_world_camera, 160, 160, distance)
    pose = Transform(np.eye(3), position)
    still = office.renderer.render(T_world_camera, [TargetView(pose)], background=False, with_coverage=True)
    right = T_world_camera.apply_vector([1.0, 0, 0])  # camera x axis in the world
    moving = office.renderer.render(T_world_camera, [TargetView(pose, velocity_world=right * speed)],
                                    background=False, with_coverage=True, exposure_s=exposure_s)

    def spread(c):
        profile = c.sum(axis=0)
        x = np.arange(len(profile))
        mean = (x * profile).sum() / profile.sum()
        return ((x - mean) ** 2 * profile).sum() / profile.sum()

    # A box blur of length L adds L^2 / 12 to the variance of the silhouette's profile.
    blur_px = np.sqrt(12 * (spread(moving.coverage) - spread(still.coverage)))
    expected_px = office.calibration.fx * speed * exposure_s / distance
    assert abs(blur_px - expected_px) < 0.2 * expected_px
    assert np.isclose(moving.coverage.sum(), still.coverage.sum(), rtol=0.02)  # blur moves, never adds


def test_two_threads_rendering_at_once_get_the_frames_of_a_serial_run(office):
    # `cfkit sim serve --onboard-model` renders for the AI-deck stream and the simulated GAP8 at the same time.
    from concurrent.futures import ThreadPoolExecutor

    scenes = [sample_scene(office, np.random.default_rng(seed)) for seed in (11, 12)]
    expected = [office.render(scene, np.random.default_rng(1)) for scene in scenes]

    def render_often(i: int) -> bool:
        return all(np.array_equal(office.render(scenes[i], np.random.default_rng(1)), expected[i]) for _ in range(12))

    with ThreadPoolExecutor(2) as pool:
        assert all(pool.map(render_often, [0, 1, 0, 1]))
