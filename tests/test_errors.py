"""cfkit's errors: each class's exit code, pickling (to cross from a worker process to its parent), and usage errors."""

import importlib
import pickle
import re
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

import cfkit
import cfkit.errors
from cfkit.cli import main
from cfkit.errors import (
    CfkitError,
    ConfigError,
    DroneRefused,
    FlightAborted,
    InputError,
    Interrupted,
    LinkLost,
    LinkTimeout,
    OutputError,
    OutputExists,
)
from cfkit.learn.tracking import TrackingError

# The exit-code rule of `cfkit.errors`: 2 = fix your input or setup and run again; 1 = the run began and failed.
EXIT_CODES = {
    "ConfigError": 2, "InputError": 2, "OutputExists": 2, "OutputError": 2, "LinkTimeout": 2, "DroneRefused": 2,
    "RerunMissing": 2, "BuildError": 2, "CoreError": 2, "MlflowMissing": 2, "TrackingError": 2,
    "LinkLost": 1, "FlightAborted": 1, "OnnxMismatch": 1, "ViewerServerError": 1, "ServiceFailed": 1,
    "Interrupted": 130,
}


def _error_classes() -> dict[str, type[CfkitError]]:
    """Every CfkitError subclass cfkit defines, by name (each module that defines one is imported)."""
    root = Path(cfkit.__file__).parent
    bases = {name for name, obj in vars(cfkit.errors).items() if isinstance(obj, type) and issubclass(obj, CfkitError)}
    for path in root.rglob("*.py"):
        if bases & set(re.findall(r"^class \w+\((\w+)\):", path.read_text(), re.MULTILINE)):
            importlib.import_module(".".join(("cfkit", *path.relative_to(root).with_suffix("").parts)))
    found, stack = {}, [CfkitError]
    while stack:
        for sub in stack.pop().__subclasses__():
            if sub.__module__.startswith("cfkit."):
                found[sub.__name__] = sub
            stack.append(sub)
    return found


def test_every_error_class_exits_with_the_code_of_its_kind():
    classes = _error_classes()
    assert set(classes) == set(EXIT_CODES), "classify each new error class by the rule in cfkit/errors.py"
    assert {name: cls.exit_code for name, cls in classes.items()} == EXIT_CODES


ERRORS = [
    ConfigError("--epochs must be positive"),
    InputError("data/x", "manifest.json is missing"),
    OutputExists("runs/a"),
    OutputError("runs/a", "No space left on device"),
    Interrupted("stopped during epoch 3"),
    LinkTimeout("the observer", "radio://0/80/2M", 2.0, "is it on?"),
    LinkLost("the target", "udp://127.0.0.1:19850", "no answer"),
    DroneRefused("the observer", "radio://0/80/2M", "take off", "locked"),
    FlightAborted("link lost", "observer", "landed"),
    TrackingError("http://127.0.0.1:5000", "connection refused"),
]


@pytest.mark.parametrize("error", ERRORS, ids=lambda e: type(e).__name__)
def test_an_error_pickles_as_itself(error: CfkitError) -> None:
    copy = pickle.loads(pickle.dumps(error))
    assert type(copy) is type(error)
    assert str(copy) == str(error)
    assert copy.__dict__ == error.__dict__
    assert copy.exit_code == error.exit_code


def _missing_manifest(path: str) -> None:
    raise InputError(path, "manifest.json is missing")


def test_an_error_in_a_worker_process_reaches_the_parent() -> None:
    with ProcessPoolExecutor(max_workers=1) as pool:
        future = pool.submit(_missing_manifest, "data/x")
        with pytest.raises(InputError, match=r"^data/x: manifest.json is missing$") as caught:
            future.result(timeout=60)
    assert caught.value.problem == "manifest.json is missing"


@pytest.mark.parametrize("args", [
    ["replay", "r.mcap", "--serve", "--port", "-1"],
    ["replay", "r.mcap", "--serve", "--port", "70000"],
    ["replay", "r.mcap", "--serve", "--grpc-port", "-5"],
    ["viz", "dataset", "d", "--serve", "--port", "65536"],
    ["viz", "run", "r", "d", "--serve", "--grpc-port", "-1"],
    ["sim", "serve", "--base-port", "-1"],
    ["sim", "serve", "--camera-port", "70000"],
    ["sim", "serve", "--mocap-port", "99999"],
], ids=" ".join)
def test_a_port_outside_0_to_65535_is_a_usage_error(capsys, args):
    # Before: OverflowError from the socket layer, with a traceback, once the recording had been read.
    assert main(args) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and f"Invalid value for '{args[-2]}'" in err, err
