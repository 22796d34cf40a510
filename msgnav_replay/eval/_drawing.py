"""Geometry of the report's drawings; ``templates/maps.svg.j2`` turns it into SVG (DESIGN.md section 6).

A top-down map shows the floor plane (x to the right, z down, as the nav map's columns and rows) in world
metres through the SVG viewBox (:class:`MapFrame`); grids laid on the floor (the nav map, explored-area
snapshots) are PNG images stretched over their extent (:class:`Raster`), written as files by the caller
(``href_of``: PNG bytes to the address a page refers to them by). The SR-versus-threshold curve (paper
Table 5) is laid out in pixels (:class:`ThresholdCurve`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from ..dataset import NavMap
from ._metrics import SR_THRESHOLDS, threshold_key
from ._records import (
    EXPLORED_FREE,
    EXPLORED_OBSTACLE,
    ExploredSnapshot,
    RecordError,
    SubtaskTrace,
    TraceObject,
    VVDTrace,
)

NAVMAP_MAX_SIDE = 480
"""Nav maps are drawn downsampled so neither side exceeds this many pixels."""

MAP_MARGIN_M = 0.5
"""Margin (m) around everything a map draws."""

GOAL_TYPE_COLOURS = {"object": "#e67e22", "description": "#27ae60", "image": "#8e44ad"}
"""Curve colours per goal type (other goal types grey, overall dark blue)."""

_VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64
)


def score_color(score: float) -> str:
    """Viridis-like colour of a visibility score in [0, 1] (dark purple 0 -> yellow 1), as ``#rrggbb``."""
    position = min(max(float(score), 0.0), 1.0) * (len(_VIRIDIS) - 1)
    low = min(int(position), len(_VIRIDIS) - 2)
    rgb = _VIRIDIS[low] + (position - low) * (_VIRIDIS[low + 1] - _VIRIDIS[low])
    return "#" + "".join(f"{round(c):02x}" for c in rgb)


def svg_number(value: float | int) -> str:
    """A size for an SVG attribute: an integer as it is, a float to 3 significant digits (a map's markers
    are sized in its 1% unit, so 0.1% of the map)."""
    return f"{value:.3g}" if isinstance(value, float) else str(value)


def svg_coordinate(value: float) -> str:
    """A floor coordinate (m) for an SVG attribute, to the centimetre without trailing zeros:
    4.617 -> ``4.62``, 2.0 -> ``2``, -0.001 -> ``0``."""
    text = f"{value:.2f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def floor_point(position: Sequence[float]) -> str:
    """A world position [x, y, z] as the map point ``x,z`` (:func:`svg_coordinate` each)."""
    return f"{svg_coordinate(position[0])},{svg_coordinate(position[2])}"


def star_points(x: float, z: float, radius: float) -> str:
    """The ``points`` of a five-pointed star centred on (x, z): outer radius ``radius``, inner 0.45 of it,
    the first tip straight up (towards -z)."""
    angles = np.pi / 2 + np.arange(10) * np.pi / 5
    radii = np.where(np.arange(10) % 2 == 0, radius, radius * 0.45)
    return " ".join(
        f"{x + r * np.cos(a):.2f},{z - r * np.sin(a):.2f}" for a, r in zip(angles, radii, strict=True)
    )


def lowest_score_first(scores: Sequence[float]) -> list[int]:
    """Indices of the scores from lowest to highest, ties in order: the best is drawn last, on top."""
    return np.argsort(scores, kind="stable").tolist()


# A map's many markers are written as data (a list per kind, JSON in the marker group's ``data-marks``) that
# the page's script draws (``templates/page.js``): each costs its page its numbers and name, not its markup.


def hundredths(value: float) -> float:
    """A number for a marker's data, rounded to 2 decimals (a floor coordinate in metres to the centimetre, a
    visibility score), never -0.0: 4.617 -> 4.62, -0.001 -> 0.0."""
    return round(float(value), 2) + 0.0


def object_marks(objects: Sequence[TraceObject], target_ids: Sequence[int]) -> list[list]:
    """The graph objects that match no target instance as ``[id, x, z, category]`` (the targets are drawn
    as stars by the template)."""
    return [
        [o.object_id, hundredths(o.position[0]), hundredths(o.position[2]), o.category]
        for o in objects
        if o.matched_instance_id is None or o.matched_instance_id not in target_ids
    ]


