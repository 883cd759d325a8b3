"""Fixtures of the recording-file tests: one short simulated sequence."""

from pathlib import Path

import pytest

from cfkit.record.generate import GenerateConfig, generate_sequence


@pytest.fixture(scope="session")
def generated(tmp_path_factory) -> Path:
    """One short simulated sequence (6 s at 10 fps), generated once per test session."""
    out = tmp_path_factory.mktemp("generated")
    generate_sequence(GenerateConfig(out=out, duration_s=6.0, fps=10.0, seed=3), 0)
    return out / "seq-0000.mcap"
