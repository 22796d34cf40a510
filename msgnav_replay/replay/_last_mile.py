"""The last mile (paper 3.3, Algorithm 2): once a target is verified, the Visibility-based Viewpoint
Decision (or, with ``--no-vvd``, the nearest traversable point) picks where the agent stops, and the
agent walks the exact geodesic leg there, a step of ``navigation.walk_step_length`` at a time
(:func:`leg_steps`; the replay observes on the way and counts the steps, as in GOAT-Bench).

What occludes the VVD's rays and which candidates are traversable are options (``vvd.occluders``,
``vvd.traversability``): the paper's observed scene and the nav map, or, as the public code does, the graph
objects' point clouds and the explored map's free cells.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..config import VVDConfig
from ..dataset import NavMap
from ..eval import VVDTrace
from ..graph import GraphObject, SceneGraph
from ..navigation import (
    FREE,
    DistanceField,
    ExploredMap,
    choose_viewpoint,
    nearest_navigable,
    nearest_viewpoint,
    shortest_path,
)


@dataclass(frozen=True)
class LastMile:
    """Where the agent stops and how it gets there."""

    vvd: VVDTrace
    """Every candidate, its score and the choice (or the fallback)."""
    leg: np.ndarray
    """float [N, 3] geodesic path from the agent to the viewpoint (its corners); [0, 3] when none is
    walkable."""


def reachable_part(navmap: NavMap, here: np.ndarray) -> NavMap:
    """The nav map restricted to the cells reachable from ``here``: a navigable cell behind a wall, in a
    part the agent cannot walk to, is neither a candidate nor a fallback."""
    return dataclasses.replace(navmap, navigable=np.isfinite(DistanceField(navmap, here).grid))


def explored_free(explored: ExploredMap) -> NavMap:
    """The explored map's observed free cells as a nav map (``vvd.traversability = "explored"``)."""
    navmap = explored.navmap
    return NavMap(explored.states == FREE, explored.origin, explored.resolution, navmap.floor_y)


def occluder_points(config: VVDConfig, explored: ExploredMap, graph: SceneGraph) -> np.ndarray:
    """float [N, 3] what blocks the VVD's rays: the observed scene surfaces (``vvd.occluders = "scene"``) or
    every graph object's points, the target's included (``"objects"``)."""
    if config.occluders == "objects":
        clouds = [o.points for o in graph.objects.values() if len(o.points)]
        return np.concatenate(clouds) if clouds else np.zeros((0, 3))
    return explored.scene_points()


def last_mile(
    target: GraphObject | None,
    occluders: np.ndarray,
    navmap: NavMap,
    here: np.ndarray,
    config: VVDConfig,
    *,
    explored: ExploredMap,
) -> LastMile:
    """VVD over ``target``'s points against ``occluders`` (``config.enabled``), else the nearest traversable
    point; then the shortest path from ``here`` to the chosen viewpoint (moved to the nearest point the agent
    can reach when the explored map's free cells decided traversability)."""
    points = target.points if target is not None else np.zeros((0, 3))
    fallback = target.center if target is not None else None
    reachable = reachable_part(navmap, here)
    traversable = explored_free(explored) if config.traversability == "explored" else reachable
    if config.enabled:
        decision = choose_viewpoint(
            points, occluders, traversable, config, fallback_position=fallback, agent_position=here
        )
    else:
        decision = nearest_viewpoint(points, reachable, fallback_position=fallback)
    trace = VVDTrace(
        candidates=[[float(v) for v in c] for c in decision.candidates],
        scores=[0.0 if not math.isfinite(s) else float(s) for s in decision.scores],
        chosen=decision.best_index,
        target_position=None if fallback is None else [float(v) for v in fallback],
        fallback=decision.fallback_reason,
        snapped=decision.snapped,
        widened=decision.widened,
    )
    if decision.position is None:
        return LastMile(trace, np.zeros((0, 3)))
    leg = shortest_path(navmap, here, nearest_navigable(reachable, decision.position))
    if not math.isfinite(leg.length):
        return LastMile(trace, np.zeros((0, 3)))
    return LastMile(trace, leg.positions)


def leg_steps(leg: np.ndarray, step_length: float) -> list[np.ndarray]:
    """The points float [K, 3] where each step of ``step_length`` along the polyline ``leg`` ends (the last
    at the leg's end): K = ceil(length / step_length), none for a leg of no length."""
    leg = np.asarray(leg, dtype=np.float64).reshape(-1, 3)
    if len(leg) < 2:
        return []
    pieces = np.linalg.norm(np.diff(leg, axis=0), axis=1)
    along = np.concatenate([[0.0], np.cumsum(pieces)])
    length = float(along[-1])
    if length <= 0:
        return []
    marks = np.minimum(step_length * np.arange(1, math.ceil(length / step_length - 1e-9) + 1), length)
    return [point_along(leg, along, mark) for mark in marks]


def point_along(leg: np.ndarray, along: np.ndarray, distance: float) -> np.ndarray:
    """The point ``distance`` metres along the polyline ``leg`` whose cumulative lengths are ``along``."""
    piece = int(np.clip(np.searchsorted(along, distance, side="right") - 1, 0, len(leg) - 2))
    span = along[piece + 1] - along[piece]
    fraction = 0.0 if span <= 0 else (distance - along[piece]) / span
    return leg[piece] + fraction * (leg[piece + 1] - leg[piece])


def leg_until(leg: np.ndarray, distance: float) -> np.ndarray:
    """The first ``distance`` metres of the polyline ``leg``: its corners before that, then the point
    reached."""
    leg = np.asarray(leg, dtype=np.float64).reshape(-1, 3)
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(leg, axis=0), axis=1))])
    kept = leg[along < distance]
    return np.concatenate([kept, point_along(leg, along, distance)[None]])
