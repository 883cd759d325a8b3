import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from cfkit.deploy.intmodel import (
    LOGIT_FRAC_BITS,
    IntLayer,
    conv_accumulate,
    decode_integer,
    dequantize_logits,
    requantize_i32,
    requantize_u8,
    run_integer,
    sigmoid_q16,
    sigmoid_table,
)
from cfkit.deploy.quantize import calibrate, images_to_tensor, to_integer
from cfkit.learn.decode import decode_argmax, sigmoid
from tests.deploy.conftest import integer_model
from tests.deploy.synthetic import synthetic_frames


def test_requantization_floors_and_clips_by_hand():
    acc = np.array([10, -10, 1000, 3])
    k = np.array([3])
    lam = np.array([2])
    # (3*10+2)>>2 = 8; (3*-10+2) = -28 -> floor(-7) -> 0 (ReLU); 3002>>2 = 750 -> 255; 11>>2 = 2
    assert requantize_u8(acc, k, lam, 2).tolist() == [8, 0, 255, 2]
    # signed: -28 >> 2 = -7 exactly, -29 >> 2 = floor(-7.25) = -8
    assert requantize_i32(np.array([-10, -10]), np.array([3]), np.array([2, 1]), 2).tolist() == [-7, -8]
    big = requantize_i32(np.array([1 << 30]), np.array([1 << 30]), np.array([0]), 0)
    assert big.tolist() == [(1 << 31) - 1]


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 3), st.sampled_from([1, 3]), st.sampled_from([1, 2]), st.integers(5, 12), st.integers(0, 2**31))
def test_conv_accumulators_equal_an_exact_convolution(cin, kernel, stride, side, seed):
    rng = np.random.default_rng(seed)
    pad = kernel // 2
    out = (side + 2 * pad - kernel) // stride + 1
    layer = IntLayer("conv", kernel, stride, pad, cin, 4, (side, side), (out, out),
                     rng.integers(-127, 128, (4, kernel, kernel, cin), dtype=np.int8))
    x = rng.integers(0, 256, (2, side, side, cin), dtype=np.uint8)
    acc = conv_accumulate(x, layer)
    # float64 convolution of integers below 2^53 is exact: an independent implementation of the same sum
    expected = torch.nn.functional.conv2d(torch.from_numpy(x.transpose(0, 3, 1, 2).astype(np.float64)),
                                          torch.from_numpy(layer.weights.transpose(0, 3, 1, 2).astype(np.float64)),
                                          stride=stride, padding=pad)
    assert np.array_equal(acc, expected.numpy().transpose(0, 2, 3, 1).astype(np.int32))


def test_sigmoid_table_and_integer_sigmoid_track_the_float_sigmoid():
    table = sigmoid_table()
    assert len(table) == 513 and table[256] == 32768 and table[0] == 0 and table[-1] == 65535
    logits = np.linspace(-20, 20, 4001)
    q = sigmoid_q16(np.round(logits * (1 << LOGIT_FRAC_BITS)).astype(np.int64))
    assert np.max(np.abs(q / 65535 - sigmoid(logits))) < 2e-4
    assert np.all(np.diff(q) >= 0)


def test_decode_integer_by_hand():
    maps = np.zeros((2, 5, 6), np.int32)
    maps[0, 3, 4] = 7 << LOGIT_FRAC_BITS  # argmax at row 3, column 4
    maps[0, 4, 5] = 7 << LOGIT_FRAC_BITS  # an equal later maximum: the first one wins
    result = decode_integer(maps, stride=8)
    assert (result.u_q4, result.v_q4) == ((4 * 8 + 3.5) * 16, (3 * 8 + 3.5) * 16)
    assert result.led_q16 == 32768  # LED logits 0 everywhere: probability 1/2
    assert abs(result.confidence_q16 / 65535 - sigmoid(7.0)) < 1e-4
    u, v = decode_argmax(dequantize_logits(maps[0]))
    assert (result.u_px, result.v_px) == (u, v)


def test_run_integer_checks_its_input():
    model = integer_model("reference", 64)
    with pytest.raises(ValueError, match="uint8"):
        run_integer(model, np.zeros((64, 64), np.float32))
    with pytest.raises(ValueError, match="takes 64x64"):
        run_integer(model, np.zeros((1, 32, 64), np.uint8))
    assert run_integer(model, np.zeros((64, 64), np.uint8)).shape == (2, 8, 8)


@pytest.mark.parametrize("variant", ["reference", "paper"])
def test_integer_network_follows_the_float_network(variant):
    torch.manual_seed(3)
    from cfkit.learn.model import LedPretextFCN
    from tests.deploy.synthetic import randomize_batch_norm

    model = randomize_batch_norm(LedPretextFCN(variant), 3)
    frames = synthetic_frames(12, 64, 5)["images"]
    integer = to_integer(model, (64, 64), calibrate(model, frames, percentile=100))
    with torch.no_grad():
        expected = model(images_to_tensor(frames)).numpy()
    got = dequantize_logits(run_integer(integer, frames))
    # untrained logits are small; the integer network must follow them closely, not just correlate
    assert np.corrcoef(got.ravel(), expected.ravel())[0, 1] > 0.999
    assert np.abs(got - expected).max() < 0.05 * np.abs(expected).max()


def test_trained_integer_network_finds_the_same_cells(trained_reference):
    frames = synthetic_frames(40, 64, 11)
    model = trained_reference
    integer = to_integer(model, (64, 64), calibrate(model, synthetic_frames(32, 64, 12)["images"]))
    with torch.no_grad():
        expected = model(images_to_tensor(frames["images"])).numpy()
    got = run_integer(integer, frames["images"])
    visible = frames["visible"]
    flat_float = expected[visible, 0].reshape(visible.sum(), -1).argmax(axis=1)
    flat_int = got[visible, 0].reshape(visible.sum(), -1).argmax(axis=1)
    assert np.mean(flat_float == flat_int) >= 0.9
