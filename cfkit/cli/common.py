"""Helpers shared by the commands: output paths, progress, summary tables."""

from __future__ import annotations

import datetime
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from cfkit.errors import OutputError, OutputExists


def prepare_output_dir(path: Path, force: bool) -> Path:
    """Create an output directory; an existing non-empty one is an error unless `force` (then it is emptied)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputError(path, "it exists and is not a directory")
    if path.exists() and any(path.iterdir()):
        if not force:
            raise OutputExists(path)
        shutil.rmtree(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(path, exc.strerror or str(exc)) from exc
    if not os.access(path, os.W_OK):
        raise OutputError(path, "permission denied")
    return path


def progress(*, figures: bool = False, interval_s: float = 10.0, stream: TextIO | None = None,
             clock: Callable[[], float] = time.monotonic):
    """Progress of a long command on stderr: a rich bar on a terminal, plain lines elsewhere.

    A rich bar prints nothing where stderr is not a terminal (`nohup`, CI, a pipe) until the command ends; there
    the progress is a line every `interval_s` and one when a task completes, as training frameworks log.

    Args:
        figures: the tasks carry a `figures` field (training's losses and speed), shown instead of done/total.
        interval_s: seconds between two plain lines of one task.
        stream: where to write (default: stderr).
        clock: seconds, monotonic (a fake one in tests).

    Returns:
        A context manager with `add_task(description, total=None, **fields)` and
        `update(task, completed=, total=, description=, **fields)`, as `rich.progress.Progress` has.
    """
    stream = sys.stderr if stream is None else stream
    isatty = getattr(stream, "isatty", None)
    if not (callable(isatty) and isatty()):
        return LineProgress(stream, interval_s, clock, figures)
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[figures]}") if figures else MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(file=stream),
        transient=True,  # the bar vanishes when done: what stays is the summary, or the one-line error
    )


@dataclass
class _LineTask:
    """One task of a `LineProgress`: what it shows and when it last printed."""

    description: str
    total: float | None
    fields: dict[str, Any]
    started: float
    printed: float
    completed: float = 0.0
    finished: bool = False


class LineProgress:
    """Progress as plain lines, for a stream that is not a terminal: `rich.progress.Progress`'s task interface.

    Each task prints its line (see `line`) at most every `interval_s`, and once when it completes if it took that
    long (a shorter task prints nothing, as a terminal's bar leaves nothing behind); `figures`: as `progress`'s.
    """

    def __init__(self, stream: TextIO, interval_s: float, clock: Callable[[], float], figures: bool = False) -> None:
        self._stream, self._interval_s, self._clock, self._figures = stream, interval_s, clock, figures
        self._tasks: list[_LineTask] = []

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def add_task(self, description: str, total: float | None = None, **fields: Any) -> int:
        """Start a task; returns its id."""
        now = self._clock()
        self._tasks.append(_LineTask(description, total, fields, started=now, printed=now))
        return len(self._tasks) - 1

    def update(self, task_id: int, *, completed: float | None = None, total: float | None = None,
               description: str | None = None, **fields: Any) -> None:
        """Record a task's progress; print its line if `interval_s` has passed since the last or it completed."""
        task = self._tasks[task_id]
        if total is not None:
            task.total = total
        if completed is not None:
            task.completed = completed
        if description is not None:
            task.description = description
        task.fields.update(fields)
        now = self._clock()
        finished = task.total is not None and task.completed >= task.total
        ends = finished and not task.finished and now - task.started >= self._interval_s
        task.finished |= finished
        if ends or (not finished and now - task.printed >= self._interval_s):
            task.printed = now
            self._stream.write(self.line(task, now) + "\n")
            self._stream.flush()

    def line(self, task: _LineTask, now: float) -> str:
        """`description: done/total unit, rate unit/s, ETA h:mm:ss`; with figures `description: figures, percent,
        ETA ...`; `done in h:mm:ss` instead of the ETA once complete."""
        elapsed = now - task.started
        if self._figures:
            parts = [str(task.fields["figures"])] if task.fields.get("figures") else []
            if task.total:
                parts.append(f"{task.completed / task.total:.0%}")
        else:  # items: how many and how fast, in the task's `unit` field if it has one
            unit = f" {task.fields['unit']}" if task.fields.get("unit") else ""
            parts = [(f"{task.completed:g}/{task.total:g}" if task.total is not None else f"{task.completed:g}") + unit]
            if elapsed > 0:
                parts.append(f"{task.completed / elapsed:.3g}{unit}/s")
        if task.total is not None and task.completed >= task.total:
            parts.append(f"done in {_clock_text(elapsed)}")
        elif task.total is not None and task.completed > 0 and elapsed > 0:
            parts.append(f"ETA {_clock_text((task.total - task.completed) * elapsed / task.completed)}")
        return f"{task.description}: {', '.join(parts)}"


def _clock_text(seconds: float) -> str:
    """`h:mm:ss`, as rich's time columns show it."""
    return str(datetime.timedelta(seconds=round(seconds)))


def summary_table(*columns: str, title: str | None = None):
    """A rich table of figures that never cuts a value: on a narrow terminal a cell wraps (folds), never `…`.

    Light borders, so that it fits 80 columns where it can; a header of two short lines (`"in\\nview"`) keeps a
    column as narrow as its figures.
    """
    from rich import box
    from rich.table import Table

    result = Table(title=title, box=box.SIMPLE_HEAD, header_style="bold", show_edge=False, padding=(0, 1, 0, 0))
    for column in columns:
        result.add_column(column, overflow="fold")
    return result


def dataset_lines(path: Path) -> list[str]:
    """What `cfkit split` and `cfkit info DIR` print of a dataset directory: its counts and the LED gauges of `Q`
    (of `T_l` in a set without `Q`: the synthetic set `T_s`)."""
    from cfkit.dataset.format import open_dataset, summary_lines
    from cfkit.learn.gauges import gauge_line

    dataset = open_dataset(path)
    return [*summary_lines(dataset), gauge_line(dataset, "Q" if len(dataset.indices("Q")) else "T_l")]
