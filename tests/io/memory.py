"""What a reader allocates: its peak traced memory."""

from __future__ import annotations

import tracemalloc


def traced(fn, *args):
    """`fn(*args)` and the peak of the memory it allocated (tracemalloc), bytes."""
    tracemalloc.start()
    try:
        result = fn(*args)
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
