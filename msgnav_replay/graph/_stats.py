"""Statistics of a scene graph and, where ground truth exists, the quality of its object association.

``match_to_ground_truth`` is evaluation-only: it reads ground-truth boxes and
never feeds back into association.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from ..dataset import ObjectRecord
from ._m3dsg import SceneGraph


def match_to_ground_truth(
    graph: SceneGraph, scene_objects: dict[int, ObjectRecord], *, padding: float = 0.05
) -> dict[int, int | None]:
    """Graph object -> the ground-truth instance whose box (padded by ``padding`` m) holds more than half of
    the object's points; when several do (a pillow inside a bed's box), the smallest box; None when none
    does."""
    return GroundTruthMatcher(scene_objects, padding=padding).match(graph)


class GroundTruthMatcher:
    """:func:`match_to_ground_truth` over a graph that grows: an object's match is worked out again only
    when its points change (``GraphObject.set_points`` gives it a new array; they are never changed in
    place), so asking at every step costs the objects that changed since the last time."""

    def __init__(self, scene_objects: Mapping[int, ObjectRecord], *, padding: float = 0.05):
        self._empty = not scene_objects
        self._instance_ids = np.array(sorted(scene_objects))
        if not self._empty:
            self._mins = np.stack([scene_objects[i].bbox_min for i in self._instance_ids]) - padding
            self._maxs = np.stack([scene_objects[i].bbox_max for i in self._instance_ids]) + padding
            self._volumes = np.prod(self._maxs - self._mins, axis=1)
        self._known: dict[int, tuple[np.ndarray, int | None]] = {}
        """Object id -> (the points it was matched with, its match)."""

    def match(self, graph: SceneGraph) -> dict[int, int | None]:
        matches: dict[int, int | None] = {}
        for object_id in sorted(graph.objects):
            points = graph.objects[object_id].points
            known = self._known.get(object_id)
            if known is None or known[0] is not points:
                known = (points, self._match_points(points))
                self._known[object_id] = known
            matches[object_id] = known[1]
        for gone in self._known.keys() - matches.keys():
            del self._known[gone]
        return matches

    def _match_points(self, points: np.ndarray) -> int | None:
        if self._empty or len(points) == 0:
            return None
        points = points.astype(np.float64)
        mins, maxs = self._mins, self._maxs
        # Only boxes that intersect the object's own bounding box can hold most of its points.
        touching = np.flatnonzero(np.all((mins <= points.max(axis=0)) & (maxs >= points.min(axis=0)), axis=1))
        inside = np.all(
            (points[:, None, :] >= mins[touching][None]) & (points[:, None, :] <= maxs[touching][None]),
            axis=2,
        )
        majority = touching[inside.mean(axis=0) > 0.5]
        if len(majority) == 0:
            return None
        return int(self._instance_ids[majority[np.argmin(self._volumes[majority])]])


def count_instance_views(instance_images: Iterable[np.ndarray], min_pixels: int) -> Counter[int]:
    """Views per ground-truth instance: the number of images in which it covers at least ``min_pixels``
    pixels."""
    views: Counter[int] = Counter()
    for image in instance_images:
        counts = np.bincount(image.ravel())
        views.update(int(i) for i in np.flatnonzero(counts[1:] >= min_pixels) + 1)
    return views


@dataclass(frozen=True)
class AssociationQuality:
    """How well graph objects correspond to the ground-truth instances seen in at least ``min_views``
    views."""

    seen_instances: int
    one_to_one: float
    """Fraction of seen instances matched by exactly one graph object."""
    found: float
    """Fraction of seen instances matched by at least one graph object."""
    overseg: float
    """Graph objects matched to seen instances / seen instances with at least one (1.0 = no
    over-segmentation)."""
    category_acc: float
    """Fraction of the objects matched to seen instances whose category is the instance's."""
    unmatched_objects: int
    """Graph objects matching no ground-truth instance."""


def association_quality(
    graph: SceneGraph, scene_objects: dict[int, ObjectRecord], views: Counter[int], *, min_views: int = 20
) -> AssociationQuality:
    """One-to-one, found, over-segmentation and category accuracy over the instances seen in >= min_views
    views."""
    matches = match_to_ground_truth(graph, scene_objects)
    seen = sorted(i for i, count in views.items() if count >= min_views and i in scene_objects)
    seen_set = set(seen)
    per_instance = Counter(instance for instance in matches.values() if instance is not None)
    matched_seen = [object_id for object_id, instance in matches.items() if instance in seen_set]
    found = [i for i in seen if per_instance[i] >= 1]
    correct = sum(graph.objects[o].category == scene_objects[matches[o]].category for o in matched_seen)
    return AssociationQuality(
        seen_instances=len(seen),
        one_to_one=sum(per_instance[i] == 1 for i in seen) / len(seen) if seen else 0.0,
        found=len(found) / len(seen) if seen else 0.0,
        overseg=len(matched_seen) / len(found) if found else 0.0,
        category_acc=correct / len(matched_seen) if matched_seen else 0.0,
        unmatched_objects=sum(instance is None for instance in matches.values()),
    )


def graph_statistics(graph: SceneGraph) -> dict[str, float | int]:
    """Objects, categories, edges, relations, frames, images per edge (mean / median / max), pairs per
    frame."""
    images_per_edge = np.array([len(frames) for frames in graph.edges.values()], dtype=np.float64)
    pairs_per_frame = np.array([len(pairs) for pairs in graph.frame_pairs.values()], dtype=np.float64)
    return {
        "objects": len(graph.objects),
        "categories": len({o.category for o in graph.objects.values()}),
        "edges": len(graph.edges),
        "relations": len(graph.relations),
        "frames": len(graph.frame_ids),
        "frames_with_edges": len(graph.frame_pairs),
        "images_per_edge_mean": float(images_per_edge.mean()) if len(images_per_edge) else 0.0,
        "images_per_edge_median": float(np.median(images_per_edge)) if len(images_per_edge) else 0.0,
        "images_per_edge_max": int(images_per_edge.max()) if len(images_per_edge) else 0,
        "pairs_per_frame_mean": float(pairs_per_frame.mean()) if len(pairs_per_frame) else 0.0,
        "points": int(sum(len(o.points) for o in graph.objects.values())),
    }
