"""Object association of the M3DSG: matching a frame's detections to the global objects, merging them in,
and the periodic merge of overlapping objects (paper 3.2, Object Update, eq. 2; after ConceptGraphs).

Matching is against the objects as they were before the frame. A detection's
candidates are the objects whose bounding boxes come within one voxel of its
own (the reference implementation tries every object); its overlap with an
object is the fraction of its points within one voxel of the object's points
(through the object's KD-tree; the reference by brute force), its similarity
the agreement of category and, when both have one, the feature cosine. The
best score overlap + w * similarity with overlap >= ``match_overlap`` and
score >= ``match_threshold`` takes the detection; otherwise it becomes a new
object. Merging unites the points (voxel down-sampled, capped), adds counts
and category/room votes (the category is the majority), averages the features
weighted by count and unites each frame's pixel boxes.

Every ``merge_interval`` frames, objects detected fewer than
``min_detections`` times are dropped once that old, and same-category objects
whose overlap in either direction is at least ``merge_overlap`` are merged
into the lower id, strongest pair first, their edges moved onto the survivor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..config import GraphConfig
from ..perception import voxel_downsample_clouds
from ..perception._rows import column_max, column_min, last_axis_all
from ._edges import relate
from ._lifting import LiftedDetection
from ._m3dsg import SceneGraph
from ._objects import Box, GraphObject, capped_points, merged_points

# ------------------------------------------------------------------------------------------------ measures


def boxes_intersect(
    det_min: np.ndarray, det_max: np.ndarray, obj_min: np.ndarray, obj_max: np.ndarray, margin: float
) -> np.ndarray:
    """Axis-aligned boxes closer than ``margin`` on every axis: det_min <= obj_max + m and obj_min <=
    det_max + m.

    The bounds broadcast against each other over the last axis (x, y, z): a [3] box against [M, 3] boxes
    gives bool [M]; [M, 1, 3] against [1, M, 3] gives every pair, bool [M, M]."""
    return last_axis_all((det_min <= obj_max + margin) & (obj_min <= det_max + margin))


def point_overlap(points: np.ndarray, tree: cKDTree, radius: float) -> float:
    """Fraction of ``points`` with a neighbour in ``tree`` at distance <= radius: |{p : min_q |p - q| <= r}|
    / |P|."""
    if len(points) == 0:
        return 0.0
    distances, _ = tree.query(points, k=1, distance_upper_bound=radius * (1 + 1e-6))
    return float(np.count_nonzero(np.isfinite(distances))) / len(points)


def overlap_bound(points: np.ndarray, obj: GraphObject, radius: float) -> float:
    """An upper bound of :func:`point_overlap` of ``points`` with an object's points: the fraction of them
    within its bounds grown by 2 r on every side (a point within r of one of the object's lies inside them;
    twice r leaves room for rounding), found without its KD-tree."""
    low, high = obj.bbox_min - 2 * radius, obj.bbox_max + 2 * radius
    inside = np.ones(len(points), dtype=bool)
    for axis in range(3):
        inside &= (points[:, axis] >= low[axis]) & (points[:, axis] <= high[axis])
    return float(np.count_nonzero(inside)) / max(len(points), 1)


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


# ------------------------------------------------------------------------------------------------ matching


def match_detections(
    detections: Sequence[LiftedDetection],
    objects: dict[int, GraphObject],
    config: GraphConfig,
    *,
    reference: bool = False,
) -> list[int | None]:
    """Each detection's best object, or None: candidates are the objects whose boxes come within one voxel of
    the detection's (every object when ``reference``)."""
    if not objects or not detections:
        return [None] * len(detections)
    object_ids = np.array(sorted(objects))
    mins = np.stack([objects[i].bbox_min for i in object_ids])
    maxs = np.stack([objects[i].bbox_max for i in object_ids])
    targets: list[int | None] = []
    for detection in detections:
        if reference:
            candidates = object_ids
        else:
            near = boxes_intersect(
                column_min(detection.points), column_max(detection.points), mins, maxs, config.voxel_size
            )
            candidates = object_ids[near]
        targets.append(best_match(detection, objects, candidates.tolist(), config, reference=reference))
    return targets


