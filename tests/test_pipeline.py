"""The demo's second training process (`cfkit.pipeline.training_in_background`)."""

import multiprocessing
import os
import signal

import pytest

from cfkit.errors import CfkitError, InputError
from cfkit.learn.config import TrainConfig
from cfkit.learn.run import CONFIG_FILE, METRICS_FILE, WEIGHTS_FILE
from cfkit.pipeline import training_in_background
from tests.sim.helpers import wait_until


def new_children(before: set) -> set:
    """Child processes started since `before` (session fixtures keep pools of their own)."""
    return set(multiprocessing.active_children()) - before


def test_the_second_process_trains_the_run_and_returns_its_directory(tiny_dataset, tmp_path):
    config = TrainConfig(dataset=str(tiny_dataset), out=str(tmp_path / "run"), strategy="ub", epochs=2, seed=0,
                         device="cpu")
    before = set(multiprocessing.active_children())
    with training_in_background(config) as trained:
        run = trained()
    assert run == tmp_path / "run" and (run / WEIGHTS_FILE).is_file()
    assert (run / METRICS_FILE).read_text().count("\n") == 2
    assert not new_children(before)


def test_the_trainings_own_error_reaches_the_caller_as_itself(tmp_path):
    config = TrainConfig(dataset=str(tmp_path / "missing"), out=str(tmp_path / "run"), strategy="ub", epochs=2)
    with training_in_background(config) as trained, pytest.raises(InputError, match="missing"):
        trained()


def test_a_killed_worker_is_an_error_and_leaving_the_block_stops_a_running_one(tiny_dataset, tmp_path):
    config = TrainConfig(dataset=str(tiny_dataset), out=str(tmp_path / "a"), strategy="ub", epochs=200, device="cpu")
    before = set(multiprocessing.active_children())
    with training_in_background(config) as trained:
        (worker,) = new_children(before)
        os.kill(worker.pid, signal.SIGKILL)
        with pytest.raises(CfkitError, match=r"ended without a result \(exit code -9\)"):
            trained()
    config = TrainConfig(dataset=str(tiny_dataset), out=str(tmp_path / "b"), strategy="ub", epochs=200, device="cpu")
    with training_in_background(config):
        (worker,) = new_children(before)
        assert wait_until(lambda: (tmp_path / "b" / CONFIG_FILE).is_file(), 60, 0.05)  # under way
    assert not worker.is_alive() and not new_children(before)


def test_the_demo_runs_its_stages_in_order_and_skips_a_flight_of_length_zero(monkeypatch, tmp_path):
    from cfkit import pipeline

    calls = []
    for name in ("write_previews", "simulate_recordings", "fly", "learn", "fly_tracking"):
        monkeypatch.setattr(pipeline, name, lambda *args, _name=name: calls.append((_name, args[0])) or tmp_path / "ub")
    pipeline.run_demo(pipeline.DemoConfig(out=tmp_path, seed=3, flight_s=0.0, track_s=6.0), report=None)
    assert calls == [("write_previews", tmp_path), ("simulate_recordings", tmp_path), ("learn", tmp_path),
                     ("fly_tracking", tmp_path / pipeline.TRACK_DIR)]
    calls.clear()
    pipeline.run_demo(pipeline.DemoConfig(out=tmp_path, seed=3, flight_s=2.0, track_s=0.0), report=None)
    assert [name for name, _ in calls] == ["write_previews", "simulate_recordings", "fly", "learn"]
    assert calls[2][1] == tmp_path / pipeline.FLIGHT_FILE
