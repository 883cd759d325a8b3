"""Fixtures of the tracking tests: the STM32 core built with sanitizers, and a child process to run it in."""

from __future__ import annotations

import pytest

from cfkit.deploy import ccore


@pytest.fixture(scope="session")
def stm32_asan(tmp_path_factory) -> str:
    return str(ccore.build("stm32", tmp_path_factory.mktemp("cbuild-stm32"), sanitize=True))


@pytest.fixture(scope="session")
def sanitized_stm32():
    with ccore.sanitized_executor() as pool:
        yield pool