def vvd_marks(vvd: VVDTrace) -> list[list]:
    """VVD's candidates, lowest score first (:func:`lowest_score_first`), as ``[x, z, score, colour, snapped,
    chosen]``: the score to 2 decimals, its :func:`score_color`, 1 for a candidate moved to the nav map (the
    last ``vvd.snapped``) and for the chosen one, else 0."""
    first_snapped = len(vvd.candidates) - vvd.snapped
    return [
        [
            hundredths(vvd.candidates[i][0]),
            hundredths(vvd.candidates[i][2]),
            hundredths(vvd.scores[i]),
            score_color(vvd.scores[i]),
            int(i >= first_snapped),
            int(i == vvd.chosen),
        ]
        for i in lowest_score_first(vvd.scores)
    ]


@dataclass(frozen=True)
class Raster:
    """A grid laid on the floor: a PNG stretched over x in [x, x + width], z in [y, y + height] (m)."""

    x: float
    y: float
    width: float
    height: float
    href: str
    """Where the page finds the PNG (a file beside it)."""
    id: str | None = None
    """Element id, for an image drawn once and referenced by ``<use>``."""


PngHref = Callable[[bytes], str]
"""Stores a PNG's bytes and returns the address a page refers to it by."""


def world_raster(
    pixels: np.ndarray,
    origin: Sequence[float],
    cells: tuple[int, int],
    resolution: float,
    href_of: PngHref,
    *,
    id: str | None = None,
) -> Raster:
    """A grid's image with its corner at ``origin`` (x, z): ``cells`` (rows, cols) of ``resolution`` m each,
    whatever resolution ``pixels`` has, stored as a PNG by ``href_of``."""
    height, width = cells
    return Raster(
        x=float(origin[0]),
        y=float(origin[1]),
        width=float(width * resolution),
        height=float(height * resolution),
        href=href_of(png_bytes(pixels)),
        id=id,
    )


def navmap_raster(navmap: NavMap, id: str, href_of: PngHref) -> Raster:
    """The nav map, navigable light and the rest grey, downsampled to at most NAVMAP_MAX_SIDE pixels."""
    navigable = np.asarray(navmap.navigable, dtype=bool)
    step = max(1, math.ceil(max(navigable.shape) / NAVMAP_MAX_SIDE))
    shown = navigable[::step, ::step]
    pixels = np.where(shown[..., None], np.uint8(236), np.uint8(170)).repeat(3, axis=2)
    return world_raster(pixels, navmap.origin, navigable.shape, navmap.resolution, href_of, id=id)


def snapshot_raster(snapshot: ExploredSnapshot, href_of: PngHref) -> Raster:
    """The explored grid as a translucent image (free cells blue, obstacles dark, unknown clear)."""
    grid = snapshot.grid()
    bgra = np.zeros((*grid.shape, 4), dtype=np.uint8)  # OpenCV's channel order
    bgra[grid == EXPLORED_FREE] = (235, 170, 90, 110)
    bgra[grid == EXPLORED_OBSTACLE] = (60, 60, 60, 220)
    return world_raster(bgra, snapshot.origin, grid.shape, snapshot.resolution, href_of)


def png_bytes(image: np.ndarray) -> bytes:
    """An image (grey, BGR or BGRA) encoded as PNG at zlib's highest compression (the rasters are small
    and few: a third smaller than at the default level, for a millisecond each)."""
    ok, encoded = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:
        raise RecordError(None, "PNG encoding failed", field="image")
    return encoded.tobytes()


@dataclass(frozen=True)
class MapFrame:
    """The floor area a map shows, (x0, z0) to (x0 + width, z0 + height) in metres, ``width_px`` wide."""

    x0: float
    z0: float
    width: float
    height: float
    width_px: int

    @property
    def height_px(self) -> int:
        """Pixel height keeping the aspect ratio: max(1, round(width_px * height / width))."""
        return max(1, round(self.width_px * self.height / self.width))

    @property
    def unit(self) -> float:
        """1% of the map's longer side (m): the scale of its markers."""
        return max(self.width, self.height) / 100


