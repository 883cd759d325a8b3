from pathlib import Path

import numpy as np
import pytest

from cfkit.cli import main
from cfkit.dataset.build import build_dataset
from cfkit.dataset.recipe import SplitConfig
from cfkit.learn.gauges import HALF_SPAN_M, led_gauges, neighbourhood_radius_px, top_hat, top_hat_score
from cfkit.record.generate import GenerateConfig, generate


@pytest.fixture(scope="module")
def close_dataset(tmp_path_factory) -> Path:
    """Six short sequences as sim-mini's (every room, dark and normal exposure, the target 0.15-0.6 m away,
    LEDs toggling every 0.5-2 s, 96x96), half of them in Q."""
    root = tmp_path_factory.mktemp("close")
    generate(GenerateConfig(out=root / "rec", sequences=6, duration_s=14.0, fps=8.0, seed=3, led_mode="toggle",
                            led_interval_s=(0.5, 2.0), distance_range_m=(0.15, 0.6), workers=2))
    config = SplitConfig(name="close", labeled=100, size=96, seed=0, led_guard_s=0.15)
    return build_dataset([root / "rec"], config, root / "ds").path


def test_a_bright_dot_gives_a_high_response_and_a_flat_image_none():
    flat = np.full((24, 24), 80, np.uint8)
    assert top_hat_score(flat) == 0.0
    dot = flat.copy()
    dot[10, 12] = 200
    assert top_hat_score(dot) == 120.0
    assert top_hat(dot)[10, 12] == 120.0 and top_hat(dot)[10, 13] == 0.0


def test_a_smooth_ramp_and_a_wide_blob_give_little():
    ramp = np.tile(np.arange(0, 96, 4, dtype=np.uint8), (24, 1))
    assert top_hat_score(ramp) == 0.0
    blob = np.full((24, 24), 50, np.uint8)
    blob[6:14, 6:14] = 200  # 8 px wide: its ring is as bright as its centre
    assert top_hat_score(blob) == 0.0


def test_the_local_score_ignores_a_dot_outside_the_neighbourhood():
    image = np.full((48, 48), 60, np.uint8)
    image[5, 40] = 250
    image[30, 20] = 90
    assert top_hat_score(image) == 190.0
    assert top_hat_score(image, (20.0, 30.0), 6.0) == 30.0
    assert top_hat_score(image, (38.0, 8.0), 6.0) == 190.0


def test_the_neighbourhood_covers_the_drone():
    # At 96 px (fx 55.2 px) the drone 0.15 m away spans 25 px from its centre; far away 8 px * 96 / 320 remain.
    assert neighbourhood_radius_px(96, 55.2, 0.15) == pytest.approx(55.2 * 0.0685 / 0.15 + 2, abs=0.05)
    assert neighbourhood_radius_px(96, 55.2, 20.0) == pytest.approx(2.4)


def test_the_led_state_shows_on_the_drone_but_not_in_the_whole_image(close_dataset):
    gauges = led_gauges(close_dataset, "Q")
    assert gauges.frames > 200 and 0.3 < gauges.lit / gauges.frames < 0.7
    assert gauges.whole_image_auc < 0.75, gauges
    assert gauges.local_auc > 0.8, gauges



def test_the_half_span_is_the_simulated_drones_reach():
    from cfkit.sim.crazyflie_model import PARTS

    reach = max(float(np.hypot(p.points[:, 0], p.points[:, 1]).max()) for p in PARTS)
    assert abs(HALF_SPAN_M - reach) < 1e-3


@pytest.mark.parametrize("command", [["info"], ["split", "--summary"]])
def test_info_and_split_summary_print_the_gauges_of_a_dataset(close_dataset, capsys, command):
    assert main([*command, str(close_dataset)]) == 0
    line = capsys.readouterr().out.splitlines()[-1]
    gauges = led_gauges(close_dataset, "Q")
    assert line.startswith(f"  LED gauges on Q ({gauges.frames} frames): whole-image top-hat AUC "
                           f"{gauges.whole_image_auc:.3f} (at most 0.70: pass)"), line
    assert line.endswith(f"on the drone {gauges.local_auc:.3f} (at least 0.85: pass)"), line
