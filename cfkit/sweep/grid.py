"""The grid file of `cfkit sweep`: what to train, on what, with which seeds.

```yaml
dataset: ../data/sim-mini          # a dataset directory, or
recipe: ../datasets/sim-mini.yaml  # a recipe: generated and split into OUT/dataset first
seeds: 10                          # training seeds 0-9 (or a list: [0, 3, 7])
held_out: [null, office]           # optional, with a recipe: every row on the ordinary split (null) and with
                                   # each room held out (its sequences Q, the other rooms T_l/T_u; OUT/dataset-<room>)
train: {epochs: 40, subset_seed: 0}  # options of every row (any `cfkit train` option, by its TrainConfig name)
synthetic: {count: 800}            # optional: EDNN's T_s (`cfkit sim synthetic` options), built into OUT/synthetic
rows:                              # rows by hand: a name, a strategy, its options (and its own seeds)
  - {name: BAS-30, strategy: bas, labeled_fraction: 0.3}
  - {name: LED-P-30, strategy: ledp, labeled_fraction: 0.3, lambda: 0.001, base: BAS-30}
  - {name: EDNN, strategy: ednn, seeds: 5}
grid:                              # and/or the product of these lists, one row each (named from its values)
  strategy: [bas, ledp]
  lambda: [0.01, 0.001]
  labeled_fraction: [0.1, 0.3]
```

Relative paths are relative to the grid file's folder (the dataset, the recipe, and the options `synthetic` and
`encoder_weights`). A row's `seeds` replaces the grid's for that row. An `ednn` row without a `synthetic` option
pre-trains on the grid's `synthetic:` set, rendered once at the dataset's image size. Without `held_out` every
trial trains on the one dataset (as `held_out: [null]`); with it the rows multiply by its entries, a trial of a
held-out room named `<row>-<room>-s<seed>`. `lambda` is `lam`. A grid row of `ledp` is paired with the `bas`
row of the same other options (the paper's BAS: LED-P's batches with lambda 0); `lambda` applies to
`ledp` rows only (the others train with 0). Every trial of one seed sees the same labelled subset
(`subset_seed`, default 0) and initialisation across rows, so a row and its base differ only in the pretext.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import re
from dataclasses import dataclass, field
from pathlib import Path

from cfkit.errors import ConfigError, InputError
from cfkit.files import read_yaml
from cfkit.learn.config import STRATEGIES, TrainConfig

KEYS = ("dataset", "recipe", "seeds", "held_out", "train", "synthetic", "rows", "grid")
PATH_OPTIONS = ("synthetic", "encoder_weights")  # train options naming files: relative to the grid's folder
SYNTHETIC_OPTIONS = ("count", "seed", "distance_range_m")  # what a grid's `synthetic:` may set
SYNTHETIC_DIR = "synthetic"  # OUT/synthetic: the grid's T_s
# TrainConfig fields a grid may set; `dataset`, `out` and `seed` are the sweep's own.
OPTIONS = tuple(f.name for f in dataclasses.fields(TrainConfig) if f.name not in ("dataset", "out", "seed", "augment"))
ALIASES = {"lambda": "lam"}
LABELS = {"ledp": "LED-P", "bas": "BAS", "bas-tl": "BAS-TL", "bas-tl-steps": "BAS-TL-STEPS", "ub": "UB",
          "dummy": "DUMMY", "aep": "AE-P", "ednn": "EDNN", "frontnet": "Frontnet", "clip": "CLIP"}


@dataclass(frozen=True)
class SweepRow:
    """One row of the table: a name, the `TrainConfig` options of its runs and the row it is compared with."""

    name: str
    options: dict = field(default_factory=dict)
    base: str | None = None
    seeds: tuple[int, ...] | None = None  # its own seeds (None: the sweep's)

    @property
    def strategy(self) -> str:
        return self.options.get("strategy", "ledp")


@dataclass(frozen=True)
class Trial:
    """One run of a sweep: a row trained with one seed, on the ordinary split or with a room held out."""

    row: SweepRow
    seed: int
    held_out: str | None = None  # the room whose sequences are Q (None: the ordinary split)

    @property
    def id(self) -> str:
        """Its folder under `OUT/trials/`: the row's name in lower case, dashes for the rest, the held-out room,
        and the seed."""
        room = f"-{slug(self.held_out)}" if self.held_out is not None else ""
        return f"{slug(self.row.name)}{room}-s{self.seed}"


def slug(name: str) -> str:
    """`LED-P-30 lambda 0.001` -> `led-p-30-lambda-0.001`."""
    return re.sub(r"[^a-z0-9.]+", "-", name.lower()).strip("-")


@dataclass(frozen=True)
class Sweep:
    """A parsed grid file (`load_sweep`)."""

    rows: tuple[SweepRow, ...]
    seeds: tuple[int, ...]
    dataset: Path | None = None
    recipe: Path | None = None
    held_out: tuple[str | None, ...] = (None,)  # the rooms held out, None the ordinary split (in-room)
    synthetic: dict | None = None  # EDNN's T_s to render (`SYNTHETIC_OPTIONS`), for its rows without one

    def __post_init__(self) -> None:
        if (self.dataset is None) == (self.recipe is None):
            raise ConfigError("a sweep needs a dataset or a recipe (one of the two)")
        if not self.held_out or len(set(self.held_out)) != len(self.held_out):
            raise ConfigError("held_out must list each room (or null, the ordinary split) once")
        if self.dataset is not None and self.held_out != (None,):
            raise ConfigError("held_out needs a recipe, from whose recordings each room is held out: a dataset "
                              "directory is split already")
        if not self.rows:
            raise ConfigError("a sweep needs at least one row (rows: or grid:)")
        if not self.seeds or any(r.seeds == () for r in self.rows):
            raise ConfigError("a sweep and each of its rows need at least one seed")
        for row in self.rows:
            if row.strategy == "ednn" and not row.options.get("synthetic") and self.synthetic is None:
                raise ConfigError(f"row {row.name!r}: ednn pre-trains on a synthetic set: give the row a synthetic: "
                                  "dataset, or the grid a synthetic: block (e.g. {count: 800}) to render one")
        names = [r.name for r in self.rows]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"row names must differ: {', '.join(twice)} appear more than once")
        ids = [slug(n) for n in names]
        if len(set(ids)) != len(ids):
            raise ConfigError("two row names make the same trial folder name (they differ only in case or "
                              "punctuation)")
        for row in self.rows:
            if row.base is not None and row.base not in names:
                raise ConfigError(f"row {row.name!r} is compared with {row.base!r}, which is no row of the sweep")
        trials = [t.id for t in self.trials()]
        if len(set(trials)) != len(trials):
            raise ConfigError("a row's name and a held-out room make the same trial folder name as another row's")

    def trials(self) -> list[Trial]:
        """Every (row, seed, held-out room), seed by seed and room by room with the paired rows first: a stopped
        sweep has whole pairs."""
        paired = {r.name for r in self.rows if r.base} | {r.base for r in self.rows if r.base}
        order = sorted(self.rows, key=lambda r: r.name not in paired)
        seeds = sorted({*self.seeds, *(s for r in self.rows for s in r.seeds or ())})
        return [Trial(row, seed, room) for seed in seeds for room in self.held_out for row in order
                if seed in (row.seeds or self.seeds)]

    def first_seeds(self, count: int) -> Sweep:
        """The sweep with only the first `count` seeds of the grid and of each row (a smoke run)."""
        rows = tuple(dataclasses.replace(r, seeds=r.seeds[:count] if r.seeds else None) for r in self.rows)
        return dataclasses.replace(self, seeds=self.seeds[:count], rows=rows)

    def to_dict(self) -> dict:
        """What `OUT/sweep.json` holds: enough to know every trial the sweep should have."""
        return {"dataset": str(self.dataset) if self.dataset else None,
                "recipe": str(self.recipe) if self.recipe else None, "seeds": list(self.seeds),
                "held_out": list(self.held_out), "synthetic": self.synthetic,
                "rows": [{"name": r.name, "options": r.options, "base": r.base,
                          "seeds": list(r.seeds) if r.seeds else None} for r in self.rows]}

    @classmethod
    def from_dict(cls, data: dict) -> Sweep:
        """The sweep of a `to_dict` (`OUT/sweep.json`; one written before `held_out` existed: the ordinary split).

        Raises:
            ConfigError: not such a mapping, or not a valid sweep.
        """
        try:
            return cls(tuple(SweepRow(r["name"], r["options"], r["base"],
                                      tuple(r["seeds"]) if r.get("seeds") else None) for r in data["rows"]),
                       tuple(data["seeds"]), dataset=Path(data["dataset"]) if data["dataset"] else None,
                       recipe=Path(data["recipe"]) if data["recipe"] else None,
                       held_out=tuple(data.get("held_out", [None])), synthetic=data.get("synthetic"))
        except (KeyError, TypeError) as exc:
            raise ConfigError(f"not a sweep ({exc})") from None


def row_name(options: dict) -> str:
    """A grid row's name from its values: `LED-P-30 lambda 0.001`, `BAS-30`, `UB`, `LED-P-n120 lambda 0.01`."""
    strategy = options.get("strategy", "ledp")
    name = LABELS[strategy]
    if options.get("labeled_fraction") is not None:
        name += f"-{options['labeled_fraction'] * 100:g}"
    if options.get("labeled") is not None:
        name += f"-n{options['labeled']}"
    if strategy == "ledp" and options.get("lam") is not None:
        name += f" lambda {options['lam']:g}"
    extra = {k: v for k, v in options.items() if k not in ("strategy", "labeled_fraction", "labeled", "lam")}
    return name + "".join(f" {k} {v}" for k, v in sorted(extra.items()))


