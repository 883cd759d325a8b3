"""The paper's metrics (section IV-H): Pearson correlations, P_k, P+_k, median error, LED AUC, and the
statistics of its table (95 % confidence intervals over replicas, one-sided Mann-Whitney U)."""

from __future__ import annotations

import numpy as np

P_THRESHOLD_PX_AT_320 = 30.0


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation coefficient (NaN when either input is constant)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.size == 0:
        return float("nan")
    a = a - a.mean()
    b = b - b.mean()
    denominator = np.sqrt((a * a).sum() * (b * b).sum())
    return float((a * b).sum() / denominator) if denominator > 0 else float("nan")


def position_errors(u: np.ndarray, v: np.ndarray, u_hat: np.ndarray, v_hat: np.ndarray) -> np.ndarray:
    """Euclidean image-space errors, px."""
    return np.hypot(np.asarray(u_hat) - np.asarray(u), np.asarray(v_hat) - np.asarray(v))


def precision_at(errors_px: np.ndarray, threshold_px: float) -> float:
    """P_k: fraction of errors strictly below `threshold_px`."""
    errors_px = np.asarray(errors_px)
    return float(np.mean(errors_px < threshold_px)) if errors_px.size else float("nan")


def p_threshold_px(image_width: int) -> float:
    """The P30 threshold for an image width: 30 px at 320 px, scaled with the width."""
    return P_THRESHOLD_PX_AT_320 * image_width / 320.0


def relative_improvement(p_model: float, p_baseline: float, p_upper_bound: float) -> float:
    """P+_k: where the model lies between the baseline (0 %) and the upper bound (100 %), as a fraction."""
    span = p_upper_bound - p_baseline
    return float((p_model - p_baseline) / span) if span != 0 else float("nan")


def roc_auc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve of binary `labels` (1 positive) by `scores`; ties count half. NaN with one class."""
    labels = np.asarray(labels).astype(bool)
    scores = np.asarray(scores, dtype=np.float64)
    positives, negatives = labels.sum(), (~labels).sum()
    if positives == 0 or negatives == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores))
    sorted_scores = scores[order]
    # Average ranks over ties (1-based).
    boundaries = np.flatnonzero(np.diff(sorted_scores)) + 1
    starts = np.concatenate([[0], boundaries])
    ends = np.concatenate([boundaries, [len(scores)]])
    for start, end in zip(starts, ends, strict=True):
        ranks[order[start:end]] = (start + end + 1) / 2
    rank_sum = ranks[labels].sum()
    return float((rank_sum - positives * (positives + 1) / 2) / (positives * negatives))


def localization_metrics(
    u: np.ndarray, v: np.ndarray, u_hat: np.ndarray, v_hat: np.ndarray, image_width: int
) -> dict[str, float]:
    """`rho_u`, `rho_v`, `p30` (threshold scaled with the width), `median_error_px`, `count`."""
    errors = position_errors(u, v, u_hat, v_hat)
    return {
        "rho_u": pearson(u, u_hat),
        "rho_v": pearson(v, v_hat),
        "p30": precision_at(errors, p_threshold_px(image_width)),
        "median_error_px": float(np.median(errors)) if errors.size else float("nan"),
        "count": int(errors.size),
    }


def confidence_interval_95(values: np.ndarray) -> tuple[float, float]:
    """Mean and half-width of the 95 % confidence interval of the mean (Student t) over replicas."""
    from scipy import stats

    values = np.asarray(values, dtype=np.float64)
    if values.size < 2:
        return float(values.mean()) if values.size else float("nan"), float("nan")
    half = stats.t.ppf(0.975, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size)
    return float(values.mean()), float(half)


def mann_whitney_greater(a: np.ndarray, b: np.ndarray) -> float:
    """One-sided Mann-Whitney U p-value of "`a` tends to be greater than `b`" (the paper's LED-P vs BAS test)."""
    from scipy import stats

    return float(stats.mannwhitneyu(a, b, alternative="greater").pvalue)
