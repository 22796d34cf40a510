"""Global objects of the M3DSG: the node o_i = {ID, C, P, B, PC, V, R} of paper 3.2 and its point cloud.

An object keeps its world points voxel down-sampled and capped, the centre P
and bounds B derived from them, and a KD-tree over them built on first use
for the overlap test; replacing the points resets all three. How detections
are matched to objects and merged into them is in ``_association``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..perception import voxel_downsample
from ..perception._rows import column_summary

Box = tuple[int, int, int, int]
"""Pixel box (x0, y0, x1, y1) of a mask in one frame, x1/y1 exclusive."""


@dataclass
class GraphObject:
    """A node o_i of the scene graph: {ID, C, P, B, PC, V, R} of paper 3.2 plus its detection history."""

    object_id: int
    category: str
    """Majority vote of ``category_votes`` (ties: the category voted first)."""
    points: np.ndarray
    """float32 [N, 3] world points (m), voxel down-sampled."""
    feature: np.ndarray | None = None
    """float32 [D] L2-normalised mean of the detections' features, weighted by count; None if none had one."""
    room: str | None = None
    num_detections: int = 1
    frame_ids: list[int] = field(default_factory=list)
    """Frames it was detected in, sorted."""
    boxes: dict[int, Box] = field(default_factory=dict)
    """Pixel box of its mask in each frame it was detected in."""
    category_votes: dict[str, int] = field(default_factory=dict)
    room_votes: dict[str, int] = field(default_factory=dict)
    first_step: int = 0
    """Index of the replay step (frames added so far) at which it was first detected."""
    center: np.ndarray = field(init=False)
    """P: mean of the points, float64 [3] (m)."""
    bbox_min: np.ndarray = field(init=False)
    bbox_max: np.ndarray = field(init=False)
    """B: axis-aligned bounds of the points, float64 [3] (m)."""
    _tree: cKDTree | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.set_points(self.points)

    def set_points(self, points: np.ndarray) -> None:
        """Replace the points and recompute centre and bounds (the KD-tree is rebuilt on next use)."""
        self.points = np.ascontiguousarray(points, dtype=np.float32)
        self.center, self.bbox_min, self.bbox_max = column_summary(self.points)
        self._tree = None

    @property
    def tree(self) -> cKDTree:
        """KD-tree over the points, built on first use after the points last changed."""
        if self._tree is None:
            self._tree = cKDTree(self.points, balanced_tree=False, compact_nodes=False)  # faster to build
        return self._tree


def merged_points(
    points: np.ndarray, new_points: np.ndarray, voxel_size: float, max_points: int
) -> np.ndarray:
    """Union of two point sets, voxel down-sampled; the voxel doubles until at most ``max_points`` remain."""
    return capped_points(
        voxel_downsample(np.concatenate([points, new_points]), voxel_size), voxel_size, max_points
    )


def capped_points(points: np.ndarray, voxel_size: float, max_points: int) -> np.ndarray:
    """Points down-sampled at ``voxel_size`` (:func:`merged_points`' union), the voxel doubling until at most
    ``max_points`` remain."""
    while len(points) > max_points:
        voxel_size *= 2.0
        points = voxel_downsample(points, voxel_size)
    return points
