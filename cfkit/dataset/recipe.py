"""Split recipes: YAML files in `datasets/` that say how recordings become a dataset.

Keys (all optional except `name`); command-line options override them:

```yaml
name: sim-mini               # dataset name
description: one line        # what the recipe is for (kept in manifest.json)
test_fraction: 0.5           # share of sequences that go to the test set Q
labeled: 1000                # frames with position labels in T_l (drawn from the training sequences)
size: 160                    # resize frames to size x size (null: keep the recorded size)
seed: 0                      # seed of the partition
max_mocap_gap_s: 0.05        # a frame needs motion-capture samples of both drones within this of it
led_guard_s: 0.15            # frames this close to an LED switch get LED label -1 (unknown)
visible_range_m: [0.1, 3.0]  # distances at which the target counts as visible
train_sequences: [flight]    # sequence ids (a recording's sequence_id, else its file name) kept out of Q
generate: {...}              # for simulated data sets: the `cfkit sim generate` options that make them
```
"""

from __future__ import annotations

import difflib
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import yaml

from cfkit.errors import ConfigError, InputError


@dataclass(frozen=True)
class SplitConfig:
    """How to turn recordings into a dataset directory (see the module docstring for the keys)."""

    name: str = "dataset"
    description: str = ""
    test_fraction: float = 0.5
    labeled: int = 1000
    size: int | None = None
    seed: int = 0
    max_mocap_gap_s: float = 0.05
    led_guard_s: float = 0.15
    visible_range_m: tuple[float, float] = (0.1, 3.0)
    train_sequences: tuple[str, ...] = ()
    generate: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "visible_range_m", tuple(float(v) for v in self.visible_range_m))
        if isinstance(self.train_sequences, str):
            raise ConfigError(f"train_sequences is a list of sequence ids, got {self.train_sequences!r}")
        object.__setattr__(self, "train_sequences", tuple(str(v) for v in self.train_sequences))
        if not 0.0 < self.test_fraction < 1.0:
            raise ConfigError(f"test_fraction must be between 0 and 1 (exclusive), got {self.test_fraction}")
        if self.labeled < 1:
            raise ConfigError(f"labeled must be at least 1, got {self.labeled}")
        if self.size is not None and (self.size < 16 or self.size % 8):
            raise ConfigError(f"size must be a multiple of 8 of at least 16 px, got {self.size}")
        if self.max_mocap_gap_s <= 0 or self.led_guard_s < 0:
            raise ConfigError("max_mocap_gap_s must be positive and led_guard_s not negative")
        lo, hi = self.visible_range_m
        if not 0 <= lo < hi:
            raise ConfigError(f"bad visible_range_m {self.visible_range_m}")

    def override(self, **values) -> SplitConfig:
        """A copy with the non-None `values` replaced (command-line options over the recipe)."""
        return replace(self, **{k: v for k, v in values.items() if v is not None})

    def to_dict(self) -> dict:
        data = asdict(self)
        data["visible_range_m"] = list(self.visible_range_m)
        data["train_sequences"] = list(self.train_sequences)
        return data


def load_recipe(path: str | Path) -> SplitConfig:
    """Read a recipe.

    Raises:
        InputError: missing or unreadable file, an unknown key (with the closest valid names), bad values.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise InputError(path, f"cannot read recipe ({exc.strerror or exc})") from exc
    except yaml.YAMLError as exc:
        raise InputError(path, f"not valid YAML ({exc.__class__.__name__})") from exc
    if not isinstance(data, dict):
        raise InputError(path, "a recipe is a mapping of keys to values")
    known = [f.name for f in fields(SplitConfig)]
    for key in data:
        if key not in known:
            close = difflib.get_close_matches(str(key), known, n=2)
            hint = f"; did you mean {' or '.join(close)}?" if close else f"; valid keys: {', '.join(known)}"
            raise InputError(path, f"unknown recipe key {key!r}{hint}")
    try:
        return SplitConfig(**data)
    except (ConfigError, TypeError, ValueError) as exc:
        raise InputError(path, str(exc)) from exc
