"""Typed records of a replay dataset (DESIGN.md section 3).

Arrays are numpy: positions are float64 ``[3]`` in metres (world frame,
y-up), poses float64 ``[4, 4]`` camera-to-world with OpenCV camera axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DatasetError  # noqa: F401 (re-exported: the dataset package names it)
from ._schema import DEFAULT_CAMERA_HEIGHT, GoalType


@dataclass(frozen=True)
class DatasetInfo:
    """The contents of ``dataset.json``."""

    name: str
    success_distance: float
    """Success if the geodesic distance to the nearest goal viewpoint is below this (m)."""
    scenes: tuple[str, ...]
    camera_height: float = DEFAULT_CAMERA_HEIGHT
    """Camera height above the floor (m) of the recorded views and goal viewpoints."""
    license: str | None = None
    source: str | None = None


@dataclass(frozen=True)
class Station:
    """Where the agent stood: a node of the nav graph."""

    station_id: int
    position: np.ndarray
    """Agent base on the floor, world frame (m)."""
    neighbors: tuple[int, ...]


@dataclass(frozen=True)
class FrameRecord:
    """One recorded RGB-D view: metadata only, images are loaded on demand."""

    frame_id: int
    station_id: int
    rgb: str
    depth: str
    instances: str | None
    """Paths relative to the scene folder."""
    pose: np.ndarray
    """4x4 camera-to-world, OpenCV axes."""
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    depth_scale: float
    """Stored depth value / depth_scale = metres; 0 means the frame has no depth."""

    @property
    def intrinsics(self) -> np.ndarray:
        """K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Frame:
    """A frame's record with its images loaded."""

    record: FrameRecord
    rgb: np.ndarray
    """uint8 [H, W, 3], RGB order."""
    depth: np.ndarray | None
    """float32 [H, W] metres, 0 where invalid; None when the frame has no depth."""
    instances: np.ndarray | None
    """uint16 [H, W] ground-truth instance ids (0 = none), when recorded."""

    @property
    def frame_id(self) -> int:
        return self.record.frame_id


@dataclass(frozen=True)
class ObjectRecord:
    """A ground-truth object instance (``objects.parquet``)."""

    instance_id: int
    category: str
    room: str | None
    center: np.ndarray
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    description: str | None = None


@dataclass(frozen=True)
class NavMap:
    """Navigable floor cells. Cell [row, col] covers
    x in [origin[0] + col*res, origin[0] + (col+1)*res) and
    z in [origin[1] + row*res, origin[1] + (row+1)*res)."""

    navigable: np.ndarray
    """bool [H, W]."""
    origin: np.ndarray
    """float64 [2]: (x, z) of cell [0, 0]'s corner (m)."""
    resolution: float
    """metres per cell."""
    floor_y: float

    def world_to_cell(self, xz: np.ndarray) -> np.ndarray:
        """(row, col) = floor((z - origin_z) / res), floor((x - origin_x) / res); int64 [..., 2]."""
        xz = np.asarray(xz, dtype=np.float64)
        col = np.floor((xz[..., 0] - self.origin[0]) / self.resolution)
        row = np.floor((xz[..., 1] - self.origin[1]) / self.resolution)
        return np.stack([row, col], axis=-1).astype(np.int64)

    def cell_to_world(self, cells: np.ndarray) -> np.ndarray:
        """Cell centre (x, z) = origin + ((col, row) + 0.5) * res; float64 [..., 2]."""
        cells = np.asarray(cells, dtype=np.float64)
        x = self.origin[0] + (cells[..., 1] + 0.5) * self.resolution
        z = self.origin[1] + (cells[..., 0] + 0.5) * self.resolution
        return np.stack([x, z], axis=-1)

    def in_bounds(self, cells: np.ndarray) -> np.ndarray:
        cells = np.asarray(cells)
        h, w = self.navigable.shape
        return (cells[..., 0] >= 0) & (cells[..., 0] < h) & (cells[..., 1] >= 0) & (cells[..., 1] < w)

    def is_navigable(self, xz: np.ndarray) -> np.ndarray:
        """True where the (x, z) positions fall on a navigable cell; False off the map."""
        cells = self.world_to_cell(xz)
        inside = self.in_bounds(cells)
        result = np.zeros(inside.shape, dtype=bool)
        result[inside] = self.navigable[cells[inside][:, 0], cells[inside][:, 1]]
        return result


@dataclass(frozen=True)
class Goal:
    """What to find. ``category`` is ground truth kept for analysis; the agent is
    given only the category (object), the text (description) or the image (image)."""

    type: GoalType
    category: str
    text: str | None = None
    image: str | None = None
    """Image-goal path relative to the dataset folder."""


@dataclass(frozen=True)
class Subtask:
    goal: Goal
    target_ids: tuple[int, ...]
    """Instances of objects.parquet that satisfy the goal."""
    viewpoints: np.ndarray
    """float64 [N, 3] navigable positions (floor y) from which the target is well seen."""
    route: tuple[int, ...] | None = None
    """Recorded station sequence for open-loop replay."""


@dataclass(frozen=True)
class Episode:
    """A lifelong episode: the scene graph persists across its subtasks."""

    episode_id: str
    scene: str
    start_station: int
    subtasks: tuple[Subtask, ...] = field(default_factory=tuple)
