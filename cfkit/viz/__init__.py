"""Rerun visualization: replay recordings, datasets and runs, and watch recording live.

- `replay.py`: one recording (camera, true and predicted target point, poses, LED, setpoints) to Rerun.
- `dataset.py`: a dataset directory (frames with labels, split statistics).
- `run.py`: a training run against its dataset (best and worst test frames, errors, metrics per epoch).
- `live.py`: `LiveViewer`, which the record and fly-track loops feed without ever blocking, and
  `ViewerTarget`, where their `--rerun` sends it.
- `entities.py`, `blueprint.py`: the entity layout and screen layout all of them share.
- `output.py`, `server.py`: where the data goes (a `.rrd` file, or Rerun's web viewer on 127.0.0.1).

rerun-sdk is imported only when one of these runs (`import_rerun`), so `cfkit --help` stays instant and
cfkit works without it.
"""

from __future__ import annotations

from types import ModuleType

from cfkit.errors import CfkitError

APPLICATION_ID = "cfkit"  # no dots: Rerun rewrites application ids that contain them


class RerunMissing(CfkitError):
    """rerun-sdk is not installed."""

    exit_code = 2

    def __init__(self) -> None:
        super().__init__("visualization needs rerun-sdk 0.41: pip install 'cfkit[viz]'")


def import_rerun() -> ModuleType:
    """The `rerun` module, or a one-line error telling how to install it."""
    try:
        import rerun
    except ImportError as exc:
        raise RerunMissing() from exc
    return rerun
