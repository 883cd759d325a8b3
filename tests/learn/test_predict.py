"""The float network on frames (`cfkit/learn/predict.py`): what inference runs."""

from __future__ import annotations

import numpy as np
import torch

from cfkit.learn.model import LedPretextFCN
from cfkit.learn.predict import float_logits, inference_network


def trained_like_model(seed: int = 0) -> LedPretextFCN:
    """A model whose batch norms hold statistics and affine weights away from their initial values."""
    torch.manual_seed(seed)
    model = LedPretextFCN()
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.2, 0.2)
            module.running_var.uniform_(0.5, 2.0)
            module.weight.data.uniform_(0.5, 1.5)
            module.bias.data.uniform_(-0.1, 0.1)
    return model.eval()


def test_inference_folds_the_batch_norms_and_computes_what_the_model_does():
    model = trained_like_model()
    network, _ = inference_network(model)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in network.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in model.modules())  # the model itself is left alone
    images = np.random.default_rng(0).integers(0, 256, (6, 64, 64), dtype=np.uint8)
    with torch.inference_mode():
        expected = model(torch.from_numpy(images.astype(np.float32) / 255.0)[:, None]).numpy()
    np.testing.assert_allclose(float_logits(model, images, batch=4), expected, rtol=1e-4, atol=1e-5)


def test_the_folded_copy_follows_the_models_weights_and_training_mode_runs_the_model():
    model = trained_like_model()
    first, _ = inference_network(model)
    assert inference_network(model)[0] is first  # kept while the weights stay
    model.load_state_dict(trained_like_model(seed=1).state_dict())  # new weights, in place
    second, _ = inference_network(model)
    assert second is not first
    images = np.random.default_rng(1).integers(0, 256, (2, 32, 32), dtype=np.uint8)
    with torch.inference_mode():
        expected = model(torch.from_numpy(images.astype(np.float32) / 255.0)[:, None]).numpy()
    np.testing.assert_allclose(float_logits(model, images), expected, rtol=1e-4, atol=1e-5)
    model.train()
    assert inference_network(model)[0] is model
