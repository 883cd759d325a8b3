"""Experiment tracking (`cfkit.learn.tracking`): what `cfkit train` and `cfkit eval` log, read back with the
real libraries: TensorBoard's event reader and MLflow's own client."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from mlflow.tracking import MlflowClient
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from cfkit.cli import main
from cfkit.errors import Interrupted
from cfkit.learn.config import TrainConfig
from cfkit.learn.figures import FIGURE_FRAMES
from cfkit.learn.run import EVAL_FILE, METRICS_FILE, TENSORBOARD_DIR, TRACKING_FILE, WEIGHTS_FILE, load_trained
from cfkit.learn.tracking import TrackingConfig, TrackingError, prepare_experiment
from cfkit.learn.train import train


def events(run: Path) -> EventAccumulator:
    accumulator = EventAccumulator(str(run / TENSORBOARD_DIR), size_guidance={"scalars": 0, "images": 0})
    accumulator.Reload()
    return accumulator


def metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / METRICS_FILE).read_text().splitlines()]


def mlflow_run(run: Path):
    """The MLflow client and run that `tracking.json` records."""
    recorded = json.loads((run / TRACKING_FILE).read_text())["mlflow"]
    client = MlflowClient(recorded["tracking_uri"])
    return client, client.get_run(recorded["run_id"])


def history(client: MlflowClient, run_id: str, key: str) -> list[tuple[int, float]]:
    return sorted((m.step, m.value) for m in client.get_metric_history(run_id, key))


def test_training_writes_each_epochs_losses_and_position_maps_to_tensorboard(tiny_dataset, tmp_path):
    run = train(TrainConfig(dataset=str(tiny_dataset), out=str(tmp_path / "run"), strategy="ledp", epochs=3, seed=0))
    tb = events(run)
    lines = metrics(run)
    for key in ("loss", "loss_task", "loss_pretext", "lr"):
        logged = [(e.step, e.value) for e in tb.Scalars(f"train/{key}")]
        assert [step for step, _ in logged] == [1, 2, 3]
        np.testing.assert_allclose([v for _, v in logged], [m[key] for m in lines], rtol=1e-6)  # float32 events
    maps = tb.Images("train/position_maps")
    assert [m.step for m in maps] == [1, 2, 3]
    assert (maps[0].width, maps[0].height) == (FIGURE_FRAMES * 96, 2 * 96)  # frames over their maps, 96x96 set
    assert "config/text_summary" in tb.Tags()["tensors"]
    assert not (run / TRACKING_FILE).exists()  # the library logs to MLflow only when told


def test_cli_train_and_eval_log_to_a_local_mlflow_store_by_default(tiny_dataset, tmp_path, monkeypatch, capsys):
    # Fixture: no $MLFLOW_TRACKING_URI, so the default store is the working directory's mlruns/
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI")
    # Test
    assert main(["train", str(tiny_dataset), "--strategy", "bas", "--epochs", "2", "--seed", "3", "--out", "run"]) == 0
    assert "MLflow run" in capsys.readouterr().out
    assert main(["eval", "run", str(tiny_dataset)]) == 0
    # Assert
    run = tmp_path / "run"
    assert (tmp_path / "mlruns" / "mlflow.db").is_file()
    client, logged = mlflow_run(run)
    assert logged.info.status == "FINISHED" and logged.info.run_name == "run"
    assert logged.data.params["train.strategy"] == "bas" and logged.data.params["train.seed"] == "3"
    assert logged.data.params["train.augment.rotation_deg"] == "9.0"  # nested entries flattened
    lines = metrics(run)
    assert history(client, logged.info.run_id, "train/loss_task") == [(m["epoch"], m["loss_task"]) for m in lines]
    figures = json.loads((run / EVAL_FILE).read_text())
    assert history(client, logged.info.run_id, "eval/Q/p30") == [(2, figures["p30"])]
    assert history(client, logged.info.run_id, "eval/Q/led_on/p30") == [(2, figures["subsets"]["led_on"]["p30"])]
    assert [(e.step, e.value) for e in events(run).Scalars("eval/Q/p30")] == [(2, pytest.approx(figures["p30"]))]
    # The model comes back as a run directory that loads: the very weights the run wrote
    assert {a.path for a in client.list_artifacts(logged.info.run_id, "model")} == {"model/config.json",
                                                                                  "model/model.pt"}
    copy = Path(client.download_artifacts(logged.info.run_id, "model", str(tmp_path / "download")))
    written = torch.load(run / WEIGHTS_FILE, weights_only=True)
    for key, value in load_trained(copy).model.state_dict().items():
        torch.testing.assert_close(value, written[key])
    assert len(client.list_artifacts(logged.info.run_id, "images")) >= 2  # the position maps, per epoch


def test_a_stopped_run_is_killed_in_mlflow_and_resume_continues_it(tiny_dataset, tmp_path):
    config = TrainConfig(dataset=str(tiny_dataset), out=str(tmp_path / "run"), strategy="bas-tl", epochs=3, seed=0)
    tracking = TrackingConfig(mlflow=str(tmp_path / "store"))

    def stop_in_epoch_three(batch, per_epoch, figures):
        if figures["epoch"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted):
        train(config, on_batch=stop_in_epoch_three, tracking=tracking)
    client, logged = mlflow_run(tmp_path / "run")
    assert logged.info.status == "KILLED"
    assert [step for step, _ in history(client, logged.info.run_id, "train/loss")] == [1, 2]
    train(config, resume=True, tracking=tracking)
    client, resumed = mlflow_run(tmp_path / "run")
    assert resumed.info.run_id == logged.info.run_id and resumed.info.status == "FINISHED"
    assert [step for step, _ in history(client, logged.info.run_id, "train/loss")] == [1, 2, 3]
    assert [e.step for e in events(tmp_path / "run").Scalars("train/loss")] == [1, 2, 3]


def test_mlflow_asked_for_but_not_installed_is_a_one_line_error(tiny_dataset, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mlflow", None)  # as where the extra is not installed: import fails
    code = main(["train", str(tiny_dataset), "--out", str(tmp_path / "run"), "--mlflow", str(tmp_path / "store")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "pip install 'cfkit[mlflow]'" in err, err
    assert not (tmp_path / "run").exists()
    # Not asked for: the run trains with TensorBoard alone
    assert main(["train", str(tiny_dataset), "--strategy", "dummy", "--out", str(tmp_path / "dummy")]) == 0
    assert (tmp_path / "dummy" / TENSORBOARD_DIR).is_dir() and not (tmp_path / "dummy" / TRACKING_FILE).exists()


def test_mlflow_off_and_a_store_that_cannot_be_made(tiny_dataset, tmp_path, capsys):
    assert main(["train", str(tiny_dataset), "--strategy", "dummy", "--out", str(tmp_path / "off"),
                 "--mlflow", "off"]) == 0
    assert not (tmp_path / "off" / TRACKING_FILE).exists()
    (tmp_path / "file").write_text("not a directory")
    config = TrainConfig(dataset=str(tiny_dataset), out=str(tmp_path / "bad"), strategy="bas-tl", epochs=1)
    with pytest.raises(TrackingError, match="file"):
        train(config, tracking=TrackingConfig(mlflow=str(tmp_path / "file" / "store")))
    assert not (tmp_path / "bad" / WEIGHTS_FILE).exists()  # it stopped before the first epoch
    train(config, resume=True, tracking=TrackingConfig(mlflow=str(tmp_path / "store")))  # the same run, trained
    assert (tmp_path / "bad" / WEIGHTS_FILE).is_file() and (tmp_path / "bad" / TRACKING_FILE).is_file()


def test_a_damaged_store_is_one_line_naming_it_not_a_traceback(tiny_dataset, tmp_path, capsys):
    """A store's SQLite file that is damaged (or was left half-migrated by a stopped process) raises SQLAlchemy's
    errors, not MLflow's: they become the same one-line TrackingError."""
    store = tmp_path / "store"
    store.mkdir()
    (store / "mlflow.db").write_bytes(b"not a SQLite database " * 8)
    with pytest.raises(TrackingError, match="its database cannot be used"):
        prepare_experiment(str(store), "sweep")
    code = main(["train", str(tiny_dataset), "--strategy", "dummy", "--out", str(tmp_path / "run"),
                 "--mlflow", str(store)])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert f"MLflow store {store}: its database cannot be used" in err and "--mlflow off" in err
