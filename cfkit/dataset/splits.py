"""The names of a dataset's three splits, as the paper writes them, and the one alias every command accepts.

`T_l` holds the position-labelled training frames, `T_u` the other training frames and `Q` the held-out test
sequences; `test` is another name for `Q`. Every option that takes a split (`cfkit eval --split`,
`cfkit viz dataset --split`) and every library function that reads one goes through `split_name`. No numpy
here: the command line imports it at start-up for its help texts.
"""

from __future__ import annotations

from cfkit.errors import ConfigError

SPLITS = ("T_l", "T_u", "Q")  # in the order of their codes in labels.npz's `split`
ALIASES = {"test": "Q"}
SPLITS_HELP = "T_l, T_u or Q (test: Q)"  # what an option taking a split says it takes


def split_name(split: str) -> str:
    """The split's name (`T_l`, `T_u` or `Q`) for a name or alias.

    Raises:
        ConfigError: neither a split nor an alias.
    """
    name = ALIASES.get(split, split)
    if name not in SPLITS:
        raise ConfigError(f"unknown split {split!r}; choose from {', '.join(SPLITS)} (or test, for Q)")
    return name
