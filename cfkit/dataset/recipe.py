"""Split recipes: YAML files in `datasets/` that say how recordings become a dataset.

Keys (all optional except `name`); command-line options override them:

```yaml
name: sim-mini               # dataset name
description: one line        # what the recipe is for (kept in manifest.json)
test_fraction: 0.5           # share of sequences that go to the test set Q
test_environment: office     # or: every sequence of this room (a recording's environment) is Q, none trains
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
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

from cfkit.errors import ConfigError, InputError
from cfkit.files import read_yaml

MAX_SIZE = 4096  # px: frames resized larger than any camera cfkit reads are a typo


def _is_number(value: object) -> bool:
    """A finite int or float that converts to a float exactly enough; not a bool (YAML's `yes`)."""
    if isinstance(value, bool):
        return False
    if isinstance(value, int):
        return abs(value) < 2**53
    return isinstance(value, float) and math.isfinite(value)


def _is_whole(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


# Each scalar key's check, and how a message names what it takes (`visible_range_m`, `train_sequences`: below).
_KINDS = (("name", lambda v: isinstance(v, str), "a name"),
          ("description", lambda v: isinstance(v, str), "a line of text"),
          ("test_fraction", _is_number, "a number"), ("labeled", _is_whole, "a whole number"),
          ("size", lambda v: v is None or _is_whole(v), "a whole number of px or null"),
          ("test_environment", lambda v: v is None or (isinstance(v, str) and v != ""), "a room's name or null"),
          ("seed", _is_whole, "a whole number"), ("max_mocap_gap_s", _is_number, "a number of s"),
          ("led_guard_s", _is_number, "a number of s"),
          ("generate", lambda v: isinstance(v, dict), "a mapping of cfkit sim generate options"))


@dataclass(frozen=True)
class SplitConfig:
    """How to turn recordings into a dataset directory (see the module docstring for the keys)."""

    name: str = "dataset"
    description: str = ""
    test_fraction: float = 0.5  # unused when test_environment is set: Q is then that whole room
    test_environment: str | None = None  # held-out room: its sequences are Q, the other rooms' T_l and T_u
    labeled: int = 1000
    size: int | None = None
    seed: int = 0
    max_mocap_gap_s: float = 0.05
    led_guard_s: float = 0.15
    visible_range_m: tuple[float, float] = (0.1, 3.0)
    train_sequences: tuple[str, ...] = ()
    generate: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name, valid, what in _KINDS:
            value = getattr(self, name)
            if not valid(value):
                raise ConfigError(f"{name} must be {what}, got {value!r:.60}")
        pair = self.visible_range_m
        if not (isinstance(pair, list | tuple) and len(pair) == 2 and all(_is_number(v) for v in pair)):
            raise ConfigError(f"visible_range_m must be two distances [min, max] in m, got {pair!r:.60}")
        object.__setattr__(self, "visible_range_m", tuple(float(v) for v in pair))
        ids = self.train_sequences
        if not isinstance(ids, list | tuple) or not all(isinstance(v, str | int) for v in ids):
            raise ConfigError(f"train_sequences is a list of sequence ids, got {ids!r:.60}")
        object.__setattr__(self, "train_sequences", tuple(str(v) for v in ids))
        if not 0.0 < self.test_fraction < 1.0:
            raise ConfigError(f"test_fraction must be between 0 and 1 (exclusive), got {self.test_fraction}")
        if self.labeled < 1:
            raise ConfigError(f"labeled must be at least 1, got {self.labeled}")
        if self.size is not None and (not 16 <= self.size <= MAX_SIZE or self.size % 8):
            raise ConfigError(f"size must be a multiple of 8 from 16 to {MAX_SIZE} px, got {self.size}")
        if self.seed < 0:
            raise ConfigError(f"seed must not be negative, got {self.seed}")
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
    data = read_yaml(path, "recipe")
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
    except ConfigError as exc:
        raise InputError(path, str(exc)) from exc
