import numpy as np
import pytest

from cfkit.learn.decode import (
    cell_centres,
    decode_argmax,
    decode_barycenter,
    decode_multi,
    decode_peaks,
    led_probability,
)
from cfkit.learn.metrics import (
    confidence_interval_95,
    detection_metrics,
    localization_metrics,
    mann_whitney_greater,
    match_detections,
    p_threshold_px,
    pearson,
    precision_at,
    relative_improvement,
    roc_auc,
)


def test_cell_centres_follow_the_pixel_centre_convention():
    u, v = cell_centres(40, 40)
    assert u[0] == 3.5 and u[-1] == 319 - 3.5 and len(v) == 40


def test_argmax_and_barycenter_by_hand():
    q = np.zeros((40, 40))
    q[10, 20] = 5.0  # row 10 (v), column 20 (u)
    assert decode_argmax(q) == (20 * 8 + 3.5, 10 * 8 + 3.5)
    p = np.zeros((40, 40))
    p[10, 20] = p[10, 22] = 1.0  # two equal cells: barycentre halfway
    u, v = decode_barycenter(p)
    assert (u, v) == pytest.approx((21 * 8 + 3.5, 10 * 8 + 3.5))
    batch = np.stack([q, np.roll(q, 3, axis=1)])
    us, _ = decode_argmax(batch)
    np.testing.assert_allclose(us, [163.5, 187.5])


def test_multi_drone_decoding_finds_two_and_drops_weak_blobs():
    p = np.random.default_rng(0).uniform(0.0, 0.05, (40, 40))
    p[5:7, 5:7] = 0.9
    p[30:32, 20:22] = 0.6
    p[20, 35] = 0.15  # above the 95th percentile but its max is below 0.2
    found = sorted(decode_multi(p, percentile=99.0))
    assert len(found) == 2
    assert found[0] == pytest.approx((5.5 * 8 + 3.5, 5.5 * 8 + 3.5))


def test_peaks_are_the_local_maxima_highest_first_and_a_plateau_is_one():
    p = np.random.default_rng(1).uniform(0.0, 0.05, (40, 40))
    p[30, 20] = 0.6  # the target
    p[5:7, 5:7] = 0.9  # a brighter drone: a 2x2 plateau
    p[5, 8] = 0.3  # a lower shoulder beside it, its own local maximum
    peaks = decode_peaks(p, count=3)
    assert [value for _, _, value in peaks] == [0.9, 0.6, 0.3]
    assert peaks[0][:2] == decode_argmax(p) == (5 * 8 + 3.5, 5 * 8 + 3.5)  # the plateau's first cell, once
    assert peaks[1][:2] == (20 * 8 + 3.5, 30 * 8 + 3.5)
    assert len(decode_peaks(p, count=100)) > 3 and len(decode_peaks(np.ones((4, 4)))) == 1


def test_led_probability_is_the_mean_of_the_sigmoid_map():
    logits = np.zeros((2, 4, 4))
    logits[1] = 100.0
    np.testing.assert_allclose(led_probability(logits), [0.5, 1.0])


def test_pearson_p30_median_by_hand():
    u = np.array([0.0, 100.0, 200.0, 300.0])
    v = np.array([10.0, 20.0, 30.0, 40.0])
    u_hat = u + np.array([3.0, 0.0, 40.0, 0.0])
    v_hat = v + np.array([4.0, 29.0, 0.0, 31.0])
    m = localization_metrics(u, v, u_hat, v_hat, image_width=320)
    # errors: 5, 29, 40, 31 -> P30 = 2/4, median = 30
    assert m["p30"] == 0.5 and m["median_error_px"] == 30.0 and m["count"] == 4
    assert m["rho_u"] == pytest.approx(np.corrcoef(u, u_hat)[0, 1])
    assert p_threshold_px(160) == 15.0
    assert precision_at(np.array([14.9, 15.0]), 15.0) == 0.5  # strictly below
    assert pearson(np.ones(3), np.arange(3)) != pearson(np.ones(3), np.arange(3))  # NaN for constant input


def test_auc_by_hand_with_ties():
    labels = np.array([0, 0, 1, 1])
    assert roc_auc(labels, np.array([0.1, 0.4, 0.35, 0.8])) == 0.75
    assert roc_auc(labels, np.array([0.5, 0.5, 0.5, 0.5])) == 0.5
    assert roc_auc(labels, np.array([0.0, 0.1, 0.8, 0.9])) == 1.0
    assert np.isnan(roc_auc(np.ones(3), np.arange(3)))


def test_relative_improvement_and_statistics():
    assert relative_improvement(0.762, 0.683, 0.939) == pytest.approx(0.3086, abs=1e-3)  # the paper's 30.9 %
    mean, half = confidence_interval_95(np.array([1.0, 2.0, 3.0]))
    assert mean == 2.0 and half == pytest.approx(2.4842, abs=1e-3)  # t(0.975, 2) * 1 / sqrt(3)
    assert mann_whitney_greater(np.array([5, 6, 7, 8, 9.0]), np.array([1, 2, 3, 4, 5.5])) < 0.01
    assert mann_whitney_greater(np.array([1, 2, 3, 4, 5.0]), np.array([5, 6, 7, 8, 9.0])) > 0.9