def map_frame(trace: SubtaskTrace, navmap: NavMap | None, width_px: int) -> MapFrame:
    """The frame of a subtask's maps: everything drawn plus MAP_MARGIN_M, the nav map and snapshot bounds
    included, at least 1 m a side."""
    points = [
        trace.start_position,
        trace.final_position,
        *trace.path,
        *trace.viewpoints,
        *(o.position for o in trace.objects),
        *(f for s in trace.steps for f in s.frontiers),
    ]
    if trace.vvd:
        points += trace.vvd.candidates
    corners = [np.asarray([[p[0], p[2]] for p in points], dtype=np.float64).reshape(-1, 2)]
    if navmap is not None:
        corners.append(_grid_corners(navmap.origin, navmap.navigable.shape, navmap.resolution))
    for snapshot in trace.explored:
        corners.append(_grid_corners(snapshot.origin, snapshot.grid().shape, snapshot.resolution))
    everything = np.concatenate(corners)
    low, high = everything.min(axis=0) - MAP_MARGIN_M, everything.max(axis=0) + MAP_MARGIN_M
    size = np.maximum(high - low, 1.0)
    return MapFrame(float(low[0]), float(low[1]), float(size[0]), float(size[1]), width_px)


def _grid_corners(origin: Sequence[float], shape: tuple[int, ...], resolution: float) -> np.ndarray:
    """(x, z) of a grid's two opposite corners: origin and origin + (cols, rows) * resolution."""
    corner = np.asarray(origin, dtype=np.float64)
    height, width = shape[:2]
    return np.stack([corner, corner + np.array([width, height]) * resolution])


@dataclass(frozen=True)
class CurvePoint:
    x: float
    y: float
    threshold: float
    """Success threshold (m)."""
    rate: float
    """SR at that threshold, in [0, 1]."""


@dataclass(frozen=True)
class CurveSeries:
    name: str
    colour: str
    points: list[CurvePoint]
    legend_y: int


@dataclass(frozen=True)
class ThresholdCurve:
    """The SR-versus-threshold plot laid out in pixels: the plot box, its ticks, the run's success
    distance and one series overall and per goal type with subtasks."""

    width_px: int
    height_px: int
    left: int
    top: int
    plot_width: int
    plot_height: int
    rate_ticks: list[tuple[str, float]]
    """(label, y) of the SR ticks 0, 20, ..., 100 %."""
    threshold_ticks: list[tuple[str, float]]
    """(label, x) of each threshold."""
    run_distance: float | None
    """The run's success distance (m) when it lies on the axis, else None."""
    run_distance_x: float | None
    series: list[CurveSeries]


def threshold_curve(summary: dict, width_px: int = 520, height_px: int = 260) -> ThresholdCurve:
    """Layout of SR (%) against the success threshold (m), overall and per goal type (paper Table 5).

    A threshold t and a rate r sit at x = left + (t - t_min) / (t_max - t_min) * plot_width,
    y = top + (1 - r) * plot_height.
    """
    left, right, top, bottom = 48, 110, 12, 36
    plot_w, plot_h = width_px - left - right, height_px - top - bottom
    groups = [("overall", summary["sr_at_threshold"], "#2c3e50")]
    groups += [
        (g, v["sr_at_threshold"], GOAL_TYPE_COLOURS.get(g, "#7f8c8d"))
        for g, v in summary["by_goal_type"].items()
        if v["subtasks"]
    ]
    thresholds = sorted(float(k) for k in summary["sr_at_threshold"]) or list(SR_THRESHOLDS)
    low = thresholds[0]
    high = max(thresholds[-1], low + 1e-6)

    def x_of(threshold: float) -> float:
        return left + (threshold - low) / (high - low) * plot_w

    def y_of(rate: float) -> float:
        return top + (1 - rate) * plot_h

    series = []
    for row, (name, rates, colour) in enumerate(groups):
        points = [(t, rates.get(threshold_key(t))) for t in thresholds]
        series.append(
            CurveSeries(
                name=name,
                colour=colour,
                points=[CurvePoint(x_of(t), y_of(r), t, r) for t, r in points if r is not None],
                legend_y=top + 14 + row * 18,
            )
        )
    run_distance = summary.get("success_distance")
    on_axis = run_distance is not None and low <= run_distance <= high
    return ThresholdCurve(
        width_px=width_px,
        height_px=height_px,
        left=left,
        top=top,
        plot_width=plot_w,
        plot_height=plot_h,
        rate_ticks=[(str(tick), y_of(tick / 100)) for tick in range(0, 101, 20)],
        threshold_ticks=[(f"{t:g}", x_of(t)) for t in thresholds],
        run_distance=run_distance if on_axis else None,
        run_distance_x=x_of(run_distance) if on_axis else None,
        series=series,
    )
