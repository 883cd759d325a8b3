"""Every option's default is written once: in the library (the config dataclass field or function parameter the
option fills), or, for what only the command line has, in the command and in `CLI_OWNED` below."""

import dataclasses
import importlib
import inspect
import subprocess
import sys

import pytest
import typer

from cfkit.cli import app
from cfkit.cli.defaults import DERIVED, library_default

# (command, option): why the command itself owns this default. A new option that repeats a library default by
# value instead of deriving it (`cfkit.cli.defaults.option`) is not here, and fails the walk below.
CLI_OWNED = {
    ("cfkit", "--version"): "prints the version",
    ("cfkit", "--verbose"): "the log level",
    ("cfkit demo", "--force"): "replace the output directory",
    ("cfkit record", "--bodies"): "the text form of FlightConfig.bodies (its default a factory): see below",
    ("cfkit record", "--rerun"): "no live view unless asked",
    ("cfkit split", "--recipe"): "no recipe: SplitConfig's defaults",
    ("cfkit split", "--out"): "required unless --summary",
    ("cfkit split", "--labeled"): "None: the recipe's or SplitConfig's value (SplitConfig.override)",
    ("cfkit split", "--test-fraction"): "None: the recipe's or SplitConfig's value",
    ("cfkit split", "--test-environment"): "None: the recipe's or SplitConfig's value",
    ("cfkit split", "--size"): "None: the recipe's or SplitConfig's value",
    ("cfkit split", "--seed"): "None: the recipe's or SplitConfig's value",
    ("cfkit split", "--summary"): "another mode of the command",
    ("cfkit train", "--out"): "TrainConfig.out is required; the command needs it unless --dry-run",
    ("cfkit train", "--dry-run"): "another mode of the command",
    ("cfkit train", "--mlflow"): "None: cfkit.learn.tracking.resolve_mlflow's default, which depends on the install",
    ("cfkit replay", "--model"): "no predictions unless asked",
    ("cfkit console", "--out"): "None: print only, log nothing",
    ("cfkit sweep", "--dataset"): "None: the grid file's dataset",
    ("cfkit sweep", "--epochs"): "None: the grid file's epochs",
    ("cfkit sweep", "--seeds"): "None: every seed of the grid file",
    ("cfkit sweep", "--mlflow"): "None: cfkit.learn.tracking.resolve_mlflow's default, as cfkit train",
    ("cfkit replay", "--save"): "None: cfkit.viz.replay.default_output unless --serve",
    ("cfkit export", "--force"): "replace the output directory",
    ("cfkit fly-track", "--camera"): "FlightConfig.camera is required; empty: none (onboard mode)",
    ("cfkit fly-track", "--out"): "None: cfkit.track.config.default_out()",
    ("cfkit fly-track", "--rerun"): "no live view unless asked",
    ("cfkit fly-track", "--bodies"): "the text form of FlightConfig.bodies: see below",
    ("cfkit sim envs", "--describe"): "what to print",
    ("cfkit sim preview", "--env"): "render_previews has no defaults: the contact sheet's",
    ("cfkit sim preview", "--seed"): "the contact sheet's",
    ("cfkit sim preview", "--count"): "the contact sheet's",
    ("cfkit sim preview", "--annotate"): "what to draw",
    ("cfkit sim generate", "--env"): "None: every room of cfkit.sim.environments",
    ("cfkit sim generate", "--force"): "replace the output directory",
    ("cfkit sim multi", "--env"): "None: every room of cfkit.sim.environments",
    ("cfkit sim serve", "--seconds"): "how long the command serves",
    **dict.fromkeys([(c, "--config") for c in ("cfkit record", "cfkit train", "cfkit fly-track",
                                               "cfkit sim generate", "cfkit sweep")],
                    "no file: every option's own default"),
    ("cfkit viz dataset", "--save"): "None: cfkit.viz.dataset.default_output unless --serve",
    ("cfkit viz run", "--save"): "None: cfkit.viz.run.default_output unless --serve",
}


def options():
    """(command path, option name, click parameter, typer OptionInfo) of every option of every command."""
    found = []

    def walk(command, path):
        callback = getattr(command.callback, "__wrapped__", command.callback)
        signature = inspect.signature(callback) if callback is not None else None
        for param in command.params:
            if param.param_type_name == "option" and param.name in signature.parameters:  # not Typer's own
                found.append((path, param.opts[0], param, signature.parameters[param.name].default))
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(typer.main.get_command(app), "cfkit")
    return found