def _options(path: Path, data: object, where: str) -> dict:
    """A mapping of train options checked by name (aliases resolved), or an InputError naming the bad key."""
    if not isinstance(data, dict):
        raise InputError(path, f"{where} must be a mapping of option names to values")
    options = {}
    for key, value in data.items():
        name = ALIASES.get(str(key), str(key).replace("-", "_"))
        if name not in OPTIONS:
            close = difflib.get_close_matches(name, [*OPTIONS, *ALIASES], n=2)
            hint = f"; did you mean {' or '.join(close)}?" if close else f"; valid: {', '.join(OPTIONS)}"
            raise InputError(path, f"unknown train option {key!r} in {where}{hint}")
        options[name] = value
    return options


def _grid_rows(path: Path, grid: object, common: dict) -> list[dict]:
    """The product of a `grid:` mapping of lists; `lam` kept for ledp rows only, duplicates dropped."""
    if not isinstance(grid, dict) or not grid:
        raise InputError(path, "grid: must map option names to lists of values")
    axes = _options(path, grid, "grid")
    for name, values in axes.items():
        if not isinstance(values, list) or not values:
            raise InputError(path, f"grid: {name} must be a non-empty list")
    rows, seen = [], set()
    for values in itertools.product(*axes.values()):
        options = {**common, **dict(zip(axes, values, strict=True))}
        if options.get("strategy", "ledp") != "ledp":
            options.pop("lam", None)
        key = tuple(sorted((k, repr(v)) for k, v in options.items()))
        if key not in seen:
            seen.add(key)
            rows.append(options)
    return rows


