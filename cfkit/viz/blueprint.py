"""Screen layouts (Rerun blueprints) that show a new user something useful at once.

- Recording (replay and live): the camera image with the true and predicted point and the heat map on the
  left; on the right the 3D scene (drones, trajectories, the camera frustum with the image inside it) above
  the LED series and, in tabs, setpoints, tracking errors, telemetry, prediction error and the metadata.
- Dataset: the frame with its label on the left; the label scatter, histograms and per-frame series right.
- Run: the worst and best test frames side by side (scrub the `rank` timeline), the error histogram, the
  metrics per epoch and the evaluation summary.
"""

from __future__ import annotations

from cfkit.viz import entities as E
from cfkit.viz import import_rerun


def _rrb():
    import_rerun()
    import rerun.blueprint as rrb

    return rrb


def recording_blueprint(model: bool = False):
    """The layout of `cfkit replay` and of the live viewer."""
    rrb = _rrb()
    tabs = [
        rrb.TimeSeriesView(origin="/setpoint", name="setpoints [m]"),
        rrb.TimeSeriesView(origin="/error", name="tracking error [m]"),
        rrb.TimeSeriesView(origin=E.TELEMETRY, name="telemetry (link %, ms, V)"),
    ]
    if model:
        tabs.insert(0, rrb.TimeSeriesView(origin="/prediction", name="prediction error [px]"))
    tabs.append(rrb.TextDocumentView(origin=E.INFO, name="recording"))
    tabs.append(rrb.TextLogView(origin="/log", name="commands"))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin=E.CAMERA, name="camera"),
            rrb.Vertical(
                rrb.Spatial3DView(origin=E.WORLD, name="3D (world, z up)"),
                rrb.TimeSeriesView(origin="/led", name="LED (1 on, 0 off)"),
                rrb.Tabs(*tabs),
                row_shares=[3, 2, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=E.TIMELINE_TIME, state="collapsed"),
        collapse_panels=True,
    )


def dataset_blueprint():
    """The layout of `cfkit viz dataset`."""
    from cfkit.viz import dataset as D

    rrb = _rrb()
    histograms = [rrb.BarChartView(origin=f"{D.HISTOGRAMS}/{name}", name=title) for name, title in D.HISTOGRAM_TITLES]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin=D.FRAME, name="frame and label"),
                rrb.TextLogView(origin=D.SEQUENCES, name="sequences (click to jump)"),
                row_shares=[3, 1],
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin=D.SCATTER, name="label positions (all frames)"),
                rrb.Tabs(*histograms, rrb.TextDocumentView(origin=D.SUMMARY, name="summary")),
                rrb.TimeSeriesView(origin=D.SERIES, name="per frame"),
                row_shares=[3, 2, 2],
            ),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline=D.TIMELINE_INDEX, state="collapsed"),
        collapse_panels=True,
    )


def run_blueprint():
    """The layout of `cfkit viz run`."""
    from cfkit.viz import run as R

    rrb = _rrb()
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial2DView(origin=R.WORST, name="worst test frames"),
                rrb.Spatial2DView(origin=R.BEST, name="best test frames"),
                rrb.Vertical(
                    rrb.TextDocumentView(origin=R.WORST_NOTE, name="worst"),
                    rrb.TextDocumentView(origin=R.BEST_NOTE, name="best"),
                ),
                column_shares=[2, 2, 1],
            ),
            rrb.Horizontal(
                rrb.BarChartView(origin=R.ERROR_HISTOGRAM, name="error distribution [px]"),
                rrb.Tabs(rrb.TimeSeriesView(origin=R.METRICS_LOSS, name="loss per epoch"),
                         rrb.TimeSeriesView(origin=R.METRICS_LR, name="learning rate")),
                rrb.TextDocumentView(origin=R.SUMMARY, name="evaluation"),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=R.TIMELINE_RANK, state="collapsed"),
        collapse_panels=True,
    )
