"""Episode recordings as rerun ``.rrd`` files (rerun-sdk 0.41).

This is the only module of the project that imports :mod:`rerun`, and it knows nothing about
the systems: what is drawn comes from the plant as a :class:`~ahmpc.logging.scene.Scene`
(static) and one :class:`~ahmpc.logging.scene.FrameDrawing` per step
(:meth:`ahmpc.envs.plant.PlantEnv.recording_scene` / ``recording_frame``). Everything is logged
through an explicit :class:`rerun.RecordingStream` (never the global one), saved to a file sink;
no viewer is ever spawned, so several recordings can be written from one process.

Timeline: one sequence timeline ``"step"`` = the plant time step ``t``. An episode's rows are
sent per entity in columns (``send_columns``): the same rows as one ``log`` call per step,
without rerun's cost per call. The automatic ``log_tick`` / ``log_time`` timelines are
disabled, so recordings are deterministic apart from row/recording ids.

Entities (paths without the leading ``/``), one row per step unless static:

    ``plant/state/<name>``      scalar per state component, names from the system model
                                (cart_pendulum: eta, v, beta, omega; collision_avoidance: px, py,
                                theta), the state *before* the step
    ``plant/input/<name>``      scalar per input component (force | speed, turn_rate)
    ``mpc/N``                   horizon used
    ``mpc/solve_time_ms``       measured solve time in ms
    ``mpc/success``             1 if the solve succeeded, else 0
    ``cost/stage``, ``cost/performance``, ``cost/computation``, ``cost/constraint``
    ``title`` (static)          :class:`rerun.TextDocument` with the title and the plant's legend
    the plant's series          e.g. ``plant/reference/eta_r`` (cart_pendulum)
    the plant's drawing         e.g. ``world/cart``, ``world/pole``, ``mpc/prediction/eta``
                                (cart_pendulum, screen coordinates); ``world/vehicle``,
                                ``world/prediction``, ``world/obstacles/projected`` (collision
                                avoidance, metres); static: ``world/track``,
                                ``world/obstacles/true``, ``world/reference_path``, ``world/goal``
                                (see the plants' ``recording_scene`` / ``recording_frame``)

Primitive -> archetype: ``Lines`` -> ``LineStrips2D``, ``Points`` -> ``Points2D``, ``Circles`` ->
``Ellipses2D``, ``Boxes`` -> ``Boxes2D``, ``Arrows`` -> ``Arrows2D``.

Read a file back with :func:`read_entity_counts` or :func:`read_entity_rows` (both use
:class:`rerun.chunk.RrdReader`).
"""

from __future__ import annotations

import functools
import os
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr

from ahmpc.logging.scene import C_PLANT, C_PRED, Arrows, Boxes, Circles, FrameDrawing, Lines, Points, Primitive, Scene

__all__ = ["record_episode", "read_entity_counts", "read_entity_rows", "read_static_entities"]

C_COST = {
    "stage": (31, 119, 180),
    "performance": (44, 160, 44),
    "computation": (255, 127, 14),
    "constraint": (214, 39, 40),
}


def _series_style(stream: rr.RecordingStream, entity: str, name: str, color: tuple[int, int, int]) -> None:
    stream.log(entity, rr.SeriesLines(names=[name], colors=[color]), static=True)


def _components(p: Primitive) -> tuple[type, dict[str, Any]]:
    """The rerun archetype of a drawing primitive and its components' instances (one list or array
    per component, ``None`` for a component the primitive leaves out)."""
    if isinstance(p, Lines):
        return rr.LineStrips2D, {"strips": [np.asarray(s, dtype=float) for s in p.strips], "colors": [p.color],
                                 "radii": [p.radius]}
    if isinstance(p, Points):
        return rr.Points2D, {"positions": np.asarray(p.points, dtype=float).reshape(-1, 2), "radii": [p.radius],
                             "colors": [p.color], "labels": p.labels}
    if isinstance(p, Circles):
        radii = np.asarray(p.radii, dtype=float).reshape(-1, 1)
        return rr.Ellipses2D, {"centers": np.asarray(p.centers, dtype=float).reshape(-1, 2),
                               "half_sizes": np.repeat(radii, 2, axis=1), "colors": [p.color], "labels": p.labels}
    if isinstance(p, Boxes):
        return rr.Boxes2D, {"centers": np.asarray(p.centers, dtype=float).reshape(-1, 2),
                            "half_sizes": np.asarray(p.half_sizes, dtype=float).reshape(-1, 2), "colors": [p.color]}
    if isinstance(p, Arrows):
        return rr.Arrows2D, {"origins": np.asarray(p.origins, dtype=float).reshape(-1, 2),
                             "vectors": np.asarray(p.vectors, dtype=float).reshape(-1, 2), "colors": [p.color]}
    raise TypeError(f"not a drawing primitive: {type(p).__name__}")


