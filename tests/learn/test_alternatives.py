"""Table I's alternatives (AE-P, EDNN, Frontnet, CLIP): their networks, losses, phases, resume, eval and the
clear errors where something they need is missing."""

import json

import numpy as np
import pytest
import torch

from cfkit.dataset.format import open_dataset
from cfkit.errors import ConfigError, InputError, Interrupted
from cfkit.learn.alternatives import focal_loss, ms_ssim_loss
from cfkit.learn.config import TrainConfig
from cfkit.learn.evaluate import evaluate
from cfkit.learn.losses import target_maps
from cfkit.learn.model import parameter_count
from cfkit.learn.networks import Autoencoder, ClipNetwork, Frontnet, pixels_to_point, point_to_pixels
from cfkit.learn.predict import FloatPredictor
from cfkit.learn.run import METRICS_FILE, WEIGHTS_FILE, load_trained
from cfkit.learn.runtime import torch_threads
from cfkit.learn.train import describe, train
from tests.fakes.clip import save_tiny_clip


@pytest.fixture(autouse=True)
def _one_thread():
    # Bit-equal resumed runs need the same kernels as the uninterrupted one: one thread, whatever ran before.
    with torch_threads(1):
        yield


@pytest.fixture(scope="module")
def clip_folder(tmp_path_factory):
    """A tiny randomly initialised CLIP vision encoder in the Hugging Face layout a real download has."""
    return save_tiny_clip(tmp_path_factory.mktemp("clip") / "tiny-clip")


def config(dataset, out, **kw):
    return TrainConfig(dataset=str(dataset), out=str(out), **{"epochs": 2, "seed": 0, "labeled": 60, **kw})


def losses_of(run) -> list[dict]:
    return [json.loads(line) for line in (run / METRICS_FILE).read_text().splitlines()]


def test_frontnet_is_the_published_size_and_its_point_maps_back_to_pixels():
    # Bonato et al.'s Frontnet at 160x96 with its four outputs: about 304 k parameters; cfkit's regresses two.
    net = Frontnet(96, 160)
    assert 295_000 < parameter_count(net) + 2 * net.fc.in_features + 2 < 310_000
    assert net(torch.rand(3, 1, 96, 160)).shape == (3, 2)
    u, v = torch.tensor([0.0, 159.0, 80.5]), torch.tensor([0.0, 95.0, 12.25])
    back = point_to_pixels(pixels_to_point(u, v, 96, 160), 96, 160)
    torch.testing.assert_close(back, torch.stack([u, v], dim=1))
    with pytest.raises(ConfigError, match="multiples of 32"):
        Frontnet(100, 96)


def test_autoencoder_reconstructs_the_image_and_maps_from_its_bottleneck():
    net = Autoencoder(96, 96, bottleneck=64)
    x = torch.rand(2, 1, 96, 96)
    with torch.no_grad():
        recon, out = net.reconstruct(x), net(x)
    assert recon.shape == x.shape and float(recon.min()) >= 0 and float(recon.max()) <= 1
    assert out.shape == (2, 2, 12, 12) and torch.equal(out[:, 1], torch.zeros(2, 12, 12))  # no LED map: p = 0.5
    assert net.encoder[-2].out_features == 64


def test_ms_ssim_loss_is_zero_for_the_image_itself_and_grows_with_the_difference():
    torch.manual_seed(0)
    x = torch.rand(2, 1, 96, 96)
    assert float(ms_ssim_loss(x, x)) == pytest.approx(0.0, abs=1e-5)
    slightly, badly = ((x + s * torch.randn_like(x)).clamp(0, 1) for s in (0.05, 0.5))
    assert 0 < float(ms_ssim_loss(slightly, x)) < float(ms_ssim_loss(badly, x))
    with pytest.raises(InputError, match="at least 33 px"):
        ms_ssim_loss(x[..., :32, :32], x[..., :32, :32])


def test_focal_loss_is_small_where_the_map_is_right_and_large_where_it_is_wrong():
    targets = target_maps(torch.tensor([40.0]), torch.tensor([50.0]), 96, 96)
    right = torch.stack([torch.logit(targets.clamp(1e-4, 1 - 1e-4)), torch.zeros_like(targets)], dim=1)
    wrong = torch.stack([torch.logit((1 - targets).clamp(1e-4, 1 - 1e-4)), torch.zeros_like(targets)], dim=1)
    assert float(focal_loss(right, targets)) < 1e-3 < float(focal_loss(wrong, targets))


