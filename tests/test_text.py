"""Counts and figures in printed text, and the printers that use them: no `1 sequences`, `-0.000` or `nan`."""

import json
import math
from types import SimpleNamespace

import pytest

from cfkit.text import known, number, plural


@pytest.mark.parametrize(("count", "expected"), [(0, "0 sequences"), (1, "1 sequence"), (2, "2 sequences")])
def test_plural(count, expected):
    assert plural(count, "sequence") == expected


def test_plural_irregular():
    assert (plural(1, "batch", "batches"), plural(3, "batch", "batches")) == ("1 batch", "3 batches")


@pytest.mark.parametrize(
    ("value", "fmt", "unit", "expected"),
    [(None, ".3f", "", "-"), (math.nan, ".3f", "", "-"), (math.inf, ".1f", " cm", "-"), (-0.0, ".3f", "", "0.000"),
     (-4e-5, ".3f", "", "0.000"), (-4e-5, ".1%", "", "0.0%"), (-0.25, ".3f", "", "-0.250"),
     (-1e-5, ".2e", "", "-1.00e-05"), (12.34, ".1f", " ms", "12.3 ms"), (3, ".0f", " %", "3 %")],
)
def test_number(value, fmt, unit, expected):
    assert number(value, fmt, unit) == expected


def test_known():
    assert known(0.0) and known(-1) and not known(None) and not known(math.nan) and not known(-math.inf)


def _figures(rho: float, auc: float, count: int = 10) -> dict:
    return {"count": count, "rho_u": rho, "rho_v": rho, "p10": 0.1, "p20": 0.2, "p30": 0.3,
            "gross_error_rate": 0.5, "median_error_px": 40.0, "led_auc": auc}


def test_evaluation_table_prints_dash_and_why_for_undefined_figures(capsys):
    from cfkit.cli.results import print_evaluation

    # DUMMY's constant predictions have no correlation; a subset of one LED state has no AUC.
    result = {**_figures(math.nan, 0.7), "subsets": {"led_on": _figures(math.nan, math.nan, 4)}}
    print_evaluation("runs/dummy", "Q", "argmax", result)
    out = capsys.readouterr().out
    assert "nan" not in out
    assert "-: not defined: rho needs predictions that vary" in out and "frames of both LED states" in out


def test_evaluation_table_without_undefined_figures_has_no_footnote(capsys):
    from cfkit.cli.results import print_evaluation

    print_evaluation("runs/ledp", "Q", "argmax", {**_figures(0.5, 0.7), "subsets": {}})
    assert "not defined" not in capsys.readouterr().out


def test_a_bas_run_ends_with_pretext_zero_not_minus_zero(tmp_path):
    from cfkit.cli.results import trained_line
    from cfkit.learn.run import METRICS_FILE

    (tmp_path / METRICS_FILE).write_text(json.dumps({"epoch": 1, "loss_task": 0.01, "loss_pretext": -0.0,
                                                     "samples_per_s": 100.0}) + "\n")
    assert "pretext 0.000," in trained_line(tmp_path)


def test_dataset_summary_counts_one_sequence_and_says_the_leds_all_agree():
    from cfkit.dataset.format import summary_lines

    counts = {"frames": 5, "visible": 5, "sequences": ["a"], "led_on": 2, "led_off": 3, "led_unknown": 0,
              "by_exposure": {"normal": 5}}
    manifest = {"name": "tiny", "format_version": 1, "frames": 5, "image_size": [96, 96], "sources": ["a.mcap"],
                "seed": 0, "counts": {"Q": counts}, "excluded": {},
                "ground_truth_check": {"median_error_px": 0.01, "worst_p99_error_px": 0.05, "min_led_agreement": 1.0}}
    lines = summary_lines(SimpleNamespace(path="data/tiny", manifest=manifest))
    assert "96x96, 1 sequence, seed 0" in lines[0] and "in 1 sequence;" in lines[1]
    assert lines[-1].endswith("LED states all agree")
    manifest["ground_truth_check"]["min_led_agreement"] = 0.99996
    assert summary_lines(SimpleNamespace(path="data/tiny", manifest=manifest))[-1].endswith(
        "LED states agree on at least 99.99%")
