"""Fixtures of the recording-file tests: short simulated sequences."""

from pathlib import Path

import pytest

from cfkit.record.generate import GenerateConfig, generate_sequence


@pytest.fixture(scope="session")
def generated(tmp_path_factory) -> Path:
    """One short simulated sequence (6 s at 10 fps), generated once per test session."""
    out = tmp_path_factory.mktemp("generated")
    generate_sequence(GenerateConfig(out=out, duration_s=6.0, fps=10.0, seed=3), 0)
    return out / "seq-0000.mcap"


@pytest.fixture(scope="session")
def small_recording(tmp_path_factory) -> Path:
    """A tiny real recording for fuzzing: 2.5 s, 3 frames, poses at 20 Hz, three chunks (about 200 kB)."""
    out = tmp_path_factory.mktemp("small")
    generate_sequence(GenerateConfig(out=out, duration_s=2.5, fps=1.0, mocap_hz=20.0, setpoint_hz=5.0, seed=3), 0)
    return out / "seq-0000.mcap"
