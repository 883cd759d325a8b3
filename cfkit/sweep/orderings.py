"""The orderings of Table I that the paper reports, checked on a sweep's rows: `cfkit report` prints each as
pass, FAIL or n/a (a row it needs is not in the sweep). Means over the seeds; where the simulator disagrees with
the paper, the report says so and nothing is tuned to make it agree.

- AE-P and CLIP near chance: their P30 within `NEAR_CHANCE` of DUMMY's (the paper: 3.7-3.8 % and 5.7-6.5 %
  against DUMMY's 8.0 %).
- UB best: no row's P30 above UB's.
- Frontnet's median error above BAS-100's (31.0 px against 8.2: direct regression localises worse than the FCN's
  maps trained on the same labels).
- EDNN between DUMMY and BAS-100 in P30 (73.3 % against 8.0 and 85.2: some accuracy, below the FCN on the real
  labels).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cfkit.sweep.summary import RowSummary

NEAR_CHANCE = 0.10  # P30 (as a fraction) within this of DUMMY's counts as chance level


@dataclass(frozen=True)
class OrderingCheck:
    """One ordering: what it claims, the figures it compared, and whether they agree (None: a row is missing)."""

    claim: str
    detail: str
    passed: bool | None

    @property
    def verdict(self) -> str:
        return "n/a" if self.passed is None else ("pass" if self.passed else "FAIL")


def _mean(row: RowSummary, figure: str) -> float:
    values = row.values(figure)
    values = values[np.isfinite(values)]
    return float(values.mean()) if values.size else math.nan


def _full_labels(row: RowSummary) -> bool:
    return row.labeled_fraction in ("", "1", "1.0")


def _bas_100(rows: list[RowSummary]) -> RowSummary | None:
    """The BAS row on every `T_l` label (the paper's BAS-100): `bas` first, else `bas-tl`."""
    for strategy in ("bas", "bas-tl"):
        found = next((r for r in rows if r.strategy == strategy and _full_labels(r)), None)
        if found is not None:
            return found
    return None


def ordering_checks(rows: list[RowSummary]) -> list[OrderingCheck]:
    """The paper's orderings (module docstring) on the rows of a report."""
    by_strategy: dict[str, list[RowSummary]] = {}
    for row in rows:
        by_strategy.setdefault(row.strategy, []).append(row)
    dummy = next(iter(by_strategy.get("dummy", [])), None)
    ub = next(iter(by_strategy.get("ub", [])), None)
    bas_100 = _bas_100(rows)
    checks = []
    for strategy, label in (("aep", "AE-P"), ("clip", "CLIP")):
        claim = f"{label} near chance (P30 within {NEAR_CHANCE * 100:.0f} points of DUMMY's)"
        if dummy is None or strategy not in by_strategy:
            checks.append(OrderingCheck(claim, f"needs DUMMY and a {strategy} row", None))
            continue
        chance = _mean(dummy, "p30")
        for row in by_strategy[strategy]:
            p30 = _mean(row, "p30")
            checks.append(OrderingCheck(f"{row.name} near chance", f"P30 {p30 * 100:.1f} % against DUMMY's "
                                        f"{chance * 100:.1f} %", abs(p30 - chance) <= NEAR_CHANCE))
    if ub is None:
        checks.append(OrderingCheck("UB best", "needs a UB row", None))
    else:
        best = max((r for r in rows if r is not ub), key=lambda r: _mean(r, "p30"), default=None)
        if best is None:
            checks.append(OrderingCheck("UB best", "UB is the only row", None))
        else:
            checks.append(OrderingCheck("UB best", f"UB P30 {_mean(ub, 'p30') * 100:.1f} %, the best other row "
                                        f"{best.name} {_mean(best, 'p30') * 100:.1f} %",
                                        _mean(ub, "p30") >= _mean(best, "p30")))
    for row in by_strategy.get("frontnet", []) or [None]:
        claim = "Frontnet's D̃ worse than BAS-100's"
        if row is None or bas_100 is None:
            checks.append(OrderingCheck(claim, "needs a frontnet row and a BAS row on all of T_l", None))
            continue
        mine, base = _mean(row, "median_error_px"), _mean(bas_100, "median_error_px")
        checks.append(OrderingCheck(f"{row.name}'s D̃ worse than {bas_100.name}'s",
                                    f"{mine:.1f} px against {base:.1f} px", mine > base))
    for row in by_strategy.get("ednn", []) or [None]:
        claim = "EDNN between DUMMY and BAS-100 in P30"
        if row is None or bas_100 is None or dummy is None:
            checks.append(OrderingCheck(claim, "needs an ednn row, DUMMY and a BAS row on all of T_l", None))
            continue
        low, mine, high = (_mean(r, "p30") for r in (dummy, row, bas_100))
        checks.append(OrderingCheck(f"{row.name} between DUMMY and {bas_100.name} in P30",
                                    f"{low * 100:.1f} < {mine * 100:.1f} < {high * 100:.1f} %", low < mine < high))
    return checks


def orderings_markdown(checks: list[OrderingCheck]) -> list[str]:
    """The checks as the report's Markdown lines."""
    lines = ["", "The paper's orderings on this sweep (means over the seeds):", ""]
    lines += [f"- {c.verdict}: {c.claim}: {c.detail}." for c in checks]
    return lines
