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


def above_target(office, distance, elevation_deg, leds):
    """Radiance of a level drone `distance` m away seen from `elevation_deg` above its PCB plane, on black."""
    e = np.deg2rad(elevation_deg)
    eye = np.array([-np.cos(e), 0.0, np.sin(e)]) * distance
    forward = -eye / distance
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    T_world_camera = Transform(np.column_stack([right, down, forward]), eye + np.array([0.0, 0.0, 1.0]))
    pose = Transform(np.eye(3), [0.0, 0.0, 1.0])
    return office.renderer.render(T_world_camera, [TargetView(pose, leds)], background=False).radiance


def test_a_lit_led_peaks_about_a_white_wall_at_half_a_metre_from_above(office):
    from cfkit.sim.renderer import led_emission, point_source_peak

    on = above_target(office, 0.5, 60.0, (True,) * 4)
    off = above_target(office, 0.5, 60.0, (False,) * 4)
    glow = (on - off).max()
    # 1.2 from straight above, times the emission at 60 degrees (0.89), plus the light on the mount under it.
    assert 1.0 < glow < 1.6, glow
    assert 0.3 < office.sensor.capture(on, 1, np.random.default_rng(0)).max() / 255 <= 1.0
    # An unresolved source: 1/d^2, flat where the LED's image outgrows the blur spot; dim from the side, hidden
    # from below.
    assert point_source_peak(1.0, 1.0) == pytest.approx(4 * point_source_peak(1.0, 2.0))
    assert point_source_peak(1.0, 0.15) == point_source_peak(1.0, 0.3)
    assert led_emission(np.pi / 2) == pytest.approx(1.0)
    assert 0.1 < led_emission(0.0) < 0.4
    assert led_emission(np.deg2rad(-15.0)) == 0.0


def test_from_below_the_lit_leds_still_light_their_drone(office):
    on = above_target(office, 0.4, -30.0, (True,) * 4)
    off = above_target(office, 0.4, -30.0, (False,) * 4)
    # No glow from below (the PCB hides the LEDs): nothing brighter than a white mount (albedo 0.78) in the most
    # light it can catch (1.5), but the motor mounts and arms catch their light.
    assert (on - off).max() <= 0.78 * 1.5 + 0.01
    assert (on - off).sum() > 0.3 * off.sum()


def test_a_light_is_washed_out_against_a_bright_background():
    from cfkit.sim.renderer import _add_glow

    dark, bright = np.zeros((40, 40), np.float32), np.full((40, 40), 5.0, np.float32)
    _add_glow(dark, np.array([[20.0, 20.0]]), np.array([1.0]))
    _add_glow(bright, np.array([[20.0, 20.0]]), np.array([1.0]))
    assert dark.max() == pytest.approx(1.0, abs=0.05)
    assert bright.max() - 5.0 < 0.2 * dark.max()


def test_every_room_has_led_like_lights_that_are_not_the_drone():
    from dataclasses import replace

    from cfkit.learn.gauges import top_hat_score
    from cfkit.sim.environments import environment_names, get_environment

    for name in environment_names():
        env = get_environment(name)
        dark_room = replace(env, lights=env.lights[:0],
                            billboards=tuple(replace(b, lights=b.lights[:0]) for b in env.billboards))
        lit, unlit = SceneRenderer(env), SceneRenderer(dark_room)
        rng = np.random.default_rng(1)
        scores = []
        for _ in range(15):
            scene = replace(sample_scene(lit, rng), exposure=1)
            T_world_camera = lit.camera_pose(scene)
            with_lights = lit.renderer.render(T_world_camera).radiance
            without = unlit.renderer.render(T_world_camera).radiance
            scores.append(top_hat_score(with_lights) - top_hat_score(without))
        # Bright dots a lit LED's size show in most views of every room, without any drone in them.
        assert np.mean(np.array(scores) > 0.3) > 0.5, (name, np.round(scores, 2))


