"""Fixtures of the tracking tests: the STM32 core built with sanitizers, a child process to run it in, and a
small network trained on the simulator (once per session) for the closed-loop flights."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cfkit.deploy import ccore


@pytest.fixture(scope="session")
def stm32_asan(tmp_path_factory) -> str:
    return str(ccore.build("stm32", tmp_path_factory.mktemp("cbuild-stm32"), sanitize=True))


@pytest.fixture(scope="session")
def sanitized_stm32():
    with ccore.sanitized_executor() as pool:
        yield pool


@pytest.fixture(scope="session")
def tracking_run(tmp_path_factory) -> Path:
    """A tiny network that localizes the target on the simulator: 8 sequences of 10 s in the mocap lab (LEDs on,
    the target 0.35-0.9 m away), 96 x 96, every label, 60 epochs (P30 85 % on its test split, 63 s on one core
    of a 2-core AMD EPYC, Zen 3; 40 epochs gave 77 %, and a confident wrong peak in one frame of four made the
    ground loop's mean error miss its bound on that machine); with its integer network as `model_int8.bin`
    (post-training quantization on 64 training frames)."""
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.format import open_dataset
    from cfkit.deploy.blob import write_blob
    from cfkit.deploy.quantize import calibrate, to_integer
    from cfkit.learn.config import TrainConfig
    from cfkit.learn.run import load_trained
    from cfkit.learn.runtime import torch_threads
    from cfkit.learn.train import train
    from cfkit.record.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("tracking-model")
    generate(GenerateConfig(out=root / "rec", sequences=8, duration_s=10.0, fps=8.0, seed=5,
                            environments=("mocap-lab",), led_mode="on", distance_range_m=(0.35, 0.9)))
    dataset = build_dataset([root / "rec"], _split(), root / "ds").path
    with torch_threads(1):  # two shared cores: more threads only contend
        run = train(TrainConfig(dataset=str(dataset), out=str(root / "run"), strategy="ub", epochs=60, seed=0,
                                device="cpu"))
        trained = load_trained(run)
        frames = np.asarray(open_dataset(dataset).images[:64])
        integer = to_integer(trained.model, trained.image_size, calibrate(trained.model, frames))
    (run / "model_int8.bin").write_bytes(write_blob(integer))
    return run


def _split():
    from cfkit.dataset.recipe import SplitConfig

    return SplitConfig(name="tracking", labeled=1, size=96, seed=0, test_fraction=0.15)
