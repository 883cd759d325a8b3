"""The strategies as the paper trains them, the fixed labelled subset, and the reference-faithful training mode."""

import json
import math
import shutil

import numpy as np
import pytest
import torch

from cfkit.dataset.format import open_dataset
from cfkit.learn.augment import BatchAugmenter
from cfkit.learn.config import TrainConfig
from cfkit.learn.evaluate import evaluate
from cfkit.learn.losses import TARGET_PROFILES, losses, target_maps
from cfkit.learn.run import CONFIG_FILE, upgrade_run_config
from cfkit.learn.train import describe, train
from cfkit.learn.training_data import select_labeled, training_data


def config(dataset, out="-", **kw):
    return TrainConfig(dataset=str(dataset), out=str(out), **{"epochs": 1, "seed": 0, "labeled": 40, **kw})


def first_batches(dataset, out, **kw) -> list[float]:
    """The task loss of every batch of a one-epoch run (each measured before that batch's step)."""
    seen = []
    train(config(dataset, out, **kw), on_batch=lambda b, n, figures: seen.append(figures["loss_task"]))
    return seen


def test_bas_trains_on_ledps_batches_and_differs_only_in_the_pretext(tiny_dataset, tmp_path):
    ds = open_dataset(tiny_dataset)
    bas, ledp = (training_data(ds, config(tiny_dataset, strategy=s)) for s in ("bas", "ledp"))
    assert len(bas.rows) > len(bas.labeled_rows) == 40  # T_u joined in
    for name in ("rows", "labeled_rows"):
        np.testing.assert_array_equal(getattr(bas, name), getattr(ledp, name))
    assert torch.equal(bas.images[:], ledp.images[:])
    for name in ("u", "v", "labelled", "led"):
        assert torch.equal(torch.nan_to_num(getattr(bas, name)), torch.nan_to_num(getattr(ledp, name))), name
    assert bas.samples_per_epoch == ledp.samples_per_epoch == len(bas.rows)
    # One seed: the same first batch (same initialisation, order and augmentation), so the same task loss before
    # any step; after the first step the pretext's gradient (lambda 0.5 to make it plain) sets them apart.
    b, lp = (first_batches(tiny_dataset, tmp_path / s, strategy=s, lam=lam) for s, lam in (("bas", None),
                                                                                           ("ledp", 0.5)))
    assert len(b) == len(lp) == math.ceil(len(bas.rows) / 64)
    assert b[0] == lp[0] and b[1:] != lp[1:]


