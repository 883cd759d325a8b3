"""The summary tables at 80 columns: every value whole, none cut to `…`."""

import io
from pathlib import Path

from rich.console import Console

from cfkit.cli.results import print_evaluation
from cfkit.cli.sim import coverage_table
from cfkit.record.generate import SequenceReport


def render(table, width: int = 80) -> str:
    out = io.StringIO()
    Console(file=out, width=width).print(table)
    return out.getvalue()


def test_the_generate_summary_fits_80_columns_whole():
    coverage = {"visible": 12345, "cells_covered": 1.0, "distance_m": [0.16, 0.95], "led": {"on": 6123, "off": 6222}}
    reports = [SequenceReport(i, Path(f"out/seq-{i:04d}.mcap"), room, "normal", 12345, coverage)
               for i, room in enumerate(("mocap-lab", "warehouse"))]
    text = render(coverage_table(reports))
    assert "…" not in text
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 80
    for value in ("seq-0001.mcap", "warehouse", "0.16-0.95", "6123/6222", "100%", "sequence", "exposure"):
        assert any(value in line for line in lines), value


def test_a_narrow_terminal_folds_values_rather_than_cutting_them():
    coverage = {"visible": 1, "cells_covered": 0.5, "distance_m": [0.16, 0.95], "led": {"on": 1, "off": 0}}
    text = render(coverage_table([SequenceReport(0, Path("seq-0000.mcap"), "warehouse", "dark", 1, coverage)]), 40)
    assert "…" not in text


def test_the_evaluation_table_fits_80_columns_whole(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    figures = {"count": 1234, "rho_u": 0.912, "rho_v": 0.876, "p10": 0.123, "p20": 0.456, "p30": 0.789,
               "gross_error_rate": 0.111, "median_error_px": 123.4, "led_auc": 0.987}
    print_evaluation(Path("runs/ledp-30"), "Q", "argmax", {**figures, "subsets": {"exposure_bright": figures}})
    out = capsys.readouterr().out
    assert "…" not in out
    for value in ("exposure_bright", "(1234)", "123.4 px", "78.9%", "0.987"):  # a cell may wrap at its space
        assert value in out, value
