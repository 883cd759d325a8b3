import numpy as np
import pytest

from cfkit.errors import ConfigError
from cfkit.geometry.camera import CameraCalibration
from cfkit.sim.environments import environment_names
from cfkit.sim.synthetic import (
    MIN_SEPARATION_PX_AT_320,
    MultiConfig,
    SyntheticConfig,
    render_multi,
    render_synthetic,
    synthetic_backdrop,
)


@pytest.fixture(scope="module")
def synthetic():
    return render_synthetic(SyntheticConfig(count=30, size=96, seed=3))


@pytest.fixture(scope="module")
def multi():
    return render_multi(MultiConfig(count=12, targets=3, size=96, seed=1))


def test_the_same_seed_gives_the_same_frames_whatever_the_workers(synthetic):
    again = render_synthetic(SyntheticConfig(count=30, size=96, seed=3, workers=2))  # two chunks of frames
    assert again.images.tobytes() == synthetic.images.tobytes()
    assert all(np.array_equal(again.labels[k], synthetic.labels[k]) for k in synthetic.labels)
    other = render_synthetic(SyntheticConfig(count=3, size=96, seed=4))
    assert not np.array_equal(other.images, synthetic.images[:3])
    assert np.array_equal(render_synthetic(SyntheticConfig(count=3, size=96, seed=3)).images, synthetic.images[:3])


def test_every_synthetic_frame_holds_the_drone_in_view_and_labelled_as_a_dataset_is(synthetic):
    labels, calibration = synthetic.labels, synthetic.calibration
    assert synthetic.images.shape == (30, 96, 96) and synthetic.images.dtype == np.uint8
    assert calibration == CameraCalibration.aideck().scaled(96, 96)
    assert labels["visible"].all() and set(labels["led"].tolist()) == {0, 1}
    assert ((labels["distance"] >= 0.2) & (labels["distance"] <= 2.0)).all()
    assert set(labels["exposure"].tolist()) <= {0, 1, 2} and labels["pose"].shape == (30, 7)
    # The label point is the target's origin, where its pose in the camera frame projects at the frames' size.
    uv = calibration.project(labels["pose"][:, :3].astype(np.float64))
    assert np.abs(uv - np.column_stack([labels["u"], labels["v"]])).max() < 0.01
    assert np.allclose(np.linalg.norm(labels["pose"][:, :3], axis=1), labels["distance"], atol=1e-5)
    assert synthetic.synthetic and synthetic.targets is None and synthetic.settings["command"] == "cfkit sim synthetic"
    assert sum(source["frames"] for source in synthetic.sources) == 30


def test_the_led_share_and_the_distance_range_are_the_configs():
    lit = render_synthetic(SyntheticConfig(count=4, size=32, led_on_fraction=1.0, distance_range_m=(1.0, 1.1)))
    assert (lit.labels["led"] == 1).all() and (lit.labels["distance"] >= 1.0).all()
    assert (lit.labels["distance"] <= 1.1).all()
    unlit = render_synthetic(SyntheticConfig(count=4, size=32, led_on_fraction=0.0))
    assert (unlit.labels["led"] == 0).all()


def test_backdrops_vary_and_are_radiance():
    shapes = [synthetic_backdrop((80, 90), np.random.default_rng(seed)) for seed in range(12)]
    assert all(b.shape == (80, 90) and b.dtype == np.float32 and (b >= 0).all() for b in shapes)
    assert len({round(float(b.mean()), 4) for b in shapes}) == 12  # a different background every time
    assert np.array_equal(synthetic_backdrop((80, 90), np.random.default_rng(5)), shapes[5])


def test_a_multi_drone_frame_holds_every_target_in_view_apart(multi):
    targets, labels = multi.targets, multi.labels
    assert targets["u"].shape == targets["v"].shape == targets["visible"].shape == (12, 3)
    assert targets["visible"].all() and not multi.synthetic
    assert np.array_equal(targets["u"][:, 0], labels["u"]) and np.array_equal(targets["visible"][:, 0],
                                                                                labels["visible"])
    uv = np.stack([targets["u"], targets["v"]], axis=-1)
    apart = [np.hypot(*(uv[:, i] - uv[:, j]).T) for i in range(3) for j in range(i + 1, 3)]
    assert np.min(apart) >= MIN_SEPARATION_PX_AT_320 * 96 / 320 - 0.1
    # Frame i is in room i % 3, each room a source.
    assert labels["sequence"].tolist() == [i % 3 for i in range(12)]
    assert [s["environment"] for s in multi.sources] == environment_names()
    assert [s["frames"] for s in multi.sources] == [4, 4, 4]


@pytest.mark.parametrize(("make", "message"), [
    (lambda: SyntheticConfig(count=0), "--count"),
    (lambda: SyntheticConfig(size=100), "multiple of 8"),
    (lambda: SyntheticConfig(distance_range_m=(0.1, 2.0)), "distance range"),
    (lambda: SyntheticConfig(led_on_fraction=1.5), "lit LEDs"),
    (lambda: SyntheticConfig(workers=0), "--workers"),
    (lambda: MultiConfig(targets=1), "--targets"),
    (lambda: MultiConfig(environments=("attic",)), "unknown environment 'attic'"),
])
def test_impossible_settings_are_one_line_config_errors(make, message):
    with pytest.raises(ConfigError, match=message):
        make()
