"""`cfkit report`: the paper's Table I and figures from a sweep's `results.csv` alone.

One row per sweep row: the training sets, lambda, rho_u, rho_v, P30 and P+30, the median error D and the LED
AUC, each as the mean over its seeds with the half-width of the 95 % confidence interval (Student t). P+30 places
an LED-P row between its BAS row (0 %) and the upper bound UB (100 %), from the means. For every row paired with a
base (each LED-P row with its BAS: the paper's BAS trains on LED-P's batches with lambda 0) the report gives the
paired difference in P30 over the seeds both finished (mean, 95 % CI, one-sided Wilcoxon signed-rank p, the
power for a 5-point effect) and the paper's own unpaired one-sided Mann-Whitney U p. Written as `table.md`,
`table.tex`, `table.csv` and `paired.csv`, with `table1.png`/`.pdf` (P30 per row with its CI), `subsets.png`/`.pdf`
(P30 on the LED-on and LED-off frames and per exposure; the Markdown has them as a second table) and, where LED-P
rows differ in lambda, `sensitivity.png`/`.pdf` (P30 against lambda for each labelled share, the paper's Fig. 5).
The Markdown ends with the paper's orderings checked on the sweep (`cfkit.sweep.orderings`).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cfkit.errors import InputError, OutputExists
from cfkit.files import write_text_atomic
from cfkit.sweep.orderings import OrderingCheck, ordering_checks, orderings_markdown
from cfkit.sweep.runner import FIGURES, RESULTS_FILE, SUBSET_FIGURES, SUBSETS, read_results, read_sweep

REPORT_DIR = "report"
FILES = ("table.md", "table.tex", "table.csv", "paired.csv", "table1.png", "table1.pdf", "subsets.png",
         "subsets.pdf", "sensitivity.png", "sensitivity.pdf")
TRAINING_SETS = {"dummy": "T_l (mean)", "bas-tl": "T_l", "bas-tl-steps": "T_l", "bas": "T_l (LED-P's batches)",
                 "ledp": "T_l + T_u (LED)", "ub": "T_l + T_u (all labelled)", "aep": "T_l + T_u (images), then T_l",
                 "ednn": "T_s, then T_l", "frontnet": "T_l", "clip": "T_l (frozen CLIP)"}
UB_GAP = 0.02  # P+30 is undefined unless UB stands this far above the base (P30 as a fraction)


@dataclass
class RowSummary:
    """One row of the table: its trials' figures by seed."""

    name: str
    strategy: str
    lam: str
    labeled_fraction: str
    base: str | None
    by_seed: dict[int, dict[str, float]] = field(default_factory=dict)

    def values(self, figure: str) -> np.ndarray:
        return np.array([f[figure] for _, f in sorted(self.by_seed.items())], dtype=np.float64)


@dataclass(frozen=True)
class Report:
    """What `build_report` found and wrote."""

    markdown: str
    rows: list[RowSummary]
    paired: list[dict]
    missing: list[str]
    failed: dict[str, str]
    files: list[Path]
    orderings: list[OrderingCheck] = field(default_factory=list)


def _number(value: str) -> float:
    try:
        return float(value)
    except ValueError:
        return math.nan


def summarize(results: Iterable[dict]) -> tuple[list[RowSummary], dict[str, str]]:
    """The done trials grouped by row (in the order rows first appear), and the failed trials' errors."""
    rows: dict[str, RowSummary] = {}
    failed = {}
    for r in results:
        if r.get("status") != "done":
            failed[r["trial"]] = r.get("error", "")
            continue
        row = rows.setdefault(r["row"], RowSummary(r["row"], r["strategy"], r.get("lam", ""),
                                                   r.get("labeled_fraction", ""), r.get("base") or None))
        row.by_seed[int(r["seed"])] = {k: _number(r.get(k, "")) for k in (*FIGURES, *SUBSET_FIGURES)}
    return list(rows.values()), failed


def _ci(values: np.ndarray) -> tuple[float, float]:
    from cfkit.learn.metrics import confidence_interval_95

    values = values[np.isfinite(values)]
    return confidence_interval_95(values) if values.size else (math.nan, math.nan)


def _cell(values: np.ndarray, scale: float = 100.0, digits: int = 1) -> str:
    mean, half = _ci(values)
    if not math.isfinite(mean):
        return "-"
    return f"{mean * scale:.{digits}f} ± {half * scale:.{digits}f}" if math.isfinite(half) else \
        f"{mean * scale:.{digits}f}"