def real_default(reference: str, name: str):
    """The default as Python sees it, importing the module (torch and all)."""
    module, _, qualname = reference.partition(":")
    target = getattr(importlib.import_module(module), qualname)
    if dataclasses.is_dataclass(target):
        field = {f.name: f for f in dataclasses.fields(target)}[name]
        return field.default_factory() if field.default is dataclasses.MISSING else field.default
    init = target.__init__ if inspect.isclass(target) else target
    return inspect.signature(init).parameters[name].default


@pytest.mark.parametrize(("command", "flag", "param", "info"),
                         [pytest.param(*option, id=f"{option[0]} {option[1]}") for option in options()])
def test_every_option_default_is_the_librarys_or_listed_as_the_commands(command, flag, param, info):
    if id(info) in DERIVED:
        reference, name, format = DERIVED[id(info)]
        expected = real_default(reference, name)
        assert param.default == (format(expected) if format else expected), (reference, name)
        assert (command, flag) not in CLI_OWNED
    elif not param.required:
        assert (command, flag) in CLI_OWNED, f"{command} {flag}: derive its default from the library (option())"


def test_min_max_options_read_back_as_the_librarys_pair():
    from cfkit.cli.sim import _pair

    formatted = [(param, DERIVED[id(info)]) for _, _, param, info in options() if DERIVED.get(id(info), (0, 0, 0))[2]]
    assert formatted
    for param, (reference, name, _) in formatted:
        assert _pair(param.default, param.opts[0]) == real_default(reference, name)


def test_the_list_of_command_owned_defaults_names_only_existing_options():
    existing = {(command, flag) for command, flag, _, _ in options()}
    assert set(CLI_OWNED) <= existing, set(CLI_OWNED) - existing


def test_the_bodies_option_spells_the_flights_default():
    from cfkit.flight.config import parse_bodies

    default = real_default("cfkit.flight.config:FlightConfig", "bodies")
    for command, flag, param, _ in options():
        if flag == "--bodies":
            assert parse_bodies(param.default) == default, command


@pytest.mark.parametrize(
    ("reference", "name", "message"),
    [
        ("cfkit.record.config:RecordConfig", "bodies", "a factory"),
        ("cfkit.record.config:RecordConfig", "target", "has no default"),
        ("cfkit.record.config:RecordConfig", "no_such_field", "has no field"),
        ("cfkit.learn.evaluate:evaluate", "no_such_parameter", "has no parameter"),
        ("cfkit.learn.train:NoSuchConfig", "epochs", "no such class"),
    ],
)
def test_a_default_that_is_not_a_constant_in_the_source_is_refused(reference, name, message):
    with pytest.raises(LookupError, match=message):
        library_default(reference, name)


def test_inherited_fields_and_imported_constants_are_followed():
    assert library_default("cfkit.track.config:TrackConfig", "connect_timeout_s") == 10.0  # FlightConfig's
    assert library_default("cfkit.sim.serve:ServeConfig", "base_port") == 19850  # cfkit.sim.crtp_server's


def test_a_default_is_read_in_the_module_that_writes_it(tmp_path, monkeypatch):
    (tmp_path / "cfkit_test_base.py").write_text("from dataclasses import dataclass, field\nRATE = 3\n\n"
                                                 "@dataclass\nclass Base:\n    rate: int = field(default=RATE)\n")
    (tmp_path / "cfkit_test_sub.py").write_text("from cfkit_test_base import Base\nRATE = 99\n\n"
                                                "class Sub(Base):\n    pass\n\n"
                                                "def run(a, b=-RATE, *, c=(1, 2)):\n    pass\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert library_default("cfkit_test_sub:Sub", "rate") == 3  # the base module's RATE, not the subclass's
    assert library_default("cfkit_test_sub:run", "c") == (1, 2)
    with pytest.raises(LookupError, match="not a constant"):
        library_default("cfkit_test_sub:run", "b")  # an expression, even of constants


def test_building_the_commands_imports_no_library_module_nor_torch_or_numpy():
    # cfkit.text (plurals, figures; the standard library only) is the one library module the printers import.
    code = ("import sys, typer, cfkit.cli\n"
            "typer.main.get_command(cfkit.cli.app)\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'numpy', 'cv2')\n"
            "       or m.startswith('cfkit.') and not m.startswith(('cfkit.cli', 'cfkit.errors', 'cfkit.text'))]\n"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