def test_options_of_one_alternative_are_refused_elsewhere_and_ednn_needs_its_synthetic_set(tiny_dataset, tmp_path):
    with pytest.raises(ConfigError, match="cfkit sim synthetic"):
        config(tiny_dataset, tmp_path / "r", strategy="ednn")
    with pytest.raises(ConfigError, match="--synthetic applies to ednn only"):
        config(tiny_dataset, tmp_path / "r", strategy="ledp", synthetic=str(tiny_dataset))
    with pytest.raises(ConfigError, match="--pretext-epochs applies to aep and ednn only"):
        config(tiny_dataset, tmp_path / "r", strategy="frontnet", pretext_epochs=3)
    with pytest.raises(ConfigError, match="openai/clip-vit-base-patch32"):
        train(config(tiny_dataset, tmp_path / "clip", strategy="clip"))
    with pytest.raises(InputError, match="not a CLIP weights folder"):
        train(config(tiny_dataset, tmp_path / "clip2", strategy="clip", encoder_weights=str(tmp_path)))


def test_aep_trains_its_autoencoder_then_the_position_head_and_resumes_across_the_phases(tiny_dataset, tmp_path):
    full = train(config(tiny_dataset, tmp_path / "full", strategy="aep", bottleneck=64, pretext_epochs=2))
    lines = losses_of(full)
    assert [line["epoch"] for line in lines] == [1, 2, 3, 4]
    assert all(line["loss_pretext"] > 0 and line["loss_task"] == 0 for line in lines[:2])  # the autoencoder
    assert all(line["loss_task"] > 0 and line["loss_pretext"] == 0 for line in lines[2:])  # then the head
    assert lines[1]["loss_pretext"] < lines[0]["loss_pretext"]
    assert torch.backends.mkldnn.enabled  # the autoencoder's phase gives oneDNN back
    partial = config(tiny_dataset, tmp_path / "partial", strategy="aep", bottleneck=64, pretext_epochs=2)

    def stop_in_the_task_phase(batch, per_epoch, figures):
        if figures["epoch"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted, match="--resume"):
        train(partial, on_batch=stop_in_the_task_phase)
    train(partial, resume=True)
    a = torch.load(full / WEIGHTS_FILE, weights_only=True)
    b = torch.load(tmp_path / "partial" / WEIGHTS_FILE, weights_only=True)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-5)  # the same run as without the stop
    assert describe(partial)["epochs"] == 4 and describe(partial)["macs_per_frame"] is None


def test_ednn_pre_trains_on_the_synthetic_set_then_fine_tunes_the_fcn(tiny_dataset, tmp_path):
    run = train(config(tiny_dataset, tmp_path / "ednn", strategy="ednn", synthetic=str(tiny_dataset),
                       pretext_epochs=2, epochs=1))
    lines = losses_of(run)
    assert len(lines) == 3 and lines[0]["loss_pretext"] > lines[1]["loss_pretext"] > 0 and lines[2]["loss_task"] > 0
    assert lines[0]["samples"] == len(open_dataset(tiny_dataset).indices("T_l"))  # all of T_s, then 60 of T_l
    assert lines[2]["samples"] == 60
    trained = load_trained(run)
    assert trained.is_fcn  # EDNN is the FCN: it exports and flies like the others
    small = tmp_path / "small"
    small.mkdir()
    with pytest.raises(InputError, match="not a complete dataset directory"):
        train(config(tiny_dataset, tmp_path / "bad", strategy="ednn", synthetic=str(small)))


def test_frontnet_learns_and_its_points_go_through_eval(tiny_dataset, tmp_path):
    run = train(config(tiny_dataset, tmp_path / "frontnet", strategy="frontnet", epochs=4, labeled=None))
    lines = losses_of(run)
    assert lines[-1]["loss_task"] < lines[0]["loss_task"]
    result = evaluate(run, tiny_dataset)
    predictions = np.load(run / "predictions.npz")
    assert result["count"] > 0 and np.isfinite(predictions["u_hat"]).all()
    assert not np.allclose(predictions["u_hat"], predictions["u_hat"][0])  # a point per frame, not a constant
    assert result["led_auc"] == pytest.approx(0.5)  # no LED estimate
    with pytest.raises(InputError, match="regresses a point"):
        FloatPredictor(load_trained(run), (96, 96))


def test_clip_trains_a_head_on_frozen_features_and_keeps_only_the_head(tiny_dataset, tmp_path, clip_folder):
    run = train(config(tiny_dataset, tmp_path / "clip", strategy="clip", encoder_weights=str(clip_folder),
                       head_width=8, epochs=3))
    weights = torch.load(run / WEIGHTS_FILE, weights_only=True)
    assert weights and all(key.startswith("head.") for key in weights)  # the encoder stays in its folder
    before = ClipNetwork(clip_folder, 96, 96, hidden=8).encoder.state_dict()
    after = load_trained(run).model.encoder.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in before)  # frozen
    assert losses_of(run)[-1]["loss_task"] < losses_of(run)[0]["loss_task"]
    result = evaluate(run, tiny_dataset)
    assert 0 <= result["p30"] <= 1 and result["count"] > 0


def test_export_refuses_a_network_of_its_own(tiny_dataset, tmp_path):
    from cfkit.deploy.export import check_architecture

    run = train(config(tiny_dataset, tmp_path / "frontnet", strategy="frontnet", epochs=1))
    with pytest.raises(InputError, match="network of its own"):
        check_architecture(run)
