"""Experiment tracking: a run's figures in TensorBoard event files (`RUN/tb/`, always) and in an MLflow tracking
store (where the `mlflow` extra is installed and a store is given).

`RunTracker` is the one interface training and evaluation call; each call goes to both sinks:

- `start(params)`: the run's `config.json`, flattened (`train.augment.max_shift`): MLflow params, a TensorBoard
  text.
- `epoch(epoch, scalars, images)`: per epoch (from 1) the losses, learning rate and speed (`train/loss_task`, ...)
  and figures (uint8 images `[H, W]`).
- `evaluation(split, figures, step)`: `eval.json`'s numbers under `eval/<split>/` (`eval/Q/p30`, subsets as
  `eval/Q/led_on/p30`), at the last epoch trained.
- `artifacts(run_dir, names)`: the model: files of the run directory as MLflow artifacts under `model/`, a run
  directory that `cfkit.learn.run.load_trained` reads back. TensorBoard keeps no files.
- leaving it (a context manager): the MLflow run ends FINISHED, KILLED after Ctrl-C, FAILED after an error.

Where MLflow logs (`mlflow_store`): a tracking URI with a scheme (`sqlite:///...`, `http://...`), or a
directory, which becomes a SQLite store in it (`DIR/mlflow.db`, artifacts under `DIR/artifacts/`): MLflow 3
refuses its plain-directory store unless `MLFLOW_ALLOW_FILE_STORE` is set, and SQLite needs no server.
`resolve_mlflow` is what `cfkit train --mlflow` logs to. MLflow's usage telemetry is switched off before it is
imported: cfkit makes no network connection of its own accord.

The run directory's `tracking.json` records the MLflow run, so that `cfkit eval` logs its figures into it and
`--resume` continues it. A store that fails when a training starts is an error before anything trains
(`TrackingError`); one that fails later is logged once and dropped, and the training goes on.

Sweeps: `cfkit sweep` trains each trial with `train(config, tracking=TrackingConfig(mlflow=store,
experiment=sweep_name, tags={"row": ..., "seed": ...}))`, so its runs group in one MLflow experiment, each with its
own `RUN/tb/`.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType, TracebackType
from urllib.parse import urlparse

import numpy as np

from cfkit.errors import CfkitError, Interrupted
from cfkit.learn.run import TENSORBOARD_DIR, read_tracking, write_tracking

log = logging.getLogger(__name__)
OFF = "off"  # `--mlflow off`: no MLflow even where it is installed
DEFAULT_STORE = "mlruns"  # the default store directory, relative to the working directory, as MLflow's own was
DEFAULT_EXPERIMENT = "cfkit"
STORE_DB = "mlflow.db"  # in a store directory
STORE_ARTIFACTS = "artifacts"
MODEL_ARTIFACTS = "model"  # the artifact folder of a run's model files
INSTALL_HINT = "pip install 'cfkit[mlflow]'"


class MlflowMissing(CfkitError):
    """An MLflow store is asked for and mlflow is not installed."""

    exit_code = 2

    def __init__(self) -> None:
        super().__init__(f"MLflow tracking needs the mlflow extra: {INSTALL_HINT}")


class TrackingError(CfkitError):
    """The MLflow store cannot be opened or refuses the run."""

    exit_code = 2

    def __init__(self, store: str, reason: str):
        self.store = store
        self.reason = reason
        super().__init__(f"MLflow store {store}: {reason}")


@dataclass(frozen=True)
class TrackingConfig:
    """Where a run is logged besides its directory (TensorBoard, in `RUN/tb/`, always).

    Attributes:
        mlflow: MLflow tracking URI or store directory (`mlflow_store`); None: no MLflow.
        experiment: the MLflow experiment the run goes into (created if missing).
        tags: the MLflow run's tags (a sweep's name and point).
    """

    mlflow: str | None = None
    experiment: str = DEFAULT_EXPERIMENT
    tags: dict[str, str] = field(default_factory=dict)


def mlflow_installed() -> bool:
    """Whether mlflow can be imported (without importing it: that takes seconds)."""
    return importlib.util.find_spec("mlflow") is not None


def import_mlflow() -> ModuleType:
    """The `mlflow` module, its telemetry off, or a one-line error telling how to install it."""
    # MLflow 3 sends usage records and fetches their settings over the network unless told not to.
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    try:
        import mlflow
    except ImportError as exc:
        raise MlflowMissing() from exc
    return mlflow


def resolve_mlflow(given: str | None) -> str | None:
    """The MLflow store `cfkit train` logs to: `given` (`off`: none), else `$MLFLOW_TRACKING_URI` or `mlruns/`
    where mlflow is installed, and none where it is not.

    Raises:
        MlflowMissing: a store is given and mlflow is not installed.
    """
    if given == OFF:
        return None
    if given is not None:
        if not mlflow_installed():
            raise MlflowMissing()
        return given
    if not mlflow_installed():
        return None
    return os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_STORE


def mlflow_store(destination: str) -> tuple[str, str | None]:
    """The tracking URI of a store, and the artifact location for an experiment it creates (None: MLflow's).

    A URI with a scheme is used as it is; a directory (made if missing) holds a SQLite store, `DIR/mlflow.db`,
    and its artifacts, `DIR/artifacts/`.
    """
    if len(urlparse(destination).scheme) > 1:  # one letter: a Windows drive
        return destination, None
    root = Path(destination).expanduser().resolve()
    root.mkdir(parents=True, exist_ok=True)
    return f"sqlite:///{root / STORE_DB}", (root / STORE_ARTIFACTS).as_uri()


def flatten(values: dict, separator: str = ".", prefix: str = "") -> dict[str, object]:
    """Nested dicts as one level: `{"train": {"lr": 0.01}}` -> `{"train.lr": 0.01}`."""
    flat: dict[str, object] = {}
    for key, value in values.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, separator, f"{name}{separator}"))
        else:
            flat[name] = value
    return flat


def numbers(values: dict[str, object]) -> dict[str, float]:
    """The entries that are numbers (not flags, texts or None), as floats; NaN stays NaN."""
    return {k: float(v) for k, v in values.items() if isinstance(v, int | float) and not isinstance(v, bool)}


class _TensorBoard:
    """Event files in `RUN/tb/` through `torch.utils.tensorboard`."""

    name = "TensorBoard"

    def __init__(self, run_dir: Path, purge_step: int | None):
        from torch.utils.tensorboard import SummaryWriter

        # purge_step: on --resume, hide what an interrupted epoch had logged past the checkpoint.
        self.writer = SummaryWriter(str(Path(run_dir) / TENSORBOARD_DIR), purge_step=purge_step)

    def params(self, params: dict[str, object]) -> None:
        rows = "\n".join(f"| {k} | {v} |" for k, v in params.items())
        self.writer.add_text("config", f"| key | value |\n|---|---|\n{rows}", 0)

    def scalars(self, values: dict[str, float], step: int) -> None:
        for key, value in values.items():
            self.writer.add_scalar(key, value, step)

    def image(self, key: str, image: np.ndarray, step: int) -> None:
        self.writer.add_image(key, image, step, dataformats="HW")

    def artifacts(self, run_dir: Path, names: tuple[str, ...]) -> None:
        return None

    def close(self, status: str) -> None:
        self.writer.close()


class _Mlflow:
    """One MLflow run, through `MlflowClient` (no global active run, so that runs of one process stay apart)."""

    name = "MLflow"

    def __init__(self, client, store: str, run_id: str, end_status: bool):
        self.client, self.store, self.run_id, self.end_status = client, store, run_id, end_status

    @classmethod
    def open(cls, destination: str, config: TrackingConfig, run_name: str, recorded: object,
             end_status: bool) -> _Mlflow:
        """Continue the `recorded` run (`tracking.json`'s entry) if it is in this store, else begin a new run in
        `config.experiment`.

        Raises:
            MlflowMissing: mlflow is not installed.
            TrackingError: the store cannot be opened or refuses the run.
        """
        import_mlflow()
        from mlflow.exceptions import MlflowException
        from mlflow.tracking import MlflowClient

        try:
            store, artifact_location = mlflow_store(destination)
            client = MlflowClient(store)
            if isinstance(recorded, dict) and recorded.get("tracking_uri") == store and recorded.get("run_id"):
                run_id = str(recorded["run_id"])
                try:
                    client.get_run(run_id)
                except MlflowException:
                    log.warning("MLflow run %s is no longer in %s: a new run begins", run_id, store)
                else:
                    if end_status:
                        client.update_run(run_id, status="RUNNING")
                    return cls(client, store, run_id, end_status)
            run = client.create_run(_experiment_id(client, config.experiment, artifact_location),
                                    run_name=run_name, tags=dict(config.tags))
        except store_errors() as exc:
            raise TrackingError(destination, store_problem(exc)) from exc
        return cls(client, store, run.info.run_id, end_status)

    def params(self, params: dict[str, object]) -> None:
        from mlflow.entities import Param

        items = [Param(k, str(v)) for k, v in params.items()]
        for start in range(0, len(items), 100):  # MLflow takes at most 100 params a batch
            self.client.log_batch(self.run_id, params=items[start:start + 100])

    def scalars(self, values: dict[str, float], step: int) -> None:
        from mlflow.entities import Metric

        now_ms = int(time.time() * 1000)
        self.client.log_batch(self.run_id, metrics=[Metric(k, v, now_ms, step) for k, v in values.items()])

    def image(self, key: str, image: np.ndarray, step: int) -> None:
        self.client.log_image(self.run_id, image, key=key, step=step)

    def artifacts(self, run_dir: Path, names: tuple[str, ...]) -> None:
        for name in names:
            self.client.log_artifact(self.run_id, str(Path(run_dir) / name), artifact_path=MODEL_ARTIFACTS)

    def close(self, status: str) -> None:
        if self.end_status:
            self.client.set_terminated(self.run_id, status)


def prepare_experiment(destination: str, experiment: str) -> None:
    """Open the store and make `experiment` in it once, before several processes log to it at the same time: the
    first use of a SQLite store creates its tables, which two processes at once fail (alembic's migration).

    Raises:
        MlflowMissing: mlflow is not installed.
        TrackingError: the store cannot be opened.
    """
    import_mlflow()
    from mlflow.tracking import MlflowClient

    try:
        store, artifact_location = mlflow_store(destination)
        _experiment_id(MlflowClient(store), experiment, artifact_location)
    except store_errors() as exc:
        raise TrackingError(destination, store_problem(exc)) from exc


def store_errors() -> tuple[type[BaseException], ...]:
    """What a failing MLflow store raises: MLflow's own errors, OS errors and, from a SQL store, SQLAlchemy's
    (a damaged database file, or one an interrupted process left half-migrated)."""
    from mlflow.exceptions import MlflowException

    try:
        from sqlalchemy.exc import SQLAlchemyError
    except ImportError:
        return (MlflowException, OSError)
    return (MlflowException, OSError, SQLAlchemyError)


def store_problem(exc: BaseException) -> str:
    """One line saying what an error of `store_errors` means for the user."""
    from mlflow.exceptions import MlflowException

    if isinstance(exc, MlflowException):
        return exc.message
    if isinstance(exc, OSError):
        return exc.strerror or str(exc)
    cause = str(getattr(exc, "orig", None) or exc).splitlines()[0]
    return (f"its database cannot be used ({cause}): damaged, or left half-migrated by a process that was stopped "
            "while creating it; train with --mlflow off or give another store")


def _experiment_id(client, name: str, artifact_location: str | None) -> str:
    """The id of experiment `name` in the client's store, which creates it if missing."""
    from mlflow.exceptions import MlflowException

    experiment = client.get_experiment_by_name(name)
    if experiment is not None:
        return experiment.experiment_id
    try:
        return client.create_experiment(name, artifact_location=artifact_location)
    except MlflowException:
        experiment = client.get_experiment_by_name(name)  # another training created it in the meantime
        if experiment is None:
            raise
        return experiment.experiment_id


class RunTracker:
    """A run's tracking sinks (TensorBoard always, MLflow where configured) behind one interface.

    Use it as a context manager: entering opens the sinks (and records the MLflow run in `tracking.json`),
    leaving closes them with the run's end status.

    Args:
        run_dir: the run directory.
        config: where to log besides TensorBoard (None: TensorBoard alone).
        resume_at: on `--resume`, the epoch the training continues at (from 0): TensorBoard hides later events
            of the interrupted attempt, and the run recorded in `tracking.json` is continued if it is in this
            store.
        evaluation: log an evaluation into the run `tracking.json` records, leaving its status as it is; a
            store that fails then is a warning, not an error (the figures are in `eval.json` already).
    """

    def __init__(self, run_dir: Path, config: TrackingConfig | None = None, *, resume_at: int | None = None,
                 evaluation: bool = False):
        self.run_dir, self.config = Path(run_dir), config or TrackingConfig()
        self.resume_at, self.evaluation_only = resume_at, evaluation
        self.continued = False  # whether this continues an MLflow run that has its params already
        self._sinks: list[_TensorBoard | _Mlflow] = []

    def __enter__(self) -> RunTracker:
        purge = self.resume_at + 1 if self.resume_at else None
        self._sinks.append(_TensorBoard(self.run_dir, purge))
        destination = self.config.mlflow
        if destination is None:
            return self
        continuing = self.resume_at is not None or self.evaluation_only
        recorded = read_tracking(self.run_dir).get("mlflow") if continuing else None
        try:
            sink = _Mlflow.open(destination, self.config, self.run_dir.name, recorded, not self.evaluation_only)
        except (MlflowMissing, TrackingError) as exc:
            if not self.evaluation_only:
                self._close("FAILED")
                raise
            log.warning("%s: the evaluation is not logged to its MLflow run (%s)", self.run_dir, exc)
            return self
        self.continued = isinstance(recorded, dict) and recorded.get("run_id") == sink.run_id
        self._sinks.append(sink)
        if not self.evaluation_only:
            write_tracking(self.run_dir, {"mlflow": {"tracking_uri": sink.store, "run_id": sink.run_id,
                                                     "experiment": self.config.experiment}})
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        if kind is None:
            status = "FINISHED"
        elif issubclass(kind, KeyboardInterrupt | Interrupted):
            status = "KILLED"
        else:
            status = "FAILED"
        self._close(status)

    def start(self, params: dict) -> None:
        """Log the run's configuration (nested dicts flattened); nothing when it continues a logged run."""
        if not self.continued:
            self._each("params", flatten(params))

    def epoch(self, epoch: int, scalars: dict[str, float], images: dict[str, np.ndarray]) -> None:
        """Log one epoch's numbers and figures (uint8 `[H, W]`), at step `epoch` (from 1)."""
        self._each("scalars", numbers(scalars), epoch)
        for key, image in images.items():
            self._each("image", key, image, epoch)

    def evaluation(self, split: str, figures: dict, step: int) -> None:
        """Log the numbers of an `eval.json` under `eval/<split>/` (its subsets as `eval/<split>/led_on/...`), at
        step `step` (the epochs trained)."""
        subsets = figures.get("subsets")
        if isinstance(subsets, dict):
            figures = {**{k: v for k, v in figures.items() if k != "subsets"}, **subsets}
        self._each("scalars", numbers(flatten(figures, "/", f"eval/{split}/")), step)

    def artifacts(self, run_dir: Path, names: tuple[str, ...]) -> None:
        """Keep files of the run directory with the run (MLflow: under `model/`)."""
        self._each("artifacts", Path(run_dir), names)

    def _each(self, method: str, *args) -> None:
        """Call `method` on every sink; a sink that fails is logged once and dropped."""
        for sink in list(self._sinks):
            try:
                getattr(sink, method)(*args)
            except self._failures(sink) as exc:
                log.warning("%s: stopped logging to %s after an error: %s", self.run_dir, sink.name, exc)
                self._sinks.remove(sink)

    @staticmethod
    def _failures(sink: _TensorBoard | _Mlflow) -> tuple[type[BaseException], ...]:
        if isinstance(sink, _Mlflow):
            return store_errors()
        return (OSError,)

    def _close(self, status: str) -> None:
        for sink in self._sinks:
            try:
                sink.close(status)
            except self._failures(sink) as exc:
                log.warning("%s: could not close %s: %s", self.run_dir, sink.name, exc)
        self._sinks = []


def log_evaluation(run_dir: Path, split: str, figures: dict, step: int) -> None:
    """Log a split's eval figures into the run's TensorBoard files and its recorded MLflow run, if any (a
    warning where mlflow is missing or the store fails: the figures are in `eval.json` whatever happens)."""
    recorded = read_tracking(run_dir).get("mlflow")
    store = recorded.get("tracking_uri") if isinstance(recorded, dict) else None
    if store is not None and not mlflow_installed():
        log.warning("%s: the evaluation is not logged to its MLflow run (%s): %s", run_dir, store, INSTALL_HINT)
        store = None
    with RunTracker(run_dir, TrackingConfig(mlflow=store), evaluation=True) as tracker:
        tracker.evaluation(split, figures, step)