def test_a_backdrop_replaces_the_room_and_the_drone_is_drawn_over_it(office):
    rng = np.random.default_rng(5)
    T_world_camera = random_camera(rng)
    view = TargetView(Transform(np.eye(3), place_in_view(office.calibration, T_world_camera, 160.0, 160.0, 0.5)))
    width, height = office.renderer.canvas_size
    flat = np.full((height, width), 0.4, np.float32)
    result = office.renderer.render(T_world_camera, [view], backdrop=flat, with_coverage=True)
    clear = result.coverage < 1e-6
    assert clear.mean() > 0.9 and np.allclose(result.radiance[clear], 0.4, atol=1e-4)  # no wall, light or object
    assert not np.allclose(result.radiance[result.coverage > 0.99], 0.4, atol=0.05)
    with pytest.raises(ValueError, match="backdrop"):
        office.renderer.render(T_world_camera, [view], backdrop=flat[:-1])


def test_other_drones_are_drawn_beside_the_scenes_target(office):
    scene = sample_scene(office, np.random.default_rng(6), distance_range_m=(0.5, 1.0), out_of_frame_margin=0.0)
    truth = office.ground_truth(scene)
    u, v = (40.0, 280.0) if truth.u > 160 else (280.0, 280.0)
    other = TargetView(Transform(np.eye(3), place_in_view(office.calibration, office.camera_pose(scene), u, v, 0.4)))
    alone = office.render(scene, np.random.default_rng(1))
    pair = office.render(scene, np.random.default_rng(1), (other,))
    changed = np.argwhere(alone != pair)
    assert len(changed) > 50 and np.hypot(changed[:, 1] - u, changed[:, 0] - v).max() < 60  # 0.1 m at 0.4 m: 46 px


def test_a_decoy_in_the_world_is_in_every_frame_and_not_in_the_ground_truth():
    from cfkit.leds import ALL_ON, led_states
    from cfkit.sim.world import SimWorld

    world = SimWorld("mocap-lab", seed=0)
    camera = world.scene_renderer.camera_pose(world.scene())
    truth = world.ground_truth()
    u, v = (60.0, 200.0) if truth.u > 160 else (260.0, 200.0)
    position = place_in_view(world.calibration, camera, u, v, 0.6)
    plain = world.scene()
    world.decoys.append(TargetView(Transform(np.eye(3), position), led_states(ALL_ON)))
    scene = world.scene()
    assert scene.others == tuple(world.decoys) and plain.others == ()
    rng = np.random.default_rng
    changed = np.argwhere(world.scene_renderer.render(plain, rng(1)) != world.scene_renderer.render(scene, rng(1)))
    assert len(changed) > 50 and np.hypot(changed[:, 1] - u, changed[:, 0] - v).max() < 60
    after = world.ground_truth()
    assert (after.u, after.v, after.visible) == (truth.u, truth.v, truth.visible)  # the label is the target's alone


def test_a_placed_decoy_stands_beside_the_target_across_the_line_of_sight_with_its_leds_lit():
    from cfkit.sim.world import SimWorld

    world = SimWorld("mocap-lab", seed=0)
    decoy = world.place_decoy(0.3, 0.1)
    target, observer = world.target.pose.translation, world.observer.pose.translation
    offset = decoy.T_world_body.translation - target
    sight = (target - observer)[:2]
    assert offset == pytest.approx([*(0.3 * np.array([-sight[1], sight[0]]) / np.linalg.norm(sight)), 0.1])
    assert decoy.leds == (True, True, True, True) and world.decoys == [decoy]
    np.testing.assert_array_equal(decoy.T_world_body.rotation, world.target.pose.rotation)
    u_target = world.ground_truth().u
    u_decoy = world.calibration.project(world.scene_renderer.camera_pose(world.scene()).inverse().apply(
        decoy.T_world_body.translation)[None])[0][0]
    assert u_decoy < u_target  # the observer's left is the image's left
