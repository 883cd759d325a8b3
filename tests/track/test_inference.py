"""What fly-track reads of a run: the held-out residuals that set the tracker's noise, and the frame predictors'
answers (argmax and peaks in the camera frame's pixels)."""

import json

import numpy as np
import pytest

from cfkit.errors import InputError
from cfkit.track.inference import held_out_residuals


def evaluated_run(path, **table):
    """A run directory with a 96 x 96 `config.json` and, if given, a `predictions.npz`."""
    path.mkdir()
    (path / "config.json").write_text(json.dumps({"image_size": [96, 96], "strategy": "ub"}))
    if table:
        np.savez(path / "predictions.npz", **table)
    return path


def test_held_out_residuals_are_in_camera_pixels_for_the_visible_targets(tmp_path):
    run = evaluated_run(tmp_path / "run", u=np.array([10.0, 20.0, 30.0]), v=np.array([40.0, 50.0, 60.0]),
                        u_hat=np.array([13.0, 20.0, 0.0]), v_hat=np.array([40.0, 48.5, 0.0]),
                        visible=np.array([True, True, False]))
    err = held_out_residuals(run, (320, 480))  # 96 px -> 480 wide (x5), 320 high (x3.33)
    assert err == pytest.approx(np.array([[15.0, 0.0], [0.0, -5.0]]))


def test_a_run_not_evaluated_has_none_and_a_damaged_table_is_an_input_error(tmp_path):
    assert held_out_residuals(evaluated_run(tmp_path / "plain"), (320, 320)) is None
    with pytest.raises(InputError, match="no v_hat, visible"):
        held_out_residuals(evaluated_run(tmp_path / "odd", u=np.zeros(2), v=np.zeros(2), u_hat=np.zeros(2)),
                           (320, 320))


def test_both_predictors_give_the_argmax_as_the_first_of_the_maps_peaks(tracking_run):
    from cfkit.deploy.blob import load_blob
    from cfkit.sim.world import SimWorld
    from cfkit.track.inference import FloatFramePredictor, Int8Predictor

    frame = SimWorld("mocap-lab", seed=0).render()
    for predictor in (FloatFramePredictor(tracking_run, frame.shape),
                      Int8Predictor(load_blob(tracking_run / "model_int8.bin"), frame.shape)):
        answer = predictor(frame)
        assert 1 < len(answer.peaks) <= 4
        assert answer.peaks[0] == pytest.approx((answer.u_px, answer.v_px, answer.confidence), abs=1e-6)
        assert [c for *_, c in answer.peaks] == sorted((c for *_, c in answer.peaks), reverse=True)
