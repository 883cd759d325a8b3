"""Help pages a person reads: metavars that say what to give (RUN, DATASET, FILE.mcap, SECONDS), no type names.

Typer shows each parameter's type (`<bool>`, `<path>`, `<list[Path]>`), a required argument as `{path}`, and
keeps a docstring's line breaks where rich would wrap to the terminal. `ReadableGroup`, the class of the root
command, rewrites the command tree it is built with: a flag shows no placeholder, every other parameter a
metavar (`METAVARS`, else `N` for a count, else its name in capitals), and each description is re-flowed.
"""

from __future__ import annotations

import inspect

from typer import _click  # Typer (>= 0.29) vendors click: its Context and Command types
from typer.core import TyperArgument, TyperGroup

# What to give, where an option's name in capitals would not say it; a (command, option) pair first.
METAVARS: dict[str | tuple[str, str], str] = {
    ("demo", "--out"): "DIR", ("record", "--out"): "FILE.mcap", ("fly-track", "--out"): "FILE.mcap",
    ("split", "--out"): "DATASET", ("train", "--out"): "RUN", ("export", "--out"): "DIR",
    ("preview", "--out"): "FILE.png", ("generate", "--out"): "DIR", ("console", "--out"): "FILE.mcap",
    ("sweep", "--out"): "DIR", ("report", "--out"): "DIR", "grid": "GRID.yaml", "sweep_dir": "SWEEP_DIR",
    # arguments, by parameter name
    "run_dir": "RUN", "dataset_dir": "DATASET", "directory": "DATASET", "recording": "FILE.mcap",
    "source": "FILE.mcap", "destination": "COPY.mcap", "files": "FILE.mcap...", "inputs": "RECORDING...",
    # options
    "--target": "URI", "--observer": "URI", "--camera": "URI", "--mocap": "URI", "--mlflow": "URI", "--host": "ADDRESS",
    "--model": "RUN", "--calib": "DATASET", "--summary": "DATASET", "--recipe": "FILE.yaml", "--config": "FILE.yaml",
    "--calibration": "FILE.yaml", "--save": "FILE.rrd", "--plot": "FILE.png", "--json": "FILE.json",
    "--blob": "FILE.bin", "--onboard-model": "FILE.bin", "--rerun": "VIEWER", "--bodies": "NAMES",
    "--geofence": "BOX", "--led-interval": "MIN,MAX", "--distance-range": "MIN,MAX", "--env": "ROOM",
    "--environment": "ROOM", "--test-environment": "ROOM", "--size": "SIZE", "--seed": "SEED", "--subset-seed": "SEED",
    "--labeled-fraction": "FRACTION", "--test-fraction": "FRACTION", "--battery": "FRACTION",
    "--loss": "P", "--mocap-frame-loss": "P", "--min-confidence": "CONFIDENCE", "--led-mode": "MODE",
    **dict.fromkeys(("--port", "--grpc-port", "--base-port", "--camera-port", "--mocap-port"), "PORT"),
    **dict.fromkeys(("--duration", "--flight", "--track", "--connect-timeout", "--period", "--time-constant",
                     "--land-after", "--seconds", "--camera-drop-every", "--mocap-dropout-every",
                     "--mocap-dropout-duration"), "SECONDS"),
    **dict.fromkeys(("--distance", "--height", "--amplitude-y", "--amplitude-z"), "METRES"),
    **dict.fromkeys(("--fps", "--mocap-hz", "--gap8-fps"), "HZ"),
    "--latency": "MS", "--address": "ADDRESS", "--gap8-console": "DEVICE", "port": "DEVICE", "--baud": "BAUD",
    "--gap8-baud": "BAUD", "--track-accel": "PSD",
}


class ReadableArgument(TyperArgument):
    """An argument shown by its metavar alone: `RUN` in the usage line and the table, not `{run}` and `<path>`."""

    def display_type_rich(self, ctx: _click.Context) -> str | None:
        """No type column: the metavar says it."""
        return None

    def get_usage_pieces(self, ctx: _click.Context) -> list[str]:
        """`RUN`, or `[RUN]` when optional."""
        name = self.display_name_raw
        return [name if self.required else f"[{name}]"]


class ReadableGroup(TyperGroup):
    """The root command: its tree of commands gets readable metavars and re-flowed descriptions."""

    def __init__(self, **attrs) -> None:
        super().__init__(**attrs)
        readable(self, self.context_settings.get("help_option_names", ["--help"]))

    def get_params(self, ctx: _click.Context) -> list[_click.Parameter]:
        """The parameters, Typer's --install-completion and --show-completion (added after `__init__`) readable."""
        params = super().get_params(ctx)
        for param in params:
            readable_param(self, param)
        return params


def readable(command: _click.Command, help_names: list[str]) -> None:
    """Give `command` and every command below it readable help (see the module's docstring)."""
    command.help = reflow(command.help)
    help_option = command.get_help_option(_click.Context(command, help_option_names=help_names))
    for param in [*command.params, *([help_option] if help_option is not None else [])]:
        readable_param(command, param)
    for sub in getattr(command, "commands", {}).values():
        readable(sub, help_names)


def readable_param(command: _click.Command, param: _click.Parameter) -> None:
    """Give a parameter of `command` its readable metavar (see the module's docstring)."""
    if isinstance(param, TyperArgument):
        param.metavar = param.metavar or METAVARS.get(param.name, param.name.upper())
        param.__class__ = ReadableArgument  # same state, readable display
    elif getattr(param, "is_flag", False) or getattr(param, "count", False):
        param.metavar = ""  # a switch takes no value: nothing to show
    elif param.metavar is None:
        param.metavar = metavar(command.name or "", param)


def metavar(command: str, param: _click.Parameter) -> str:
    """The metavar of an option of `command` that declares none."""
    flag = max(param.opts, key=len)
    if (command, flag) in METAVARS:
        return METAVARS[command, flag]
    if flag in METAVARS:
        return METAVARS[flag]
    if getattr(param, "type_descriptor", None) is not None and param.type_descriptor.annotation is int:
        return "N"
    return flag.lstrip("-").replace("-", "_").upper()


def reflow(text: str | None) -> str | None:
    """Join the lines of each paragraph, so rich wraps a description to the terminal, not at the source's."""
    if not text:
        return text
    return "\n\n".join(" ".join(paragraph.split("\n")) for paragraph in inspect.cleandoc(text).split("\n\n"))
