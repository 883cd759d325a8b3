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

Table I and its figures are of the trials on the ordinary split. Trials with a room held out (the grid's
`held_out`: trained on the other rooms, tested on that room's sequences) make the generalization table
(`generalization.csv`, and a section of the Markdown): per held-out room and row, P30 on the held-out room, the
row's P30 on the ordinary split (in room), and the retention, held-out P30 over in-room P30, seed by seed over the
seeds both finished (trained with the same seed), as its mean with the Student t 95 % CI of
those ratios, the method of the paired differences; and each paired row's difference from its base in that room.
`decoders.png`/`.pdf` draws P30 and the median error of every row with the argmax and the barycenter decoder
(results.csv's `p30_argmax`, ... columns; rows of older sweeps, without them, are skipped with a note).
The Markdown also checks the paper's orderings of Table I on the sweep (`cfkit.sweep.orderings`).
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
from cfkit.learn.evaluate import POINT_DECODERS
from cfkit.sweep.figures import decoders_figure, sensitivity_figure, subsets_figure, table_figure
from cfkit.sweep.orderings import OrderingCheck, ordering_checks, orderings_markdown
from cfkit.sweep.runner import (
    DECODER_FIGURES,
    FIGURES,
    RESULTS_FILE,
    SUBSET_FIGURES,
    SUBSETS,
    read_results,
    read_sweep,
)
from cfkit.sweep.summary import RowSummary, cell, ci, format_ci, has_decoders, summarize

REPORT_DIR = "report"
FILES = ("table.md", "table.tex", "table.csv", "paired.csv", "generalization.csv", "table1.png", "table1.pdf",
         "subsets.png", "subsets.pdf", "sensitivity.png", "sensitivity.pdf", "decoders.png", "decoders.pdf")
TRAINING_SETS = {"dummy": "T_l (mean)", "bas-tl": "T_l", "bas-tl-steps": "T_l", "bas": "T_l (LED-P's batches)",
                 "ledp": "T_l + T_u (LED)", "ub": "T_l + T_u (all labelled)", "aep": "T_l + T_u (images), then T_l",
                 "ednn": "T_s, then T_l", "frontnet": "T_l", "clip": "T_l (frozen CLIP)"}
UB_GAP = 0.02  # P+30 is undefined unless UB stands this far above the base (P30 as a fraction)


@dataclass(frozen=True)
class Report:
    """What `build_report` found and wrote."""

    markdown: str
    rows: list[RowSummary]
    paired: list[dict]  # Table I's (the ordinary split)
    generalization: list[dict]  # `generalization()`: one entry per held-out room and row
    missing: list[str]
    failed: dict[str, str]
    files: list[Path]
    orderings: list[OrderingCheck] = field(default_factory=list)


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
            "-" if dummy else cell(row.values("rho_u")), "-" if dummy else cell(row.values("rho_v")),
            cell(row.values("p30")), f"{plus * 100:.1f}" if math.isfinite(plus) else "-",
            cell(row.values("median_error_px"), scale=1.0), "-" if dummy else cell(row.values("led_auc")),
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

    return [[r.name, cell(r.values("p10")), cell(r.values("p20")), cell(r.values("p30")),
             cell(r.values("gross_error_rate")), " / ".join(mean(r, f"p30_{s}") for s in SUBSETS[:2]),
             " / ".join(mean(r, f"p30_{s}") for s in SUBSETS[2:])] for r in rows]


def _table(header: tuple[str, ...], cells: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(c) + " |" for c in cells)]


def _paired_line(p: dict, where: str = "") -> str:
    """A paired row against its base, as the Markdown says it (`where`: e.g. ` with office held out`)."""
    if p["pairs"] < 2:
        return f"- {p['row']} against {p['base']}{where}: {p['pairs']} seed(s) finished by both, too few to pair."
    return (f"- {p['row']} minus {p['base']} (its paired base){where}, over {p['pairs']} seeds in P30: "
            f"{p['mean'] * 100:+.1f} points, 95 % CI [{p['ci_low'] * 100:+.1f}, {p['ci_high'] * 100:+.1f}], "
            f"SD {p['sd'] * 100:.1f}; one-sided Wilcoxon signed-rank p = {p['wilcoxon_p']:.3f}; power for a "
            f"5-point effect {p['power_5_points']:.0%}; the paper's one-sided Mann-Whitney U p = "
            f"{p['mann_whitney_p']:.3f}.")


def _markdown(cells: list[list[str]], details: list[list[str]], paired: list[dict]) -> list[str]:
    lines = _table(HEADER, cells)
    lines.append("")
    lines += _table(DETAIL_HEADER, details)
    lines.append("")
    lines.append("Means over the seeds ± the half-width of the 95 % confidence interval (Student t).")
    lines += [_paired_line(p) for p in paired]
    return lines


GENERALIZATION_HEADER = ("model", "held out", "seeds", "P30 held out [%]", "P30 in room [%]", "retention [%]")


def _retention(row: RowSummary, in_room: RowSummary | None) -> np.ndarray:
    """Held-out P30 over in-room P30, seed by seed over the seeds both finished (none where in-room P30 is 0)."""
    if in_room is None:
        return np.array([])
    seeds = sorted(set(row.by_seed) & set(in_room.by_seed))
    return np.array([row.by_seed[s]["p30"] / in_room.by_seed[s]["p30"] for s in seeds
                     if in_room.by_seed[s]["p30"] > 0])


def generalization(rows: list[RowSummary]) -> list[dict]:
    """Per held-out room and row: P30 there, the same row's in-room P30 and the retention (`_retention`), each as
    mean and CI half-width (fractions; NaN where not defined), and under `paired`, for a row with a base, its
    difference from its base in that room (`paired_statistics` over the room's rows; None for the others)."""
    in_room = {r.name: r for r in rows if not r.held_out}
    rooms: dict[str, list[RowSummary]] = {}
    for row in rows:
        if row.held_out:
            rooms.setdefault(row.held_out, []).append(row)
    out = []
    for room, group in rooms.items():
        paired = {p["row"]: p for p in paired_statistics(group)}
        for row in group:
            reference = in_room.get(row.name)
            retention = _retention(row, reference)
            (p30, p30_ci), (ref, ref_ci), (kept, kept_ci) = (
                ci(row.values("p30")), ci(reference.values("p30")) if reference else (math.nan, math.nan),
                ci(retention))
            out.append({"held_out": room, "row": row.name, "base": row.base or "", "seeds": len(row.by_seed),
                        "p30_mean": p30, "p30_ci95": p30_ci, "in_room_p30_mean": ref, "in_room_p30_ci95": ref_ci,
                        "retention_mean": kept, "retention_ci95": kept_ci, "retention_pairs": len(retention),
                        "paired": paired.get(row.name)})
    return out


GENERALIZATION_COLUMNS = ("held_out", "row", "base", "seeds", "p30_mean", "p30_ci95", "in_room_p30_mean",
                          "in_room_p30_ci95", "retention_mean", "retention_ci95", "retention_pairs")
PAIRED_COLUMNS = ("pairs", "mean", "ci_low", "ci_high", "wilcoxon_p")  # generalization.csv's `minus_base_*`


def _generalization_csv(entries: list[dict]) -> str:
    return _csv([*GENERALIZATION_COLUMNS, *(f"minus_base_{k}" for k in PAIRED_COLUMNS)],
                [[*(e[k] for k in GENERALIZATION_COLUMNS),
                  *((e["paired"] or {}).get(k, "") for k in PAIRED_COLUMNS)] for e in entries])


def _generalization_markdown(entries: list[dict]) -> list[str]:
    cells = [[e["row"], e["held_out"], str(e["seeds"]), format_ci(e["p30_mean"], e["p30_ci95"]),
              format_ci(e["in_room_p30_mean"], e["in_room_p30_ci95"]),
              format_ci(e["retention_mean"], e["retention_ci95"])] for e in entries]
    return ["", "Generalization: each row trained on the other rooms and tested on the held-out room's sequences, "
            "beside the same row on the ordinary split (in room).", "", *_table(GENERALIZATION_HEADER, cells), "",
            "Retention: held-out P30 over in-room P30, seed by seed over the seeds both finished (trained with the "
            "same seed); its mean ± the half-width of the Student t 95 % CI of those ratios.",
            *(_paired_line(e["paired"], f" with {e['held_out']} held out") for e in entries if e["paired"])]


def decoder_rows(rows: list[RowSummary]) -> list[list[str]]:
    """P30 and the median error of each row with each decoder (mean ± CI), for the rows that have them."""
    return [[r.label, *(cell(r.values(f"p30_{d}")) for d in POINT_DECODERS),
             *(cell(r.values(f"median_error_px_{d}"), scale=1.0) for d in POINT_DECODERS)]
            for r in rows if has_decoders(r)]


DECODER_HEADER = ("model", *(f"P30 {d} [%]" for d in POINT_DECODERS), *(f"D̃ {d} [px]" for d in POINT_DECODERS))


def _decoders_markdown(rows: list[RowSummary]) -> list[str]:
    cells = decoder_rows(rows)
    lines = ["", "Decoders: the same networks' maps decoded by argmax and by barycenter.", "",
             *_table(DECODER_HEADER, cells)] if cells else []
    without = [r.label for r in rows if not has_decoders(r)]
    if without:
        lines.append(f"- Decoders: {len(without)} row(s) without the decoder columns in results.csv (an older "
                     f"sweep), left out of decoders.png: {', '.join(without)}.")
    return lines


def _notes(missing: list[str], failed: dict[str, str]) -> list[str]:
    lines = [f"- Missing (not finished): {len(missing)} trial(s): {', '.join(missing)}."] if missing else []
    return lines + [f"- Failed: {trial}: {error}" for trial, error in failed.items()]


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
    if sweep is not None:  # the grid file's order of rooms and rows, not the order in which trials ran
        order = {r.name: i for i, r in enumerate(sweep.rows)}
        rooms = {room or "": i for i, room in enumerate(sweep.held_out)}
        rows.sort(key=lambda r: (rooms.get(r.held_out, len(rooms)), order.get(r.name, len(order))))
    in_room = [r for r in rows if not r.held_out]  # Table I: the ordinary split
    paired = paired_statistics(in_room)
    cells = table_rows(in_room)
    held_out = generalization(rows)
    lines = _markdown(cells, detail_rows(in_room), paired)
    lines += (_generalization_markdown(held_out) if held_out else []) + _decoders_markdown(rows)
    orderings = ordering_checks(in_room)
    lines += orderings_markdown(orderings)
    markdown = "\n".join([*lines, *_notes(missing, failed)]) + "\n"
    columns = (*FIGURES, *SUBSET_FIGURES, *DECODER_FIGURES)
    figures_by_row = [[r.name, r.strategy, r.lam, r.labeled_fraction, len(r.by_seed),
                       *(x for k in columns for x in ci(r.values(k)))] for r in in_room]
    texts = {
        "table.md": markdown, "table.tex": _latex(cells),
        "table.csv": _csv(["row", "strategy", "lam", "labeled_fraction", "seeds",
                           *(f"{k}_{s}" for k in columns for s in ("mean", "ci95"))], figures_by_row),
        "paired.csv": _csv(list(paired[0]) if paired else ["row", "base"],
                           [list(p.values()) for p in paired]),
    }
    if held_out:
        texts["generalization.csv"] = _generalization_csv(held_out)
    files = []
    for name, text in texts.items():
        write_text_atomic(out / name, text)
        files.append(out / name)
    if in_room:
        table_figure(in_room, out / "table1.png")
        subsets_figure(in_room, out / "subsets.png")
        files += [out / "table1.png", out / "table1.pdf", out / "subsets.png", out / "subsets.pdf"]
    if sensitivity_figure(in_room, out / "sensitivity.png"):
        files += [out / "sensitivity.png", out / "sensitivity.pdf"]
    decoded = [r for r in rows if has_decoders(r)]
    if decoded:
        decoders_figure(decoded, out / "decoders.png")
        files += [out / "decoders.png", out / "decoders.pdf"]
    return Report(markdown, rows, paired, held_out, missing, failed, files, orderings)

