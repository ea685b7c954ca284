"""Reading a recording back with rerun's own reader (`rerun.chunk.RrdReader`): what it holds,
and opening it in the viewer (`jaxview replay FILE.rrd`)."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
from rerun.chunk import RrdReader


def _reader(path) -> RrdReader:
    """rerun's reader; a stream saved by a viewer (no footer, read whole) is fine here."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        try:
            return RrdReader(str(path))
        except RuntimeError as exc:  # not an .rrd, truncated, a future format
            raise ValueError(f"{path}: cannot read it as a rerun recording: {exc}") from None


@contextlib.contextmanager
def _readable(path):
    """rerun's reader raises RuntimeError lazily, while it streams (a truncated file: "Message
    payload ... exceeds file size"): a ValueError naming the file instead."""
    try:
        yield
    except RuntimeError as exc:
        raise ValueError(f"{path}: cannot read it as a rerun recording: {exc}") from None


def _archetype(field) -> str | None:
    meta = field.metadata or {}
    name = meta.get(b"rerun:archetype")
    return name.decode().rsplit(".", 1)[-1] if name else None


def summary(path: str | Path, timeline: str = "sim_time") -> dict:
    """What a .rrd holds: ``entities`` (path -> archetypes, temporal ``rows``, ``static_rows``), the
    blueprint's ``views`` ((kind, name) pairs, empty without a blueprint), the span of ``timeline``
    (``t0``, ``t1``: s for a duration or timestamp timeline, the step numbers for a sequence; None
    if absent) and its ``timeline_kind`` ("duration", "timestamp", "sequence" or None)."""
    with _readable(path):
        return _summary(path, timeline)


def _summary(path, timeline: str) -> dict:
    reader = _reader(path)
    if not reader.recordings():
        raise ValueError(f"{path}: no recording in this file")
    entities: dict[str, dict] = {}
    times, kinds = [], set()
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        entry = entities.setdefault(chunk.entity_path, {"archetypes": set(), "rows": 0, "static_rows": 0})
        entry["archetypes"].update(a for a in map(_archetype, batch.schema) if a)
        entry["static_rows" if chunk.is_static else "rows"] += chunk.num_rows
        if timeline in batch.schema.names:
            kind, values = _timeline_values(batch.column(timeline))
            kinds.add(kind)
            times.append(values)
    views = []
    for bp in reader.blueprints():
        for chunk in reader.stream(store=bp):
            batch = chunk.to_record_batch()
            if "ViewBlueprint:class_identifier" in batch.schema.names:
                kind = batch.column("ViewBlueprint:class_identifier").to_pylist()[0][0]
                names = batch.column("ViewBlueprint:display_name").to_pylist()[0] if (
                    "ViewBlueprint:display_name" in batch.schema.names
                ) else [None]  # fmt: skip
                views.append((kind, names[0] if names else None))
    t = np.concatenate(times) if times else None
    return {
        "entities": {k: {**v, "archetypes": sorted(v["archetypes"])} for k, v in sorted(entities.items())},
        "views": sorted(views, key=lambda v: (v[0], v[1] or "")),
        "t0": None if t is None or not t.size else float(t.min()),
        "t1": None if t is None or not t.size else float(t.max()),
        "timeline_kind": "/".join(sorted(kinds)) or None,
    }


def _timeline_values(column) -> tuple[str, np.ndarray]:
    """A timeline column's kind and values: seconds for a duration or timestamp (rerun stores
    nanoseconds), the step numbers as they are for a sequence (an integer column)."""
    import pyarrow as pa

    kind = "sequence"
    if pa.types.is_duration(column.type):
        kind = "duration"
    elif pa.types.is_timestamp(column.type):
        kind = "timestamp"
    values = np.asarray(column.cast("int64").to_numpy(zero_copy_only=False), dtype=np.float64)
    return kind, values if kind == "sequence" else values * 1e-9


def rows(path: str | Path, entity: str, component: str, timeline: str = "sim_time") -> tuple[np.ndarray, list]:
    """One component of one entity, temporal rows sorted by time: (times (N,) s, or steps on a
    sequence timeline, values: a list of each row's instances, e.g. ``"Scalars:scalars"`` -> [[v], ...])."""
    with _readable(path):
        return _rows(path, entity, component, timeline)


def _rows(path, entity: str, component: str, timeline: str) -> tuple[np.ndarray, list]:
    entity = "/" + entity.lstrip("/")
    times, values = [], []
    for chunk in _reader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        if component not in batch.schema.names or timeline not in batch.schema.names:
            continue
        times.append(_timeline_values(batch.column(timeline))[1])
        values += batch.column(component).to_pylist()
    if not times:
        return np.zeros(0), []
    t = np.concatenate(times)
    order = np.argsort(t, kind="stable")
    return t[order], [values[i] for i in order]


def scalars(path: str | Path, entity: str, timeline: str = "sim_time") -> tuple[np.ndarray, np.ndarray]:
    """A time series: (times (N,) s, or steps on a sequence timeline, values (N,))."""
    t, v = rows(path, entity, "Scalars:scalars", timeline)
    return t, np.array([r[0] if r else np.nan for r in v], float)


def viewer_command(path: str | Path, web: bool = False) -> list[str]:
    """The command that opens ``path`` in rerun's viewer (native, or ``web`` in the browser)."""
    return [sys.executable, "-m", "rerun", *(["--web-viewer"] if web else []), str(path)]


def open_viewer(path: str | Path, web: bool = False) -> int:
    """Open a recording in the viewer (blocks until it is closed); its exit code."""
    return subprocess.call(viewer_command(path, web))
