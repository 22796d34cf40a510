"""Visibility-based Viewpoint Decision (paper section 3.3.4, Algorithm 2 and the supplementary's four steps).

1. Candidates: around the target centroid c = mean(PC_o), on circles of radii R
   in the xz plane, K angles theta_k = 2 pi k / K each, at camera height h above
   the floor: v = (c_x + r cos theta, floor_y + h, c_z + r sin theta), index
   j * K + k for radius j. A candidate is kept if its nav-map cell is navigable. When none is (a
   target amid furniture), the rings widen to R + k * ``widen_step``, k = 1 .. ``max_widenings``, until
   one is (``ViewpointDecision.widened``), before the fallback below.
2. Ray: Q(v, p) = {v + t (p - v) / |p - v| : t in [m, |p - v| - m]}, with the end margin m = tau
   as the paper writes it (``VVDConfig.ray_end_margin``; the public code trims 3 tau).
3. Occlusion: p is visible from v iff min_{s in PC} |q - s| >= tau for every q in Q
   (an empty segment, |p - v| < 2 m, is visible), decided exactly (point-to-segment
   distances). The target's own points are in PC; the margin at the far end is what
   lets a ray reach them.
4. Score S_v = (visible target points) / (target points), on a seeded sub-sample of
   at most ``max_target_points``; the best candidate wins, ties to the lowest index.
   Fallback to the nearest navigable point of the centroid when no candidate is
   traversable or all score 0; with ``snap_candidates`` (the public code) the
   untraversable candidates moved to their nearest navigable points are scored
   first, and the best of them wins if it scores above 0; with ``fallback =
   "bbox-corner"`` (the public code) the fallback is the navigable point nearest
   the middle of the target box's bottom edge closest to the agent.

Both scorers decide the same exact test (the continuous segment against every scene point, no sampling
error) and share one signature: :func:`visibility_scores_reference` follows the algorithm ray by ray and
:func:`visibility_scores`, used in runs, tests all rays at once (see its docstring). The scene cloud is the
occupancy voxel grid of the observed surfaces, filled between depth samples (:mod:`._explored`), so a wall
blocks every ray through it.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..config import VVDConfig
from ..dataset import NavMap
from ._geodesic import nearest_navigable

logger = logging.getLogger(__name__)

DISTANCE_TOLERANCE = 1e-6
"""A ray sample counts as clear when its distance to the scene is >= tau - this (m): the sample at the
far end lies exactly tau from its own target point, which rounding must not turn into an occlusion."""

FAST_STEP_FRACTION = 0.75
"""The fast scorer samples each segment at most tau * this apart."""

Scorer = Callable[[np.ndarray, np.ndarray, np.ndarray, float, float | None], np.ndarray]
"""(candidates [M, 3], target points [P, 3], scene points [N, 3], tau, end margin m) -> visibility scores
float64 [M]."""


@dataclass(frozen=True)
class ViewpointDecision:
    """Where the agent ends a subtask, and why."""

    position: np.ndarray | None
    """float64 [3] floor point to navigate to; None only when the target has no points and no fallback
    position was given."""
    candidates: np.ndarray
    """float64 [M, 3] candidate viewpoints (camera height)."""
    traversable: np.ndarray
    """bool [M]."""
    scores: np.ndarray
    """float64 [M] visibility scores; NaN for candidates that are not traversable (never scored)."""
    best_index: int | None
    """Index of the winning candidate; None on a fallback."""
    fallback_reason: str | None
    """Why the decision fell back (no points, no traversable candidate, all scores 0); None otherwise."""
    method: str = "vvd"
    """"vvd" or "nearest" (the ``--no-vvd`` ablation)."""
    snapped: int = 0
    """The last ``snapped`` candidates are untraversable ones moved to their nearest navigable points
    (``VVDConfig.snap_candidates``)."""
    widened: int = 0
    """k: the candidates are on the rings R + k * ``widen_step``, widened k times because none of the
    narrower rings' candidates was traversable."""


