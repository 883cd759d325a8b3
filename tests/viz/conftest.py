import json
from pathlib import Path

import numpy as np
import pytest
import torch

from cfkit.cli import app
from cfkit.learn.model import LedPretextFCN
from cfkit.learn.run import METRICS_FILE, save_weights, write_config
from cfkit.record.generate import GenerateConfig, generate, generate_sequence


def _register_viz_commands() -> None:
    """Add `replay` and `viz` to the CLI unless `cfkit.cli` already does (the lead wires them in)."""
    from cfkit.cli import viz

    if not any(getattr(c.callback, "__name__", "") == "replay" for c in app.registered_commands):
        viz.register(app)


_register_viz_commands()


@pytest.fixture(scope="session")
def recording(tmp_path_factory) -> Path:
    """One short simulated sequence: 3 s at 10 fps (31 frames), with LED switches and setpoints."""
    out = tmp_path_factory.mktemp("viz-recording")
    generate_sequence(GenerateConfig(out=out, duration_s=3.0, fps=10.0, seed=11), 0)
    return out / "seq-0000.mcap"


def make_run(path: Path, image_size=(320, 320), variant: str = "reference", seed: int = 0, epochs: int = 3) -> Path:
    """A run directory with a randomly initialised model (what `cfkit train` writes, minus the training)."""
    path.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    model = LedPretextFCN(variant)
    # Random but not degenerate batch-norm statistics, so the maps are not flat.
    for module in model.modules():
        if isinstance(module, torch.nn.BatchNorm2d):
            module.running_mean.uniform_(-0.1, 0.1)
            module.running_var.uniform_(0.5, 1.5)
    model.eval()
    with torch.no_grad():  # an untrained net's maps are nearly flat: amplify the head so they have contrast
        head = [m for m in model.modules() if isinstance(m, torch.nn.Conv2d)][-1]
        noise = torch.rand(2, 1, *image_size, generator=torch.Generator().manual_seed(seed))
        mean = model(noise).mean(dim=(0, 2, 3))
        head.weight.mul_(3000.0)
        head.bias.copy_((head.bias - mean) * 3000.0)
    save_weights(path, model.state_dict())
    write_config(path, {"variant": variant, "image_size": list(image_size), "strategy": "LED-P"})
    rows = [{"epoch": e, "loss": 1.0 / (e + 1), "loss_task": 0.5 / (e + 1), "loss_pretext": 0.7 - 0.1 * e,
             "lr": 0.01 / 5 ** (e // 2), "val_p30": 0.1 * e} for e in range(epochs)]
    (path / METRICS_FILE).write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


@pytest.fixture(scope="session")
def run_dir(tmp_path_factory) -> Path:
    return make_run(tmp_path_factory.mktemp("viz-run") / "led-p")


@pytest.fixture(scope="session")
def dataset_dir(tmp_path_factory) -> Path:
    """A tiny dataset: two 2 s sequences at 10 fps, one of them the test set."""
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.recipe import SplitConfig

    recordings = tmp_path_factory.mktemp("viz-ds-recordings")
    generate(GenerateConfig(out=recordings, sequences=2, duration_s=2.0, fps=10.0, seed=4))
    out = tmp_path_factory.mktemp("viz-ds") / "mini"
    build_dataset([recordings], SplitConfig(name="mini", labeled=5, seed=0), out)
    return out


def model_output(run: Path, frames: np.ndarray):
    """What the run's model says on frames, computed here independently of cfkit.viz."""
    from cfkit.learn.decode import decode_argmax, led_probability, sigmoid
    from cfkit.learn.run import load_trained

    trained = load_trained(run)
    with torch.no_grad():
        logits = trained.model(torch.from_numpy(frames.astype(np.float32) / 255.0)[:, None]).numpy()
    u, v = decode_argmax(logits[:, 0])
    return np.asarray(u), np.asarray(v), sigmoid(logits[:, 0]), np.atleast_1d(led_probability(logits[:, 1]))
