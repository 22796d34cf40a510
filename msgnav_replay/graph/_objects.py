"""Global objects of the M3DSG and the geometry of matching and merging them (paper 3.2, eq. 2, after
ConceptGraphs).

A detection matches an object by spatial overlap (the fraction of its
points within one voxel of the object's points, after a bounding-box
pre-check) and semantic similarity (category agreement, and visual feature
cosine when both have features). A matched detection is merged into the
object: points united and voxel down-sampled, category by vote, detection
counts added, features averaged weighted by count.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..perception import voxel_downsample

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

    def __post_init__(self) -> None:
        self.set_points(self.points)

    def set_points(self, points: np.ndarray) -> None:
        """Replace the points and recompute centre and bounds."""
        self.points = np.ascontiguousarray(points, dtype=np.float32)
        self.center = self.points.mean(axis=0, dtype=np.float64)
        self.bbox_min = self.points.min(axis=0).astype(np.float64)
        self.bbox_max = self.points.max(axis=0).astype(np.float64)


def majority(votes: dict[str, int]) -> str | None:
    """The key with the most votes; ties go to the first key inserted (the earliest vote)."""
    return max(votes, key=votes.__getitem__) if votes else None


def boxes_intersect(
    det_min: np.ndarray, det_max: np.ndarray, obj_min: np.ndarray, obj_max: np.ndarray, margin: float
) -> np.ndarray:
    """Axis-aligned boxes closer than ``margin`` on every axis: det_min <= obj_max + m and obj_min <=
    det_max + m.

    ``obj_min``/``obj_max`` are [M, 3]; returns bool [M]."""
    return np.all((det_min <= obj_max + margin) & (obj_min <= det_max + margin), axis=1)


def point_overlap(points: np.ndarray, tree: cKDTree, radius: float) -> float:
    """Fraction of ``points`` with a neighbour in ``tree`` at distance <= radius: |{p : min_q |p - q| <= r}|
    / |P|."""
    if len(points) == 0:
        return 0.0
    distances, _ = tree.query(points, k=1, distance_upper_bound=radius * (1 + 1e-6))
    return float(np.count_nonzero(np.isfinite(distances))) / len(points)


def point_overlap_reference(points: np.ndarray, other: np.ndarray, radius: float) -> float:
    """The same fraction by brute force over every pair of points (the literal definition, O(|P| |Q|))."""
    if len(points) == 0 or len(other) == 0:
        return 0.0
    squared = ((points[:, None, :].astype(np.float64) - other[None, :, :]) ** 2).sum(axis=2)
    return float(np.mean(squared.min(axis=1) <= (radius * (1 + 1e-6)) ** 2))


def semantic_similarity(
    category: str, feature: np.ndarray | None, other_category: str, other_feature: np.ndarray | None
) -> float:
    """s = [c = c'] without features; s = ([c = c'] + cos(v, v')) / 2 when both have one (features
    L2-normalised)."""
    same = 1.0 if category == other_category else 0.0
    if feature is None or other_feature is None:
        return same
    return 0.5 * (same + float(np.dot(feature, other_feature)))


def merged_points(
    points: np.ndarray, new_points: np.ndarray, voxel_size: float, max_points: int
) -> np.ndarray:
    """Union of two point sets, voxel down-sampled; the voxel doubles until at most ``max_points`` remain."""
    union = voxel_downsample(np.concatenate([points, new_points]), voxel_size)
    while len(union) > max_points:
        voxel_size *= 2.0
        union = voxel_downsample(union, voxel_size)
    return union


def averaged_feature(
    feature: np.ndarray | None, count: int, other: np.ndarray | None, other_count: int
) -> np.ndarray | None:
    """v = normalise((n v + n' v') / (n + n')); the one that exists if only one does."""
    if feature is None or other is None:
        return feature if other is None else other
    mean = (feature.astype(np.float64) * count + other.astype(np.float64) * other_count) / (
        count + other_count
    )
    norm = np.linalg.norm(mean)
    return (mean / norm).astype(np.float32) if norm > 0 else None


def union_box(box: Box, other: Box) -> Box:
    return min(box[0], other[0]), min(box[1], other[1]), max(box[2], other[2]), max(box[3], other[3])


def absorb(target: GraphObject, source: GraphObject, *, voxel_size: float, max_points: int) -> None:
    """Merge ``source`` into ``target`` in place: points, votes, counts, feature, frames, boxes, first
    step."""
    target.set_points(merged_points(target.points, source.points, voxel_size, max_points))
    target.feature = averaged_feature(
        target.feature, target.num_detections, source.feature, source.num_detections
    )
    target.num_detections += source.num_detections
    for category, count in source.category_votes.items():
        target.category_votes[category] = target.category_votes.get(category, 0) + count
    for room, count in source.room_votes.items():
        target.room_votes[room] = target.room_votes.get(room, 0) + count
    target.category = majority(target.category_votes) or target.category
    target.room = majority(target.room_votes)
    for frame_id, box in source.boxes.items():
        target.boxes[frame_id] = union_box(target.boxes[frame_id], box) if frame_id in target.boxes else box
    target.frame_ids = sorted(target.boxes)
    target.first_step = min(target.first_step, source.first_step)