def _pair(rows: list[SweepRow]) -> list[SweepRow]:
    """Each unpaired ledp row gets the bas row of the same other options as its base, if the sweep has one."""
    def rest(options: dict) -> tuple:
        return tuple(sorted((k, repr(v)) for k, v in options.items() if k not in ("strategy", "lam")))

    bas = {rest(r.options): r.name for r in rows if r.strategy == "bas"}
    return [dataclasses.replace(r, base=bas.get(rest(r.options))) if r.strategy == "ledp" and r.base is None else r
            for r in rows]


def _seeds(path: Path, value: object) -> tuple[int, ...]:
    if isinstance(value, bool) or not isinstance(value, int | list):
        raise InputError(path, "seeds: must be a count (10: seeds 0-9) or a list of seeds")
    if isinstance(value, int):
        if value < 1:
            raise InputError(path, "seeds: must be at least 1")
        return tuple(range(value))
    if not value or not all(isinstance(s, int) and not isinstance(s, bool) for s in value):
        raise InputError(path, "seeds: must be a non-empty list of integers")
    return tuple(value)


def _held_out(path: Path, value: object) -> tuple[str | None, ...]:
    if not isinstance(value, list) or not value or not all(v is None or (isinstance(v, str) and v) for v in value):
        raise InputError(path, "held_out: must be a non-empty list of room names (null: the ordinary split)")
    return tuple(value)


