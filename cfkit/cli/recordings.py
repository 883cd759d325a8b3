"""`cfkit info` and `cfkit recover`: look at and repair recordings."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path

import typer

from cfkit.text import plural


def register(app: typer.Typer) -> None:
    app.command(epilog="Example: cfkit info recordings/sim-mini/seq-0000.mcap")(info)
    app.command(epilog="Example: cfkit recover crashed.mcap repaired.mcap")(recover)


def info(path: Path = typer.Argument(..., help="A recording (.mcap) or a dataset directory.")) -> None:
    """Describe a recording or a dataset directory.

    Describe a recording (duration, topics with schema, count and rate, dropped and late frames, each drone's
    link quality, latency, battery and supervisor states, metadata, whether the file was closed cleanly) or a
    dataset directory (counts per split)."""
    from rich.console import Console

    from cfkit.cli.common import summary_table
    from cfkit.io.recording_reader import recording_info

    if path.is_dir():
        from cfkit.cli.common import dataset_lines

        for line in dataset_lines(path):
            typer.echo(line)
        return

    summary = recording_info(path)
    console = Console()
    start = datetime.fromtimestamp(summary.start_ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
    state = ("[green]closed cleanly[/green]" if summary.clean
             else "[yellow]cut off (no summary; `cfkit recover` it)[/yellow]")
    if summary.corrupt_chunks:
        state += (f", [red]{plural(summary.corrupt_chunks, 'corrupt chunk')} skipped ({_lost(summary.messages_lost)}; "
                  "`cfkit recover` keeps the rest)[/red]")
    console.print(f"[bold]{summary.path}[/bold]  {summary.size_bytes / 1e6:.1f} MB, {state}")
    console.print(f"start {start}, duration {summary.duration_s:.2f} s, {summary.message_count} messages")
    console.print(f"camera: {summary.frames} frames, {summary.dropped_frames} dropped, {summary.late_frames} late "
                  "(> 100 ms after capture)")
    table = summary_table("topic", "schema", "count", "rate [Hz]")
    for topic in summary.topics:
        table.add_row(topic.topic, topic.schema, str(topic.count), f"{topic.rate_hz:.1f}")
    console.print(table)
    _print_telemetry(console, summary.telemetry)
    for name, values in summary.metadata.items():
        meta = summary_table("key", "value", title=f"metadata {name}")
        for key, value in values.items():
            meta.add_row(key, value if len(value) < 100 else value[:97] + "...")
        console.print(meta)


def _print_telemetry(console, telemetry: dict) -> None:
    """A line per drone: its link, battery and supervisor over the recording; or that none was recorded."""
    from cfkit.cli.flying import number
    from cfkit.io.telemetry import supervisor_names

    if not telemetry:
        console.print("telemetry: none recorded (a simulated sequence, or a file from before cfkit recorded it)",
                      soft_wrap=True)
        return
    for t in telemetry.values():
        down = ", the link down at the end" if t.ended_disconnected else ""
        states = ", ".join(supervisor_names(bits) for bits in t.supervisor_states) or "-"
        console.print(f"telemetry {t.drone}: {t.samples} samples, link quality min {number(t.quality_min, '.0f', ' %')}"
                      f" / median {number(t.quality_median, '.0f', ' %')}, {t.pings_lost} of {t.pings_sent} pings "
                      f"lost{down}, latency median {number(t.latency_median_ms, '.1f')} / p95 "
                      f"{number(t.latency_p95_ms, '.1f', ' ms')}, battery {number(t.battery_start_v, '.2f')} -> "
                      f"{number(t.battery_end_v, '.2f', ' V')}, supervisor states seen: {states}", soft_wrap=True,
                      highlight=False)


def recover(
    source: Path = typer.Argument(..., help="A cut-off (or any) recording."),
    destination: Path = typer.Argument(..., help="Where to write the repaired, indexed copy (must not exist)."),
) -> None:
    """Rewrite a cut-off (crash, power loss, full disk) or damaged recording into a valid, indexed MCAP file of
    its intact messages."""
    from cfkit.io.recording_reader import recover as recover_file

    result = recover_file(source, destination)
    notes = ["the input was complete"] if result.complete else []
    if result.cut_off:
        notes.append("the input was cut off; everything before the break is saved")
    if result.corrupt_chunks:
        notes.append(f"dropped {plural(result.corrupt_chunks, 'corrupt chunk')}, {_lost(result.messages_lost)}")
    elif result.messages_lost:
        notes.append(_lost(result.messages_lost))
    typer.echo(f"wrote {destination}: {result.saved} messages saved ({'; '.join(notes)})")


def _lost(count: int | None) -> str:
    return "an unknown number of messages lost" if count is None else f"{plural(count, 'message')} lost"
