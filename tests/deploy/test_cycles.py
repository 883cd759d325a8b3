import pytest

from cfkit.deploy.cycles import PAPER_FPS, PORTABLE, PULP_NN, CycleModel, estimate
from cfkit.learn.model import macs_per_frame
from tests.deploy.conftest import integer_model


def test_reference_model_at_175_mhz_on_8_cores_is_near_the_measured_21_fps():
    model = integer_model("reference", 320)
    result = estimate(model, 1)
    assert result["macs"] == macs_per_frame("reference", 320, 320) == 104_960_000
    # the model's kernels are the best published ones with hidden data movement: an upper bound near the
    # paper's measurement, not below it, and not far above
    assert PAPER_FPS <= result["fps"] <= 1.3 * PAPER_FPS
    assert result["macs_per_cycle"] <= PULP_NN.peak_macs_per_cycle < 32  # below the hardware's peak
    first, head = result["layers"][0], result["layers"][-1]
    assert first["macs_per_cycle"] == pytest.approx(15.5 * 9 / 12)  # 9 of 12 SIMD lanes used
    assert head["macs_per_cycle"] == pytest.approx(15.5 * 0.5)  # 2 of 4 output channels


def test_the_paper_variant_could_not_have_run_at_21_fps():
    reference = estimate(integer_model("reference", 320), 1)
    paper = estimate(integer_model("paper", 320), 1)
    assert paper["macs"] == macs_per_frame("paper", 320, 320)
    assert paper["fps"] < PAPER_FPS / 2 and reference["fps"] / paper["fps"] > 3


def test_estimate_scales_with_clock_and_kernel_quality():
    model = integer_model("reference", 320)
    base = estimate(model, 1)
    doubled = estimate(model, 1, CycleModel(clock_hz=350e6))
    assert doubled["fps"] == pytest.approx(2 * base["fps"])
    portable = estimate(model, 1, PORTABLE)
    assert portable["fps"] < base["fps"] / 5  # plain C without Xpulp SIMD
    assert estimate(model, 4)["cycles"] < base["cycles"]  # fewer barriers with taller bands