def _synthetic(path: Path, value: object) -> dict:
    """A grid's `synthetic:` block: `SyntheticConfig` options by name (`distance_range` is `distance_range_m`)."""
    if not isinstance(value, dict):
        raise InputError(path, f"synthetic: must map options of cfkit sim synthetic ({', '.join(SYNTHETIC_OPTIONS)}) "
                               "to values")
    options = {}
    for key, item in value.items():
        name = {"distance_range": "distance_range_m"}.get(str(key), str(key).replace("-", "_"))
        if name not in SYNTHETIC_OPTIONS:
            raise InputError(path, f"unknown option {key!r} in synthetic:; valid: {', '.join(SYNTHETIC_OPTIONS)}")
        options[name] = list(item) if isinstance(item, list | tuple) else item
    return options


def load_sweep(path: str | Path) -> Sweep:
    """Read and check a grid file (see the module docstring).

    Raises:
        InputError: missing or unreadable file, an unknown key or option (with the closest names), bad values.
    """
    path = Path(path)
    data = read_yaml(path, "sweep grid")
    if not isinstance(data, dict):
        raise InputError(path, "a sweep grid is a mapping (dataset or recipe, seeds, held_out, train, rows, grid)")
    for key in data:
        if key not in KEYS:
            close = difflib.get_close_matches(str(key), KEYS, n=1)
            hint = f"; did you mean {close[0]}?" if close else f"; valid keys: {', '.join(KEYS)}"
            raise InputError(path, f"unknown key {key!r}{hint}")
    common = _options(path, data.get("train", {}), "train")
    rows: list[SweepRow] = []
    for i, entry in enumerate(data.get("rows") or []):
        if not isinstance(entry, dict) or "name" not in entry:
            raise InputError(path, f"rows[{i}] must be a mapping with a name")
        entry = dict(entry)
        name, base = str(entry.pop("name")), entry.pop("base", None)
        seeds = _seeds(path, entry.pop("seeds")) if "seeds" in entry else None
        rows.append(SweepRow(name, {**common, **_options(path, entry, f"row {name!r}")},
                             str(base) if base is not None else None, seeds))
    if "grid" in data:
        rows += [SweepRow(row_name({k: v for k, v in o.items() if k not in common}), o)
                 for o in _grid_rows(path, data["grid"], common)]
    folder = path.parent
    rows = [dataclasses.replace(r, options={k: str(folder / v) if k in PATH_OPTIONS and v else v
                                            for k, v in r.options.items()}) for r in _pair(rows)]
    try:
        sweep = Sweep(tuple(rows), _seeds(path, data.get("seeds", 1)),
                      dataset=folder / data["dataset"] if data.get("dataset") else None,
                      recipe=folder / data["recipe"] if data.get("recipe") else None,
                      held_out=_held_out(path, data["held_out"]) if "held_out" in data else (None,),
                      synthetic=_synthetic(path, data["synthetic"]) if "synthetic" in data else None)
        for row in sweep.rows:  # each row's options as TrainConfig checks them, before anything trains
            if row.strategy not in STRATEGIES:
                raise ConfigError(f"row {row.name!r}: unknown strategy {row.strategy!r}; choose from "
                                  f"{', '.join(STRATEGIES)}")
            try:
                rendered = {"synthetic": "-"} if row.strategy == "ednn" and not row.options.get("synthetic") else {}
                TrainConfig(dataset="-", out="-", **{**row.options, **rendered})
            except (ConfigError, TypeError) as exc:
                raise ConfigError(f"row {row.name!r}: {exc}") from None
    except ConfigError as exc:
        raise InputError(path, str(exc)) from None
    return sweep
