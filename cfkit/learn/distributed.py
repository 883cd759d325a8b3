"""Data-parallel training of one run on several processes (`cfkit train --nproc N`), with torch.distributed:
gloo on CPUs, NCCL on GPUs.

This process is rank 0: it begins (or resumes) the run directory, holds its lock, shows the progress and writes
every file; ranks 1 to N-1 are spawned processes that train beside it. Every rank draws the same batch order and
takes its share of each batch (`rows[rank::N]`), augments it with its own generator, and DistributedDataParallel
averages the gradients, so a step sees the whole batch of `--batch` frames, as one process would. Batch norm
normalises each rank's share with its own statistics (32 frames of the paper's 64 on 2 ranks) and DDP keeps rank
0's running statistics for evaluation: SyncBatchNorm would add an all-reduce per batch-norm layer and step, nine
of them, a cost of the same order as this small network's convolutions on CPUs. The checkpoint holds every rank's
augmentation generator, so `--resume` continues each rank where it stopped.

Under `torchrun` (several machines, or GPUs of one), every process runs `cfkit train` with the same options and the
run directory on a path all of them see; the one torchrun makes rank 0 begins the run, the others join it:

    torchrun --nnodes 2 --nproc-per-node 1 --rdzv-backend c10d --rdzv-endpoint HOST:29500 \\
        $(which cfkit) train data/sim-mini --strategy bas --out /shared/runs/bas

`auto` processes: one per core on a CPU with more than one core (where one-thread processes keep activations
channels-last and PyTorch's small convolutions and batch norms scale poorly across threads), one per GPU.
"""

from __future__ import annotations

import datetime
import os
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import torch
import torch.distributed as dist

from cfkit.errors import ConfigError

T = TypeVar("T")
COLLECTIVE_TIMEOUT_S = 120  # a rank gone (killed, crashed) fails the others' next collective after this


@dataclass(frozen=True)
class Rank:
    """Where this process stands in a run's process group (`Rank(0, 1)`: training alone)."""

    rank: int = 0
    world: int = 1

    @property
    def main(self) -> bool:
        """Rank 0: the process that writes the run directory and reports progress."""
        return self.rank == 0

    def share(self, index: torch.Tensor) -> torch.Tensor:
        """This rank's rows of a batch's `index`."""
        return index[self.rank::self.world] if self.world > 1 else index

    def sum(self, values: list[float]) -> list[float]:
        """`values` summed over the ranks (as they are when training alone)."""
        if self.world == 1:
            return values
        tensor = torch.tensor(values, dtype=torch.float64)
        dist.all_reduce(tensor)
        return tensor.tolist()

    def gather(self, state: torch.Tensor) -> list[torch.Tensor]:
        """Every rank's `state` (a generator's), in rank order."""
        if self.world == 1:
            return [state]
        states: list = [None] * self.world
        dist.all_gather_object(states, state)
        return states


def resolve_nproc(nproc: int | str, device: str = "auto") -> int:
    """The processes `--nproc` means: a count, or `auto` (module docstring).

    Raises:
        ConfigError: not a positive count or `auto`.
    """
    if nproc == "auto":
        if device != "cpu" and torch.cuda.is_available():
            return torch.cuda.device_count()
        return max(1, len(os.sched_getaffinity(0)))
    try:
        count = int(nproc)
    except (TypeError, ValueError):
        count = 0
    if count < 1:
        raise ConfigError(f"--nproc must be a count of at least 1 or auto, got {nproc!r}")
    return count


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def launched_rank() -> Rank | None:
    """The rank a launcher (`torchrun`: `RANK`, `WORLD_SIZE`, `MASTER_ADDR`, ...) started this process as (None:
    not launched so, or alone)."""
    try:
        world = int(os.environ.get("WORLD_SIZE", "1"))
        return Rank(int(os.environ["RANK"]), world) if world > 1 else None
    except (KeyError, ValueError):
        return None


def join_group(rank: Rank, port: int | None, device: torch.device) -> None:
    """Join the run's process group (gloo on a CPU, NCCL on GPUs) on 127.0.0.1:`port`, or where the launcher's
    environment says (`port` None: torchrun's `MASTER_ADDR`/`MASTER_PORT`), with this rank's share of the cores
    (its local share under a launcher: `LOCAL_WORLD_SIZE` processes on this machine)."""
    local = int(os.environ.get("LOCAL_RANK", rank.rank)) if port is None else rank.rank
    on_machine = int(os.environ.get("LOCAL_WORLD_SIZE", rank.world)) if port is None else rank.world
    if device.type == "cuda":
        torch.cuda.set_device(local % torch.cuda.device_count())
    else:
        torch.set_num_threads(max(1, len(os.sched_getaffinity(0)) // on_machine))
    dist.init_process_group("nccl" if device.type == "cuda" else "gloo",
                            init_method="env://" if port is None else f"tcp://127.0.0.1:{port}",
                            rank=rank.rank, world_size=rank.world,
                            timeout=datetime.timedelta(seconds=COLLECTIVE_TIMEOUT_S))


def announce(rank: Rank, error: str | None) -> None:
    """Rank 0 tells the others whether the run could begin (`error`: why not), or a rank hears it.

    Raises:
        ConfigError: on the other ranks, rank 0's error.
    """
    message = [error]
    dist.broadcast_object_list(message, src=0)
    if not rank.main and message[0] is not None:
        raise ConfigError(f"rank 0 could not begin the run: {message[0]}")


def leave_group(completed: bool) -> None:
    """Leave the run's process group (if this process joined one); after a run that `completed`, every rank first
    meets the others at a barrier.

    The barrier's wait hands the GIL to gloo's worker threads, which free the last collective's tensors: a worker
    that still needs the GIL once the interpreter has begun to exit aborts the process (pytorch/pytorch#179291).
    """
    if not dist.is_initialized():
        return
    if completed:
        dist.barrier()
    dist.destroy_process_group()


def _worker(rank: int, world: int, port: int, run: Callable[[Rank, int], object]) -> None:
    """A spawned rank: train beside rank 0; Ctrl-C (sent to every process) is rank 0's to report."""
    completed = False
    try:
        run(Rank(rank, world), port)
        completed = True
    except KeyboardInterrupt:
        pass
    finally:
        leave_group(completed)


def run_ranks(world: int, main: Callable[[Rank, int], T], worker: Callable[[Rank, int], object]) -> T:
    """`main(rank, port)` as rank 0 in this process (its result is returned) and `worker(rank, port)` (picklable)
    as ranks 1 to `world` - 1 in spawned processes.

    A spawned rank that fails makes rank 0 fail at its next collective; whatever ends rank 0 early (an error,
    Ctrl-C) ends the spawned ranks at once, so none is left behind.
    """
    import multiprocessing

    port = _free_port()
    context = multiprocessing.get_context("spawn")  # torch's thread pools do not survive fork
    workers = [context.Process(target=_worker, args=(r, world, port, worker), daemon=True) for r in range(1, world)]
    for process in workers:
        process.start()
    completed = False
    try:
        result = main(Rank(0, world), port)
        completed = True
    except BaseException:
        for process in workers:
            process.terminate()
        raise
    finally:
        leave_group(completed)
        for process in workers:
            process.join()
    failed = [f"rank {r}" for r, process in enumerate(workers, start=1) if process.exitcode]
    if failed:
        raise RuntimeError(f"{', '.join(failed)} of the run's processes failed")
    return result
