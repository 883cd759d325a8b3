"""The target tracker: its Kalman filter against steps computed by hand, tracking, gating, dropping and
re-acquiring a track, and the C core equal to the Python twin on the shared vectors."""

import json
from dataclasses import asdict

import numpy as np
import pytest

from cfkit.track.tracker import MIN_NOISE_PX, Outcome, Status, TargetTracker, TrackerParams, noise_from_residuals
from tests.track import cworkers
from tests.track.track_scenarios import C_NAMES, VECTORS, build_vectors


def test_a_predict_and_update_step_by_hand():
    tracker = TargetTracker(TrackerParams(meas_noise_px=2.0, accel_psd_px2_per_s3=100.0, init_speed_px_per_s=10.0,
                                          confirm_frames=1))
    assert tracker.step(0, 100.0, 50.0, True) == Outcome.ACCEPTED  # N = 1: confirmed at once
    assert tracker.position == (100.0, 50.0) and tracker.covariance()[0] == (4.0, 0.0, 100.0)
    assert tracker.step(100, 101.0, 50.0, True) == Outcome.ACCEPTED
    # dt = 0.1 s. Predict: P00 = 4 + 0.1 (0 + 0.1 100) + 100 0.1^3 / 3 = 5.03333, P01 = 0.1 100 + 100 0.1^2 / 2
    # = 10.5, P11 = 100 + 100 0.1 = 110. Innovation y = 1 px, S = 9.03333; K = (0.557196, 1.162362).
    # Update: u = 100.557196, du/dt = 1.162362 px/s, P00 = 5.03333 4 / 9.03333 = 2.228782,
    # P01 = 10.5 (1 - 0.557196) = 4.649446, P11 = 110 - 1.162362 10.5 = 97.795203.
    (u, v), (du, dv) = tracker.position, tracker.velocity
    assert u == pytest.approx(100.557196, abs=1e-5) and v == pytest.approx(50.0)
    assert du == pytest.approx(1.162362, abs=1e-5) and dv == 0.0
    p00, p01, p11 = tracker.covariance()[0]
    assert p00 == pytest.approx(2.228782, abs=1e-5) and p01 == pytest.approx(4.649446, abs=1e-5)
    assert p11 == pytest.approx(97.795203, abs=1e-4)
    assert float(tracker.d2) == pytest.approx(1 / 9.033333, abs=1e-6)
    assert tracker.covariance()[1][0] == pytest.approx(p00)  # the v axis: same covariance, no innovation


def test_a_constant_velocity_target_is_tracked_with_zero_steady_error():
    tracker = TargetTracker()
    for i in range(120):
        t_ms = 48 * i
        assert tracker.step(t_ms, 40.0 + 0.09 * t_ms, 250.0 - 0.05 * t_ms, True) in (Outcome.ACQUIRING,
                                                                                      Outcome.ACCEPTED)
    (u, v), (du, dv) = tracker.position, tracker.velocity
    assert u == pytest.approx(40.0 + 0.09 * t_ms, abs=0.02) and v == pytest.approx(250.0 - 0.05 * t_ms, abs=0.02)
    assert du == pytest.approx(90.0, abs=0.1) and dv == pytest.approx(-50.0, abs=0.1)  # px/s
    # Coasting over unconfident frames follows the same line.
    for i in range(120, 124):
        assert tracker.step(48 * i, 0.0, 0.0, False) == Outcome.COASTED
    assert tracker.position[0] == pytest.approx(40.0 + 0.09 * 48 * 123, abs=0.05)


def test_an_outlier_beyond_the_gate_is_rejected_and_the_track_goes_on():
    rng = np.random.default_rng(0)
    tracker = TargetTracker()
    for i in range(20):
        tracker.step(50 * i, 160.0 + rng.normal(0, 2), 160.0 + rng.normal(0, 2), True)
    before = tracker.position
    # Where the filter expects it at the next frame: the position (the velocity is near zero); 60 px off is
    # far beyond a gate of a few sigma (sqrt(5.99 S), S = P00 + r^2 about 120 px^2: about 27 px).
    assert tracker.step(1000, before[0] + 60.0, before[1], True) == Outcome.REJECTED
    assert float(tracker.d2) > TrackerParams().gate_chi2
    assert tracker.position == pytest.approx(before, abs=1.0)  # predicted only
    assert tracker.confirmed and tracker.misses == 1
    assert tracker.step(1050, 160.0, 160.0, True) == Outcome.ACCEPTED and tracker.misses == 0
    # Just inside the gate is taken: the same distance scaled to d2 = 5.9.
    s = tracker.covariance()[0][0] + 10.0**2
    assert tracker.step(1050, tracker.position[0] + np.sqrt(5.9 * s), tracker.position[1], True) == Outcome.ACCEPTED


