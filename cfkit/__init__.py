"""cfkit: LED-state pretext learning of drone-to-drone visual localization for Crazyflie nano-drones.

The Python API, for notebooks and scripts: the functions the command line calls, by the command that calls them.

    generate(GenerateConfig(out=..., sequences=...))   cfkit sim generate: simulated recordings (MCAP)
    open_recording(path) -> Recording                   cfkit info / replay: metadata, topics, frames, messages
    build_dataset(inputs, SplitConfig(...), out)        cfkit split: label and partition recordings into a dataset
    load_recipe(path) -> SplitConfig                    cfkit split --recipe: a recipe file (datasets/*.yaml)
    open_dataset(path) -> DatasetDir                    cfkit info DIR: a dataset's images, labels and splits
    render_synthetic(SyntheticConfig(count=...))        cfkit sim synthetic: the synthetic set T_s's frames
    render_multi(MultiConfig(count=..., targets=...))   cfkit sim multi: multi-drone frames of the rooms
    write_frames(out, images, labels, split, ...)       ... written as a dataset directory
    read_targets(dataset) -> dict                       every drone's point of a multi-drone set (targets.npz)
    train(TrainConfig(dataset=..., out=...)) -> Path    cfkit train: one run directory
    TrackingConfig(mlflow=...)                          train(..., tracking=): also log the run to MLflow
    evaluate(run, dataset, split="Q") -> dict           cfkit eval: the paper's metrics, written into the run
    load_trained(run) -> TrainedModel                   a run's model
    FloatPredictor(trained, frame_size)(frames)         predictions on uint8 frames (B, H, W): u, v, confidence
    export_run(ExportConfig(run_dir=..., out_dir=...))  cfkit export: the int8 model for the GAP8

Each is documented where it lives (`help(cfkit.train)`); errors a user can fix are `cfkit.errors.CfkitError`.
The README's "Python API" section has an example that runs as a test.

`import cfkit` stays cheap: the names above are imported on first use (PEP 562), and heavy dependencies (torch,
OpenCV, cflib, rerun) by the subpackages that need them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

# name -> the module that defines it
_API = {
    "generate": "cfkit.record.generate", "GenerateConfig": "cfkit.record.generate",
    "open_recording": "cfkit.io.recording_reader",
    "build_dataset": "cfkit.dataset.build",
    "SplitConfig": "cfkit.dataset.recipe", "load_recipe": "cfkit.dataset.recipe",
    "open_dataset": "cfkit.dataset.format", "read_targets": "cfkit.dataset.format",
    "write_frames": "cfkit.dataset.build",
    "render_synthetic": "cfkit.sim.synthetic", "SyntheticConfig": "cfkit.sim.synthetic",
    "render_multi": "cfkit.sim.synthetic", "MultiConfig": "cfkit.sim.synthetic",
    "train": "cfkit.learn.train", "TrainConfig": "cfkit.learn.config", "TrackingConfig": "cfkit.learn.tracking",
    "evaluate": "cfkit.learn.evaluate",
    "load_trained": "cfkit.learn.run", "FloatPredictor": "cfkit.learn.predict",
    "export_run": "cfkit.deploy.export", "ExportConfig": "cfkit.deploy.export",
}
__all__ = ["__version__", *_API]

if TYPE_CHECKING:  # for type checkers and editors; at run time `__getattr__` imports them
    from cfkit.dataset.build import build_dataset as build_dataset
    from cfkit.dataset.build import write_frames as write_frames
    from cfkit.dataset.format import open_dataset as open_dataset
    from cfkit.dataset.format import read_targets as read_targets
    from cfkit.dataset.recipe import SplitConfig as SplitConfig
    from cfkit.dataset.recipe import load_recipe as load_recipe
    from cfkit.deploy.export import ExportConfig as ExportConfig
    from cfkit.deploy.export import export_run as export_run
    from cfkit.io.recording_reader import open_recording as open_recording
    from cfkit.learn.config import TrainConfig as TrainConfig
    from cfkit.learn.evaluate import evaluate as evaluate
    from cfkit.learn.predict import FloatPredictor as FloatPredictor
    from cfkit.learn.run import load_trained as load_trained
    from cfkit.learn.tracking import TrackingConfig as TrackingConfig
    from cfkit.learn.train import train as train
    from cfkit.record.generate import GenerateConfig as GenerateConfig
    from cfkit.record.generate import generate as generate
    from cfkit.sim.synthetic import MultiConfig as MultiConfig
    from cfkit.sim.synthetic import SyntheticConfig as SyntheticConfig
    from cfkit.sim.synthetic import render_multi as render_multi
    from cfkit.sim.synthetic import render_synthetic as render_synthetic


def __getattr__(name: str) -> Any:
    """Import an API name from its module on first use (and keep it)."""
    module = _API.get(name)
    if module is None:
        raise AttributeError(f"module 'cfkit' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_API})
