"""Read a Rerun .rrd back as plain Python: rows per entity, sorted by a timeline."""

from __future__ import annotations

import warnings
from collections import defaultdict
from pathlib import Path

import pyarrow as pa
import rerun.chunk as rc


def chunks(path: Path) -> list:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a footerless file warns; the segments and recording have footers
        return list(rc.RrdReader(path).stream())


def columns(chunk) -> dict[str, list]:
    batch = chunk.to_record_batch()
    out = {}
    for name, column in zip(batch.schema.names, batch.columns, strict=True):
        if name == "rerun.controls.RowId":
            continue
        if pa.types.is_duration(column.type):
            column = column.cast(pa.int64())
        out[name] = column.to_pylist()
    return out


def entities(path: Path) -> dict[str, dict[str, list]]:
    """entity path -> column name -> values over all its temporal rows (static rows under `static:`)."""
    rows: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in chunks(path):
        key = ("static:" if chunk.is_static else "") + chunk.entity_path
        for name, values in columns(chunk).items():
            rows[key][name].extend(values)
    return rows


def series(rows: dict[str, list], timeline: str, component: str) -> list[tuple[int, object]]:
    """(time, value) pairs of one component, sorted by `timeline`; single-instance values unwrapped."""
    pairs = [
        (t, v[0] if isinstance(v, list) and len(v) == 1 else v)
        for t, v in zip(rows[timeline], rows[component], strict=True)
    ]
    return sorted(pairs, key=lambda p: p[0])


def view_classes(path: Path) -> list[str]:
    """The kinds of view ("2D", "3D", "TimeSeries", ...) the file's default layout (blueprint) holds."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        reader = rc.RrdReader(path)
        (blueprint,) = reader.blueprints()
        kinds = []
        for chunk in reader.stream(store=blueprint):
            for value in columns(chunk).get("ViewBlueprint:class_identifier", []):
                kinds.extend(value if isinstance(value, list) else [value])
    return sorted(kinds)
