"""Ground truth the replay reads about the agent's graph: for analysis (was the target seen, chosen) and
for the one provider that declares it sees ground truth (``local/oracle``; ``OracleTruth``)."""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence

import numpy as np

from ..dataset import ObjectRecord
from ..graph import GroundTruthMatcher, SceneGraph, match_to_ground_truth
from ..navigation import Frontier
from ..reasoning import OracleTruth


def visible_instances(instances: np.ndarray, min_pixels: int) -> frozenset[int]:
    """Instance ids covering at least ``min_pixels`` pixels of an instance image (0 = no instance)."""
    counts = np.bincount(instances.ravel())
    return frozenset(int(i) for i in np.flatnonzero(counts >= min_pixels) if i != 0)


def target_object_ids(
    graph: SceneGraph,
    scene_objects: Mapping[int, ObjectRecord],
    target_ids: Collection[int],
    *,
    matcher: GroundTruthMatcher | None = None,
) -> list[int]:
    """Graph objects matched to the ground-truth instances ``target_ids``, sorted (``matcher``: one over
    ``scene_objects`` kept across calls, which reworks only the objects that changed)."""
    matched = match_to_ground_truth(graph, scene_objects) if matcher is None else matcher.match(graph)
    targets = set(target_ids)
    return sorted(object_id for object_id, instance in matched.items() if instance in targets)


def viewpoint_distances(
    graph: SceneGraph, object_ids: Sequence[int], viewpoints: np.ndarray
) -> dict[int, float]:
    """{object id: min over the viewpoints v of |(c - v)_xz|} for each object's centre c (none without
    viewpoints)."""
    points = np.asarray(viewpoints, dtype=np.float64).reshape(-1, 3)[:, [0, 2]]
    if len(points) == 0:
        return {}
    return {
        object_id: float(np.linalg.norm(points - graph.objects[object_id].center[[0, 2]], axis=1).min())
        for object_id in object_ids
    }


def oracle_truth(
    graph: SceneGraph,
    scene_objects: Mapping[int, ObjectRecord],
    target_ids: Collection[int],
    viewpoints: np.ndarray,
    target_category: str,
    frontiers: Sequence[Frontier],
    frontier_goal_distances: Sequence[float],
    target_frames: Sequence[int],
    *,
    matcher: GroundTruthMatcher | None = None,
) -> OracleTruth:
    """What ``local/oracle`` is told at one question: the target objects in the graph now, the target's
    category, each frontier's geodesic distance to the goal, the frames that show a target and the objects
    seen beside it there, and how far each target object is from the nearest goal viewpoint."""
    targets = target_object_ids(graph, scene_objects, target_ids, matcher=matcher)
    return OracleTruth(
        target_object_ids=tuple(targets),
        target_category=target_category,
        frontier_goal_distances={f.index: d for f, d in zip(frontiers, frontier_goal_distances, strict=True)},
        target_frame_ids=tuple(target_frames),
        beside_target_object_ids=tuple(graph.objects_seen_in(set(target_frames))),
        target_viewpoint_distances=viewpoint_distances(graph, targets, viewpoints),
    )
