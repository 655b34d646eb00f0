"""Episode recordings as rerun ``.rrd`` files (rerun-sdk 0.41).

This is the only module of the project that imports :mod:`rerun`. Everything is logged through an
explicit :class:`rerun.RecordingStream` (never the global one), saved to a file sink; no viewer is
ever spawned, so several recordings can be written from one process (or from worker processes).

Timeline: one sequence timeline ``"step"`` = the plant time step ``t``. The automatic
``log_tick`` / ``log_time`` timelines are disabled, so recordings are deterministic apart from
row/recording ids.

Entities (paths without the leading ``/``):

common, one row per step
    ``plant/state/<name>``      scalar per state component (cart_pendulum: eta, v, beta, omega;
                                collision_avoidance: px, py, theta), the state *before* the step
    ``plant/input/<name>``      scalar per input component (force | speed, turn_rate)
    ``mpc/N``                   horizon used
    ``mpc/solve_time_ms``       measured solve time in ms
    ``mpc/success``             1 if the solve succeeded, else 0
    ``cost/stage``, ``cost/performance``, ``cost/computation``, ``cost/constraint``
common, static
    ``title``                   :class:`rerun.TextDocument` with the title and a short legend

cart_pendulum
    ``plant/reference/eta_r``   scalar reference at ``t``
    ``mpc/prediction/eta``      line strip ``(k, eta_k)``, k = 0..N (prediction index)
    ``mpc/prediction/beta``     line strip ``(k, beta_k)``
    ``mpc/prediction/eta_r``    line strip ``(k, eta_r,k)`` when ``reference_pred`` is given
    ``world/cart``              box of the cart;  ``world/pole``  line of the pole (length 2l)
    ``world/reference``         vertical marker at ``eta_r``
    ``world/prediction/pole_tip``  predicted pole-tip path;  ``world/prediction/cart``  cart path
    ``world/track`` (static)    the rail and the ``|eta| <= eta_max`` bounds
    The ``world/*`` drawing uses screen coordinates (rerun 2D views are y-down): drawn
    ``y = -height``, so the upright pole points up in the viewer. Heights are not physical data.

collision_avoidance (world coordinates as given, metres; 2D views are y-down so the map is shown
mirrored, which keeps all relative positions)
    ``world/obstacles/true`` (static)     :class:`rerun.Ellipses2D` circles of radius r
    ``world/reference_path`` (static)     line strip of the reference points
    ``world/goal`` (static)               point
    ``world/vehicle``                     point at (px, py);  ``world/vehicle/heading`` arrow
    ``world/trail``                       line strip of the positions up to ``t``
    ``world/prediction``                  line strip of the predicted (px, py), k = 0..N
    ``world/reference_point``             current reference point
    ``world/obstacles/projected``         circles: projection at the last prediction step N
    ``world/obstacles/projection_drift``  per obstacle, line strip of projected centres over k

Read a file back with :func:`read_entity_counts` (uses :class:`rerun.chunk.RrdReader`).
"""

from __future__ import annotations

import math
import os
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr

__all__ = ["record_episode", "read_entity_counts", "read_static_entities", "SYSTEMS"]

SYSTEMS = ("cart_pendulum", "collision_avoidance")

STATE_NAMES = {
    "cart_pendulum": ("eta", "v", "beta", "omega"),
    "collision_avoidance": ("px", "py", "theta"),
}
INPUT_NAMES = {
    "cart_pendulum": ("force",),
    "collision_avoidance": ("speed", "turn_rate"),
}
POLE_HALF_LENGTH = 0.25  # l of the cart-pendulum (pole length 2l), used for the drawing only

# colours (RGB)
C_PLANT = (31, 119, 180)
C_PRED = (255, 127, 14)
C_REF = (44, 160, 44)
C_TRUE_OBS = (214, 39, 40)
C_PROJ_OBS = (148, 103, 189)
C_GOAL = (255, 215, 0)
C_GREY = (127, 127, 127)
C_COST = {
    "stage": (31, 119, 180),
    "performance": (44, 160, 44),
    "computation": (255, 127, 14),
    "constraint": (214, 39, 40),
}


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def _arr(value: Any) -> np.ndarray | None:
    """``value`` as a float array (``None`` stays ``None``)."""
    return None if value is None else np.asarray(value, dtype=float)