def _plus(row: RowSummary, rows: dict[str, RowSummary]) -> float:
    """P+30 of a paired row from the means: (P30 - base) / (UB - base)."""
    from cfkit.learn.metrics import relative_improvement

    ub = next((r for r in rows.values() if r.strategy == "ub"), None)
    base = rows.get(row.base or "")
    if ub is None or base is None:
        return math.nan
    means = [float(np.nanmean(r.values("p30"))) for r in (row, base, ub)]
    return relative_improvement(*means) if means[2] - means[1] >= UB_GAP else math.nan


def paired_statistics(rows: list[RowSummary]) -> list[dict]:
    """Each paired row against its base in P30, over the seeds both finished."""
    from cfkit.learn.metrics import mann_whitney_greater, paired_comparison

    by_name = {r.name: r for r in rows}
    out = []
    for row in rows:
        base = by_name.get(row.base or "")
        if base is None:
            continue
        seeds = sorted(set(row.by_seed) & set(base.by_seed))
        a = np.array([row.by_seed[s]["p30"] for s in seeds])
        b = np.array([base.by_seed[s]["p30"] for s in seeds])
        entry = {"row": row.name, "base": base.name, "pairs": len(seeds), "mean": math.nan, "ci_low": math.nan,
                 "ci_high": math.nan, "sd": math.nan, "wilcoxon_p": math.nan, "power_5_points": math.nan,
                 "mann_whitney_p": math.nan}
        if len(seeds) >= 2:
            c = paired_comparison(a, b)
            entry.update(mean=c.mean, ci_low=c.mean - c.half_width, ci_high=c.mean + c.half_width, sd=c.sd,
                         wilcoxon_p=c.wilcoxon_p, power_5_points=c.power.get(0.05, math.nan))
        if len(row.by_seed) and len(base.by_seed):
            entry["mann_whitney_p"] = mann_whitney_greater(row.values("p30"), base.values("p30"))
        out.append(entry)
    return out


HEADER = ("model", "training sets", "λ", "seeds", "ρu [%]", "ρv [%]", "P30 [%]", "P+30 [%]", "D̃ [px]", "AUC [%]")


def table_rows(rows: list[RowSummary]) -> list[list[str]]:
    """The cells of Table I, one list per row, in `HEADER`'s order."""
    by_name = {r.name: r for r in rows}
    cells = []
    for row in rows:
        dummy = row.strategy == "dummy"
        plus = _plus(row, by_name)
        lam = row.lam if row.strategy == "ledp" else ("0" if row.strategy == "bas" else "-")
        cells.append([
            row.name, TRAINING_SETS.get(row.strategy, row.strategy), lam, str(len(row.by_seed)),
            "-" if dummy else _cell(row.values("rho_u")), "-" if dummy else _cell(row.values("rho_v")),
            _cell(row.values("p30")), f"{plus * 100:.1f}" if math.isfinite(plus) else "-",
            _cell(row.values("median_error_px"), scale=1.0), "-" if dummy else _cell(row.values("led_auc")),
        ])
    return cells


DETAIL_HEADER = ("model", "P10 [%]", "P20 [%]", "P30 [%]", "gross [%]", "LED on / off P30 [%]",
                 "dark / normal / bright P30 [%]")


def detail_rows(rows: list[RowSummary]) -> list[list[str]]:
    """The finer figures of each row: P10, P20, P30, gross errors, P30 by LED state and by exposure (means)."""
    def mean(row: RowSummary, figure: str) -> str:
        values = row.values(figure)
        values = values[np.isfinite(values)]
        return f"{values.mean() * 100:.1f}" if values.size else "-"

    return [[r.name, _cell(r.values("p10")), _cell(r.values("p20")), _cell(r.values("p30")),
             _cell(r.values("gross_error_rate")), " / ".join(mean(r, f"p30_{s}") for s in SUBSETS[:2]),
             " / ".join(mean(r, f"p30_{s}") for s in SUBSETS[2:])] for r in rows]


def _table(header: tuple[str, ...], cells: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(c) + " |" for c in cells)]


