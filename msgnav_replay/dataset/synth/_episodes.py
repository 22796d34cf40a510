"""GOAT-style lifelong episodes: goals, descriptions and recorded exploration routes.

An episode holds 3-5 subtasks mixing the three goal types (object category,
scene-generated description, image of the target); a set fraction of them
target an object of a novel category (outside ScanNet-200, so only found
through the Adaptive Vocabulary Update), each novel category at most once per
episode since the vocabulary persists across its subtasks. Each subtask's route starts
where the previous one ended, walks the nav graph through up to two other rooms
(as an agent exploring would) and ends at the station that sees the target,
preferring the one nearest a goal viewpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from ._furniture import SceneObject
from ._stations import StationGraph


def describe(target: SceneObject, objects: list[SceneObject]) -> str:
    """'the <colour> <category>[ on the <parent>] in the <room>, next to the <a> and the <b>'.

    The neighbours are the two nearest objects (by centre distance, same room first)
    of two categories other than the target's and its parent's."""
    by_id = {o.instance_id: o for o in objects}
    parent = by_id.get(target.parent_id) if target.parent_id else None
    text = f"the {target.colour_name} {target.category}"
    if parent is not None:
        text += f" on the {parent.category}"
    text += f" in the {target.room}"
    ranked = sorted(
        (
            o
            for o in objects
            if o.category != target.category and (parent is None or o.category != parent.category)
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

    objects: list[SceneObject]
    stations: StationGraph
    viewpoints: dict[int, np.ndarray]
    """instance id -> [N, 3] goal viewpoints (objects with none are absent)."""
    fractions: dict[int, np.ndarray]
    """instance id -> [N] visible fraction of each viewpoint."""
    seen_from: dict[int, set[int]]
    """instance id -> stations from which it is well seen."""


class RoutePlanner:
    """Shortest paths on the nav graph (edge length = distance between stations)."""

    def __init__(self, stations: StationGraph):
        self.stations = stations
        rows = [i for i, nbrs in enumerate(stations.neighbors) for _ in nbrs]
        cols = [j for nbrs in stations.neighbors for j in nbrs]
        lengths = np.linalg.norm(stations.positions[rows] - stations.positions[cols], axis=1)
        graph = csr_matrix((lengths, (rows, cols)), shape=(len(stations.positions),) * 2)
        self.distance, self.predecessor = dijkstra(graph, directed=False, return_predecessors=True)

    def path(self, start: int, end: int) -> list[int]:
        """Stations from start to end inclusive, along a shortest path."""
        path = [end]
        while path[-1] != start:
            path.append(int(self.predecessor[start, path[-1]]))
        return path[::-1]

    def room_anchor(self, room: str) -> int | None:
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
        rooms = sorted(set(self.stations.rooms) - skip)
        detours = int(rng.choice([0, 1, 1, 2]))
        chosen = [rooms[i] for i in rng.permutation(len(rooms))[:detours]]
        anchors = [a for a in (self.room_anchor(room) for room in chosen) if a is not None]
        anchors.sort(key=lambda a: (self.distance[start, a], a))
        route = [start]
        for waypoint in anchors + [end]:
            route += self.path(route[-1], waypoint)[1:]
        return route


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


def _goal_types(count: int, rng: np.random.Generator) -> list[str]:
    """One of each type (in random order) first, then random types."""
    types = ["object", "description", "image"]
    order = [types[i] for i in rng.permutation(3)]
    order += [types[int(rng.integers(3))] for _ in range(max(0, count - 3))]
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
        if goal_type == "object":
            targets = tuple(sorted(by_category[category]))
        else:
            targets = (pick,)
        with_views = [t for t in targets if t in scene.viewpoints]
        viewpoints = np.concatenate([scene.viewpoints[t] for t in with_views])
        goal_stations = set().union(*(scene.seen_from.get(t, set()) for t in with_views))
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
            )
        )
        used.update(targets)
        used_categories.add(category)
        current = route[-1]
    return subtasks
