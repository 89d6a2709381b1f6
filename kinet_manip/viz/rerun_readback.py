"""Reads a written .rrd back in Python, so that the tests can check the entities, components, values,
static-ness and timelines of what this package records.

    rec = Readback(Path("episode.rrd"))                  # the recording; Readback(path, blueprint=True): its layout
    rec.column("push", "/episode_0/world/objects/object_0", "Transform3D:translation")  # one value per push

rerun-sdk 0.46 has no `rr.dataframe` (0.23's load_recording / view / select): this reads the file's chunks with
`rerun.chunk.RrdReader` and pyarrow alone (the dataframe API that replaced it needs datafusion, which the
`viz` extra does not install), and gives the rows as 0.23's view did: one per index value, the latest
logged row (by row id) where several were logged at the same value, nulls left out. Components are named
as 0.46 names them, `Archetype:field` (`Transform3D:translation`, `Arrows2D:vectors`).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from kinet_manip.errors import KinetError
from kinet_manip.viz.rerun_common import rerun_module

if TYPE_CHECKING:
    from rerun.catalog import Schema
    from rerun_bindings import ComponentColumnDescriptor

ROW_ID = "rerun.controls.RowId"  # a TUID; its bytes sort in logging order


class Readback:
    """One store of an .rrd: the first recording, or with `blueprint` the first blueprint, in memory."""

    def __init__(self, path: Path, blueprint: bool = False) -> None:
        rerun_module()  # the KinetError that says how to install rerun, before the import below
        from rerun.chunk import RrdReader

        reader = RrdReader(Path(path))
        stores = reader.blueprints() if blueprint else reader.recordings()
        if not stores:
            raise KinetError(f"{path}: no {'blueprint' if blueprint else 'recording'} in the file")
        store = reader.store(store=stores[0])
        self.application_id: str = stores[0].application_id
        self.schema: Schema = store.schema()
        self._chunks = store.stream().to_chunks()

    def entities(self, component: str | None = None) -> set[str]:
        """Entity paths with data (recording properties left out); with `component`, those that have it."""
        return {c.entity_path for c in self.schema.columns_for() if component in (None, c.component)}

    def is_static(self, entity: str, component: str) -> bool:
        """Whether the component was logged static on the entity (a KinetError when it was never logged)."""
        return self._descriptor(entity, component).is_static

    def column(self, index: str, entity: str, component: str) -> list[Any]:
        """The component's values on timeline `index`, one per index value in order (each a list of instances)."""
        if self.is_static(entity, component):
            raise KinetError(f"{entity}:{component} is static: read it with static()")
        if index not in {c.name for c in self.schema.index_columns()}:
            raise KinetError(f"no timeline {index!r} in the recording")
        latest: dict[int, tuple[bytes, Any]] = {}
        for chunk in self._chunks:
            if chunk.entity_path != entity or chunk.is_static or index not in chunk.timeline_names:
                continue
            batch = chunk.to_record_batch()
            if component not in batch.schema.names:
                continue
            times = batch.column(index).cast("int64").to_pylist()  # durations and timestamps as ns
            for t, row, value in zip(times, batch.column(ROW_ID).to_pylist(), batch.column(component).to_pylist()):
                if t is not None and value is not None and (t not in latest or row > latest[t][0]):
                    latest[t] = (row, value)
        return [latest[t][1] for t in sorted(latest)]

    def static(self, entity: str, component: str) -> list[Any]:
        """The component's static value on the entity (a list of instances); the last one logged wins."""
        if not self.is_static(entity, component):
            raise KinetError(f"{entity}:{component} is not static")
        rows = []
        for chunk in self._chunks:
            if chunk.entity_path != entity or not chunk.is_static:
                continue
            batch = chunk.to_record_batch()
            if component in batch.schema.names:
                rows += [
                    (r, v)
                    for r, v in zip(batch.column(ROW_ID).to_pylist(), batch.column(component).to_pylist())
                    if v is not None
                ]
        return max(rows, key=lambda r: r[0])[1]

    def _descriptor(self, entity: str, component: str) -> ComponentColumnDescriptor:
        col = self.schema.column_for(entity, component)
        if col is None:
            raise KinetError(f"{entity}:{component} is not in the recording")
        return col
