"""Helpers shared by the commands: output paths, progress bars."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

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


def progress():
    """A rich progress bar on stderr with the columns cfkit's long commands use."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=Console(stderr=True),
        transient=True,  # the bar vanishes when done: what stays is the summary, or the one-line error
    )


def dataset_lines(path: Path) -> list[str]:
    """What `cfkit split` and `cfkit info DIR` print of a dataset directory: its counts and the LED gauges of `Q`."""
    from cfkit.dataset.format import open_dataset, summary_lines
    from cfkit.learn.gauges import gauge_line

    dataset = open_dataset(path)
    return [*summary_lines(dataset), gauge_line(dataset)]