def with_camera_height(config: VVDConfig, dataset_camera_height: float) -> VVDConfig:
    """``config`` with h set: its own ``camera_height``, else the dataset's (the height of its views)."""
    if config.camera_height is not None:
        return config
    return dataclasses.replace(config, camera_height=float(dataset_camera_height))


def camera_height(config: VVDConfig) -> float:
    """h of ``config``, which :func:`with_camera_height` must have set."""
    if config.camera_height is None:
        raise ValueError(
            "VVDConfig.camera_height is None: set it, or take the dataset's (with_camera_height)"
        )
    return config.camera_height


def candidate_viewpoints(
    centroid: np.ndarray, floor_y: float, config: VVDConfig, widened: int = 0
) -> np.ndarray:
    """float64 [len(R) * K, 3]: v = (c_x + r cos(2 pi k / K), floor_y + h, c_z + r sin(2 pi k / K)) for r in
    R + widened * ``widen_step``."""
    theta = 2.0 * math.pi * np.arange(config.num_angles) / config.num_angles
    radii = np.asarray(config.radii, dtype=np.float64)[:, None] + widened * config.widen_step
    x = centroid[0] + radii * np.cos(theta)
    z = centroid[2] + radii * np.sin(theta)
    return np.stack([x.ravel(), np.full(x.size, floor_y + camera_height(config)), z.ravel()], axis=1)


def subsample_points(points: np.ndarray, max_points: int, seed: int) -> np.ndarray:
    """At most ``max_points`` of ``points``, drawn without replacement by numpy's Generator(seed),
    kept in their original order."""
    if len(points) <= max_points:
        return points
    chosen = np.random.default_rng(seed).choice(len(points), size=max_points, replace=False)
    return points[np.sort(chosen)]


def segment_distances(starts: np.ndarray, ends: np.ndarray, points: np.ndarray) -> np.ndarray:
    """float64 [N]: the distance from each point to its segment start_i -> end_i,
    |a + t (b - a) - c| with t = clip((c - a).(b - a) / |b - a|^2, 0, 1)."""
    offsets = ends - starts
    squared = np.einsum("ij,ij->i", offsets, offsets)
    t = np.einsum("ij,ij->i", points - starts, offsets) / np.maximum(squared, 1e-24)
    closest = starts + np.clip(t, 0.0, 1.0)[:, None] * offsets
    return np.linalg.norm(points - closest, axis=1)