def _finite(a: np.ndarray) -> bool:
    return a.size > 0 and bool(np.all(np.isfinite(a)))


def _names(defaults: Sequence[str], n: int, prefix: str) -> list[str]:
    return [defaults[i] if i < len(defaults) else f"{prefix}{i}" for i in range(n)]


def _scalar(stream: rr.RecordingStream, entity: str, value: Any) -> None:
    if value is None:
        return
    v = float(value)
    # NaN would still be a row; rerun shows it as a gap, which is what we want for "no value".
    stream.log(entity, rr.Scalars([v]))


def _series_style(stream: rr.RecordingStream, entity: str, name: str, color: tuple[int, int, int]) -> None:
    stream.log(entity, rr.SeriesLines(names=[name], colors=[color]), static=True)


# ----------------------------------------------------------------------------------------------
# static (episode) data
# ----------------------------------------------------------------------------------------------
def _legend(system: str, title: str) -> str:
    lines = [f"# {title or 'episode'}", "", f"system: `{system}`", "", "timeline `step` = plant step t.", ""]
    if system == "cart_pendulum":
        lines += [
            "- blue: plant (cart, pole); orange: MPC prediction; green: reference.",
            "- `world/*` is a drawing in screen coordinates (y = -height, so up is up).",
            "- `mpc/prediction/*`: x axis = prediction index k.",
        ]
    else:
        lines += [
            "- red: true obstacles; purple: obstacles as projected at the last prediction step;",
            "  green: reference path / point; gold: goal; blue: vehicle and trail; orange: prediction.",
            "- 2D views are y-down: the map is shown mirrored.",
        ]
    return "\n".join(lines)


def _log_static(stream: rr.RecordingStream, system: str, episode: Mapping[str, Any], title: str,
                nx: int, nu: int) -> None:
    stream.log("title", rr.TextDocument(_legend(system, title), media_type=rr.MediaType.MARKDOWN), static=True)

    for name in _names(STATE_NAMES[system], nx, "x"):
        _series_style(stream, f"plant/state/{name}", name, C_PLANT)
    for name in _names(INPUT_NAMES[system], nu, "u"):
        _series_style(stream, f"plant/input/{name}", name, C_PLANT)
    _series_style(stream, "mpc/N", "N", C_PRED)
    _series_style(stream, "mpc/solve_time_ms", "solve time [ms]", C_PRED)
    _series_style(stream, "mpc/success", "success", C_PRED)
    for part, color in C_COST.items():
        _series_style(stream, f"cost/{part}", part, color)

    if system == "cart_pendulum":
        _series_style(stream, "plant/reference/eta_r", "eta_r", C_REF)
        eta_max = float(episode.get("eta_max", 1.5))
        stream.log(
            "world/track",
            rr.LineStrips2D(
                [
                    [[-eta_max, 0.0], [eta_max, 0.0]],
                    [[-eta_max, 0.1], [-eta_max, -0.1]],
                    [[eta_max, 0.1], [eta_max, -0.1]],
                ],
                colors=[C_GREY],
                radii=[0.005],
            ),
            static=True,
        )
        return

    # collision_avoidance
    obstacles = _arr(episode.get("obstacles"))
    if obstacles is not None and obstacles.size:
        obstacles = obstacles.reshape(-1, 3)
        stream.log(
            "world/obstacles/true",
            rr.Ellipses2D(
                centers=obstacles[:, :2],
                half_sizes=np.repeat(obstacles[:, 2:3], 2, axis=1),
                colors=[C_TRUE_OBS],
                labels=[f"obstacle {i}" for i in range(len(obstacles))],
            ),
            static=True,
        )
    reference = _arr(episode.get("reference"))
    if reference is not None and reference.size >= 2:
        stream.log(
            "world/reference_path",
            rr.LineStrips2D([reference.reshape(-1, 2)], colors=[C_REF], radii=[0.03]),
            static=True,
        )
    goal = _arr(episode.get("goal"))
    if goal is not None and goal.size >= 2:
        stream.log(
            "world/goal",
            rr.Points2D([goal.reshape(-1)[:2]], radii=[0.2], colors=[C_GOAL], labels=["goal"]),
            static=True,
        )


