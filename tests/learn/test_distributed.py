"""`cfkit train --nproc`: one run trained data-parallel by two processes on the CPU (gloo), against the same run in
one process, and resumed after a stop."""

import json

import pytest
import torch

from cfkit.errors import ConfigError, Interrupted
from cfkit.learn.config import TrainConfig
from cfkit.learn.distributed import Rank, resolve_nproc
from cfkit.learn.run import METRICS_FILE, WEIGHTS_FILE
from cfkit.learn.train import train


def config(dataset, out, **kw):
    return TrainConfig(dataset=str(dataset), out=str(out), **{"strategy": "bas", "epochs": 3, "seed": 0,
                                                              "labeled": 60, "precision": "fp32", **kw})


def task_losses(run) -> list[float]:
    return [json.loads(line)["loss_task"] for line in (run / METRICS_FILE).read_text().splitlines()]


def test_two_processes_train_the_run_one_would_and_resume_it(tiny_dataset, tmp_path):
    alone = train(config(tiny_dataset, tmp_path / "alone"))
    threads = torch.get_num_threads()
    ranked = train(config(tiny_dataset, tmp_path / "ranked", nproc=2))
    assert torch.get_num_threads() == threads  # rank 0 ran here and gave the threads back
    # Each rank augments its half of every batch with its own draws and normalises it with its own batch norm
    # statistics: not the same numbers as one process, the same training.
    for one, two in zip(task_losses(alone), task_losses(ranked), strict=True):
        assert two == pytest.approx(one, rel=0.15)
    assert json.loads((ranked / "config.json").read_text())["train"]["nproc"] == 2
    stopped = config(tiny_dataset, tmp_path / "stopped", nproc=2)

    def stop_in_epoch_three(batch, per_epoch, figures):
        if figures["epoch"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted, match="--resume"):
        train(stopped, on_batch=stop_in_epoch_three)
    assert len(task_losses(tmp_path / "stopped")) == 2
    train(stopped, resume=True)
    a = torch.load(ranked / WEIGHTS_FILE, weights_only=True)
    b = torch.load(tmp_path / "stopped" / WEIGHTS_FILE, weights_only=True)
    for key in a:  # every rank continued where it stopped: the run without the stop
        torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-5)


def test_nproc_is_a_count_or_auto_and_trains_the_fcn():
    assert resolve_nproc("auto", "cpu") >= 1 and resolve_nproc(3) == 3
    with pytest.raises(ConfigError, match="at least 1 or auto"):
        resolve_nproc("0")
    with pytest.raises(ConfigError, match="at least 1 or auto"):
        TrainConfig(dataset="-", out="-", nproc=0)
    with pytest.raises(ConfigError, match="the FCN's strategies"):
        TrainConfig(dataset="-", out="-", strategy="frontnet", nproc=2)


def test_a_rank_takes_its_share_of_each_batch():
    index = torch.arange(7)
    shares = [Rank(r, 3).share(index).tolist() for r in range(3)]
    assert shares == [[0, 3, 6], [1, 4], [2, 5]] and Rank().share(index).tolist() == list(range(7))


def test_torchrun_starts_one_run_on_two_processes(tiny_dataset, tmp_path):
    """`torchrun -m cfkit train ...`: the process torchrun makes rank 0 begins and writes the run, the other joins."""
    import subprocess
    import sys

    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2", "-m", "cfkit",
               "train", str(tiny_dataset), "--strategy", "bas-tl", "--epochs", "1", "--labeled", "40", "--precision",
               "fp32", "--out", str(tmp_path / "run"), "--mlflow", "off"]
    done = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("wrote ") == 1  # rank 0's closing line alone
    assert len(task_losses(tmp_path / "run")) == 1 and (tmp_path / "run" / WEIGHTS_FILE).is_file()