def _trimmed_rays(
    candidates: np.ndarray, targets: np.ndarray, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(starts, ends, has_segment) of every ray v -> p, candidate-major: Q(v, p) from v + m u to p - m u,
    u = (p - v) / |p - v|; ``has_segment`` is False where |p - v| < 2 m (an empty segment)."""
    origins = np.repeat(candidates, len(targets), axis=0)
    points = np.tile(targets, (len(candidates), 1))
    offsets = points - origins
    lengths = np.linalg.norm(offsets, axis=1)
    directions = offsets / np.maximum(lengths, 1e-12)[:, None]
    return origins + margin * directions, points - margin * directions, lengths - 2.0 * margin >= 0


def visibility_scores_reference(
    candidates: np.ndarray,
    target_points: np.ndarray,
    scene_points: np.ndarray,
    tau: float,
    margin: float | None = None,
) -> np.ndarray:
    """Algorithm 2 taken literally, ray by ray: p is visible from v iff every scene point is at least tau
    from the segment Q(v, p) (t in [m, |p - v| - m], m = ``margin``, default tau): the exact
    point-to-segment distance (:func:`segment_distances`) of every scene point in a ball that holds the
    segment's tau-neighbourhood (KD-tree). S_v = visible / |targets|. float64 [M]."""
    margin = tau if margin is None else margin
    scene = np.asarray(scene_points, dtype=np.float64).reshape(-1, 3)
    scene = scene[np.isfinite(scene).all(axis=1)]
    tree = cKDTree(scene) if len(scene) else None
    candidates = np.asarray(candidates, dtype=np.float64).reshape(-1, 3)
    targets = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
    if len(targets) == 0:
        return np.zeros(len(candidates))
    starts, ends, has_segment = _trimmed_rays(candidates, targets, margin)
    visible = np.ones(len(starts), dtype=bool)
    for ray in np.flatnonzero(has_segment) if tree is not None else ():
        middle = 0.5 * (starts[ray] + ends[ray])
        reach = 0.5 * float(np.linalg.norm(ends[ray] - starts[ray])) + tau
        near = scene[tree.query_ball_point(middle, reach)]
        if len(near):
            gaps = segment_distances(
                np.tile(starts[ray], (len(near), 1)), np.tile(ends[ray], (len(near), 1)), near
            )
            visible[ray] = bool(np.all(gaps >= tau - DISTANCE_TOLERANCE))
    return visible.reshape(len(candidates), len(targets)).mean(axis=1)


def _ball_offsets(radius_cells: float) -> np.ndarray:
    """int64 [n, 3] integer offsets o with |o| <= radius_cells."""
    reach = int(math.floor(radius_cells))
    axis = np.arange(-reach, reach + 1)
    offsets = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    return offsets[np.linalg.norm(offsets, axis=1) <= radius_cells]


_FINE_CELLS_PER_TAU = 3
"""The blocked lookup's cell is tau / this."""

_BAND_NEIGHBOURS = 8
"""Scene points a band sample's exact test takes from the KD-tree at once (more only if all are in reach)."""


class _OcclusionGrids:
    """Two lookups that settle most ray samples without a nearest-point query, over a box holding every ray.

    Coordinates are in fine cells of size g = tau / 3 from the box corner ``low``.
    - near (cell size ``reach``): cells holding a scene point, dilated by one cell. A sample outside it is
      farther than ``reach`` from every scene point: nothing can block the segment near it.
    - inside (cell size g): cells b + o around the cell b of each scene point with |o| g + g sqrt(3) < tau;
      every point of such a cell is closer than tau to that scene point: blocked.
    Samples in neither get the exact tests of :func:`visibility_scores`.
    """

    def __init__(self, scene: np.ndarray, low: np.ndarray, high: np.ndarray, tau: float, reach: float):
        self.low, self.cell, self.reach = low, tau / _FINE_CELLS_PER_TAU, reach
        self.fine_shape = np.ceil((high - low) / self.cell).astype(np.int64) + 1
        self.coarse_shape = np.ceil((high - low) / reach).astype(np.int64) + 1
        occupied = np.zeros(self.coarse_shape, dtype=bool)
        coarse_cells = np.floor((scene - low) / reach).astype(np.int64)
        occupied[coarse_cells[:, 0], coarse_cells[:, 1], coarse_cells[:, 2]] = True
        self.near = ndimage.maximum_filter(occupied, size=3, mode="constant").ravel()
        fine_cells = np.floor((scene - low) / self.cell).astype(np.int64)
        offsets = _ball_offsets(_FINE_CELLS_PER_TAU - math.sqrt(3.0) - 1e-9)
        cells = (fine_cells[:, None, :] + offsets[None]).reshape(-1, 3)
        cells = cells[((cells >= 0) & (cells < self.fine_shape)).all(1)]
        self.inside = np.zeros(int(np.prod(self.fine_shape)), dtype=bool)
        self.inside[_flat_index(cells, self.fine_shape)] = True

    def classify(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(near, blocked) of world samples float64 [n, 3]: ``near`` are the indices of the samples the near
        grid does not clear, ``blocked`` (bool, aligned with ``near``) those of them the inside grid settles
        as occluded."""
        coarse = np.floor((samples - self.low) / self.reach).astype(np.int64)
        near = np.flatnonzero(self.near[_flat_index(coarse, self.coarse_shape)])
        fine = np.floor((samples[near] - self.low) / self.cell).astype(np.int64)
        return near, self.inside[_flat_index(fine, self.fine_shape)]


def _flat_index(cells: np.ndarray, shape: np.ndarray) -> np.ndarray:
    """Row-major flat index of int [n, 3] cells in a grid of ``shape``."""
    return (cells[:, 0] * shape[1] + cells[:, 1]) * shape[2] + cells[:, 2]


def visibility_scores(
    candidates: np.ndarray,
    target_points: np.ndarray,
    scene_points: np.ndarray,
    tau: float,
    margin: float | None = None,
) -> np.ndarray:
    """Algorithm 2, exact, vectorised over all candidates' rays at once (the same test as
    :func:`visibility_scores_reference`).

    Every segment Q(v, p) (t in [m, |p - v| - m], m = ``margin``, default tau) is sampled at the same n
    fractions of its length, n chosen so samples are at most h = tau / 2 apart on the longest segment; a
    scene point within tau of the segment is then within r = tau + h / 2 of a sample. Samples are tested
    from the target end (where the target's own surface occludes), one fraction per round, each round only
    for the rays not yet blocked: a sample farther than r from the scene (near grid) clears nothing but
    itself; a sample closer than tau to a scene point (inside grid, else the KD-tree's nearest distance)
    blocks its ray; for a sample between tau and r the scene points within r get the exact point-to-segment
    distance. S_v = visible / |targets|. float64 [M].
    """
    margin = tau if margin is None else margin
    candidates = np.asarray(candidates, dtype=np.float64).reshape(-1, 3)
    targets = np.asarray(target_points, dtype=np.float64).reshape(-1, 3)
    if len(targets) == 0 or len(candidates) == 0:
        return np.zeros(len(candidates))
    reach = tau * (1.0 + 0.5 * FAST_STEP_FRACTION)
    low = np.minimum(candidates.min(0), targets.min(0)) - 2.0 * reach
    high = np.maximum(candidates.max(0), targets.max(0)) + 2.0 * reach
    scene = np.asarray(scene_points).reshape(-1, 3)
    inside_box = np.ones(len(scene), dtype=bool)
    for axis in range(3):  # drops NaN rows too
        inside_box &= (scene[:, axis] >= low[axis]) & (scene[:, axis] <= high[axis])
    scene = scene[inside_box].astype(np.float64)
    if len(scene) == 0:
        return np.ones(len(candidates))
    grids = _OcclusionGrids(scene, low, high, tau, reach)
    tree = cKDTree(scene)
    starts, ends, has_segment = _trimmed_rays(candidates, targets, margin)
    rays = np.flatnonzero(has_segment)  # empty segments are visible
    origins, segments = starts[rays], ends[rays] - starts[rays]
    count = int(
        np.ceil(float(np.linalg.norm(segments, axis=1).max(initial=0.0)) / (tau * FAST_STEP_FRACTION))
    )
    blocked = np.zeros(len(starts), dtype=bool)
    for fraction in np.linspace(1.0, 0.0, count + 1) if count > 0 else [0.0]:
        if len(rays) == 0:
            break
        samples = origins + fraction * segments
        near, inside = grids.classify(samples)
        hit = np.zeros(len(rays), dtype=bool)
        hit[near[inside]] = True
        unsure = near[~inside]
        if len(unsure):
            hit[unsure] = _passes_within(
                tree, scene, samples[unsure], origins[unsure], segments[unsure], tau, reach
            )
        if hit.any():
            blocked[rays[hit]] = True
            keep = ~hit
            rays, origins, segments = rays[keep], origins[keep], segments[keep]
    return 1.0 - blocked.reshape(len(candidates), len(targets)).mean(axis=1)


def _passes_within(
    tree: cKDTree,
    scene: np.ndarray,
    samples: np.ndarray,
    origins: np.ndarray,
    segments: np.ndarray,
    tau: float,
    reach: float,
) -> np.ndarray:
    """bool [n]: a scene point within ``reach`` of sample i is closer than tau to its whole segment
    origin_i + t segment_i, t in [0, 1] (exact point-to-segment distances of the nearest scene points)."""
    distances, indices = tree.query(samples, k=_BAND_NEIGHBOURS, distance_upper_bound=reach)
    hit = distances[:, 0] < tau - DISTANCE_TOLERANCE  # the sample itself is that close
    band = np.flatnonzero(~hit & np.isfinite(distances[:, 0]))
    rows, columns = np.nonzero(np.isfinite(distances[band]))
    rows = band[rows]
    ends = origins + segments
    gaps = segment_distances(origins[rows], ends[rows], scene[indices[rows, columns]])
    np.logical_or.at(hit, rows, gaps < tau - DISTANCE_TOLERANCE)
    for row in band[np.isfinite(distances[band, -1]) & ~hit[band]]:  # all k within reach: look at every one
        near = scene[tree.query_ball_point(samples[row], reach)]
        gaps = segment_distances(
            np.tile(origins[row], (len(near), 1)), np.tile(ends[row], (len(near), 1)), near
        )
        hit[row] = bool((gaps < tau - DISTANCE_TOLERANCE).any())
    return hit


def _finite_points(points: np.ndarray, what: str) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(points).all(axis=1)
    if not finite.all():
        logger.warning("VVD: %d non-finite %s dropped", int((~finite).sum()), what)
    return points[finite]


def bbox_corner(points: np.ndarray, agent_position: np.ndarray) -> np.ndarray:
    """The public code's fallback point: of the middles of the four bottom edges of the points' axis-aligned
    box, (x_min | x_max, y_min, z_mid) and (x_mid, y_min, z_min | z_max), the one nearest the agent in xz
    (ties to the first)."""
    low, high = points.min(axis=0), points.max(axis=0)
    middle = 0.5 * (low + high)
    corners = np.array(
        [
            [low[0], low[1], middle[2]],
            [high[0], low[1], middle[2]],
            [middle[0], low[1], low[2]],
            [middle[0], low[1], high[2]],
        ]
    )
    distances = np.linalg.norm(
        corners[:, [0, 2]] - np.asarray(agent_position, dtype=np.float64)[[0, 2]], axis=1
    )
    return corners[int(np.argmin(distances))]


def _fallback(
    reason: str,
    point: np.ndarray | None,
    navmap: NavMap,
    candidates: np.ndarray,
    traversable: np.ndarray,
    scores: np.ndarray,
) -> ViewpointDecision:
    logger.warning("VVD falls back to the nearest navigable point: %s", reason)
    position = None if point is None else nearest_navigable(navmap, point)
    return ViewpointDecision(position, candidates, traversable, scores, None, reason)


def choose_viewpoint(
    target_points: np.ndarray,
    scene_points: np.ndarray,
    navmap: NavMap,
    config: VVDConfig,
    *,
    fallback_position: np.ndarray | None = None,
    agent_position: np.ndarray | None = None,
    scorer: Scorer = visibility_scores,
) -> ViewpointDecision:
    """Algorithm 2: the traversable candidate that sees the largest fraction of the target's points.

    Args:
        target_points: float [P, 3] the target object's points (world, m).
        scene_points: float [N, 3] the scene cloud (the target's own points included).
        navmap: decides traversability and the fallback.
        config: R, K, h, tau, ray end margin, max_target_points, seed.
        fallback_position: where to fall back to when the target has no points (e.g. its recorded centre).
        agent_position: where the agent stands (``config.fallback = "bbox-corner"`` falls back next to the
            bounding-box edge nearest it; the centroid when not given).
        scorer: :func:`visibility_scores` (runs) or :func:`visibility_scores_reference` (tests).
    """
    targets = _finite_points(target_points, "target points")
    empty = np.zeros((0, 3))
    if len(targets) == 0:
        centroid = None if fallback_position is None else np.asarray(fallback_position, dtype=np.float64)
        return _fallback("target has no points", centroid, navmap, empty, np.zeros(0, bool), np.zeros(0))
    centroid = targets.mean(axis=0)
    widened, candidates, traversable = widened_candidates(centroid, navmap, config)
    scores = np.full(len(candidates), np.nan)
    scored = subsample_points(targets, config.max_target_points, config.seed)
    scene = np.asarray(scene_points).reshape(-1, 3)

    def score(viewpoints: np.ndarray) -> np.ndarray:
        return scorer(viewpoints, scored, scene, config.obstruction_distance, config.ray_end_margin)

    reason = "no traversable candidate"
    if traversable.any():
        scores[traversable] = score(candidates[traversable])
        best = int(np.argmax(np.where(traversable, scores, -1.0)))  # argmax: first (lowest) index on ties
        if scores[best] > 0.0:
            position = np.array([candidates[best, 0], navmap.floor_y, candidates[best, 2]])
            return ViewpointDecision(position, candidates, traversable, scores, best, None, widened=widened)
        reason = "all candidates score 0"
    if config.snap_candidates:
        decision = _snapped_decision(candidates, traversable, scores, navmap, camera_height(config), score)
        if decision is not None:
            return dataclasses.replace(decision, widened=widened)
    fallback = centroid
    if config.fallback == "bbox-corner" and agent_position is not None:
        fallback = bbox_corner(targets, agent_position)
    decision = _fallback(reason, fallback, navmap, candidates, traversable, scores)
    return dataclasses.replace(decision, widened=widened)


def widened_candidates(
    centroid: np.ndarray, navmap: NavMap, config: VVDConfig
) -> tuple[int, np.ndarray, np.ndarray]:
    """(k, candidates, traversable): the paper's rings R (k = 0), else the first of R + k * widen_step,
    k = 1 .. max_widenings, with a traversable candidate (the widest when none has one)."""
    for widened in range(max(config.max_widenings, 0) + 1):
        candidates = candidate_viewpoints(centroid, navmap.floor_y, config, widened)
        traversable = navmap.is_navigable(candidates[:, [0, 2]])
        if traversable.any():
            break
    return widened, candidates, traversable


def _snapped_decision(
    candidates: np.ndarray,
    traversable: np.ndarray,
    scores: np.ndarray,
    navmap: NavMap,
    camera_height: float,
    score: Callable[[np.ndarray], np.ndarray],
) -> ViewpointDecision | None:
    """The public code's step before the fallback: the untraversable candidates moved to their nearest
    navigable points (:func:`snapped_candidates`) are scored and appended; the best wins if it scores
    above 0 (ties to the first), else None."""
    snapped = snapped_candidates(candidates[~traversable], navmap, camera_height)
    if len(snapped) == 0:
        return None
    snapped_scores = score(snapped)
    best = int(np.argmax(snapped_scores))
    if snapped_scores[best] <= 0.0:
        return None
    return ViewpointDecision(
        position=np.array([snapped[best, 0], navmap.floor_y, snapped[best, 2]]),
        candidates=np.concatenate([candidates, snapped]),
        traversable=np.concatenate([traversable, np.ones(len(snapped), bool)]),
        scores=np.concatenate([scores, snapped_scores]),
        best_index=len(candidates) + best,
        fallback_reason=None,
        snapped=len(snapped),
    )


def snapped_candidates(candidates: np.ndarray, navmap: NavMap, camera_height: float) -> np.ndarray:
    """Each candidate moved to its nearest navigable point (:func:`nearest_navigable`), at camera height
    ``floor_y + h``; repeats dropped (first kept). float64 [S, 3]."""
    if len(candidates) == 0:
        return np.zeros((0, 3))
    moved = nearest_navigable(navmap, candidates)
    moved[:, 1] = navmap.floor_y + camera_height
    _, first = np.unique(np.round(moved, 6), axis=0, return_index=True)
    return moved[np.sort(first)]


def nearest_viewpoint(
    target_points: np.ndarray, navmap: NavMap, *, fallback_position: np.ndarray | None = None
) -> ViewpointDecision:
    """The ``--no-vvd`` ablation (the paper's baseline): the navigable point nearest the target's centroid."""
    targets = _finite_points(target_points, "target points")
    if len(targets) == 0:
        centroid = None if fallback_position is None else np.asarray(fallback_position, dtype=np.float64)
        reason = "target has no points"
        logger.warning("nearest viewpoint: %s", reason)
    else:
        centroid, reason = targets.mean(axis=0), None
    position = None if centroid is None else nearest_navigable(navmap, centroid)
    return ViewpointDecision(
        position, np.zeros((0, 3)), np.zeros(0, bool), np.zeros(0), None, reason, "nearest"
    )