# ----------------------------------------------------------------------------------------------
# per-step data
# ----------------------------------------------------------------------------------------------
def _log_common(stream: rr.RecordingStream, system: str, step: Mapping[str, Any]) -> None:
    x = _arr(step.get("x"))
    if x is not None:
        x = x.reshape(-1)
        for name, v in zip(_names(STATE_NAMES[system], x.size, "x"), x):
            _scalar(stream, f"plant/state/{name}", v)
    u = _arr(step.get("u"))
    if u is not None:
        u = u.reshape(-1)
        for name, v in zip(_names(INPUT_NAMES[system], u.size, "u"), u):
            _scalar(stream, f"plant/input/{name}", v)
    _scalar(stream, "mpc/N", step.get("N"))
    if step.get("solve_time_s") is not None:
        _scalar(stream, "mpc/solve_time_ms", 1e3 * float(step["solve_time_s"]))
    if step.get("success") is not None:
        _scalar(stream, "mpc/success", 1.0 if bool(step["success"]) else 0.0)
    _scalar(stream, "cost/stage", step.get("stage_cost"))
    for part in ("performance", "computation", "constraint"):
        _scalar(stream, f"cost/{part}", step.get(f"cost_{part}"))


def _pole_points(eta: float, beta: float, l: float) -> np.ndarray:
    """Pivot and tip of the pole in screen coordinates (y = -height)."""
    return np.array([[eta, 0.0], [eta + 2 * l * math.sin(beta), -2 * l * math.cos(beta)]])


def _log_cart_pendulum(stream: rr.RecordingStream, step: Mapping[str, Any], l: float) -> None:
    ref = step.get("reference")
    if ref is not None:
        ref = float(np.asarray(ref, dtype=float).reshape(-1)[0])
        _scalar(stream, "plant/reference/eta_r", ref)
        stream.log("world/reference", rr.LineStrips2D([[[ref, 0.15], [ref, -0.6]]], colors=[C_REF], radii=[0.004]))

    x = _arr(step.get("x"))
    if x is not None and x.size >= 3:
        x = x.reshape(-1)
        eta, beta = float(x[0]), float(x[2])
        stream.log("world/cart", rr.Boxes2D(centers=[[eta, 0.0]], half_sizes=[[0.1, 0.05]], colors=[C_PLANT]))
        stream.log("world/pole", rr.LineStrips2D([_pole_points(eta, beta, l)], colors=[C_PLANT], radii=[0.012]))

    x_pred = _arr(step.get("x_pred"))
    if x_pred is not None and x_pred.ndim == 2 and x_pred.shape[1] >= 3 and _finite(x_pred):
        k = np.arange(x_pred.shape[0], dtype=float)
        eta_p, beta_p = x_pred[:, 0], x_pred[:, 2]
        stream.log("mpc/prediction/eta", rr.LineStrips2D([np.c_[k, eta_p]], colors=[C_PRED], radii=[0.01]))
        stream.log("mpc/prediction/beta", rr.LineStrips2D([np.c_[k, beta_p]], colors=[C_PRED], radii=[0.01]))
        tips = np.c_[eta_p + 2 * l * np.sin(beta_p), -2 * l * np.cos(beta_p)]
        stream.log("world/prediction/pole_tip", rr.LineStrips2D([tips], colors=[C_PRED], radii=[0.005]))
        stream.log("world/prediction/cart", rr.LineStrips2D([np.c_[eta_p, np.zeros_like(eta_p)]],
                                                             colors=[C_PRED], radii=[0.008]))
    ref_pred = _arr(step.get("reference_pred"))
    if ref_pred is not None and ref_pred.size >= 1 and _finite(ref_pred):
        ref_pred = ref_pred.reshape(-1)
        k = np.arange(ref_pred.size, dtype=float)
        stream.log("mpc/prediction/eta_r", rr.LineStrips2D([np.c_[k, ref_pred]], colors=[C_REF], radii=[0.01]))


