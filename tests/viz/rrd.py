"""Reading `.rrd` files back with Rerun's own reader (`rr.chunk.RrdReader`), for assertions."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr


class Rrd:
    """The chunks of one `.rrd` file, grouped by entity: temporal rows sorted by a timeline, static rows apart."""

    def __init__(self, path: str | Path):
        reader = rr.chunk.RrdReader(str(path))
        self.recordings = reader.recordings()
        self.blueprints = reader.blueprints()
        self._temporal: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        self._static: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        for chunk in reader.stream().to_chunks():
            (self._static if chunk.is_static else self._temporal)[chunk.entity_path].append(chunk.to_record_batch())

    @property
    def entities(self) -> set[str]:
        return set(self._temporal) | set(self._static)

    def table(self, entity: str, order_by: str | None = None) -> pa.Table:
        """All temporal rows of an entity (sorted by `order_by` when given)."""
        batches = self._temporal.get(entity, [])
        if not batches:
            return pa.table({})
        table = pa.concat_tables([pa.Table.from_batches([b]) for b in batches], promote_options="permissive")
        if order_by is not None:
            table = table.sort_by(order_by)
        return table

    def rows(self, entity: str) -> int:
        return self.table(entity).num_rows

    def column(self, entity: str, column: str, order_by: str | None = None) -> list:
        """A component column as Python values, ordered by a timeline."""
        table = self.table(entity, order_by)
        return table.column(column).to_pylist() if column in table.column_names else []

    def times(self, entity: str, timeline: str) -> np.ndarray:
        """A timeline's values (int64; ns for timestamps), in row order sorted by that timeline."""
        table = self.table(entity, timeline)
        return np.array(table.column(timeline).cast(pa.int64()).to_pylist(), dtype=np.int64)

    def static(self, entity: str, column: str):
        """The last static value of a component."""
        for batch in reversed(self._static.get(entity, [])):
            if column in batch.schema.names:
                return batch.column(column).to_pylist()[-1]
        return None

    def scalars(self, entity: str, order_by: str) -> np.ndarray:
        """`Scalars:scalars` of an entity as an array `(rows, k)`."""
        return np.array(self.column(entity, "Scalars:scalars", order_by), dtype=float)
