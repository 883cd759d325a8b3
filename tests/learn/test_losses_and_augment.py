import math

import numpy as np
import pytest
import torch

from cfkit.learn.augment import BatchAugmenter, simplex2d
from cfkit.learn.config import TrainConfig, learning_rate
from cfkit.learn.losses import losses, target_maps


def test_target_map_is_a_soft_disk_brought_to_the_grid():
    maps = target_maps(torch.tensor([83.5, float("nan")]), torch.tensor([43.5, 10.0]), 160, 160)
    assert maps.shape == (2, 20, 20)
    assert maps[1].sum() == 0  # unknown position: empty map
    # (83.5, 43.5) is the centre of cell (row 5, column 10): the whole disk (area pi r^2) lies in it
    assert maps[0].argmax() == 5 * 20 + 10
    np.testing.assert_allclose(float(maps[0].sum()) * 64, math.pi * 4.0**2, rtol=0.1)  # plus the soft edge
    assert 0.7 < float(maps[0].max()) < 0.85


def test_loss_terms_on_a_crafted_batch():
    targets = torch.zeros(3, 2, 2)
    targets[0, 0, 0] = 1.0
    logits = torch.full((3, 2, 2, 2), -1e4)  # sigmoid 0 everywhere
    logits[1, 1] = 1e4  # sample 1 says LEDs on with certainty
    labelled = torch.tensor([True, False, True])
    led = torch.tensor([1, 1, -1])
    terms = losses(logits, targets, labelled, led, lam=0.25)
    # task: sample 0 misses one of 4 cells by 1 -> 0.25; sample 2 is perfect -> 0; mean over the 2 labelled
    assert terms.task == pytest.approx(0.125)
    # pretext: sample 0 predicts p = 1e-6 for an "on" (clamped), sample 1 predicts 1 -> 0; sample 2 unknown
    assert terms.led_known == 2 and terms.pretext == pytest.approx(-math.log(1e-6) / 2, rel=1e-3)
    assert float(terms.total) == pytest.approx(0.75 * 0.125 + 0.25 * terms.pretext, rel=1e-5)
    # the paper's normalisation: the sums over the batch divided by the counts a batch holds on average
    paper = losses(logits, targets, labelled, led, lam=0.25, task_count=4.0, pretext_count=3.0)
    assert paper.task == pytest.approx(0.25 / 4.0) and paper.pretext == pytest.approx(-math.log(1e-6) / 3, rel=1e-3)
    bas = losses(logits, targets, labelled, led, lam=0.0)
    assert bas.pretext == 0.0 and bas.led_known == 0 and float(bas.total) == pytest.approx(0.125)


def test_learning_rate_schedule_divides_by_five_each_quarter():
    config = TrainConfig(dataset=".", out=".", epochs=200)
    rates = [learning_rate(config, e) for e in range(200)]
    assert rates[0] == rates[49] == 1e-2 and rates[50] == pytest.approx(2e-3) and rates[100] == pytest.approx(4e-4)
    assert rates[150] == rates[199] == pytest.approx(8e-5)


def dot_images(u, v, size=96):
    images = torch.zeros(len(u), 1, size, size)
    for i, (x, y) in enumerate(zip(u, v, strict=True)):
        images[i, 0, int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2] = 1.0
    return images


def peaks(images):
    out = []
    for image in images[:, 0]:
        yy, xx = torch.meshgrid(torch.arange(image.shape[0]), torch.arange(image.shape[1]), indexing="ij")
        w = image.clamp(min=0)
        out.append(((xx * w).sum() / w.sum(), (yy * w).sum() / w.sum()))
    return torch.tensor(out)


@pytest.mark.parametrize("which", ["flip", "rotation", "translation", "all"])
def test_each_augmentation_moves_the_label_with_the_image(which):
    augmenter = BatchAugmenter(96, 96, seed=3)
    u = torch.tensor([20.0, 48.0, 70.0, 33.0])
    v = torch.tensor([30.0, 48.0, 60.0, 75.0])
    flip = torch.tensor([True, True, False, True]) if which in ("flip", "all") else torch.zeros(4, dtype=torch.bool)
    angle = torch.tensor([0.15, -0.1, 0.05, 0.157]) if which in ("rotation", "all") else torch.zeros(4)
    shift = torch.tensor([[9.0, -4.0], [0.0, 6.0], [-9.0, 9.0], [3.0, 0.0]]) if which in ("translation", "all") \
        else torch.zeros(4, 2)
    out, u2, v2 = augmenter.geometric(dot_images(u, v), u + 0.0, v + 0.0, flip, angle, shift)
    found = peaks(out)
    np.testing.assert_allclose(found[:, 0], u2, atol=0.6)
    np.testing.assert_allclose(found[:, 1], v2, atol=0.6)
    if which != "all":
        assert not torch.allclose(u2, u) or not torch.allclose(v2, v)


def test_random_augmentation_keeps_labels_on_the_dots_and_stays_in_range():
    augmenter = BatchAugmenter(96, 96, seed=1)
    u = torch.tensor([30.0, 50.0, 60.0, 40.0])
    v = torch.tensor([40.0, 45.0, 50.0, 55.0])
    out, u2, v2 = augmenter(dot_images(u, v), u + 0.0, v + 0.0)
    assert out.min() >= 0 and out.max() <= 1
    for i in range(4):
        # the brightest spot is where the label went (noise is far weaker than the dot)
        row, col = divmod(int(out[i, 0].argmax()), 96)
        assert abs(col - float(u2[i])) <= 1.5 and abs(row - float(v2[i])) <= 1.5
    nan_out = augmenter(dot_images(u[:1], v[:1]), torch.tensor([float("nan")]), torch.tensor([float("nan")]))
    assert torch.isnan(nan_out[1]).all()


def test_simplex_noise_changes_the_image_at_several_frequencies():
    augmenter = BatchAugmenter(128, 128, seed=0)
    flat = torch.full((8, 1, 128, 128), 0.5)
    noisy, _, _ = augmenter(flat, torch.full((8,), 64.0), torch.full((8,), 64.0))
    difference = (noisy - flat)[:, 0].numpy()
    assert np.abs(difference).max() > 0.02  # it really changes pixels (the reference code's stub did not)
    spectrum = np.abs(np.fft.rfft2(difference - difference.mean(axis=(1, 2), keepdims=True))).mean(axis=0)
    radius = np.hypot(*np.meshgrid(np.fft.rfftfreq(128) * 128, np.fft.fftfreq(128) * 128))
    bands = [spectrum[(radius >= lo) & (radius < hi)].mean() for lo, hi in ((1, 3), (3, 6), (6, 12), (12, 24))]
    baseline = spectrum[radius > 48].mean()
    assert all(b > 5 * baseline for b in bands)  # energy in every octave band, not just one
    values = simplex2d(np.linspace(0, 10, 500), np.linspace(3, 7, 500), seed=1)
    assert -1.0 <= values.min() < -0.3 and 0.3 < values.max() <= 1.0