def _archetype(p: Primitive) -> Any:
    """The rerun archetype of a drawing primitive (one row)."""
    archetype, components = _components(p)
    return archetype(**{k: v for k, v in components.items() if v is not None})


def _log_static(stream: rr.RecordingStream, scene: Scene, title: str) -> None:
    legend = [f"# {title or 'episode'}", "", f"system: `{scene.system}`", "", "timeline `step` = plant step t.", "",
              *scene.legend]
    stream.log("title", rr.TextDocument("\n".join(legend), media_type=rr.MediaType.MARKDOWN), static=True)
    for name in scene.state_names:
        _series_style(stream, f"plant/state/{name}", name, C_PLANT)
    for name in scene.input_names:
        _series_style(stream, f"plant/input/{name}", name, C_PLANT)
    _series_style(stream, "mpc/N", "N", C_PRED)
    _series_style(stream, "mpc/solve_time_ms", "solve time [ms]", C_PRED)
    _series_style(stream, "mpc/success", "success", C_PRED)
    for part, color in C_COST.items():
        _series_style(stream, f"cost/{part}", part, color)
    for entity, (name, color) in scene.series.items():
        _series_style(stream, entity, name, color)
    for entity, primitive in scene.static.items():
        stream.log(entity, _archetype(primitive), static=True)


def _step_values(scene: Scene, step: Mapping[str, Any]) -> Iterator[tuple[str, float | Primitive]]:
    """``(entity, value)`` of everything one step logs: a float for a scalar series, a primitive
    for a drawing."""
    for kind, key, names in (("state", "x", scene.state_names), ("input", "u", scene.input_names)):
        values = step.get(key)
        if values is not None:
            for name, v in zip(names, np.asarray(values, dtype=float).reshape(-1)):
                yield f"plant/{kind}/{name}", float(v)
    scalars = {"mpc/N": step.get("N"),
               "mpc/solve_time_ms": None if step.get("solve_time_s") is None else 1e3 * float(step["solve_time_s"]),
               "mpc/success": None if step.get("success") is None else float(bool(step["success"])),
               "cost/stage": step.get("stage_cost"),
               **{f"cost/{part}": step.get(f"cost_{part}") for part in ("performance", "computation", "constraint")}}
    drawn: FrameDrawing = step.get("drawing") or FrameDrawing()
    for entity, value in {**scalars, **drawn.series}.items():
        if value is not None:  # NaN is still a row: rerun shows it as a gap, what "no value" should look like
            yield entity, float(value)
    yield from drawn.drawing.items()


def _send_entity(stream: rr.RecordingStream, entity: str, rows: list[tuple[int, float | Primitive]]) -> None:
    """All rows of one entity in columns (``rr.send_columns``): the same rows as one ``log`` call
    per step, without its per-call cost. Rows of a drawing are grouped by archetype and by the
    components they have, so that a component a row leaves out is not cleared in it."""
    if isinstance(rows[0][1], float):
        groups = {None: rows}
    else:
        groups = {}
        for t, p in rows:
            archetype, components = _components(p)
            groups.setdefault((archetype, tuple(k for k, v in components.items() if v is not None)), []).append(
                (t, components))
    for key, group in groups.items():
        times = rr.TimeColumn("step", sequence=[t for t, _ in group])
        if key is None:
            stream.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=[v for _, v in group]))
            continue
        archetype, names = key
        columns = []
        for name in names:
            parts = [components[name] for _, components in group]
            if isinstance(parts[0], np.ndarray):
                values = np.concatenate(parts)
            elif name == "strips":
                values = _strips_array([strip for part in parts for strip in part])
            else:
                values = [v for part in parts for v in part]
            columns += list(archetype.columns(**{name: values}).partition([len(part) for part in parts]))
        stream.send_columns(entity, indexes=[times], columns=columns)


@functools.cache
def _strips_type() -> pa.DataType:
    """The Arrow type of rerun's line strips (as its own conversion of one strip makes it)."""
    return rr.components.LineStrip2DBatch([np.zeros((2, 2))]).as_arrow_array().type