def best_match(
    detection: LiftedDetection,
    objects: dict[int, GraphObject],
    candidates: Sequence[int],
    config: GraphConfig,
    *,
    reference: bool = False,
) -> int | None:
    """argmax over the candidates of score = overlap + w * similarity, among those with overlap >=
    match_overlap and score >= match_threshold (ties: the first candidate); None when none qualifies.

    ``reference``: overlap by brute force instead of the objects' KD-trees."""
    best, best_score = None, -np.inf
    for object_id in candidates:
        obj = objects[object_id]
        if reference:
            overlap = point_overlap_reference(detection.points, obj.points, config.voxel_size)
        elif overlap_bound(detection.points, obj, config.voxel_size) < config.match_overlap:
            continue
        else:
            overlap = point_overlap(detection.points, obj.tree, config.voxel_size)
        if overlap < config.match_overlap:
            continue
        similarity = semantic_similarity(detection.category, detection.feature, obj.category, obj.feature)
        score = overlap + config.match_semantic_weight * similarity
        if score >= config.match_threshold and score > best_score:
            best, best_score = object_id, score
    return best


# ------------------------------------------------------------------------------------------------- merging


def majority(votes: dict[str, int]) -> str | None:
    """The key with the most votes; ties go to the first key inserted (the earliest vote)."""
    return max(votes, key=votes.__getitem__) if votes else None


def summed_votes(votes: dict[str, int], other: dict[str, int]) -> dict[str, int]:
    """n_k = n_k + n'_k for every key of either (the keys of ``votes`` first, in their order)."""
    summed = dict(votes)
    for key, count in other.items():
        summed[key] = summed.get(key, 0) + count
    return summed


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
    """The smallest pixel box holding both: (min x0, min y0, max x1, max y1)."""
    return min(box[0], other[0]), min(box[1], other[1]), max(box[2], other[2]), max(box[3], other[3])


def absorb(target: GraphObject, source: GraphObject, *, voxel_size: float, max_points: int) -> None:
    """Merge ``source`` into ``target`` in place: points, votes, counts, feature, frames, boxes, first
    step."""
    target.set_points(merged_points(target.points, source.points, voxel_size, max_points))
    absorb_record(target, source)


def absorb_record(target: GraphObject, source: GraphObject | Sighting) -> None:
    """:func:`absorb` but for the points: votes, counts, feature, frames, boxes, first step."""
    target.feature = averaged_feature(
        target.feature, target.num_detections, source.feature, source.num_detections
    )
    target.num_detections += source.num_detections
    target.category_votes = summed_votes(target.category_votes, source.category_votes)
    target.room_votes = summed_votes(target.room_votes, source.room_votes)
    target.category = majority(target.category_votes) or target.category
    target.room = majority(target.room_votes)
    for frame_id, box in source.boxes.items():
        target.boxes[frame_id] = union_box(target.boxes[frame_id], box) if frame_id in target.boxes else box
    target.frame_ids = sorted(target.boxes)
    target.first_step = min(target.first_step, source.first_step)


@dataclass(frozen=True)
class Sighting:
    """What a detection merged into an object brings besides its points, as :func:`absorb_record` reads a
    source object (one detection, in one frame, at one step)."""

    feature: np.ndarray | None
    category_votes: dict[str, int]
    room_votes: dict[str, int]
    boxes: dict[int, Box]
    first_step: int
    num_detections: int = 1


def sighting(detection: LiftedDetection, frame_id: int, step: int) -> Sighting:
    """The :class:`Sighting` of a detection (the fields :func:`detection_object` gives it)."""
    rooms = {detection.room: 1} if detection.room is not None else {}
    return Sighting(detection.feature, {detection.category: 1}, rooms, {frame_id: detection.box}, step)


def detection_object(detection: LiftedDetection, object_id: int, frame_id: int, step: int) -> GraphObject:
    """A one-detection object: the detection's points, label, feature and room, seen in one frame."""
    return GraphObject(
        object_id=object_id,
        category=detection.category,
        points=detection.points,
        feature=detection.feature,
        room=detection.room,
        num_detections=1,
        frame_ids=[frame_id],
        boxes={frame_id: detection.box},
        category_votes={detection.category: 1},
        room_votes={detection.room: 1} if detection.room is not None else {},
        first_step=step,
    )


