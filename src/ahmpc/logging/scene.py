"""What an episode recording shows, described without any recording library.

A plant describes its own picture (:meth:`ahmpc.envs.plant.PlantEnv.recording_scene` for
the static part, :meth:`~ahmpc.envs.plant.PlantEnv.recording_frame` for one step) with the
primitives below; :mod:`ahmpc.logging.rerun` turns them into rerun archetypes and knows
nothing about the systems. Coordinates are 2D; entity paths are written without the
leading ``/``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Color = tuple[int, int, int]

# colours (RGB) shared by every system's drawing
C_PLANT: Color = (31, 119, 180)
C_PRED: Color = (255, 127, 14)
C_REF: Color = (44, 160, 44)
C_TRUE_OBS: Color = (214, 39, 40)
C_PROJ_OBS: Color = (148, 103, 189)
C_GOAL: Color = (255, 215, 0)
C_GREY: Color = (127, 127, 127)


@dataclass(frozen=True)
class Lines:
    """Line strips, each an ``(n, 2)`` array of points."""

    strips: list[np.ndarray]
    color: Color
    radius: float


@dataclass(frozen=True)
class Points:
    points: np.ndarray  # (n, 2)
    color: Color
    radius: float
    labels: list[str] | None = None


@dataclass(frozen=True)
class Circles:
    centers: np.ndarray  # (n, 2)
    radii: np.ndarray  # (n,)
    color: Color
    labels: list[str] | None = None


@dataclass(frozen=True)
class Boxes:
    centers: np.ndarray  # (n, 2)
    half_sizes: np.ndarray  # (n, 2)
    color: Color


@dataclass(frozen=True)
class Arrows:
    origins: np.ndarray  # (n, 2)
    vectors: np.ndarray  # (n, 2)
    color: Color


Primitive = Lines | Points | Circles | Boxes | Arrows


@dataclass(frozen=True)
class Scene:
    """The static part of a recording of one episode.

    Attributes:
        system: system key (names the recording's application id).
        state_names, input_names: entity names of ``plant/state/*`` and ``plant/input/*``.
        legend: Markdown lines of the recording's legend (after the title).
        series: extra per-step scalar series, entity -> (display name, colour).
        static: static drawing, entity -> primitive (track, true obstacles, path, goal).
    """

    system: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    legend: tuple[str, ...] = ()
    series: dict[str, tuple[str, Color]] = field(default_factory=dict)
    static: dict[str, Primitive] = field(default_factory=dict)


@dataclass(frozen=True)
class FrameDrawing:
    """The system-specific part of one recorded step: scalar series and drawing."""

    series: dict[str, float] = field(default_factory=dict)
    drawing: dict[str, Primitive] = field(default_factory=dict)


def finite(a: np.ndarray | None) -> bool:
    """A non-empty array without NaN/inf (a failed solve's prediction is all NaN)."""
    return a is not None and np.size(a) > 0 and bool(np.all(np.isfinite(a)))
