"""Shared fixtures and the `--slow` switch."""

from __future__ import annotations

from pathlib import Path

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--slow", action="store_true", default=False, help="also run tests marked slow")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    if config.getoption("--slow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(autouse=True)
def _mlflow_store(tmp_path_factory, monkeypatch) -> None:
    """`cfkit train` logs to MLflow by default where mlflow is installed, into `$MLFLOW_TRACKING_URI` else the
    working directory's `mlruns/`: in tests, into one store of the session's temporary directory."""
    monkeypatch.setenv("MLFLOW_TRACKING_URI", str(tmp_path_factory.getbasetemp() / "mlruns"))


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory) -> Path:
    """A tiny simulated dataset: 4 short sequences in the office with the target 0.2-0.6 m away (at 96 px as
    wide as sim-mini's), 96x96, 120 frames of T_l."""
    from cfkit.dataset.build import build_dataset
    from cfkit.dataset.recipe import SplitConfig
    from cfkit.record.generate import GenerateConfig, generate

    root = tmp_path_factory.mktemp("tiny")
    generate(GenerateConfig(out=root / "rec", sequences=4, duration_s=8.0, fps=10.0, seed=2,
                            environments=("office",), led_mode="toggle", distance_range_m=(0.2, 0.6)))
    result = build_dataset([root / "rec"], SplitConfig(name="tiny", labeled=120, size=96, seed=0), root / "ds")
    return result.path
