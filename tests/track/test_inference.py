"""What fly-track reads of a run besides its network: the held-out residuals that set the tracker's noise."""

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