def test_bas_tl_sees_only_t_l_and_the_step_matched_one_as_many_batches_as_ledp(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    tl = training_data(ds, config(tiny_dataset, strategy="bas-tl"))
    steps = training_data(ds, config(tiny_dataset, strategy="bas-tl-steps"))
    ledp = training_data(ds, config(tiny_dataset, strategy="ledp"))
    t_l = set(ds.indices("T_l").tolist())
    for data in (tl, steps):
        np.testing.assert_array_equal(data.rows, data.labeled_rows)
        assert set(data.rows.tolist()) <= t_l and bool(data.labelled.all())
    assert tl.samples_per_epoch == 40 and steps.samples_per_epoch == ledp.samples_per_epoch > 40
    order = steps.epoch_order(torch.Generator().manual_seed(0))
    counts = np.bincount(order.numpy(), minlength=40)
    assert len(order) == ledp.samples_per_epoch and counts.min() >= ledp.samples_per_epoch // 40
    assert counts.max() <= -(-ledp.samples_per_epoch // 40)  # whole passes, each frame once per pass
    assert describe(config(tiny_dataset, strategy="bas-tl-steps"))["batches_per_epoch"] == math.ceil(
        ledp.samples_per_epoch / 64)
    ub = training_data(ds, config(tiny_dataset, strategy="ub", labeled=None))
    assert bool(ub.labelled.all()) and len(ub.rows) == len(ledp.rows) - 40 + len(t_l)


def test_a_fixed_subset_seed_keeps_the_labelled_frames_across_training_seeds(tiny_dataset):
    ds = open_dataset(tiny_dataset)
    fixed = [select_labeled(ds, config(tiny_dataset, seed=s, subset_seed=7)) for s in (0, 1, 2)]
    drawn = [select_labeled(ds, config(tiny_dataset, seed=s)) for s in (0, 1, 2)]
    assert all(np.array_equal(fixed[0], f) for f in fixed)
    assert not np.array_equal(drawn[0], drawn[1])
    np.testing.assert_array_equal(drawn[1], select_labeled(ds, config(tiny_dataset, seed=5, subset_seed=1)))


def test_reference_pretext_loss_is_cross_entropy_on_the_probabilities():
    targets = torch.zeros(3, 2, 2)
    labelled = torch.tensor([False, False, False])
    logits = torch.zeros(3, 2, 2, 2)  # LED probability 0.5 for sample 0
    logits[1, 1] = 30.0  # probability 1
    logits[2, 1] = -30.0  # probability 0
    led = torch.tensor([1, 1, 1])
    terms = losses(logits, targets, labelled, led, lam=0.5, pretext_loss="ce-prob")
    # -log softmax([1 - p, p])[1] = log(1 + e^(1 - 2p)): log 2 at p = 0.5, log(1 + 1/e) at 1, log(1 + e) at 0
    expected = (math.log(2) + math.log(1 + math.exp(-1)) + math.log(1 + math.e)) / 3
    assert terms.pretext == pytest.approx(expected, rel=1e-5)
    bce = losses(logits[:1], targets[:1], labelled[:1], led[:1], lam=0.5)
    ce = losses(logits[:1], targets[:1], labelled[:1], led[:1], lam=0.5, pretext_loss="ce-prob")
    assert bce.pretext == pytest.approx(math.log(2)) == ce.pretext  # equal at p = 0.5, but their slopes differ:
    slopes = []
    for two_class in (False, True):
        p = torch.tensor([0.5], requires_grad=True)
        loss = (torch.nn.functional.cross_entropy(torch.stack([1 - p, p], 1), torch.ones(1, dtype=torch.long))
                if two_class else torch.nn.functional.binary_cross_entropy(p, torch.ones(1)))
        loss.backward()
        slopes.append(float(p.grad))
    assert slopes == pytest.approx([-2.0, -1.0])  # BCE's -1/p, the reference's -2 sigmoid(1 - 2p)


def test_reference_target_is_the_tanh_profile_pooled_to_the_grid():
    profile = TARGET_PROFILES["reference"]
    assert float(profile(torch.tensor(5.0))) == pytest.approx(0.5)
    assert float(profile(torch.tensor(0.0))) == pytest.approx((1 + math.tanh(1.0)) / 2)
    assert float(profile(torch.tensor(15.0))) == pytest.approx((1 - math.tanh(2.0)) / 2)  # the tail, 1.8 %
    u, v, size = 40.3, 51.7, 96
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    for name in ("reference", "disk"):
        full = TARGET_PROFILES[name](torch.from_numpy(np.hypot(xx - u, yy - v)))
        by_hand = full.reshape(12, 8, 12, 8).mean(dim=(1, 3))  # average-pooled by 8, as the reference does
        maps = target_maps(torch.tensor([u]), torch.tensor([v]), size, size, profile=name)[0]
        np.testing.assert_allclose(maps.numpy(), by_hand.numpy(), atol=2e-4)
    wide = target_maps(torch.tensor([u]), torch.tensor([v]), size, size, profile="reference")[0]
    narrow = target_maps(torch.tensor([u]), torch.tensor([v]), size, size, profile="disk")[0]
    assert int((wide > 0.01).sum()) > 2 * int((narrow > 0.01).sum())


def test_zero_padding_fills_the_uncovered_border_with_black():
    images = torch.full((1, 1, 32, 32), 0.8)
    shift = torch.tensor([[6.0, 0.0]])
    for padding, border in (("replicate", 0.8), ("zeros", 0.0)):
        out, _, _ = BatchAugmenter(32, 32, padding=padding).geometric(images, torch.tensor([16.0]),
                                                                      torch.tensor([16.0]), torch.tensor([False]),
                                                                      torch.tensor([0.0]), shift)
        assert float(out[0, 0, 16, 0]) == pytest.approx(border) and float(out[0, 0, 16, 31]) == pytest.approx(0.8)


def test_reference_mode_starts_the_position_maps_at_one_half(tiny_dataset, tmp_path):
    # PyTorch's default initialisation: maps near 0.5 everywhere, so the first batch's task loss is about 0.25
    # (the squared distance from 0.5 to a target of mostly zeros); cfkit's prior start makes it two orders smaller.
    reference = first_batches(tiny_dataset, tmp_path / "reference", strategy="bas-tl", mode="reference")
    cfkit = first_batches(tiny_dataset, tmp_path / "cfkit", strategy="bas-tl")
    assert 0.1 < reference[0] < 0.4 and cfkit[0] < reference[0] / 50
    assert json.loads((tmp_path / "reference" / CONFIG_FILE).read_text())["train"]["mode"] == "reference"
    with pytest.raises(Exception, match="unknown training mode"):
        config(tiny_dataset, mode="paper")


def test_runs_written_before_the_paper_bas_read_as_bas_tl(tiny_dataset, tmp_path):
    run = train(config(tiny_dataset, tmp_path / "new", strategy="bas-tl"))
    old = shutil.copytree(run, tmp_path / "old")
    written = json.loads((old / CONFIG_FILE).read_text())
    del written["strategies_version"]
    written["strategy"] = written["train"]["strategy"] = "bas"  # as a version-1 run wrote its T_l-only baseline
    (old / CONFIG_FILE).write_text(json.dumps(written))
    assert upgrade_run_config(written)["train"]["strategy"] == "bas-tl"
    assert evaluate(old, tiny_dataset)["strategy"] == "bas-tl"
    # --resume of such a run asks for the strategy under its new name
    train(config(tiny_dataset, old, strategy="bas-tl"), resume=True)
    with pytest.raises(Exception, match="strategy 'bas-tl' there, 'bas' here"):
        train(config(tiny_dataset, old, strategy="bas"), resume=True)