def _strips_array(strips: list[np.ndarray]) -> pa.Array:
    """Line strips (each ``(n_i, 2)``) as one Arrow array of rerun's strip type: the points of all
    strips in one conversion, not one per strip (rerun's own conversion of a list of strips)."""
    lengths = np.fromiter((len(s) for s in strips), dtype=np.int32, count=len(strips))
    points = pa.array(np.concatenate(strips).astype(np.float32).ravel()) if len(strips) else pa.array([], pa.float32())
    offsets = pa.array(np.concatenate([[0], np.cumsum(lengths)]).astype(np.int32))
    strip_type = _strips_type()
    return pa.ListArray.from_arrays(offsets, pa.FixedSizeListArray.from_arrays(points, type=strip_type.value_type),
                                    type=strip_type)


def record_episode(path: str | Path, scene: Scene, steps: list[dict], title: str = "") -> Path:
    """Write one episode to the rerun recording ``path`` (an ``.rrd`` file) and return its path.

    ``scene`` is the plant's :meth:`recording_scene`; ``steps`` holds one dict per plant step
    with ``t``, ``x``, ``u``, ``N``, ``solve_time_s``, ``success``, ``stage_cost``,
    ``cost_{performance,computation,constraint}`` and ``drawing`` (the plant's
    :class:`FrameDrawing`); missing keys are skipped, unknown keys ignored. The file is first
    written to a temporary file next to ``path`` and then renamed, so a reader never sees a
    half-written file.
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be an ahmpc.logging.scene.Scene (the plant's recording_scene()), "
                        f"got {type(scene).__name__}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    stream = rr.RecordingStream(f"ahmpc_{scene.system}", recording_id=uuid.uuid4(), make_default=False,
                                make_thread_default=False)
    try:
        stream.set_log_tick_enabled(False)
        stream.set_log_time_enabled(False)
        stream.save(tmp)
        if title:
            stream.send_recording_name(title)
        _log_static(stream, scene, title)
        rows: dict[str, list[tuple[int, float | Primitive]]] = {}
        for i, step in enumerate(steps):
            t = int(step.get("t", i))
            for entity, value in _step_values(scene, step):
                rows.setdefault(entity, []).append((t, value))
        for entity, entity_rows in rows.items():
            _send_entity(stream, entity, entity_rows)
        stream.flush()
        stream.disconnect()  # drops the file sink: footer written, file closed
        os.replace(tmp, path)
    except BaseException:
        try:
            stream.disconnect()
        finally:
            tmp.unlink(missing_ok=True)
        raise
    finally:
        del stream
    return path


def _iter_chunks(path: str | Path):
    from rerun.chunk import RrdReader

    return RrdReader(str(path)).stream()


def read_entity_counts(path: str | Path, timeline: str = "step") -> dict[str, int]:
    """Per entity path (without leading ``/``), the number of distinct ``timeline`` values logged.

    Entities that only hold static data (``title``, the true obstacles, the reference path, ...)
    are included with count 0; rerun-internal entities (``__properties``) are left out.
    """
    import pyarrow.compute as pc

    steps: dict[str, set[int]] = {}
    for chunk in _iter_chunks(path):
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__"):
            continue
        seen = steps.setdefault(entity, set())
        if chunk.is_static or timeline not in chunk.timeline_names or chunk.is_empty:
            continue
        column = chunk.to_record_batch().column(timeline)
        seen.update(int(v) for v in pc.unique(column).to_pylist() if v is not None)
    return {entity: len(values) for entity, values in sorted(steps.items())}


def read_static_entities(path: str | Path) -> set[str]:
    """Entity paths (without leading ``/``) that hold static data in the recording ``path``."""
    return {
        chunk.entity_path.lstrip("/")
        for chunk in _iter_chunks(path)
        if chunk.is_static and not chunk.entity_path.lstrip("/").startswith("__")
    }


def read_entity_rows(path: str | Path, timeline: str = "step") -> dict[str, dict[int, dict[str, Any]]]:
    """Per entity path (without leading ``/``), its rows on ``timeline``: step -> component name
    (e.g. ``"Scalars:scalars"``) -> the logged value (as a Python list); static data and rerun's
    own columns (row ids, other timelines) left out."""
    rows: dict[str, dict[int, dict[str, Any]]] = {}
    for chunk in _iter_chunks(path):
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__") or chunk.is_static or timeline not in chunk.timeline_names or chunk.is_empty:
            continue
        batch = chunk.to_record_batch()
        components = [n for n in batch.schema.names if ":" in n and not n.startswith("rerun.")]
        by_step = rows.setdefault(entity, {})
        for row in batch.select([timeline, *components]).to_pylist():
            by_step.setdefault(int(row[timeline]), {}).update({k: row[k] for k in components if row[k] is not None})
    return rows