def test_of_several_peaks_the_one_nearest_the_prediction_continues_the_track():
    tracker = TargetTracker(TrackerParams(confirm_frames=1))
    assert tracker.nearest(0, [(10.0, 10.0)]) is None  # no track yet
    for i in range(10):  # moving right at 100 px/s
        tracker.step(50 * i, 100.0 + 5.0 * i, 160.0, True)
    state = (tracker.position, tracker.velocity, tracker.covariance())
    # At 500 ms the filter expects about u = 150: the decoy at 120 is nearer the last peak, but behind the motion.
    assert tracker.nearest(500, [(120.0, 160.0), (151.0, 161.0), (300.0, 40.0)]) == 1
    assert (tracker.position, tracker.velocity, tracker.covariance()) == state  # nothing changed
    assert tracker.nearest(500, []) is None
    # Dropped (K unconfident frames), the track is re-acquired on the peak nearest where it was last.
    for i in range(10, 10 + tracker.params.max_misses):
        tracker.step(50 * i, 0.0, 0.0, False)
    assert tracker.status == Status.NONE and tracker.lost
    assert tracker.nearest(800, [(300.0, 40.0), (160.0, 158.0)]) == 1
    tracker.reset()
    assert not tracker.lost and tracker.nearest(800, [(300.0, 40.0), (160.0, 158.0)]) is None


def test_reacquisition_after_k_misses_needs_n_persistent_confident_frames():
    params = TrackerParams(max_misses=4, confirm_frames=3)
    tracker = TargetTracker(params)
    t = 0
    for _ in range(10):
        t += 50
        tracker.step(t, 100.0, 100.0, True)
    assert tracker.confirmed
    outcomes = []
    for _ in range(params.max_misses):  # the target jumped away and stays there: K misses drop the track
        t += 50
        outcomes.append(tracker.step(t, 250.0, 60.0, True))
    assert outcomes == [Outcome.REJECTED] * 3 + [Outcome.DROPPED] and tracker.status == Status.NONE
    t += 50
    assert tracker.step(t, 251.0, 61.0, True) == Outcome.ACQUIRING
    t += 50
    assert tracker.step(t, 0.0, 0.0, False) == Outcome.IDLE and tracker.status == Status.NONE  # did not persist
    for expected in (Outcome.ACQUIRING, Outcome.ACQUIRING):
        t += 50
        assert tracker.step(t, 251.0, 61.0, True) == expected and not tracker.confirmed
    t += 50
    assert tracker.step(t, 20.0, 300.0, True) == Outcome.ACQUIRING and tracker.hits == 1  # elsewhere: again
    for expected in (Outcome.ACQUIRING, Outcome.ACCEPTED):
        t += 50
        assert tracker.step(t, 20.5, 300.5, True) == expected
    assert tracker.confirmed and tracker.position == pytest.approx((20.4, 300.4), abs=0.5)


def test_unconfident_frames_coast_and_k_of_them_drop_the_track():
    tracker = TargetTracker(TrackerParams(max_misses=3, confirm_frames=1))
    tracker.step(0, 50.0, 50.0, True)
    assert [tracker.step(10 * i, 0.0, 0.0, False) for i in (1, 2, 3)] == [Outcome.COASTED, Outcome.COASTED,
                                                                          Outcome.DROPPED]
    assert tracker.step(40, 0.0, 0.0, False) == Outcome.IDLE


def test_the_noise_of_residuals_ignores_the_gross_errors_the_gate_is_for():
    rng = np.random.default_rng(3)
    err = rng.normal(0.0, [6.0, 8.0], (4000, 2))
    err[:800] = rng.choice([-1.0, 1.0], (800, 2)) * rng.uniform(60, 180, (800, 2))  # 20 % wrong peaks
    assert noise_from_residuals(err) == pytest.approx(np.sqrt((6.0**2 + 8.0**2) / 2), rel=0.1)
    assert noise_from_residuals(np.zeros((5, 2))) == MIN_NOISE_PX
    with pytest.raises(ValueError):
        noise_from_residuals(np.zeros((0, 2)))


def test_bad_parameters_are_refused():
    for bad in ({"meas_noise_px": 0.0}, {"gate_chi2": -1.0}, {"max_misses": 0}, {"confirm_frames": 0}):
        with pytest.raises(ValueError):
            TrackerParams(**bad)


def test_track_vectors_are_up_to_date():
    assert json.loads(VECTORS.read_text()) == build_vectors(), "run: python -m tests.track.track_scenarios"


def test_c_tracker_equals_the_python_twin_on_the_shared_vectors(stm32_asan, sanitized_stm32):
    vectors = json.loads(VECTORS.read_text())
    assert len(vectors["scenarios"]) >= 4
    outcomes = set()
    for scenario in vectors["scenarios"]:
        got = sanitized_stm32.submit(cworkers.run_track_scenario, stm32_asan, scenario).result(timeout=60)
        assert len(got) == len(scenario["expected"])
        for i, (c, py) in enumerate(zip(got, scenario["expected"], strict=True)):
            assert c == py, f"{scenario['name']} frame {i}"  # float32 in both: bit for bit
            outcomes.add(c["outcome"])
    assert outcomes == set(Outcome)  # the vectors reach every outcome


def test_c_and_python_tracker_defaults_agree(stm32_asan, sanitized_stm32):
    c = sanitized_stm32.submit(cworkers.track_default_params, stm32_asan).result(timeout=60)
    py = {C_NAMES[name]: value for name, value in asdict(TrackerParams()).items()}
    assert c.keys() == py.keys()
    for name, value in py.items():
        assert c[name] == pytest.approx(value, rel=1e-6), name