def _markdown(cells: list[list[str]], details: list[list[str]], paired: list[dict], missing: list[str],
              failed: dict[str, str]) -> str:
    lines = _table(HEADER, cells)
    lines.append("")
    lines += _table(DETAIL_HEADER, details)
    lines.append("")
    lines.append("Means over the seeds ± the half-width of the 95 % confidence interval (Student t).")
    for p in paired:
        if p["pairs"] >= 2:
            lines.append(
                f"- {p['row']} minus {p['base']} (its paired base), over {p['pairs']} seeds in P30: "
                f"{p['mean'] * 100:+.1f} points, 95 % CI [{p['ci_low'] * 100:+.1f}, {p['ci_high'] * 100:+.1f}], "
                f"SD {p['sd'] * 100:.1f}; one-sided Wilcoxon signed-rank p = {p['wilcoxon_p']:.3f}; power for a "
                f"5-point effect {p['power_5_points']:.0%}; the paper's one-sided Mann-Whitney U p = "
                f"{p['mann_whitney_p']:.3f}.")
        else:
            lines.append(f"- {p['row']} against {p['base']}: {p['pairs']} seed(s) finished by both, too few to pair.")
    if missing:
        lines.append(f"- Missing (not finished): {len(missing)} trial(s): {', '.join(missing)}.")
    for trial, error in failed.items():
        lines.append(f"- Failed: {trial}: {error}")
    return "\n".join(lines) + "\n"


def _latex(cells: list[list[str]]) -> str:
    def tex(text: str) -> str:
        return (text.replace("\\", r"\textbackslash{}").replace("_", r"\_").replace("%", r"\%")
                .replace("±", r"$\pm$").replace("λ", r"$\lambda$").replace("ρ", r"$\rho$").replace("D̃", r"$\tilde{D}$")
                .replace("&", r"\&"))

    lines = [r"\begin{tabular}{l" + "c" * (len(HEADER) - 1) + "}", r"\toprule",
             " & ".join(tex(h) for h in HEADER) + r" \\", r"\midrule"]
    lines += [" & ".join(tex(c) for c in row) + r" \\" for row in cells]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"


def _csv(header: Iterable[str], rows: Iterable[Iterable[object]]) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def _pyplot():
    """matplotlib's pyplot on the file-only backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    return plt


def _save(plt, fig, path: Path) -> None:
    """`fig` as PNG and PDF beside each other (`path` with each suffix), then closed."""
    fig.tight_layout()
    for suffix in (".png", ".pdf"):
        fig.savefig(path.with_suffix(suffix), dpi=150)
    plt.close(fig)


def _table_figure(rows: list[RowSummary], path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 0.5 + 0.45 * len(rows)))
    for y, row in enumerate(rows):
        values = row.values("p30")
        mean, half = _ci(values)
        ax.scatter(values * 100, np.full(values.size, y), s=12, color="0.6", zorder=1)
        ax.errorbar(mean * 100, y, xerr=half * 100 if math.isfinite(half) else None, fmt="o", color="C0",
                    capsize=3, zorder=2)
    ax.set_yticks(range(len(rows)), [r.name for r in rows])
    ax.invert_yaxis()
    ax.set_xlabel("P30 on Q [%] (mean, 95 % CI; grey: seeds)")
    ax.grid(axis="x", alpha=0.3)
    _save(plt, fig, path)


def _subsets_figure(rows: list[RowSummary], path: Path) -> None:
    """Bars of each row's mean P30 on the LED-on and LED-off frames and on each exposure's frames."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6.4, 1.2 * len(rows) + 2), 4.0))
    width = 0.8 / len(SUBSETS)
    for i, subset in enumerate(SUBSETS):
        means = [float(np.nanmean(r.values(f"p30_{subset}"))) if np.isfinite(r.values(f"p30_{subset}")).any()
                 else 0.0 for r in rows]
        ax.bar(np.arange(len(rows)) + (i - (len(SUBSETS) - 1) / 2) * width, np.array(means) * 100, width,
               label=subset.replace("_", " "))
    ax.set_xticks(range(len(rows)), [r.name for r in rows], rotation=20, ha="right")
    ax.set_ylabel("P30 on Q [%] (mean over the seeds)")
    ax.legend(fontsize=8, ncol=3)
    ax.grid(axis="y", alpha=0.3)
    _save(plt, fig, path)


