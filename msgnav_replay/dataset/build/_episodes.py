"""GOAT-style lifelong episodes: goals, descriptions and routes, planned from the object annotations.

An episode holds a few subtasks mixing the three goal types (object category,
generated description, image of the target); a set fraction of them target an
object of a novel category (outside ScanNet-200, so only found through the
Adaptive Vocabulary Update), each novel category at most once per episode since
the vocabulary persists across its subtasks. Each subtask's route starts where
the previous one ended and ends at a station that sees the target:

- :class:`GraphRoutePlanner` (stations placed on the floor) walks the nav graph through up to two other
  rooms (as an agent exploring would) to the station nearest a goal viewpoint;
- :class:`RecordedRoutePlanner` (stations grouped from a recording, numbered in recorded order) replays
  the recording forward to the first station that sees the target, else backward to the nearest one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .._schema import GOAL_TYPES
from ._source import ObjectAnnotation
from ._stations import StationGraph


def describe(target: ObjectAnnotation, objects: Sequence[ObjectAnnotation]) -> str:
    """'the[ <colour>] <category>[ on the <parent>][ in the <room>], next to the <a> and the <b>'
    (colour, parent and room where known).

    The neighbours are the two nearest objects (by centre distance, same room first) of two categories
    other than the target's and its parent's, structure (walls, floors) excluded."""
    by_id = {o.instance_id: o for o in objects}
    parent = by_id.get(target.parent_id) if target.parent_id else None
    text = "the " + " ".join(word for word in (target.colour_name, target.category) if word)
    if parent is not None:
        text += f" on the {parent.category}"
    if target.room is not None:
        text += f" in the {target.room}"
    ranked = sorted(
        (
            o
            for o in objects
            if o.targetable
            and o.category != target.category
            and (parent is None or o.category != parent.category)
        ),
        key=lambda o: (o.room != target.room, float(np.linalg.norm(o.center - target.center)), o.instance_id),
    )
    names: list[str] = []
    for other in ranked:
        if other.category not in names:
            names.append(other.category)
        if len(names) == 2:
            break
    if names:
        text += ", next to " + " and ".join(f"the {name}" for name in names)
    return text


@dataclass(frozen=True)
class SceneTargets:
    """What episode generation needs to know about a scene."""

    objects: Sequence[ObjectAnnotation]
    stations: StationGraph
    viewpoints: dict[int, np.ndarray]
    """instance id -> [N, 3] goal viewpoints the stations can reach (objects with none are absent: never a
    target)."""
    fractions: dict[int, np.ndarray]
    """instance id -> [N] visible fraction of each viewpoint."""
    seen_from: dict[int, set[int]]
    """instance id -> stations from which it is well seen."""


class RoutePlanner(Protocol):
    """Where episodes start and how a subtask's route reaches a station that sees its target."""

    def start(self, rng: np.random.Generator) -> int:
        """An episode's start station."""

    def route(
        self, start: int, goal_stations: set[int], viewpoints: np.ndarray, rng: np.random.Generator
    ) -> list[int]:
        """Stations from ``start`` to one of ``goal_stations``, each a nav-graph neighbour of the last."""


class GraphRoutePlanner:
    """Shortest paths on the nav graph (edge length = distance between stations) with room detours."""

    def __init__(self, stations: StationGraph):
        self.stations = stations
        rows = [i for i, nbrs in enumerate(stations.neighbors) for _ in nbrs]
        cols = [j for nbrs in stations.neighbors for j in nbrs]
        lengths = np.linalg.norm(stations.positions[rows] - stations.positions[cols], axis=1)
        graph = csr_matrix((lengths, (rows, cols)), shape=(len(stations.positions),) * 2)
        self.distance, self.predecessor = dijkstra(graph, directed=False, return_predecessors=True)

    def start(self, rng: np.random.Generator) -> int:
        """A station drawn uniformly."""
        return int(rng.integers(len(self.stations.positions)))

    def path(self, start: int, end: int) -> list[int]:
        """Stations from start to end inclusive, along a shortest path."""
        path = [end]
        while path[-1] != start:
            path.append(int(self.predecessor[start, path[-1]]))
        return path[::-1]

    def room_anchor(self, room: str | None) -> int | None:
        """The station of a room nearest the mean of that room's stations."""
        members = [i for i, r in enumerate(self.stations.rooms) if r == room]
        if not members:
            return None
        mean = self.stations.positions[members].mean(axis=0)
        return min(members, key=lambda i: (float(np.linalg.norm(self.stations.positions[i] - mean)), i))

    def route(
        self, start: int, goal_stations: set[int], viewpoints: np.ndarray, rng: np.random.Generator
    ) -> list[int]:
        """Start -> up to two other rooms' anchors -> the goal station scored by
        (distance to the nearest viewpoint) + 0.25 (graph distance from start)."""
        goals = sorted(goal_stations)
        near = [float(np.min(np.linalg.norm(viewpoints - self.stations.positions[s], axis=1))) for s in goals]
        end = min(
            zip(goals, near, strict=True),
            key=lambda item: (item[1] + 0.25 * self.distance[start, item[0]], item[0]),
        )[0]
        skip = {self.stations.rooms[start], self.stations.rooms[end]}
        rooms = sorted(room for room in set(self.stations.rooms) - skip if room is not None)
        detours = int(rng.choice([0, 1, 1, 2]))
        chosen = [rooms[i] for i in rng.permutation(len(rooms))[:detours]]
        anchors = [a for a in (self.room_anchor(room) for room in chosen) if a is not None]
        anchors.sort(key=lambda a: (self.distance[start, a], a))
        route = [start]
        for waypoint in anchors + [end]:
            route += self.path(route[-1], waypoint)[1:]
        return route


