"""The `cfkit` command line: thin Typer commands over the library.

Every command parses its options, calls one library function and prints the result. Errors users can
fix (`CfkitError`) end as one line on stderr and a non-zero exit code; Ctrl-C ends with code 130.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading

import typer

from cfkit import __version__
from cfkit.cli.help import ReadableGroup
from cfkit.errors import CfkitError

app = typer.Typer(
    name="cfkit",
    help="Record, split, train, deploy and fly LED-pretext drone localization for Crazyflies; "
    "a simulator stands in for every piece of hardware.",
    epilog="Example: cfkit demo --out demo  (the whole pipeline on the simulator)",
    no_args_is_help=True,
    cls=ReadableGroup,  # help in metavars a person reads, wrapped to the terminal
    add_completion=True,  # --install-completion, --show-completion; values: cfkit/cli/completion.py
    pretty_exceptions_enable=False,
    rich_markup_mode="rich",
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"cfkit {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Log debug messages."),
) -> None:
    from rich.logging import RichHandler

    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(message)s",
        handlers=[RichHandler(show_path=False, show_time=False, console=_stderr_console())],
        force=True,
    )


def _stderr_console():
    from rich.console import Console

    return Console(stderr=True)


def _register() -> None:
    from cfkit.cli import console, demo, export, learn, record, recordings, sim, split, sweep, track, viz

    app.add_typer(sim.app, name="sim")
    demo.register(app)
    record.register(app)
    recordings.register(app)
    split.register(app)
    learn.register(app)
    viz.register(app)
    export.register(app)
    track.register(app)
    console.register(app)
    sweep.register(app)


_register()


def _let_ctrl_c_through() -> None:
    """Make Ctrl-C (SIGINT) stop every command, even one that starts with SIGINT ignored.

    A shell script's background job (`cfkit train ... &`) starts so, and Python leaves it so: `kill -INT` would
    then do nothing where a user expects the trainer's resumable stop. Commands that fly or serve put their own
    handlers on top of this one while they run.
    """
    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns (and exits with) the command's exit code."""
    _let_ctrl_c_through()
    try:
        code = app(args=argv, prog_name="cfkit", standalone_mode=False)
    except typer.TyperException as exc:  # usage errors: unknown option, bad value, missing argument
        if type(exc).__name__ == "NoArgsIsHelpError":
            print(exc.format_message(), file=sys.stderr)
            code = 0
        else:
            ctx = getattr(exc, "ctx", None)
            hint = f" (see: {ctx.command_path} --help)" if ctx is not None else ""
            print(f"cfkit: error: {exc.format_message()}{hint}", file=sys.stderr)
            code = exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        print("cfkit: interrupted", file=sys.stderr)
        code = 130
    except CfkitError as exc:
        print(f"cfkit: error: {exc}", file=sys.stderr)
        code = exc.exit_code
    if argv is None:
        sys.exit(code or 0)
    return int(code or 0)