def _sensitivity_figure(rows: list[RowSummary], path: Path) -> bool:
    """P30 against lambda for each labelled share (LED-P rows), its BAS as a dashed line; False: nothing to draw."""
    by_share: dict[str, list[tuple[float, RowSummary]]] = {}
    for row in rows:
        if row.strategy == "ledp" and math.isfinite(_number(row.lam)) and _number(row.lam) > 0:
            by_share.setdefault(row.labeled_fraction, []).append((_number(row.lam), row))
    if not any(len({lam for lam, _ in group}) >= 2 for group in by_share.values()):
        return False
    plt = _pyplot()
    names = {r.name: r for r in rows}
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, (share, group) in enumerate(sorted(by_share.items())):
        group.sort(key=lambda item: item[0])
        label = f"{_number(share) * 100:g} % of T_l" if math.isfinite(_number(share)) else "all of T_l"
        means = [_ci(r.values("p30")) for _, r in group]
        ax.errorbar([lam for lam, _ in group], [m * 100 for m, _ in means],
                    yerr=[h * 100 if math.isfinite(h) else 0 for _, h in means], marker="o", capsize=3,
                    color=f"C{i}", label=f"LED-P, {label}")
        base = names.get(group[0][1].base or "")
        if base is not None:
            ax.axhline(np.nanmean(base.values("p30")) * 100, color=f"C{i}", linestyle="--", alpha=0.7,
                       label=f"{base.name}")
    ax.set_xscale("log")
    ax.set_xlabel("λ (pretext weight)")
    ax.set_ylabel("P30 on Q [%]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(plt, fig, path)
    return True


def build_report(sweep_dir: str | Path, out: str | Path | None = None, force: bool = False) -> Report:
    """Read `SWEEP_DIR/results.csv` and write the table and figures into `out` (default `SWEEP_DIR/report`).

    Raises:
        InputError: no results.csv, or one without a finished trial.
        OutputExists: a report file exists and `force` is not set.
    """
    sweep_dir = Path(sweep_dir)
    if not (sweep_dir / RESULTS_FILE).is_file():
        raise InputError(sweep_dir, f"has no {RESULTS_FILE}: not a sweep directory, or no trial has ended yet")
    results = read_results(sweep_dir)
    rows, failed = summarize(results)
    if not rows:
        raise InputError(sweep_dir / RESULTS_FILE, "holds no finished trial")
    out = Path(out) if out is not None else sweep_dir / REPORT_DIR
    existing = [out / name for name in FILES if (out / name).exists()]
    if existing and not force:
        raise OutputExists(existing[0], "add --force to write the report again")
    out.mkdir(parents=True, exist_ok=True)
    sweep = read_sweep(sweep_dir)
    done = {r["trial"] for r in results if r.get("status") == "done"}
    missing = [t.id for t in sweep.trials() if t.id not in done and t.id not in failed] if sweep else []
    if sweep is not None:  # the grid file's order of rows, not the order in which trials ran
        order = {r.name: i for i, r in enumerate(sweep.rows)}
        rows.sort(key=lambda r: order.get(r.name, len(order)))
    paired = paired_statistics(rows)
    cells = table_rows(rows)
    orderings = ordering_checks(rows)
    markdown = _markdown(cells, detail_rows(rows), paired, missing, failed) + "\n".join(
        orderings_markdown(orderings)) + "\n"
    figures_by_row = [[r.name, r.strategy, r.lam, r.labeled_fraction, len(r.by_seed),
                       *(x for k in (*FIGURES, *SUBSET_FIGURES) for x in _ci(r.values(k)))] for r in rows]
    texts = {
        "table.md": markdown, "table.tex": _latex(cells),
        "table.csv": _csv(["row", "strategy", "lam", "labeled_fraction", "seeds",
                           *(f"{k}_{s}" for k in (*FIGURES, *SUBSET_FIGURES) for s in ("mean", "ci95"))],
                          figures_by_row),
        "paired.csv": _csv(list(paired[0]) if paired else ["row", "base"],
                           [list(p.values()) for p in paired]),
    }
    files = []
    for name, text in texts.items():
        write_text_atomic(out / name, text)
        files.append(out / name)
    _table_figure(rows, out / "table1.png")
    _subsets_figure(rows, out / "subsets.png")
    files += [out / "table1.png", out / "table1.pdf", out / "subsets.png", out / "subsets.pdf"]
    if _sensitivity_figure(rows, out / "sensitivity.png"):
        files += [out / "sensitivity.png", out / "sensitivity.pdf"]
    return Report(markdown, rows, paired, missing, failed, files, orderings)

