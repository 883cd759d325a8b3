"""The Python API (`import cfkit`): cheap to import, documented, the CLI's own functions; the README's example runs."""

from __future__ import annotations

import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

import cfkit

ROOT = Path(__file__).resolve().parents[1]


def test_import_cfkit_loads_no_subpackage_and_no_heavy_dependency():
    code = ("import sys, cfkit; print(sorted(m for m in sys.modules if m.startswith('cfkit') or m in "
            "('numpy', 'torch', 'cv2', 'cflib', 'rerun', 'mcap', 'yaml')))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert result.stdout.strip() == "['cfkit']"


@pytest.mark.parametrize("name", [n for n in cfkit.__all__ if n != "__version__"])
def test_each_api_name_is_the_librarys_own_object_and_help_lists_it(name):
    module = importlib.import_module(cfkit._API[name])
    assert getattr(cfkit, name) is getattr(module, name)  # the function the command calls, not a copy
    assert name in dir(cfkit)
    assert re.search(rf"\b{name}\(", cfkit.__doc__), f"help(cfkit) does not list {name}"


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'trian'"):
        cfkit.trian  # noqa: B018


def readme_api_example() -> str:
    """The README's Python API block."""
    section = (ROOT / "README.md").read_text(encoding="utf-8").split("## Python API", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readmes_example_runs_on_a_tiny_generated_set(tiny_dataset, tmp_path, monkeypatch, capsys):
    (tmp_path / "recordings").mkdir()
    (tmp_path / "recordings" / "sim-mini").symlink_to(tiny_dataset.parent / "rec")  # the fixture's recordings
    monkeypatch.chdir(tmp_path)
    exec(compile(readme_api_example(), "README.md", "exec"), {"__name__": "__main__"})
    out = capsys.readouterr().out
    assert "P30 on Q:" in out and "'seed': '" in out
    assert (tmp_path / "runs/api/eval.json").is_file() and (tmp_path / "data/api/manifest.json").is_file()
    assert (tmp_path / "deploy/api/model_int8.bin").is_file()
