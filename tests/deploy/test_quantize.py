import numpy as np
import pytest
import torch

from cfkit.deploy.intmodel import dequantize_logits, run_integer
from cfkit.deploy.quantize import (
    FakeQuantFCN,
    calibrate,
    fine_tune,
    images_to_tensor,
    quantize_weights,
    to_integer,
)
from cfkit.learn.model import LedPretextFCN
from tests.deploy.synthetic import randomize_batch_norm, synthetic_frames


def test_weights_are_quantized_per_output_channel():
    w = np.zeros((2, 1, 3, 3))
    w[0, 0, 1, 1], w[0, 0, 0, 0] = 0.5, -0.25
    w[1, 0, 2, 2] = -4.0
    q, scale = quantize_weights(w)
    assert q.shape == (2, 3, 3, 1)  # [out, ky, kx, in]
    assert q[0, 1, 1, 0] == 127 and q[0, 0, 0, 0] == -64 and q[1, 2, 2, 0] == -127
    assert scale.tolist() == pytest.approx([0.5 / 127, 4.0 / 127])


def test_calibration_takes_the_percentile_or_the_maximum():
    torch.manual_seed(0)
    model = randomize_batch_norm(LedPretextFCN("reference"), 0)
    frames = synthetic_frames(8, 32, 0)["images"]
    maxima = calibrate(model, frames, percentile=100)
    p99 = calibrate(model, frames, percentile=99)
    assert len(maxima) == 8 and all(m > 0 for m in maxima)
    assert all(p <= m for p, m in zip(p99, maxima, strict=True)) and sum(p99) < sum(maxima)
    with torch.no_grad():  # the maximum of the first ReLU output, directly
        first = torch.relu(model.layers[1](model.layers[0](images_to_tensor(frames))))
    assert maxima[0] == pytest.approx(float(first.max()), rel=1e-6)


def test_first_layer_requantization_is_within_one_step_of_the_float_layer():
    torch.manual_seed(1)
    model = randomize_batch_norm(LedPretextFCN("reference"), 1)
    frames = synthetic_frames(6, 32, 1)["images"]
    ranges = calibrate(model, frames, percentile=100)
    integer = to_integer(model, (32, 32), ranges)
    from cfkit.deploy.intmodel import run_layer

    got = run_layer(frames[:, :, :, None], integer.layers[0]).astype(np.int64)
    with torch.no_grad():
        real = torch.relu(model.layers[1](model.layers[0](images_to_tensor(frames)))).numpy()
    expected = np.clip(np.round(real.transpose(0, 2, 3, 1) / (ranges[0] / 255)), 0, 255)
    # int8 weights are the only approximation left at the first layer: at most one uint8 step
    assert np.abs(got - expected).max() <= 1


def test_fake_quantized_model_simulates_the_integer_model():
    torch.manual_seed(2)
    model = randomize_batch_norm(LedPretextFCN("paper"), 2)
    frames = synthetic_frames(6, 32, 2)["images"]
    ranges = [16 * r for r in calibrate(model, frames)]  # coarse activations: their error dominates
    with torch.no_grad():
        fake = FakeQuantFCN(model, ranges).eval()(images_to_tensor(frames)).numpy()
        float_out = model(images_to_tensor(frames)).numpy()
    integer = dequantize_logits(run_integer(to_integer(model, (32, 32), ranges), frames))
    # the same quantization grid: they differ by the integer model's final 2^-10 logit rounding alone
    # (a quarter step on average), while the float model is far off
    step = 2.0**-10
    assert np.abs(fake - integer).mean() < 0.35 * step
    assert np.abs(float_out - integer).mean() > 2.5 * step


def test_fine_tuning_lowers_the_distillation_loss_and_keeps_the_original(one_thread):
    torch.manual_seed(4)
    model = randomize_batch_norm(LedPretextFCN("reference"), 4)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    frames = synthetic_frames(32, 32, 4)["images"]
    # a coarse activation grid so quantization error dominates
    ranges = [r * 4 for r in calibrate(model, frames)]
    losses = []
    tuned = fine_tune(model, ranges, frames, epochs=4, lr=1e-3, on_epoch=lambda _e, loss: losses.append(loss))
    assert len(losses) == 4 and losses[-1] < losses[0]
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())
    assert set(tuned.state_dict()) == set(before) and not tuned.training
