"""What a source hands the pipeline for one scene (:class:`SceneSource`), and how it reports bad input.

A source (the synthetic apartments, a ScanNet scan, an HM3D scene) reads or
makes its scene and hands over:

- ``mesh``: a :class:`SceneMesh` in the format's y-up world (metres) with the
  instance id of every triangle and its colour model (a shading called with the
  hit triangles and barycentric coordinates);
- ``objects``: one :class:`ObjectAnnotation` per instance id (category, room or
  None, axis-aligned box and centre in the y-up world, optional colour name and
  supporting object for descriptions, and whether it may be a goal);
- optionally a ``recording`` (:class:`Recording`): frames with camera-to-world
  poses (OpenCV axes, y-up world) and intrinsics at the output size, and a
  loader of their images. Stations are then grouped from the trajectory and the
  recorded order becomes each subtask's route; without one, stations are placed
  on the navigable floor and their views rendered from the mesh;
- optionally its own nav map (one it knows exactly) and station candidates,
  and how to name the room at a floor position;
- optionally its own episodes (:class:`GivenEpisode`, GOAT-Bench's): a start
  pose and subtasks with their targets, goal viewpoints, description text and
  image-goal camera. The pipeline then places a station at each start, routes
  each subtask over the nav graph and renders the image goals, instead of
  planning episodes from the annotations.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .._types import DatasetError, NavMap
from ._mesh import SceneMesh
from ._render import Camera

STRUCTURE_WORDS = frozenset({"wall", "walls", "floor", "ceiling"})
"""A category whose last word is one of these is structure (wall, shower wall, closet ceiling...)."""


def is_structure(category: str) -> bool:
    """Walls, floors and ceilings (any category whose last word names one)."""
    words = category.split()
    return bool(words) and words[-1] in STRUCTURE_WORDS


class SourceError(DatasetError):
    """Bad or partial input of a source, located by file (and field): ``file[ field F]: message``."""


@dataclass(frozen=True)
class ObjectAnnotation:
    """A ground-truth object instance as the pipeline needs it (``objects.parquet`` and episodes)."""

    instance_id: int
    """>= 1; the value of its triangles in ``SceneMesh.instance`` and of its pixels in instance images."""
    category: str
    room: str | None
    bbox_min: np.ndarray
    bbox_max: np.ndarray
    """float64 [3] axis-aligned box in the y-up world (m)."""
    colour_name: str | None = None
    """A colour word for descriptions ('the red armchair'), when the source knows one."""
    parent_id: int | None = None
    """The object it stands on, when the source knows it."""
    targetable: bool = True
    """False for structure (walls, floors, ceilings): listed, never a goal."""
    description: str | None = None
    """The source's own description of the instance (objects.parquet); None: generated (``describe``)."""

    @property
    def center(self) -> np.ndarray:
        """The box centre (bbox_min + bbox_max) / 2."""
        return (self.bbox_min + self.bbox_max) / 2.0


@dataclass(frozen=True)
class RecordedImages:
    """One recorded frame's images at the output size."""

    rgb: np.ndarray
    """uint8 [H, W, 3] RGB."""
    depth: np.ndarray
    """uint16 [H, W] z-depth, stored value / ``Recording.depth_scale`` = metres, 0 = no measurement."""
    instances: np.ndarray | None
    """uint16 [H, W] instance ids (0 = none), or None to render them from the mesh."""


@dataclass(frozen=True)
class RecordedFrame:
    """A recorded view: its id, time, pose and intrinsics at the output size."""

    frame_id: int
    """Unique in the scene (ScanNet: the frame index of the export)."""
    time: float
    """Increasing along the recording (any unit: the grouping window is in the same unit)."""
    pose: np.ndarray
    """float64 [4, 4] camera-to-world, OpenCV axes, y-up world."""
    fx: float
    fy: float
    cx: float
    cy: float


@dataclass(frozen=True)
class Recording:
    """A recorded trajectory: frames in recorded order and how to load their images."""

    frames: tuple[RecordedFrame, ...]
    width: int
    height: int
    depth_scale: float
    load: Callable[[RecordedFrame], RecordedImages]
    station_window: float
    """A station groups frames within this time of its first frame (``RecordedFrame.time`` units)."""


@dataclass(frozen=True)
class GivenSubtask:
    """A subtask a source brings, with its targets and where success is measured."""

    goal_type: str
    """object, description or image."""
    category: str
    target_ids: tuple[int, ...]
    """Instances of ``objects`` that satisfy the goal (an object goal: every instance of its category)."""
    viewpoints: np.ndarray
    """float64 [N >= 1, 3] goal viewpoints on the scene's floor (snapped onto the nav map if a fraction
    of a cell off it)."""
    text: str | None = None
    """The description (description goals)."""
    image_camera: Camera | None = None
    """The camera the goal picture is rendered from (image goals)."""


@dataclass(frozen=True)
class GivenEpisode:
    """An episode a source brings: where the agent starts and its subtasks in order."""

    episode_id: str
    start: np.ndarray
    """float64 [2] (x, z) of the start on the floor; it becomes a station."""
    start_yaw_deg: float
    """Heading of the start (0 = +z, 90 = +x); the start station's views centre on it."""
    subtasks: tuple[GivenSubtask, ...]


@dataclass(frozen=True)
class SceneSource:
    """One scene as a source hands it to the pipeline (see the module docstring)."""

    scene_id: str
    mesh: SceneMesh
    objects: tuple[ObjectAnnotation, ...]
    stream: int
    """Key of the scene's random streams: draws come from numpy Generators seeded by (seed, stream, stage)."""
    recording: Recording | None = None
    navmap: NavMap | None = None
    """None: computed from the mesh."""
    station_candidates: np.ndarray | None = None
    """(x, z) [N, 2] where stations may go when there is no recording; None: a grid over the floor."""
    room_of: Callable[[float, float], str | None] = field(default=lambda x, z: None)
    """The room at a floor position (x, z), or None."""
    novel_categories: frozenset[str] = frozenset()
    """Categories outside the initial vocabulary that episodes target at ``novel_goal_fraction``."""
    notes: tuple[str, ...] = ()
    """What the summary should say about this scene's input (missing optional files, fallbacks)."""
    skipped_frames: dict[str, int] = field(default_factory=dict)
    """Recorded frames not imported, by reason."""
    episodes: tuple[GivenEpisode, ...] | None = None
    """The source's own episodes (no recording then); None: planned from the annotations."""
    dropped_targets: int = 0
    """Instances the source left out of its episodes' object goals (no goal view point on the floor)."""