def merge_detections(
    graph: SceneGraph,
    detections: Sequence[LiftedDetection],
    targets: Sequence[int | None],
    *,
    frame_id: int,
    step: int,
    already_detected: set[int],
    config: GraphConfig,
) -> list[int]:
    """Merge each detection into its target object, or add it as a new object when None (a target in
    ``already_detected``, this frame's objects before an AVU re-detection, is left as it is); returns the ids.

    The merges into existing objects are carried out in rounds, the i-th detection of each target in round
    i, and the points of a round's merges are down-sampled at once (``perception.voxel_downsample_clouds``);
    new objects take their ids in detection order."""
    object_ids: list[int] = []
    queued: dict[int, list[LiftedDetection]] = {}
    for detection, target in zip(detections, targets, strict=True):
        if target is None:
            incoming = detection_object(detection, graph.next_object_id, frame_id, step)
            graph.objects[graph.new_object_id()] = incoming
            object_ids.append(incoming.object_id)
            continue
        if target not in already_detected:
            queued.setdefault(target, []).append(detection)
        object_ids.append(target)
    rounds = max((len(queue) for queue in queued.values()), default=0)
    for index in range(rounds):
        merging = [(graph.objects[t], queue[index]) for t, queue in queued.items() if index < len(queue)]
        unions = voxel_downsample_clouds(
            [np.concatenate([obj.points, detection.points]) for obj, detection in merging], config.voxel_size
        )
        for (obj, detection), union in zip(merging, unions, strict=True):
            obj.set_points(capped_points(union, config.voxel_size, config.max_object_points))
            absorb_record(obj, sighting(detection, frame_id, step))
    return object_ids


# ---------------------------------------------------------------------------------------- periodic merge


def stale_objects(objects: dict[int, GraphObject], step: int, config: GraphConfig) -> list[int]:
    """Sorted ids of the objects with fewer than ``min_detections`` detections that are at least
    ``merge_interval`` steps old: n_i < n_min and t - t_i >= merge_interval."""
    return [
        object_id
        for object_id in sorted(objects)
        if objects[object_id].num_detections < config.min_detections
        and step - objects[object_id].first_step >= config.merge_interval
    ]


def merge_candidates(objects: dict[int, GraphObject], config: GraphConfig) -> list[tuple[float, int, int]]:
    """(overlap, a, b), a < b, for same-category pairs whose boxes come within one voxel and whose overlap
    max(overlap(P_a, P_b), overlap(P_b, P_a)) >= merge_overlap, strongest first (ties by ids)."""
    object_ids = sorted(objects)
    if len(object_ids) < 2:
        return []
    mins = np.stack([objects[i].bbox_min for i in object_ids])
    maxs = np.stack([objects[i].bbox_max for i in object_ids])
    touching = boxes_intersect(mins[:, None, :], maxs[:, None, :], mins[None], maxs[None], config.voxel_size)
    candidates = []
    for row, col in zip(*np.nonzero(np.triu(touching, k=1)), strict=True):
        a, b = objects[object_ids[row]], objects[object_ids[col]]
        if a.category != b.category:
            continue
        overlap = max(
            point_overlap(a.points, b.tree, config.voxel_size),
            point_overlap(b.points, a.tree, config.voxel_size),
        )
        if overlap >= config.merge_overlap:
            candidates.append((overlap, object_ids[row], object_ids[col]))
    return sorted(candidates, key=lambda item: (-item[0], item[1], item[2]))


def merge_plan(candidates: Sequence[tuple[float, int, int]]) -> list[tuple[int, int]]:
    """(keep, drop) merges in candidate order: each pair's ids are followed through the merges before it to
    their survivors; pairs that already share one are skipped, otherwise the higher id joins the lower."""
    remap: dict[int, int] = {}
    plan = []
    for _, a, b in candidates:
        a, b = survivor(remap, a), survivor(remap, b)
        if a == b:
            continue
        keep, drop = min(a, b), max(a, b)
        plan.append((keep, drop))
        remap[drop] = keep
    return plan


def survivor(remap: dict[int, int], object_id: int) -> int:
    """Follow {dropped id: id it joined} to the id that survives."""
    while object_id in remap:
        object_id = remap[object_id]
    return object_id


def merge_overlapping(graph: SceneGraph, config: GraphConfig) -> dict[int, int]:
    """Carry out :func:`merge_plan` over :func:`merge_candidates`: each dropped object joins its keeper and
    its E and H (or relations, refreshed) move onto it. Returns {dropped id: surviving id}."""
    plan = merge_plan(merge_candidates(graph.objects, config))
    for keep, drop in plan:
        absorb(
            graph.objects[keep],
            graph.objects[drop],
            voxel_size=config.voxel_size,
            max_points=config.max_object_points,
        )
        changed = graph.remap_edges(keep, drop)
        del graph.objects[drop]
        if config.variant == "text":
            relate(graph, changed, config)
    remap = {drop: keep for keep, drop in plan}
    return {drop: survivor(remap, drop) for drop in remap}
