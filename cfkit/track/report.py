"""`cfkit track-report`: the figures of `cfkit fly-track` recordings (paper section V-E and Fig. 7).

From each recording's `/track/error` messages (the observer against its ideal position on its plane, as
recorded during the flight) over the trajectory (`trajectory_time >= 0`): the mean and standard deviation of
the absolute position error on the plane (the paper's 4.2 cm, sigma 4.0 cm for LED-P-30); from
`/observer/servo`, the capture -> setpoint latency of the ground loop (median and 95th percentile) and, with
`--tracker kalman`, what the predictions did to the track (accepted, coasted, rejected, ...: every prediction in
the ground loop; onboard, the newest one at each log sample that brought results); from
`/observer/prediction`, the share of confident predictions. A figure shows the measured and the ideal `y` and
`z` of the observer over time (as the paper's Fig. 7), one colour per run; several runs also give a comparison
table.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cfkit.errors import InputError
from cfkit.files import check_output_file, replace_atomic, write_text_atomic
from cfkit.flight.flight import FLIGHT_METADATA
from cfkit.io import recording as rec
from cfkit.io.recording_reader import open_recording
from cfkit.text import number, plural
from cfkit.track.tracker import Outcome

TRACK_METADATA = "cfkit.track"  # the metadata record `cfkit.track.mission` writes


@dataclass
class TrackRun:
    """One fly-track recording, read back.

    Attributes:
        path: the file.
        name: its stem.
        info: the `cfkit.track` metadata (plan, mode, network, controller).
        flight: the `cfkit.flight` metadata (how it ended), if the file has it.
        t_s: trajectory time of each error sample, s.
        observer_yz: measured observer plane coordinates `(N, 2)`, m.
        ideal_yz: ideal ones `(N, 2)`, m.
        error_m: position error on the plane `(N,)`, m.
        latencies_ms: capture -> setpoint latencies of the ground loop, ms.
        predictions: predictions recorded.
        confident: of which at least the servo's confidence threshold.
        track_outcomes: the tracker's outcomes by name (`cfkit.track.tracker.Outcome`, lower case), counted over
            the servo messages that carry one; empty without the tracker.
    """

    path: Path
    name: str
    info: dict[str, str]
    flight: dict[str, str]
    t_s: np.ndarray
    observer_yz: np.ndarray
    ideal_yz: np.ndarray
    error_m: np.ndarray
    latencies_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))
    predictions: int = 0
    confident: int = 0
    track_outcomes: dict[str, int] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """`name (model, network, mode)`, leaving out what the name already says (`ground (ub, float)`)."""
        model = Path(self.info.get("model", "")).name
        parts = [p for p in (model, self.info.get("network", "?"), self.info.get("mode", "?")) if p and p != self.name]
        parts = list(dict.fromkeys(parts))  # a run named by its mode or model says it once
        return f"{self.name} ({', '.join(parts)})" if parts else self.name

    def summary(self) -> dict:
        """The figures of this run (NaN where there are no samples)."""
        e, lat = self.error_m, self.latencies_ms
        return {
            "run": self.name, "file": str(self.path), "mode": self.info.get("mode", ""),
            "network": self.info.get("network", ""), "model": self.info.get("model", ""),
            "trajectory": self.info.get("trajectory", ""), "reason": self.flight.get("reason", "unknown"),
            "tracked_s": float(self.t_s.max()) if len(self.t_s) else 0.0, "samples": len(e),
            "error_mean_m": float(e.mean()) if len(e) else math.nan,
            "error_std_m": float(e.std()) if len(e) else math.nan,
            "error_median_m": float(np.median(e)) if len(e) else math.nan,
            "error_max_m": float(e.max()) if len(e) else math.nan,
            "latency_median_ms": float(np.median(lat)) if len(lat) else math.nan,
            "latency_p95_ms": float(np.percentile(lat, 95)) if len(lat) else math.nan,
            "latency_count": len(lat), "predictions": self.predictions, "confident": self.confident,
            **{f"track_{name}": count for name, count in self.track_outcomes.items()},
        }


def load_run(path: str | Path) -> TrackRun:
    """Read a fly-track recording.

    Raises:
        InputError: unreadable, or not a fly-track recording (no `/track/error` messages).
    """
    path = Path(path)
    recording = open_recording(path)
    metadata = recording.metadata()
    info = dict(metadata.get(TRACK_METADATA, {}))
    threshold = float(info.get("min_confidence", 0.2))
    samples = []
    for message in recording.messages(rec.TOPIC_TRACKING_ERROR):
        m = message.decode()
        if m.trajectory_time >= 0:
            samples.append((m.trajectory_time, m.observer_plane_y, m.observer_plane_z, m.ideal_plane_y,
                            m.ideal_plane_z, m.error))
    if not samples:
        raise InputError(path, f"no tracking error samples ({rec.TOPIC_TRACKING_ERROR}): not a cfkit fly-track "
                               "recording, or it ended before the target moved")
    data = np.array(samples, dtype=float)
    latencies, outcomes = [], Counter()
    for message in recording.messages(rec.TOPIC_SERVO):
        m = message.decode()
        if m.latency > 0:
            latencies.append(m.latency * 1000.0)
        outcome = rec.servo_track_outcome(m)
        if outcome is not None:
            outcomes[Outcome(outcome)] += 1
    track_outcomes = {o.name.lower(): outcomes[o] for o in Outcome} if outcomes else {}
    predictions = confident = 0
    for message in recording.messages(rec.TOPIC_PREDICTION):
        predictions += 1
        confident += message.decode().confidence >= threshold
    return TrackRun(path, path.stem, info, dict(metadata.get(FLIGHT_METADATA, {})), data[:, 0], data[:, 1:3],
                    data[:, 3:5], data[:, 5], np.array(latencies, dtype=float), predictions, confident,
                    track_outcomes)


def _cm(value: float) -> str:
    """Metres as centimetres, `-` where there are no samples."""
    return number(100 * value, ".1f")


def describe(run: TrackRun) -> str:
    """One line: the run's error and latency figures."""
    s = run.summary()
    line = (f"{run.name}: {s['trajectory']}, {s['mode']} ({s['network']}), {s['tracked_s']:.1f} s tracked: position "
            f"error on the plane mean {_cm(s['error_mean_m'])} cm, std {_cm(s['error_std_m'])} cm "
            f"({plural(s['samples'], 'sample')})")
    if s["latency_count"]:
        line += f"; latency capture -> setpoint median {number(s['latency_median_ms'], '.1f')} ms, " \
                f"p95 {number(s['latency_p95_ms'], '.1f')} ms"
    if s["predictions"]:
        line += f"; {s['confident'] / s['predictions']:.0%} of {plural(s['predictions'], 'prediction')} confident"
    if run.track_outcomes:
        counts = [f"{count} {name}" for name, count in run.track_outcomes.items() if count or name == "accepted"]
        line += f"; tracker: {', '.join(counts)}"
    return line + f"; {s['reason']}"