def test_paired_comparison_on_crafted_numbers():
    from cfkit.learn.metrics import paired_comparison, paired_t_power

    base = np.array([0.60, 0.62, 0.58, 0.65, 0.61, 0.59, 0.63, 0.60, 0.64, 0.62])
    gain = np.array([0.04, 0.06, 0.05, 0.03, 0.07, 0.05, 0.04, 0.06, 0.05, 0.05])
    c = paired_comparison(base + gain, base)
    assert c.count == 10 and c.mean == pytest.approx(0.05)
    assert c.sd == pytest.approx(float(np.std(gain, ddof=1)))
    assert c.half_width == pytest.approx(2.262157 * c.sd / np.sqrt(10), rel=1e-5)  # t(0.975, 9)
    assert c.wilcoxon_p == pytest.approx(1 / 1024)  # all ten differences positive: the exact one-sided p
    # Power of the one-sided paired t-test at 5 %: with d = effect / sd = 1 and 10 pairs, 0.897 (G*Power's figure);
    # 8 pairs are the fewest with 80 %.
    assert paired_t_power(0.08, 0.08, 10) == pytest.approx(0.897, abs=2e-3)
    flat = paired_comparison(base + np.array([0.08, -0.08] * 5), base, effects=(0.08,))
    assert flat.mean == pytest.approx(0.0, abs=1e-12) and flat.wilcoxon_p > 0.4
    sd = flat.sd
    assert flat.pairs_for_80[0.08] == next(n for n in range(2, 100) if paired_t_power(0.08, sd, n) >= 0.8)
    assert paired_comparison(base, base).wilcoxon_p == 1.0
    with pytest.raises(ValueError, match="two equally long"):
        paired_comparison(base, base[:5])


def test_p_at_several_thresholds_and_the_gross_error_rate():
    u = np.zeros(5)
    errors = np.array([1.0, 2.5, 5.0, 8.9, 20.0])  # px at 96 px: thresholds 3, 6 and 9 px, gross from 9 px
    figures = localization_metrics(u, u, errors, u, 96)
    assert figures["p10"] == pytest.approx(2 / 5) and figures["p20"] == pytest.approx(3 / 5)
    assert figures["p30"] == pytest.approx(4 / 5) and figures["gross_error_rate"] == pytest.approx(1 / 5)


def test_detections_match_targets_one_to_one_closest_pair_first():
    targets = np.array([[100.0, 100.0], [130.0, 100.0]])
    # 12 px from the first and 18 px from the second target: it takes the first; the second detection, 25 px from
    # the first target and 5 px from the second, takes the second.
    assert match_detections([[112.0, 100.0], [125.0, 100.0]], targets, 30.0) == 2
    # Two detections near one target: one match, the other a false positive even within 30 px of the other target.
    assert match_detections([[100.0, 101.0], [101.0, 100.0]], targets[:1], 30.0) == 1
    # Greedy by distance: (1) takes the only target, though (0) would also have matched it.
    assert match_detections([[120.0, 100.0], [102.0, 100.0]], targets[:1], 30.0) == 1
    assert match_detections([[130.0, 100.0]], targets[:1], 30.0) == 0  # 30 px is not within 30 px
    assert match_detections(np.zeros((0, 2)), targets, 30.0) == 0
    assert match_detections([[1.0, 1.0]], np.zeros((0, 2)), 30.0) == 0


def test_precision_and_recall_count_detections_against_the_targets_in_view():
    u = np.array([[100.0, 200.0], [100.0, 200.0], [50.0, 60.0]])
    v = np.full((3, 2), 100.0)
    visible = np.array([[True, True], [True, False], [False, False]])
    detections = [np.array([[101.0, 100.0], [199.0, 99.0], [10.0, 10.0]]),  # 2 hits, 1 miss
                  np.array([[200.0, 100.0]]),  # on a target out of view: a false positive; the one in view missed
                  np.zeros((0, 2))]
    figures = detection_metrics(detections, u, v, visible, 30.0)
    assert (figures["true_positives"], figures["false_positives"], figures["false_negatives"]) == (2, 2, 1)
    assert (figures["detections"], figures["targets"], figures["frames"]) == (4, 3, 3)
    assert figures["precision"] == 0.5 and figures["recall"] == pytest.approx(2 / 3)
    assert figures["f1"] == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    nothing = detection_metrics([np.zeros((0, 2))], u[:1], v[:1], visible[:1], 30.0)
    assert np.isnan(nothing["precision"]) and nothing["recall"] == 0.0 and np.isnan(nothing["f1"])
    wrong = detection_metrics([np.array([[0.0, 0.0]])], u[:1], v[:1], visible[:1], 30.0)
    assert wrong["precision"] == wrong["recall"] == wrong["f1"] == 0.0
