import pytest

from cfkit.deploy.memplan import L2_BYTES, memory_plan, ring_rows, schedule, step_count
from tests.deploy.conftest import integer_model


def _simulate(model, band_rows):
    """Run the schedule against rings of the planned size: every row a step reads must be computed and
    still in its slot (not overwritten). Returns the rows computed per layer, in order."""
    layers = model.layers
    rows = ring_rows(model, band_rows)
    slots = [dict() for _ in layers]  # slot -> row held
    computed = [[] for _ in layers]
    for step in schedule(model, band_rows):
        layer = layers[step.layer]
        if step.layer > 0:
            below = layers[step.layer - 1]
            for r in range(step.first, step.first + step.count):
                for ky in range(layer.kernel):
                    y = r * layer.stride - layer.pad + ky
                    if 0 <= y < below.out_size[0]:
                        assert slots[step.layer - 1].get(y % rows[step.layer - 1]) == y, (step, y)
        for r in range(step.first, step.first + step.count):
            computed[step.layer].append(r)
            if step.layer < len(layers) - 1:
                slots[step.layer][r % rows[step.layer]] = r
    return computed


@pytest.mark.parametrize("variant", ["reference", "paper"])
@pytest.mark.parametrize("band_rows", [1, 2, 3, 5])
def test_schedule_computes_every_row_once_from_rows_still_in_the_rings(variant, band_rows):
    model = integer_model(variant, 64)
    computed = _simulate(model, band_rows)
    assert computed == [list(range(layer.out_size[0])) for layer in model.layers]


def test_rings_are_a_few_rows_and_grow_with_the_band():
    model = integer_model("reference", 64)
    assert ring_rows(model, 1) == [3, 3, 3, 3, 3, 3, 1, 1]  # a 3x3 window below each 3x3 layer, 1 for 1x1
    assert all(b >= a for a, b in zip(ring_rows(model, 1), ring_rows(model, 4), strict=True))
    assert step_count(model, 1) == sum(layer.out_size[0] for layer in model.layers)
    assert step_count(model, 64) == len(model.layers)  # one band: each layer at once
    full = ring_rows(model, 64)
    assert full == [layer.out_size[0] for layer in model.layers[:-1]]


@pytest.mark.parametrize("variant", ["reference", "paper"])
def test_320_frames_fit_the_gap8_l2_with_weights_and_outputs(variant):
    model = integer_model(variant, 320)
    blob_bytes = {"reference": 23616, "paper": 32416}[variant]
    plan = memory_plan(model, 1, blob_bytes)
    assert plan.fits_l2 and plan.l2_total_bytes <= L2_BYTES
    first_layer_full_output = 8 * 320 * 320
    assert first_layer_full_output > L2_BYTES  # the reason for the row bands
    assert sum(plan.ring_bytes) < 70 * 1024
    assert plan.output_bytes == 2 * 40 * 40 * 4 and plan.input_bytes == 320 * 320
    assert plan.core_total_bytes == plan.blob_bytes + plan.input_bytes + plan.arena_bytes + plan.output_bytes + \
        plan.core_state_bytes
    assert not memory_plan(model, 40, blob_bytes).fits_l2  # whole maps would not fit


def test_band_height_is_checked():
    model = integer_model("reference", 64)
    with pytest.raises(ValueError, match="band height"):
        ring_rows(model, 0)
    with pytest.raises(ValueError, match="band height"):
        ring_rows(model, 65)
