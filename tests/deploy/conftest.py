"""Fixtures of the deploy tests: the sanitized C core, small integer networks, a trained run and a dataset."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest
import torch

from cfkit.deploy import ccore
from cfkit.deploy.intmodel import IntegerModel
from cfkit.deploy.quantize import calibrate, to_integer
from cfkit.learn.model import LedPretextFCN
from cfkit.learn.runtime import torch_threads
from tests.deploy.synthetic import randomize_batch_norm, train_model, write_dataset, write_run


@pytest.fixture(scope="session")
def gap8_asan(tmp_path_factory) -> str:
    """The GAP8 core + message codec, built once per session with ASan and UBSan."""
    return str(ccore.build("gap8", tmp_path_factory.mktemp("cbuild"), sanitize=True))


@pytest.fixture(scope="session")
def sanitized():
    """A child process able to load sanitized libraries (a sanitizer finding breaks the pool: the test fails)."""
    with ccore.sanitized_executor() as pool:
        yield pool


@functools.cache
def integer_model(variant: str, size: int, seed: int = 0) -> IntegerModel:
    """An untrained network with random batch-norm terms, calibrated on random frames."""
    torch.manual_seed(seed)
    model = randomize_batch_norm(LedPretextFCN(variant), seed)
    frames = np.random.default_rng(seed).integers(0, 256, (8, size, size), dtype=np.uint8)
    return to_integer(model, (size, size), calibrate(model, frames, percentile=99.9))


@pytest.fixture(scope="session")
def one_thread():
    """Torch on one thread: the machine's two cores are shared, and extra threads only contend."""
    with torch_threads(1):
        yield


@pytest.fixture(scope="session")
def trained_reference(one_thread) -> LedPretextFCN:
    """The reference FCN trained briefly on 64x64 synthetic frames (P30 near 100 % on them)."""
    return train_model("reference", 64, steps=150)


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory) -> Path:
    return write_dataset(tmp_path_factory.mktemp("data") / "synthetic-64", 64)


@pytest.fixture(scope="session")
def trained_run(tmp_path_factory, trained_reference) -> Path:
    return write_run(tmp_path_factory.mktemp("runs") / "led-p", trained_reference, "reference", 64)
