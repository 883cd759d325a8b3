"""The report's figures (matplotlib, PNG and PDF): Table I's P30 per row, the LED and exposure subsets, the
sensitivity to lambda (the paper's Fig. 5) and argmax against barycenter decoding, each from the rows alone."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from cfkit.learn.evaluate import POINT_DECODERS
from cfkit.sweep.runner import SUBSETS
from cfkit.sweep.summary import RowSummary, ci, number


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


def table_figure(rows: list[RowSummary], path: Path) -> None:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 0.5 + 0.45 * len(rows)))
    for y, row in enumerate(rows):
        values = row.values("p30")
        mean, half = ci(values)
        ax.scatter(values * 100, np.full(values.size, y), s=12, color="0.6", zorder=1)
        ax.errorbar(mean * 100, y, xerr=half * 100 if math.isfinite(half) else None, fmt="o", color="C0",
                    capsize=3, zorder=2)
    ax.set_yticks(range(len(rows)), [r.name for r in rows])
    ax.invert_yaxis()
    ax.set_xlabel("P30 on Q [%] (mean, 95 % CI; grey: seeds)")
    ax.grid(axis="x", alpha=0.3)
    _save(plt, fig, path)


def subsets_figure(rows: list[RowSummary], path: Path) -> None:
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


def sensitivity_figure(rows: list[RowSummary], path: Path) -> bool:
    """P30 against lambda for each labelled share (LED-P rows), its BAS as a dashed line; False: nothing to draw."""
    by_share: dict[str, list[tuple[float, RowSummary]]] = {}
    for row in rows:
        if row.strategy == "ledp" and math.isfinite(number(row.lam)) and number(row.lam) > 0:
            by_share.setdefault(row.labeled_fraction, []).append((number(row.lam), row))
    if not any(len({lam for lam, _ in group}) >= 2 for group in by_share.values()):
        return False
    plt = _pyplot()
    names = {r.name: r for r in rows}
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for i, (share, group) in enumerate(sorted(by_share.items())):
        group.sort(key=lambda item: item[0])
        label = f"{number(share) * 100:g} % of T_l" if math.isfinite(number(share)) else "all of T_l"
        means = [ci(r.values("p30")) for _, r in group]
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


def decoders_figure(rows: list[RowSummary], path: Path) -> None:
    """P30 and the median error of each row with each decoder, side by side (mean, 95 % CI)."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9.6, 0.8 + 0.45 * len(rows)), sharey=True)
    for ax, (figure, scale, label) in zip(axes, (("p30", 100.0, "P30 on Q [%]"),
                                                 ("median_error_px", 1.0, "D̃ on Q [px]")), strict=True):
        for i, decoder in enumerate(POINT_DECODERS):
            offset = (i - (len(POINT_DECODERS) - 1) / 2) * 0.25
            for y, row in enumerate(rows):
                mean, half = ci(row.values(f"{figure}_{decoder}"))
                ax.errorbar(mean * scale, y + offset, xerr=half * scale if math.isfinite(half) else None, fmt="o",
                            color=f"C{i}", capsize=3, label=decoder if y == 0 else None)
        ax.set_xlabel(f"{label} (mean, 95 % CI)")
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_yticks(range(len(rows)), [r.label for r in rows])
    axes[0].invert_yaxis()
    axes[0].legend(fontsize=8)
    _save(plt, fig, path)
