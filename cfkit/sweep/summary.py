"""A sweep's `results.csv` as the report's rows (`summarize`: a `RowSummary` per row and held-out room, its
figures by seed) and the means with their 95 % confidence intervals (Student t) the report prints and draws."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from cfkit.sweep.runner import DECODER_FIGURES, FIGURES, SUBSET_FIGURES


@dataclass
class RowSummary:
    """One row of the table (on the ordinary split, or with a room held out): its trials' figures by seed."""

    name: str
    strategy: str
    lam: str
    labeled_fraction: str
    base: str | None
    held_out: str = ""  # the room held out of its training ("": the ordinary split)
    by_seed: dict[int, dict[str, float]] = field(default_factory=dict)

    def values(self, figure: str) -> np.ndarray:
        return np.array([f[figure] for _, f in sorted(self.by_seed.items())], dtype=np.float64)

    @property
    def label(self) -> str:
        """Its name, with the held-out room where it has one: `BAS-30 (office held out)`."""
        return f"{self.name} ({self.held_out} held out)" if self.held_out else self.name



def number(value: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):  # "" (not measured) or None (a short line of a hand-edited file)
        return math.nan


def summarize(results: Iterable[dict]) -> tuple[list[RowSummary], dict[str, str]]:
    """The done trials grouped by row and held-out room (in the order they first appear), and the failed trials'
    errors."""
    rows: dict[tuple[str, str], RowSummary] = {}
    failed = {}
    for r in results:
        if r.get("status") != "done":
            failed[r["trial"]] = r.get("error", "")
            continue
        held_out = r.get("held_out") or ""
        row = rows.setdefault((r["row"], held_out), RowSummary(r["row"], r["strategy"], r.get("lam", ""),
                                                               r.get("labeled_fraction", ""), r.get("base") or None,
                                                               held_out))
        row.by_seed[int(r["seed"])] = {k: number(r.get(k)) for k in (*FIGURES, *SUBSET_FIGURES, *DECODER_FIGURES)}
    return list(rows.values()), failed


def ci(values: np.ndarray) -> tuple[float, float]:
    from cfkit.learn.metrics import confidence_interval_95

    values = values[np.isfinite(values)]
    return confidence_interval_95(values) if values.size else (math.nan, math.nan)


def cell(values: np.ndarray, scale: float = 100.0, digits: int = 1) -> str:
    return format_ci(*ci(values), scale, digits)


def format_ci(mean: float, half: float, scale: float = 100.0, digits: int = 1) -> str:
    """`mean ± half` scaled (a fraction as %, by default), the mean alone without a CI, `-` without a mean."""
    if not math.isfinite(mean):
        return "-"
    return f"{mean * scale:.{digits}f} ± {half * scale:.{digits}f}" if math.isfinite(half) else \
        f"{mean * scale:.{digits}f}"


def has_decoders(row: RowSummary) -> bool:
    return all(np.isfinite(row.values(column)).any() for column in DECODER_FIGURES)
