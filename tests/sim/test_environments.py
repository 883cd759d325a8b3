import numpy as np
import pytest

from cfkit.errors import ConfigError
from cfkit.sim.environments import environment_names, get_environment
from cfkit.sim.world import SimWorld


def test_at_least_three_distinct_rooms():
    names = environment_names()
    assert len(names) >= 3 and len(set(names)) == len(names)
    atlases = [get_environment(n).atlas_levels[2] for n in names]
    assert all(np.isfinite(a).all() and a.min() >= 0 for a in atlases)
    sizes = {tuple(get_environment(n).room_max) for n in names}
    assert len(sizes) == len(names)


@pytest.mark.parametrize("name", environment_names())
def test_rooms_hold_distractors_brighter_than_any_wall(name):
    env = get_environment(name)
    atlas = env.atlas_levels[0]
    assert atlas.max() > 4.0  # lamps, windows, strobe rings
    assert len(env.billboards) >= 5
    assert np.all(env.flight_min < env.flight_max)
    assert np.all(env.flight_min > env.room_min) and np.all(env.flight_max < env.room_max)


def test_rooms_are_the_same_every_time():
    get_environment.cache_clear()
    a = get_environment("office").atlas_levels[1].copy()
    get_environment.cache_clear()
    np.testing.assert_array_equal(a, get_environment("office").atlas_levels[1])


def test_unknown_room_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown environment"):
        get_environment("moon")


def test_world_steps_and_renders_deterministically():
    def run(seed):
        world = SimWorld("warehouse", seed=seed)
        world.target.set_position_setpoint(world.target.state.position + np.array([0, 0.5, 0.2]))
        frames = []
        for _ in range(5):
            world.step(1 / 30)
            frames.append(world.render())
        return frames, world.ground_truth()

    (a, truth), (b, _) = run(3), run(3)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert truth.visible and 1.0 < truth.distance_m < 1.3  # the target starts 1.2 m ahead of the camera