def _log_collision_avoidance(stream: rr.RecordingStream, step: Mapping[str, Any], trail: list[np.ndarray]) -> None:
    x = _arr(step.get("x"))
    if x is not None and x.size >= 2:
        x = x.reshape(-1)
        pos = x[:2].copy()
        trail.append(pos)
        stream.log("world/vehicle", rr.Points2D([pos], radii=[0.15], colors=[C_PLANT]))
        if x.size >= 3:
            heading = 0.6 * np.array([math.cos(x[2]), math.sin(x[2])])
            stream.log("world/vehicle/heading", rr.Arrows2D(origins=[pos], vectors=[heading], colors=[C_PLANT]))
        if len(trail) >= 2:
            stream.log("world/trail", rr.LineStrips2D([np.asarray(trail)], colors=[C_PLANT], radii=[0.03]))
        else:
            stream.log("world/trail", rr.LineStrips2D([np.asarray([pos, pos])], colors=[C_PLANT], radii=[0.03]))

    x_pred = _arr(step.get("x_pred"))
    if x_pred is not None and x_pred.ndim == 2 and x_pred.shape[1] >= 2 and _finite(x_pred[:, :2]):
        stream.log("world/prediction", rr.LineStrips2D([x_pred[:, :2]], colors=[C_PRED], radii=[0.04]))

    ref_pt = _arr(step.get("reference_point"))
    if ref_pt is not None and ref_pt.size >= 2:
        stream.log("world/reference_point", rr.Points2D([ref_pt.reshape(-1)[:2]], radii=[0.1], colors=[C_REF]))

    proj = _arr(step.get("projected_obstacles"))
    if proj is not None and proj.size:
        if proj.ndim == 2:  # (n, 3): a single prediction step
            proj = proj[None]
        last = proj[-1].reshape(-1, 3)
        stream.log(
            "world/obstacles/projected",
            rr.Ellipses2D(
                centers=last[:, :2],
                half_sizes=np.repeat(last[:, 2:3], 2, axis=1),
                colors=[C_PROJ_OBS],
            ),
        )
        if proj.shape[0] >= 2:
            drift = [proj[:, j, :2] for j in range(proj.shape[1])]
            stream.log("world/obstacles/projection_drift", rr.LineStrips2D(drift, colors=[C_PROJ_OBS], radii=[0.02]))


# ----------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------
def record_episode(
    path: str | Path,
    system: str,
    steps: list[dict],
    episode: dict,
    title: str = "",
) -> Path:
    """Write one episode to the rerun recording ``path`` (an ``.rrd`` file) and return its path.

    ``steps`` holds one dict per plant step (see the module docstring for keys and entities);
    missing optional keys are skipped, unknown keys ignored. The file is first written to a
    temporary file next to ``path`` and then renamed, so a reader never sees a half-written file.
    """
    if system not in SYSTEMS:
        raise ValueError(f"unknown system {system!r}, expected one of {SYSTEMS}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    episode = dict(episode or {})
    l = float(episode.get("l", POLE_HALF_LENGTH))

    nx = max((np.size(s["x"]) for s in steps if s.get("x") is not None), default=len(STATE_NAMES[system]))
    nu = max((np.size(s["u"]) for s in steps if s.get("u") is not None), default=len(INPUT_NAMES[system]))

    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    stream = rr.RecordingStream(f"ahmpc_{system}", recording_id=uuid.uuid4(), make_default=False,
                                make_thread_default=False)
    try:
        stream.set_log_tick_enabled(False)
        stream.set_log_time_enabled(False)
        stream.save(tmp)
        if title:
            stream.send_recording_name(title)
        _log_static(stream, system, episode, title, nx, nu)
        trail: list[np.ndarray] = []
        for i, step in enumerate(steps):
            stream.set_time("step", sequence=int(step.get("t", i)))
            _log_common(stream, system, step)
            if system == "cart_pendulum":
                _log_cart_pendulum(stream, step, l)
            else:
                _log_collision_avoidance(stream, step, trail)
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