COLUMNS = ("run", "network", "mode", "trajectory", "error mean (cm)", "error std (cm)", "latency median (ms)",
           "latency p95 (ms)", "confident", "ended")


def comparison_rows(runs: list[TrackRun]) -> list[list[str]]:
    """The comparison table's rows (strings, `COLUMNS` order)."""
    rows = []
    for run in runs:
        s = run.summary()
        model = Path(s["model"]).name
        rows.append([s["run"], f"{model} ({s['network']})" if model else s["network"], s["mode"], s["trajectory"],
                     _cm(s["error_mean_m"]), _cm(s["error_std_m"]), number(s["latency_median_ms"], ".1f"),
                     number(s["latency_p95_ms"], ".1f"),
                     f"{s['confident'] / s['predictions']:.0%}" if s["predictions"] else "-", s["reason"]])
    return rows


def format_table(runs: list[TrackRun]) -> str:
    """The comparison table as aligned text (Markdown-compatible)."""
    rows = [list(COLUMNS), *comparison_rows(runs)]
    widths = [max(len(row[i]) for row in rows) for i in range(len(COLUMNS))]
    lines = ["| " + " | ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)) + " |" for row in rows]
    lines.insert(1, "|" + "|".join("-" * (w + 2) for w in widths) + "|")
    return "\n".join(lines)


def plot_title(runs: list[TrackRun]) -> str:
    """The tracking plot's title: the trajectory, and with one run its label and figures."""
    title = runs[0].info.get("trajectory", "") + " trajectory: observer measured vs ideal"
    if len(runs) == 1:
        s = runs[0].summary()
        title += f"\n{runs[0].label}: error mean {_cm(s['error_mean_m'])} cm, std {_cm(s['error_std_m'])} cm"
    return title


def plot(runs: list[TrackRun], out: str | Path) -> Path:
    """Measured vs ideal `y` and `z` of the observer over time (Fig. 7), one colour per run; a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, run in enumerate(runs):
        colour = colours[i % len(colours)]
        s = run.summary()
        for axis, k in zip(axes, (0, 1), strict=True):
            axis.plot(run.t_s, run.ideal_yz[:, k], color=colour, linestyle="--", linewidth=1.0,
                      label=f"ideal ({run.name})" if len(runs) > 1 else "ideal")
            axis.plot(run.t_s, run.observer_yz[:, k], color=colour, linewidth=1.5,
                      label=(f"{run.label}: {_cm(s['error_mean_m'])} cm" if len(runs) > 1 else "measured"))
    axes[0].set_ylabel("y (m, lateral)")
    axes[1].set_ylabel("z (m)")
    axes[1].set_xlabel("time (s)")
    axes[0].set_title(plot_title(runs), fontsize=10)
    for axis in axes:
        axis.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="best")
    fig.tight_layout()
    replace_atomic(out, lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)
    return out


@dataclass(frozen=True)
class Report:
    """What `track_report` produced.

    Attributes:
        runs: the recordings read.
        lines: one line per run.
        table: the comparison table (several runs), or "".
        plot: the figure.
        json: the figures as JSON, if written.
    """

    runs: list[TrackRun]
    lines: list[str]
    table: str
    plot: Path
    json: Path | None = None


def track_report(paths: list[str | Path], plot_path: str | Path | None = None,
                 json_path: str | Path | None = None, force: bool = False) -> Report:
    """Read fly-track recordings, write the figure (and the figures as JSON), return the report.

    Args:
        paths: one or more recordings.
        plot_path: the PNG to write; default `<first file>.track.png`.
        json_path: also write every run's figures here (a `.json` file).
        force: overwrite an existing figure or JSON file.

    Raises:
        InputError: no file, or one that is not a fly-track recording.
        OutputExists: the figure or the JSON file exists and `force` is not set (checked before reading).
        OutputError: an output of another suffix, a directory, or in a missing or read-only directory.
    """
    if not paths:
        raise InputError(Path("."), "no recordings given")
    first = Path(paths[0])
    out = check_output_file(Path(plot_path) if plot_path is not None else first.with_suffix(".track.png"),
                            (".png",), force)
    written = check_output_file(Path(json_path), (".json",), force) if json_path is not None else None
    runs = [load_run(p) for p in paths]
    plot(runs, out)
    if written is not None:
        clean = [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.summary().items()}
                 for r in runs]
        write_text_atomic(written, json.dumps(clean, indent=2) + "\n")
    return Report(runs, [describe(r) for r in runs], format_table(runs) if len(runs) > 1 else "", out, written)
