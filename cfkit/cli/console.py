"""`cfkit console`: the GAP8's UART console and result stream, read with pyserial, printed and logged to MCAP."""

from __future__ import annotations

from pathlib import Path

import typer

from cfkit.cli.defaults import option

CONSOLE = "cfkit.deploy.console:read_console"
EXAMPLE = ("Example: cfkit console /dev/ttyUSB0 --baud 115200 --out gap8.mcap  (a USB-serial adapter on the "
           "AI-deck's UART; cfkit sim serve --gap8-uart offers a simulated one)")


def register(app: typer.Typer) -> None:
    """Add `console` to the `cfkit` app."""
    app.command("console", epilog=EXAMPLE)(console)


def console(
    port: str = typer.Argument(..., help="Serial port: /dev/ttyUSB0, COM3, or the pseudo-terminal cfkit sim serve "
                               "--gap8-uart prints."),
    baud: int = option(CONSOLE, "baud", "--baud", help="Baud rate of the GAP8's UART."),
    out: Path = typer.Option(None, "--out", help="MCAP file to log to (never overwritten): /gap8/result "
                             "(cfkit.Prediction) and /gap8/console (foxglove.Log), stamped with host time."),
    seconds: float = option(CONSOLE, "seconds", "--seconds", help="Stop after this long, s (default: at Ctrl-C)."),
) -> None:
    """Print and log what the GAP8 sends on its UART: result messages and printf lines.

    Each per-frame result message (the 16 bytes the GAP8 sends the STM32) is decoded with the firmware's parser
    and printed as one line; text lines are printed as they are. Malformed bytes are dropped (the parser
    resynchronises on the next message) and counted in the summary. Ends at Ctrl-C, after --seconds, or with exit
    code 1 when the port goes away; the MCAP file is finished in every case."""
    import signal
    import threading

    from cfkit.deploy.console import describe, read_console
    from cfkit.files import check_output_file

    if out is not None:
        check_output_file(out, (".mcap",))  # before the port opens; the writer refuses an existing file
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        summary = read_console(port, baud, out, on_event=lambda event: typer.echo(describe(event)), stop=stop,
                               seconds=seconds)
    finally:
        signal.signal(signal.SIGINT, previous)
    typer.echo(f"{summary.messages} result messages, {summary.lines} text lines, {summary.malformed_bytes} "
               f"malformed bytes ({summary.bad_crc} bad CRC) in {summary.seconds:.1f} s"
               + (f"; logged to {out}" if out is not None else ""), err=True)
