"""`cfkit viz run`: the worst and best test frames, the error distribution, metrics per epoch."""

import json

import numpy as np
import pytest

from cfkit.cli import main
from cfkit.dataset.format import open_dataset
from cfkit.errors import InputError
from cfkit.learn.run import EVAL_FILE, PREDICTIONS_FILE
from cfkit.viz import run as R
from cfkit.viz.blueprint import run_blueprint
from cfkit.viz.output import ViewerOutput
from tests.viz.conftest import make_run, model_output
from tests.viz.rrd import Rrd


def evaluate(run, dataset_dir):
    """What `cfkit eval` writes (predictions.npz, eval.json), computed here with the model directly."""
    dataset = open_dataset(dataset_dir)
    index = dataset.indices("Q")
    u_hat, v_hat, _, led_prob = model_output(run, np.asarray(dataset.images[index]))
    labels = dataset.labels
    np.savez(run / PREDICTIONS_FILE, u=labels["u"][index], v=labels["v"][index], u_hat=u_hat, v_hat=v_hat,
             led=labels["led"][index], led_prob=led_prob, sequence=labels["sequence"][index], index=index)
    error = np.hypot(u_hat - labels["u"][index], v_hat - labels["v"][index])
    (run / EVAL_FILE).write_text(json.dumps({"rho_u": 0.1, "rho_v": 0.2, "p30": float(np.nanmean(error < 30)),
                                               "median_error_px": float(np.nanmedian(error)), "led_auc": 0.5,
                                               "count": len(index), "subsets": {}}))
    return index, error


def log_to(run, dataset_dir, out, count=4):
    with ViewerOutput(out, blueprint=run_blueprint()) as output:
        stats = R.log_run(run, dataset_dir, output.rec, count=count)
    return stats, Rrd(out)


def test_worst_and_best_frames_errors_and_metrics(tmp_path, dataset_dir):
    run = make_run(tmp_path / "evaluated", seed=5, epochs=4)
    index, error = evaluate(run, dataset_dir)
    stats, rrd = log_to(run, dataset_dir, tmp_path / "run.rrd", count=4)
    known = np.isfinite(error)
    assert stats.from_predictions_file and stats.test_frames == int(known.sum()) and stats.shown == 4
    shown_worst = rrd.column(f"{R.WORST}/image/prediction", "Points2D:positions", R.TIMELINE_RANK)
    shown_truth = rrd.column(f"{R.WORST}/image/truth", "Points2D:positions", R.TIMELINE_RANK)
    worst_errors = [float(np.hypot(*(np.array(p[0]) - np.array(t[0])))) for p, t in
                    zip(shown_worst, shown_truth, strict=True)]
    np.testing.assert_allclose(worst_errors, np.sort(error[known])[::-1][:4], rtol=1e-5)
    best_p = rrd.column(f"{R.BEST}/image/prediction", "Points2D:positions", R.TIMELINE_RANK)
    best_t = rrd.column(f"{R.BEST}/image/truth", "Points2D:positions", R.TIMELINE_RANK)
    best_errors = [float(np.hypot(*(np.array(p[0]) - np.array(t[0])))) for p, t in zip(best_p, best_t, strict=True)]
    np.testing.assert_allclose(best_errors, np.sort(error[known])[:4], rtol=1e-5)
    # The image shown at rank 0 is the dataset frame with the largest error.
    dataset = open_dataset(dataset_dir)
    worst_frame = index[np.flatnonzero(known)[np.argmax(error[known])]]
    buffer = rrd.column(f"{R.WORST}/image", "Image:buffer", R.TIMELINE_RANK)[0]
    np.testing.assert_array_equal(np.array(buffer, np.uint8).reshape(dataset.images.shape[1:]),
                                  dataset.images[worst_frame])
    assert rrd.rows(f"{R.WORST}/image/position_map") == 4 and rrd.rows(R.WORST_NOTE) == 4
    histogram = rrd.static(R.ERROR_HISTOGRAM, "BarChart:values")[0]["buffer"]
    assert sum(histogram) == int(known.sum())
    np.testing.assert_allclose(rrd.scalars(f"{R.METRICS_LOSS}/total", R.TIMELINE_EPOCH).ravel(),
                               [1.0, 0.5, 1 / 3, 0.25])
    np.testing.assert_array_equal(rrd.times(R.METRICS_LR, R.TIMELINE_EPOCH), [0, 1, 2, 3])
    assert rrd.rows(f"{R.METRICS_EXTRA}/val_p30") == 4
    assert "median_error_px" in rrd.static(R.SUMMARY, "TextDocument:text")[0]


def test_without_predictions_the_model_is_run_on_the_test_set(tmp_path, dataset_dir):
    run = make_run(tmp_path / "trained-only", seed=6)
    stats, rrd = log_to(run, dataset_dir, tmp_path / "r.rrd", count=100)
    dataset = open_dataset(dataset_dir)
    index = dataset.indices("Q")
    u_hat, v_hat, *_ = model_output(run, np.asarray(dataset.images[index]))
    assert not stats.from_predictions_file and stats.shown == stats.test_frames == len(index)
    best = np.array([p[0] for p in rrd.column(f"{R.BEST}/image/prediction", "Points2D:positions", R.TIMELINE_RANK)])
    predicted = set(map(tuple, np.column_stack([u_hat, v_hat]).round(3)))
    assert set(map(tuple, best.round(3))) <= predicted


def test_bad_runs_get_one_line_errors(tmp_path, dataset_dir, capsys):
    wide = make_run(tmp_path / "wide", image_size=(240, 320))
    code = main(["viz", "run", str(wide), str(dataset_dir), "--save", str(tmp_path / "w.rrd")])
    _, err = capsys.readouterr()
    assert code == 2 and err.count("\n") == 1 and "aspect ratio" in err
    other = make_run(tmp_path / "other")
    evaluate(other, dataset_dir)
    with np.load(other / PREDICTIONS_FILE) as npz:
        data = dict(npz)
    data["index"] = data["index"] + 10_000
    np.savez(other / PREDICTIONS_FILE, **data)
    with pytest.raises(InputError, match="another dataset"):
        R.load_predictions(other, open_dataset(dataset_dir))
    code = main(["viz", "run", str(tmp_path / "missing"), str(dataset_dir)])
    _, err = capsys.readouterr()
    assert code == 2 and "not a run directory" in err


def test_cli_saves_next_to_the_run(tmp_path, dataset_dir, capsys):
    run = make_run(tmp_path / "led-p-5")
    code = main(["viz", "run", str(run), str(dataset_dir), "--count", "2"])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert (tmp_path / "led-p-5.rrd").is_file() and "2 worst and best" in out
