"""The paper's metrics (section IV-H): Pearson correlations, P_k, P+_k, median error, LED AUC, and the
statistics of its table (95 % confidence intervals over replicas, one-sided Mann-Whitney U), plus the paired
comparison of two strategies trained on the same replicas (`paired_comparison`) and the precision and recall of
several drones found in one frame (`match_detections`, `detection_metrics`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

P_THRESHOLD_PX_AT_320 = 30.0
# P_k thresholds reported besides P30 (px at 320 px, scaled with the width), and the gross-error threshold: a
# prediction farther than this from the target is a missed detection rather than an imprecise one.
P_THRESHOLDS_PX_AT_320 = (10.0, 20.0, 30.0)
GROSS_ERROR_PX_AT_320 = 30.0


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


def p_threshold_px(image_width: int, at_320: float = P_THRESHOLD_PX_AT_320) -> float:
    """A threshold of `at_320` px at 320 px (default: P30's), scaled with the image width."""
    return at_320 * image_width / 320.0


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
    """`rho_u`, `rho_v`, `p10`, `p20`, `p30` (thresholds scaled with the width), `gross_error_rate` (the
    fraction of errors at or beyond 30 px scaled), `median_error_px`, `count`."""
    errors = position_errors(u, v, u_hat, v_hat)
    figures = {"rho_u": pearson(u, u_hat), "rho_v": pearson(v, v_hat)}
    for at_320 in P_THRESHOLDS_PX_AT_320:
        figures[f"p{at_320:.0f}"] = precision_at(errors, p_threshold_px(image_width, at_320))
    gross = p_threshold_px(image_width, GROSS_ERROR_PX_AT_320)
    figures["gross_error_rate"] = float(np.mean(errors >= gross)) if errors.size else float("nan")
    figures["median_error_px"] = float(np.median(errors)) if errors.size else float("nan")
    figures["count"] = int(errors.size)
    return figures


def match_detections(detections: np.ndarray, targets: np.ndarray, threshold_px: float) -> int:
    """How many detections match a target one to one: greedily, the closest pair first, pairs strictly closer
    than `threshold_px`.

    Args:
        detections: `(M, 2)` image points `(u, v)`, px.
        targets: `(K, 2)` the targets' image points, px.
        threshold_px: the largest distance of a match (exclusive), px.
    """
    detections = np.asarray(detections, np.float64).reshape(-1, 2)
    targets = np.asarray(targets, np.float64).reshape(-1, 2)
    distance = np.hypot(detections[:, None, 0] - targets[None, :, 0], detections[:, None, 1] - targets[None, :, 1])
    used_detections, used_targets = set(), set()
    for flat in np.argsort(distance, axis=None, kind="stable"):
        i, j = divmod(int(flat), len(targets))
        if distance[i, j] >= threshold_px:
            break
        if i not in used_detections and j not in used_targets:
            used_detections.add(i)
            used_targets.add(j)
    return len(used_detections)


def detection_metrics(detections: list[np.ndarray], targets_u: np.ndarray, targets_v: np.ndarray,
                      visible: np.ndarray, threshold_px: float) -> dict[str, float]:
    """Precision, recall and F1 of the drones detected in each frame against the targets in view there.

    Args:
        detections: per frame, `(M, 2)` detected image points, px.
        targets_u: `(N, K)` the targets' image columns, px.
        targets_v: `(N, K)` their rows, px.
        visible: `(N, K)` whether each target is in view (only those count).
        threshold_px: the largest distance of a match (exclusive), px.

    Returns:
        `precision`, `recall`, `f1` (NaN where undefined), `true_positives`, `false_positives`, `false_negatives`,
        `detections`, `targets` (in view), `frames`, `threshold_px`.
    """
    matched = found = present = 0
    for points, u, v, seen in zip(detections, targets_u, targets_v, visible, strict=True):
        points = np.asarray(points, np.float64).reshape(-1, 2)
        targets = np.column_stack([u, v])[np.asarray(seen, bool)]
        matched += match_detections(points, targets, threshold_px)
        found += len(points)
        present += len(targets)
    precision = matched / found if found else float("nan")
    recall = matched / present if present else float("nan")
    f1 = float("nan")
    if found and present:
        f1 = 2 * precision * recall / (precision + recall) if matched else 0.0
    return {"precision": precision, "recall": recall, "f1": f1, "true_positives": matched,
            "false_positives": found - matched, "false_negatives": present - matched, "detections": found,
            "targets": present, "frames": len(detections), "threshold_px": float(threshold_px)}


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


@dataclass(frozen=True)
class PairedComparison:
    """`a - b` over replicas in which `a` and `b` were trained on the same data and seeds.

    Attributes:
        count: replicas (pairs).
        mean: mean difference.
        half_width: half-width of its 95 % confidence interval (Student t on the differences).
        sd: standard deviation of the differences.
        wilcoxon_p: one-sided Wilcoxon signed-rank p-value of "a is greater than b".
        power: for each effect size asked for, the power of a one-sided paired t-test at 5 % with `count`
            pairs, if the differences' SD is `sd`.
        pairs_for_80: for each effect size, the pairs that test needs for 80 % power at that SD.
    """

    count: int
    mean: float
    half_width: float
    sd: float
    wilcoxon_p: float
    power: dict[float, float]
    pairs_for_80: dict[float, int]


def paired_t_power(effect: float, sd: float, pairs: int, alpha: float = 0.05) -> float:
    """Power of the one-sided paired t-test at level `alpha` to detect a true mean difference `effect`."""
    from scipy import stats

    if pairs < 2 or not sd > 0:
        return float("nan")
    df = pairs - 1
    critical = stats.t.ppf(1 - alpha, df)
    return float(stats.nct.sf(critical, df, effect / (sd / np.sqrt(pairs))))


def paired_comparison(a: np.ndarray, b: np.ndarray, effects: tuple[float, ...] = (0.05, 0.08)) -> PairedComparison:
    """The paired statistics of `a - b` (e.g. LED-P-30's P30 minus BAS-30's, replica by replica).

    Raises:
        ValueError: `a` and `b` differ in length or hold fewer than two pairs.
    """
    from scipy import stats

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape or a.size < 2:
        raise ValueError(f"a paired comparison needs two equally long series of at least 2, got {a.size} and {b.size}")
    differences = a - b
    mean, half = confidence_interval_95(differences)
    sd = float(differences.std(ddof=1))
    # All-zero differences: no evidence either way (scipy's test is undefined there).
    any_nonzero = bool(np.any(differences != 0))
    wilcoxon = float(stats.wilcoxon(differences, alternative="greater").pvalue) if any_nonzero else 1.0
    power = {e: paired_t_power(e, sd, a.size) for e in effects}
    needed = {e: next((n for n in range(2, 1001) if paired_t_power(e, sd, n) >= 0.8), 1000) if sd > 0 else 2
              for e in effects}
    return PairedComparison(int(a.size), mean, half, sd, wilcoxon, power, needed)
