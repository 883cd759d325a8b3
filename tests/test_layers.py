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
        if package in ("cli", "__init__", "__main__"):
            continue  # the command line may use everything
        for imported in _imports(path) - {package}:
            if imported not in ALLOWED[package]:
                offenders.append(f"{path.relative_to(ROOT)} imports cfkit.{imported}")
    assert offenders == []


def _sim_modules(path: Path) -> set[str]:
    """The `cfkit.sim` modules a file imports."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("cfkit.sim."):
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names if alias.name.startswith("cfkit.sim.")}
    return names


def test_only_the_recording_in_virtual_time_steps_the_simulator():
    users = {str(path.relative_to(ROOT)): _sim_modules(path) for path in ROOT.rglob("*.py")
             if _package(path) not in ("sim", "cli", "pipeline") and "sim" in _imports(path)}
    steppers = sorted(user for user, modules in users.items() if modules - {"cfkit.sim.synthetic"})
    assert steppers == ["record/generate.py"]
    # The others only render generated sets (EDNN's T_s, multi-drone frames), which steps no simulated time.
    assert sorted(users) == ["__init__.py", "record/generate.py", "sweep/runner.py"]


def test_the_table_names_every_package():
    packages = {_package(path) for path in ROOT.rglob("*.py")} - {"cli", "__init__", "__main__"}
    assert packages == set(ALLOWED)
