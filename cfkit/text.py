"""Counts and figures as people read them: `1 sequence`, `3 sequences`, `-` for a figure that is not known."""

from __future__ import annotations

import math


def plural(count: int, noun: str, nouns: str | None = None) -> str:
    """`1 sequence`, `0 sequences`, `2 sequences`; `nouns`: the plural where it is not `noun` + `s`."""
    return f"{count} {noun if count == 1 else nouns or noun + 's'}"


def known(value: float | None) -> bool:
    """Whether `value` is a figure: not None, NaN or infinite."""
    return value is not None and math.isfinite(value)


def number(value: float | None, fmt: str, unit: str = "") -> str:
    """`value` formatted with `fmt` (`.3f`, `.1%`) and `unit`, or `-` for a figure that is not known.

    None, NaN and infinities are `-`; a value that rounds to zero prints without a sign (`0.000`, not the
    `-0.000` of a tiny negative or -0.0).
    """
    if not known(value):
        return "-"
    text = f"{value:{fmt}}"
    if text.startswith("-") and not any(digit in text for digit in "123456789"):
        text = text[1:]
    return f"{text}{unit}"
