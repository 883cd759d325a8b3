"""The package layering of docs/architecture.md: every import between cfkit's packages points down."""

from __future__ import annotations

import ast
from pathlib import Path

import cfkit

# What each package may import of the others (module-level or lazy: every import counts).
BASE = {"errors", "files", "arrays", "leds", "exposure", "angles", "geometry", "text"}
ALLOWED = {
    "errors": set(), "files": {"errors"}, "arrays": {"errors"}, "leds": set(), "exposure": {"errors"}, "angles": set(),
    "geometry": {"errors", "files"},  # files: reading a calibration file
    "io": BASE,
    "sim": BASE | {"io"},
    "flight": BASE | {"io"},
    "dataset": BASE | {"io"},
    "record": BASE | {"io", "flight", "sim"},  # sim: only record/generate.py, checked below
    "learn": BASE | {"dataset"},
    "deploy": BASE | {"learn", "dataset", "io"},
    "viz": BASE | {"io", "dataset", "learn"},
    "track": BASE | {"io", "flight", "learn", "deploy"},
    "sweep": BASE | {"dataset", "learn", "record", "sim"},  # record, sim: a recipe's recordings, EDNN's T_s
    "pipeline": BASE | {"io", "sim", "flight", "dataset", "record", "learn", "deploy", "viz", "track"},
    "text": set(),  # a base module, listed last: counts and figures in printed text
}
ROOT = Path(cfkit.__file__).parent


def _package(path: Path) -> str:
    return path.relative_to(ROOT).parts[0].removesuffix(".py")


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return {name.split(".")[1] for name in names if name.startswith("cfkit.")}


def test_every_import_between_packages_points_down():
    offenders = []
    for path in sorted(ROOT.rglob("*.py")):
        package = _package(path)
        if package in ("cli", "__init__"):
            continue  # the command line may use everything
        for imported in _imports(path) - {package}:
            if imported not in ALLOWED[package]:
                offenders.append(f"{path.relative_to(ROOT)} imports cfkit.{imported}")
    assert offenders == []


def test_only_the_recording_in_virtual_time_steps_the_simulator():
    users = sorted(str(path.relative_to(ROOT)) for path in ROOT.rglob("*.py")
                   if _package(path) not in ("sim", "cli", "pipeline") and "sim" in _imports(path))
    assert users == ["record/generate.py"]


def test_the_table_names_every_package():
    packages = {_package(path) for path in ROOT.rglob("*.py")} - {"cli", "__init__"}
    assert packages == set(ALLOWED)
