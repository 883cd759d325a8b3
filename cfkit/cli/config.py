"""`--config FILE.yaml`: a command's options from a file, the command line over it, and the effective config.

The file's keys are the command's option names (`labeled: 120`, `labeled-fraction: 0.3` or `labeled_fraction`)
and its arguments' (`dataset: data/sim-mini`). `config_option` is an eager option: click reads it before the
others, its callback checks every key and value and puts them in the context's `default_map`, so an option given
on the command line wins and `--help` after `--config` shows the file's values as the defaults. Each command that
takes it writes `effective_config()` next to its output, in the same keys: a file `--config` reads back.
"""

from __future__ import annotations

import difflib
import enum
from pathlib import Path
from typing import Any

import typer
from typer import _click  # Typer (>= 0.29) vendors click: its Context and Parameter types
from typer._click.globals import get_current_context

FLAG = "--config"  # never a key of the file nor of the effective config


def config_option() -> Any:
    """The `--config FILE.yaml` option of a command (declare it first: its values are the others' defaults)."""
    return typer.Option(None, FLAG, is_eager=True, callback=_load, show_default=False,
                        help="YAML file of option values (keys: the option names, e.g. epochs: 40); options given "
                             "on the command line override it.")


def key_of(param: _click.Parameter) -> str:
    """A parameter's key in a config file: its longest flag without dashes (`labeled-fraction`), or an argument's
    name."""
    if param.param_type_name == "option":
        return max(param.opts, key=len).lstrip("-")
    return param.name or ""


def _normal(key: str) -> str:
    """Dashes and underscores are the same in a key."""
    return key.replace("_", "-")


def _keys(command: _click.Command) -> dict[str, _click.Parameter]:
    """The keys a config file may set for `command`, normalised, and their parameters."""
    return {_normal(key_of(p)): p for p in command.params if FLAG not in p.opts and p.expose_value}


def _load(ctx: _click.Context, param: _click.Parameter, value: Path | None) -> Path | None:
    """Read the file into `ctx.default_map`, each value checked as the command line would check it."""
    if value is None or ctx.resilient_parsing:  # resilient: shell completion, which must not fail on a bad file
        return value
    from cfkit.errors import InputError
    from cfkit.files import read_yaml

    data = read_yaml(value, "config")
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(value, "a config file is a mapping of option names to values")
    known = _keys(ctx.command)
    defaults: dict[str, Any] = {}
    for key, item in data.items():
        target = known.get(_normal(str(key)))
        if target is None:
            names = sorted(key_of(p) for p in known.values())
            close = difflib.get_close_matches(_normal(str(key)), names, n=2)
            hint = f"; did you mean {' or '.join(close)}?" if close else f"; valid keys: {', '.join(names)}"
            raise InputError(value, f"unknown option {key!r} of {ctx.command_path}{hint}")
        if isinstance(item, bool) and not getattr(target, "is_flag", False):  # YAML 1.1 reads on/off/yes/no so
            raise InputError(value, f"{key}: YAML reads this as {str(item).lower()}, not text; quote it ('on')")
        try:
            target.get_runtime_param().coerce(item, param=target, ctx=ctx)  # Typer's own conversion
        except typer.BadParameter as exc:
            raise InputError(value, exc.format_message()) from None
        defaults[target.name or ""] = item
    ctx.default_map = {**(ctx.default_map or {}), **defaults}
    return value


def effective_config(ctx: _click.Context | None = None) -> dict[str, Any]:
    """The running command's options and arguments as they took effect (file, command line or default), by key,
    in JSON's and YAML's types."""
    ctx = ctx or get_current_context()
    return {key_of(p): _plain(ctx.params[p.name]) for p in _keys(ctx.command).values() if p.name in ctx.params}


def _plain(value: Any) -> Any:
    """A value JSON and YAML write: paths and enums as text, tuples as lists."""
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, list | tuple):
        return [_plain(v) for v in value]
    return value


def effective_metadata(ctx: _click.Context | None = None) -> dict[str, str]:
    """`effective_config()` as an MCAP metadata record holds it: each value as JSON text."""
    import json

    return {key: json.dumps(value) for key, value in effective_config(ctx).items()}


def write_effective_config(path: Path, ctx: _click.Context | None = None) -> Path:
    """Write `effective_config()` to `path` as YAML, atomically; returns `path`."""
    import yaml

    from cfkit.files import write_text_atomic

    write_text_atomic(path, yaml.safe_dump(effective_config(ctx), sort_keys=False))
    return path
