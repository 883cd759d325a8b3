"""Command-line options whose defaults are the library's: a config dataclass's field or a function's parameter.

`option("cfkit.learn.config:TrainConfig", "epochs", "--epochs", help=...)` is a `typer.Option` whose default is
`TrainConfig.epochs`'s, so every default is written once, in the library. Typer builds every command's options
at start-up, and importing the configs there would load torch, numpy and the simulator for `cfkit --help`; so
the default is read from the module's source instead: a literal, `field(default=...)`, or a module constant
(followed through `from ... import`). `tests/cli/test_defaults.py` checks each one against the imported class.
"""

from __future__ import annotations

import ast
import contextlib
import functools
import importlib.machinery
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import typer

# id(typer OptionInfo) -> (reference, name, format): which library default each derived option shows.
DERIVED: dict[int, tuple[str, str, Callable[[Any], Any] | None]] = {}


def option(reference: str, name: str, *flags: str, format: Callable[[Any], Any] | None = None, **kwargs) -> Any:
    """A `typer.Option` whose default is the default of `name` in `reference`.

    Args:
        reference: `module:Class` (a dataclass's field; a class with its own `__init__`: that parameter) or
            `module:function` (a parameter).
        name: the field or parameter.
        *flags: the option's names (`--epochs`).
        format: turns the library's value into the option's (a pair `(1.0, 4.0)` into the text `1,4`).
        **kwargs: the other `typer.Option` arguments (`help`, ...).
    """
    value = library_default(reference, name)
    info = typer.Option(format(value) if format is not None else value, *flags, **kwargs)
    DERIVED[id(info)] = (reference, name, format)
    return info


def library_constant(reference: str) -> Any:
    """A module constant (`module:NAME`), read from source as the defaults are: a help text that quotes the
    library's own words (`cfkit.dataset.splits:SPLITS_HELP`) without importing the library at start-up.

    Raises:
        LookupError: no such module or constant, or its value is not a literal.
    """
    module, _, name = reference.partition(":")
    return _evaluate(module, ast.Name(name), reference, name)


def port_option(reference: str, name: str, *flags: str, help: str) -> Any:
    """`option` for a TCP/UDP port: Typer refuses a value outside 0-65535 as a usage error (exit code 2) before the
    command runs, for every port option alike. A callback rather than an `IntRange`, whose range would widen
    every help page's metavar column."""
    return option(reference, name, *flags, help=help, callback=_check_port)


def _check_port(value: int | None) -> int | None:
    if value is not None and not 0 <= value <= 65535:
        raise typer.BadParameter(f"{value} is not a port (0-65535)")
    return value


def pair_text(pair: tuple[float, float]) -> str:
    """`(1.0, 4.0)` -> `1,4`: a MIN,MAX option's text."""
    return ",".join(f"{value:g}" for value in pair)


def library_default(reference: str, name: str) -> Any:
    """The default of field or parameter `name` of `reference` (`module:Class` or `module:function`), from source.

    Raises:
        LookupError: no such class, function, field or parameter, or its default is not a constant.
    """
    module, _, qualname = reference.partition(":")
    node = _definitions(module).get(qualname)
    if node is None:
        raise LookupError(f"{reference}: no such class or function")
    found = _default_node(module, node, name)
    if found is None:
        raise LookupError(f"{reference}: {name} has no default")
    return _evaluate(*found, reference, name)


class _Imported(NamedTuple):
    """A name a module imports: `from MODULE import NAME`."""

    module: str
    name: str


@functools.cache
def _definitions(module: str) -> dict[str, ast.AST | _Imported]:
    """The module's top-level classes, functions and constants (their value's node) by name, and its imports."""
    names: dict[str, ast.AST | _Imported] = {}
    for node in ast.parse(_module_path(module).read_text(encoding="utf-8")).body:
        if isinstance(node, ast.ClassDef | ast.FunctionDef):
            names[node.name] = node
        elif isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            names[node.targets[0].id] = node.value
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.value is not None:
            names[node.target.id] = node.value
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for alias in node.names:
                names[alias.asname or alias.name] = _Imported(node.module, alias.name)
    return names


def _module_path(module: str) -> Path:
    """The source file of `module`, found without importing it or the packages above it."""
    spec, path = None, None
    parts = module.split(".")
    for depth in range(1, len(parts) + 1):
        name = ".".join(parts[:depth])
        loaded = sys.modules.get(name)  # where it was imported from, if it was
        spec = loaded.__spec__ if loaded is not None else importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.origin is None:
            raise LookupError(f"no module {module}")
        path = spec.submodule_search_locations
    return Path(spec.origin)


def _default_node(module: str, node: ast.AST | _Imported, name: str) -> tuple[str, ast.expr] | None:
    """The default's expression and the module it is written in; None if `name` has no default."""
    if isinstance(node, _Imported):
        return _default_node(node.module, _definitions(node.module)[node.name], name)
    if isinstance(node, ast.FunctionDef):
        args = node.args
        positional = [*args.posonlyargs, *args.args]
        if name not in {a.arg for a in [*positional, *args.kwonlyargs]}:
            raise LookupError(f"{module}:{node.name} has no parameter {name}")
        defaults = dict(zip([a.arg for a in positional[len(positional) - len(args.defaults):]], args.defaults,
                            strict=True))
        defaults.update((a.arg, d) for a, d in zip(args.kwonlyargs, args.kw_defaults, strict=True) if d is not None)
        return (module, defaults[name]) if name in defaults else None
    if isinstance(node, ast.ClassDef):
        init = next((n for n in node.body if isinstance(n, ast.FunctionDef) and n.name == "__init__"), None)
        if init is not None:
            return _default_node(module, init, name)
        for item in node.body:  # a dataclass: its annotated fields
            if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name) and item.target.id == name:
                return (module, item.value) if item.value is not None else None
        for base in node.bases:  # inherited fields
            if isinstance(base, ast.Name) and base.id in _definitions(module):
                with contextlib.suppress(LookupError):
                    return _default_node(module, _definitions(module)[base.id], name)
        raise LookupError(f"{module}:{node.name} has no field {name}")
    raise LookupError(f"{module}: {name} is looked up on something that is neither a class nor a function")


def _evaluate(module: str, node: ast.expr, reference: str, name: str) -> Any:
    """The value of a constant expression written in `module`: a literal, `field(default=...)`, a constant, or
    two of these added (tuples joined)."""
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "field":
        value = next((k.value for k in node.keywords if k.arg == "default"), None)
        if value is None:
            raise LookupError(f"{reference}: {name}'s default is a factory, not a constant")
        return _evaluate(module, value, reference, name)
    if isinstance(node, ast.Name):
        target = _definitions(module).get(node.id)
        if isinstance(target, _Imported):
            return _evaluate(target.module, ast.Name(target.name), reference, name)
        if isinstance(target, ast.expr):
            return _evaluate(module, target, reference, name)
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):  # `FCN_STRATEGIES + ALTERNATIVES`
        return _evaluate(module, node.left, reference, name) + _evaluate(module, node.right, reference, name)
    try:
        return ast.literal_eval(node)
    except ValueError:
        raise LookupError(f"{reference}: {name}'s default {ast.unparse(node)} is not a constant") from None