@dataclass(frozen=True)
class RecordedRoutePlanner:
    """Routes along a recording whose stations are numbered in recorded order (consecutive stations are
    nav-graph neighbours): the recording replayed forward, or backward when the target is behind."""

    stations: int
    """Number of stations."""

    def start(self, rng: np.random.Generator) -> int:
        """A station drawn uniformly."""
        return int(rng.integers(self.stations))

    def route(
        self, start: int, goal_stations: set[int], viewpoints: np.ndarray, rng: np.random.Generator
    ) -> list[int]:
        """start, start + 1, ..., the first goal station at or after start; else start, start - 1, ...,
        the last goal station before it."""
        ahead = [s for s in goal_stations if s >= start]
        if ahead:
            return list(range(start, min(ahead) + 1))
        return list(range(start, max(goal_stations) - 1, -1))


@dataclass(frozen=True)
class PlannedSubtask:
    goal_type: str
    category: str
    target_ids: tuple[int, ...]
    viewpoints: np.ndarray
    route: list[int]
    text: str | None = None
    image_target: int | None = None
    """For image goals: the instance the picture shows."""
    left_out: tuple[int, ...] = ()
    """For object goals: the instances of the category left out of the targets, having no reachable goal
    viewpoint (GOAT-Bench keeps only instances with view points)."""


def _goal_types(count: int, rng: np.random.Generator) -> list[str]:
    """One of each type (in random order) first, then random types."""
    types = GOAL_TYPES
    order = [types[i] for i in rng.permutation(len(types))]
    order += [types[int(rng.integers(len(types)))] for _ in range(max(0, count - len(types)))]
    return order[:count]


def plan_episode(
    scene: SceneTargets,
    planner: RoutePlanner,
    start: int,
    count: int,
    rng: np.random.Generator,
    *,
    novel_categories: frozenset[str] = frozenset(),
    novel_fraction: float = 0.0,
) -> list[PlannedSubtask]:
    """Subtasks of one episode, each routed from where the previous ended.

    Each subtask targets, with probability ``novel_fraction``, an object of a novel category not yet
    targeted in the episode (when there is one), else an object of another category."""
    by_id = {o.instance_id: o for o in scene.objects}
    eligible = sorted(i for i in scene.viewpoints if scene.seen_from.get(i))
    novel = [i for i in eligible if by_id[i].category in novel_categories]
    known = [i for i in eligible if by_id[i].category not in novel_categories] or eligible
    by_category: dict[str, list[int]] = {}
    for o in scene.objects:
        by_category.setdefault(o.category, []).append(o.instance_id)
    subtasks: list[PlannedSubtask] = []
    used: set[int] = set()
    used_categories: set[str] = set()
    current = start
    for goal_type in _goal_types(count, rng):
        wants_novel = rng.random() < novel_fraction
        unused_novel = [i for i in novel if by_id[i].category not in used_categories]
        pool = unused_novel if wants_novel and unused_novel else known
        fresh = (
            [i for i in pool if i not in used and current not in scene.seen_from[i]]
            or [i for i in pool if i not in used]
            or pool
        )
        if goal_type != "object":
            ambiguous = [i for i in fresh if len(by_category[by_id[i].category]) > 1]
            if ambiguous and rng.random() < 0.7:
                fresh = ambiguous
        pick = fresh[int(rng.integers(len(fresh)))]
        category = by_id[pick].category
        left_out: tuple[int, ...] = ()
        if goal_type == "object":
            targets = tuple(sorted(t for t in by_category[category] if t in scene.viewpoints))
            left_out = tuple(sorted(t for t in by_category[category] if t not in scene.viewpoints))
        else:
            targets = (pick,)
        viewpoints = np.concatenate([scene.viewpoints[t] for t in targets])
        goal_stations = set().union(*(scene.seen_from.get(t, set()) for t in targets))
        route = planner.route(current, goal_stations, viewpoints, rng)
        subtasks.append(
            PlannedSubtask(
                goal_type=goal_type,
                category=category,
                target_ids=targets,
                viewpoints=viewpoints,
                route=route,
                text=describe(by_id[pick], scene.objects) if goal_type == "description" else None,
                image_target=pick if goal_type == "image" else None,
                left_out=left_out,
            )
        )
        used.update(targets)
        used_categories.add(category)
        current = route[-1]
    return subtasks
