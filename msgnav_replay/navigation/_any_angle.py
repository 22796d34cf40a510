"""Exact geodesics on the nav map: Euclidean shortest paths inside the navigable region (DESIGN.md section 6).

The navigable region is the union of the nav map's navigable cells as closed squares; a path may run along
its boundary (hug a wall) but never through a blocked cell's interior, nor squeeze between two blocked cells
that touch at a corner. In such a polygonal region a shortest path between two points is a polyline that
bends only at reflex vertices of the region (Lozano-Perez and Wesley 1979): here the grid vertices with
exactly three navigable cells around them. So, with V the reflex vertices and |ab| the Euclidean length,

    d(p, G) = min( min_{g in G, p sees g} |pg| ,  min_{c in V, p sees c} |pc| + D_G(c) ),

where D_G(c) is the shortest distance from vertex c to the goal set G over the visibility graph of V
(Dijkstra from a virtual source joined to every vertex c with weight min_{g sees c} |cg|). "p sees q" is
:meth:`_Region.clear`: the segment pq stays in the region. Distances are measured from the exact
positions (no cell-centre quantisation): two points 4.8 cm apart in one cell are 4.8 cm apart.

A position outside the region is moved to the nearest point of the region (the snap is logged and counted
in :data:`._geodesic.snap_counts`). Work is in cell units, u = (x - origin_x) / res along the columns and
w = (z - origin_z) / res along the rows, so grid vertices are exact integers.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from ..dataset import NavMap
from ..perception._rows import row_norms
from ._geodesic import NoNavigableCellError, ShortestPath, snap_counts

logger = logging.getLogger(__name__)

_ON_LINE = 1e-9
"""In cell units: a coordinate this close to an integer lies on a grid line."""

_SNAP_CANDIDATES = 9
"""Navigable cells (nearest centres first) whose squares are searched for the nearest point of the region."""

_SEGMENT_CHUNK = 1 << 15
"""Crossings (and sample points) handled at once by :meth:`_Region.clear`: bounds its memory, and chunks
this small stay in cache (a large new array costs its page faults: 2^21 took a third longer)."""

_PRUNE_SAMPLES = 16
"""Inner points per segment of the cheap rejection test before the exact line-of-sight test."""


@dataclass(frozen=True)
class _Region:
    """The navigable region of one nav map, its reflex vertices and their visibility graph."""

    navmap: NavMap

    @cached_property
    def padded(self) -> np.ndarray:
        """bool [H + 2, W + 2]: the navigable grid with a blocked border (cell (r, c) at [r + 1, c + 1])."""
        return np.pad(np.asarray(self.navmap.navigable, dtype=bool), 1)

    @cached_property
    def _corners(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, w) float64 [V, 2] of the reflex vertices (grid vertices with exactly 3 navigable cells around)
        and, int64 [V, 2], the signs (su, sw) of the quadrant their blocked cell fills."""
        grid = self.padded.astype(np.int8)
        quadrants = {
            (-1, -1): grid[:-1, :-1],
            (1, -1): grid[:-1, 1:],
            (-1, 1): grid[1:, :-1],
            (1, 1): grid[1:, 1:],
        }
        around = sum(quadrants.values())  # vertex (w, u) at [w, u]
        w, u = np.nonzero(around == 3)
        signs = np.zeros((len(u), 2), dtype=np.int64)
        for sign, cells in quadrants.items():
            signs[cells[w, u] == 0] = sign
        return np.column_stack([u, w]).astype(np.float64), signs

    @property
    def vertices(self) -> np.ndarray:
        """float64 [V, 2] (u, w) of the reflex vertices."""
        return self._corners[0]

    @property
    def signs(self) -> np.ndarray:
        """int64 [V, 2] (su, sw) of the quadrant each reflex vertex's blocked cell fills."""
        return self._corners[1]

    @cached_property
    def edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(a, b, |ab|) of the visibility graph: reflex vertices a < b that see each other, the line ab
        tangent to the region at both (a shortest path can bend at a only if the line does not cut into a's
        blocked quadrant on either side of a)."""
        vertices, signs = self._corners
        count = len(vertices)
        a, b = np.triu_indices(count, k=1)
        direction = np.sign(vertices[b] - vertices[a]).astype(np.int64)
        # the line cuts into vertex v's quadrant s_v where d or -d points strictly into it
        cuts = [(direction == signs[v]).all(1) | (direction == -signs[v]).all(1) for v in (a, b)]
        tangent = ~cuts[0] & ~cuts[1]
        a, b = a[tangent], b[tangent]
        clear = self.clear(vertices[a], vertices[b])
        a, b = a[clear], b[clear]
        return a, b, np.linalg.norm(vertices[a] - vertices[b], axis=1)

    @cached_property
    def _centres(self) -> tuple[cKDTree, np.ndarray]:
        """KD-tree over the navigable cells' centres (u, w), and those cells (row, col)."""
        cells = np.argwhere(np.asarray(self.navmap.navigable, dtype=bool))
        return cKDTree(cells[:, ::-1] + 0.5), cells

    # -- positions --------------------------------------------------------------------------------------
    def to_cells(self, positions: np.ndarray) -> np.ndarray:
        """float64 [N, 2] (u, w) of world positions [N, 3]."""
        xz = np.asarray(positions, dtype=np.float64).reshape(-1, 3)[:, [0, 2]]
        return (xz - np.asarray(self.navmap.origin, dtype=np.float64)) / float(self.navmap.resolution)

    def to_world(self, points: np.ndarray) -> np.ndarray:
        """float64 [N, 3] floor points (x, floor_y, z) of (u, w) points [N, 2]."""
        xz = np.asarray(self.navmap.origin) + np.asarray(points).reshape(-1, 2) * float(
            self.navmap.resolution
        )
        return np.column_stack([xz[:, 0], np.full(len(xz), self.navmap.floor_y), xz[:, 1]])

    def snap(self, points: np.ndarray) -> np.ndarray:
        """Each (u, w) point itself if it lies in the region, else the nearest point of the region (the
        nearest point of one of the ``_SNAP_CANDIDATES`` navigable squares with the nearest centres)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        tree, cells = self._centres
        if len(cells) == 0:
            raise NoNavigableCellError("nav map has no navigable cell")
        count = min(_SNAP_CANDIDATES, len(cells))
        _, nearest = tree.query(points, k=count)
        nearest = np.asarray(nearest).reshape(len(points), count)
        low = cells[nearest][..., ::-1].astype(np.float64)  # square [low, low + 1] in (u, w)
        closest = np.clip(points[:, None, :], low, low + 1.0)
        gaps = np.linalg.norm(closest - points[:, None, :], axis=2)
        best = np.argmin(gaps, axis=1)
        moved = gaps[np.arange(len(points)), best] > _ON_LINE
        if moved.any():
            self._count_snaps(points[moved])
        snapped = points.copy()
        snapped[moved] = closest[np.flatnonzero(moved), best[moved]]
        return snapped

    def _count_snaps(self, points: np.ndarray) -> None:
        height, width = self.navmap.navigable.shape
        off = (points[:, 0] < 0) | (points[:, 1] < 0) | (points[:, 0] > width) | (points[:, 1] > height)
        for count, reason in ((int(off.sum()), "off the map"), (int((~off).sum()), "not navigable")):
            if count:
                snap_counts[reason] += count
                logger.debug("%d position(s) %s moved to the nearest navigable point", count, reason)

    # -- line of sight ----------------------------------------------------------------------------------
    def clear(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """bool [N]: segment start_i -> end_i (cell units) lies in the region.

        The segment is cut at every grid line it crosses; each piece lies inside one cell or along one grid
        line. A piece inside a cell needs that cell navigable; a piece along a grid line needs one of the
        two cells beside it navigable; two consecutive pieces in diagonally adjacent cells (the segment
        passes a grid vertex) need one of the two other cells at that vertex navigable (no squeezing
        between blocked cells that touch at a corner)."""
        starts = np.asarray(starts, dtype=np.float64).reshape(-1, 2)
        ends = np.asarray(ends, dtype=np.float64).reshape(-1, 2)
        result = np.zeros(len(starts), dtype=bool)
        maybe = np.flatnonzero(~self._sample_blocked(starts, ends))
        starts, ends = starts[maybe], ends[maybe]
        crossings = _crossing_counts(starts, ends)
        begin = 0
        while begin < len(starts):
            end = begin + 1
            total = int(crossings[begin])
            while end < len(starts) and total + crossings[end] <= _SEGMENT_CHUNK:
                total += int(crossings[end])
                end += 1
            result[maybe[begin:end]] = self._clear_chunk(starts[begin:end], ends[begin:end])
            begin = end
        return result

    def _sample_blocked(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """bool [N]: an inner point of the segment, among evenly spaced ones (:data:`_PRUNE_SAMPLES` of them,
        then one per cell of its length for the segments that pass), lies strictly inside a blocked cell
        (off every grid line), so the segment certainly leaves the region. A cheap test that spares the exact
        one most segments of a cluttered map; it never rejects a clear segment."""
        offsets = np.abs(ends - starts)
        lengths = offsets[:, 0] + offsets[:, 1]
        blocked = self._any_sample_blocked(starts, ends, np.full(len(starts), _PRUNE_SAMPLES))
        left = np.flatnonzero(~blocked)
        dense = np.ceil(lengths[left]).astype(np.int64)
        blocked[left] = self._any_sample_blocked(starts[left], ends[left], dense)
        return blocked

    def _any_sample_blocked(self, starts: np.ndarray, ends: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """bool [N]: of ``counts[i]`` points evenly spaced strictly inside segment i, one lies strictly inside
        a blocked cell."""
        blocked = np.zeros(len(starts), dtype=bool)
        totals = np.cumsum(counts)
        offsets = ends - starts
        begin = 0
        while begin < len(starts):  # chunks of about _SEGMENT_CHUNK points
            end = max(begin + 1, int(np.searchsorted(totals, totals[begin] - counts[begin] + _SEGMENT_CHUNK)))
            part = np.arange(begin, min(end, len(starts)))
            owner = np.repeat(part, counts[part])
            fraction = (_ranks(counts[part]) + 1.0) / (counts[owner] + 1.0)
            u = starts[owner, 0] + fraction * offsets[owner, 0]  # coordinate by coordinate: narrow arrays
            w = starts[owner, 1] + fraction * offsets[owner, 1]  # are slow to reduce across
            inner = (np.abs(u - np.round(u)) > _ON_LINE) & (np.abs(w - np.round(w)) > _ON_LINE)
            outside = ~self._navigable_cells(np.floor(w).astype(np.int64), np.floor(u).astype(np.int64))
            blocked[owner[inner & outside]] = True
            begin = int(part[-1]) + 1
        return blocked

    def _clear_chunk(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        offsets = ends - starts
        on_line = (np.abs(offsets) < _ON_LINE) & (np.abs(starts - np.round(starts)) < _ON_LINE)
        along = on_line.any(axis=1)  # the segment runs along a grid line
        clear = np.ones(len(starts), dtype=bool)
        if along.any():
            clear[along] = self._clear_along_lines(starts[along], ends[along], on_line[along, 0])
        if (~along).any():
            clear[~along] = self._clear_across_lines(starts[~along], ends[~along])
        return clear

    def _clear_across_lines(self, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """:meth:`clear` for segments that do not run along a grid line: the cells on both sides of every
        grid-line crossing, and the cells of the first and last pieces, must be navigable; at a crossing
        through a grid vertex, so must one of the two cells beside the diagonal step."""
        offsets = ends - starts
        blocked = np.zeros(len(starts), dtype=bool)
        first, last = np.ones(len(starts)), np.zeros(len(starts))
        for axis in range(2):  # axis 0: lines u = k (columns), axis 1: lines w = k (rows)
            owner, t = _line_crossings(starts, ends, axis)
            if len(owner) == 0:
                continue
            np.minimum.at(first, owner, t)
            np.maximum.at(last, owner, t)
            other = 1 - axis
            line = np.round(starts[owner, axis] + t * offsets[owner, axis]).astype(np.int64)
            across = starts[owner, other] + t * offsets[owner, other]
            at_vertex = np.abs(across - np.round(across)) < _ON_LINE
            forward = offsets[owner] > 0
            # cell (row, col) = (w index, u index) just before and just after the crossing
            before, after = np.zeros((len(owner), 2), np.int64), np.zeros((len(owner), 2), np.int64)
            before[:, other] = line - forward[:, axis]
            after[:, other] = line - ~forward[:, axis]
            vertex_line = np.round(across).astype(np.int64)
            plain = np.floor(across).astype(np.int64)
            before[:, axis] = np.where(at_vertex, vertex_line - forward[:, other], plain)
            after[:, axis] = np.where(at_vertex, vertex_line - ~forward[:, other], plain)
            ok = self._navigable(before) & self._navigable(after)
            side_a = self._navigable(np.column_stack([before[:, 0], after[:, 1]]))
            side_b = self._navigable(np.column_stack([after[:, 0], before[:, 1]]))
            ok &= ~at_vertex | side_a | side_b
            blocked[owner[~ok]] = True
        for t in (0.5 * first, 0.5 * (last + 1.0)):  # midpoints of the first and last pieces
            middle = starts + t[:, None] * offsets
            blocked |= ~self._navigable(np.floor(middle[:, ::-1]).astype(np.int64))
        return ~blocked

    def _clear_along_lines(self, starts: np.ndarray, ends: np.ndarray, vertical: np.ndarray) -> np.ndarray:
        """:meth:`clear` for segments along a grid line (u constant if ``vertical``, else w constant): each
        unit piece of the line they cover needs one of the two cells beside it navigable."""
        rows = np.arange(len(starts))
        varying = np.where(vertical, 1, 0)
        a, b = starts[rows, varying], ends[rows, varying]
        low = np.floor(np.minimum(a, b) + _ON_LINE)
        counts = np.maximum(np.ceil(np.maximum(a, b) - _ON_LINE) - low, 0).astype(np.int64)
        owner = np.repeat(rows, counts)
        index = (low[owner] + _ranks(counts)).astype(np.int64)
        line = np.round(starts[owner, 1 - varying[owner]]).astype(np.int64)
        up = vertical[owner]
        # along u = k (vertical): pieces in rows `index` between cols k - 1 and k; along w = k: the reverse
        cell_a = np.where(up[:, None], np.column_stack([index, line]), np.column_stack([line, index]))
        cell_b = cell_a - np.where(up[:, None], [0, 1], [1, 0])
        ok = self._navigable(cell_a) | self._navigable(cell_b)
        blocked = np.zeros(len(starts), dtype=bool)
        blocked[owner[~ok]] = True
        return ~blocked

    def _navigable(self, cells: np.ndarray) -> np.ndarray:
        """bool [N]: cell (row, col) is navigable (False off the map)."""
        return self._navigable_cells(cells[:, 0], cells[:, 1])

    def _navigable_cells(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """bool [N]: cell (rows[i], cols[i]) is navigable (False off the map)."""
        padded = self.padded
        rows = np.clip(rows + 1, 0, padded.shape[0] - 1)
        cols = np.clip(cols + 1, 0, padded.shape[1] - 1)
        return padded[rows, cols]


def _ranks(counts: np.ndarray) -> np.ndarray:
    """0, 1, ..., c_i - 1 for each count c_i, concatenated."""
    return np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)


def _line_crossings(starts: np.ndarray, ends: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """(segment index, t) of every crossing t in (0, 1) of a grid line of coordinate ``axis`` strictly
    between the segment's ends."""
    a, b = starts[:, axis], ends[:, axis]
    first = np.floor(np.minimum(a, b) + _ON_LINE) + 1
    counts = np.maximum(np.ceil(np.maximum(a, b) - _ON_LINE) - first, 0).astype(np.int64)
    owner = np.repeat(np.arange(len(starts)), counts)
    lines = first[owner] + _ranks(counts)
    return owner, (lines - a[owner]) / (b[owner] - a[owner])


def _crossing_counts(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Grid lines strictly inside each segment's u and w ranges, plus its two ends."""
    low, high = np.minimum(starts, ends), np.maximum(starts, ends)
    lines = np.maximum(np.ceil(high - _ON_LINE) - np.floor(low + _ON_LINE) - 1, 0).astype(np.int64)
    return lines.sum(axis=1) + 2


_region_cache: list[_Region] = []
_REGION_CACHE_SIZE = 4


def _region(navmap: NavMap) -> _Region:
    """The (cached) region of ``navmap``; built once per nav map object."""
    for cached in _region_cache:
        if cached.navmap is navmap:
            return cached
    region = _Region(navmap)
    _region_cache.insert(0, region)
    del _region_cache[_REGION_CACHE_SIZE:]
    return region


class GoalDistance:
    """Exact geodesic distance d(p, G) from any position to the nearest of a set of goals (module docstring),
    and the shortest path there."""

    def __init__(self, navmap: NavMap, goals: np.ndarray):
        """Args:
        navmap: the scene's nav map.
        goals: float [N, 3] or [3] world positions; each outside the region moves to its nearest point.
        """
        self.navmap = navmap
        self._region = region = _region(navmap)
        goals = np.asarray(goals, dtype=np.float64).reshape(-1, 3)
        self._goals = region.snap(region.to_cells(goals)) if len(goals) else np.zeros((0, 2))
        count = len(region.vertices)
        direct, self._first_goal = np.full(count, np.inf), np.full(count, -1, dtype=np.int64)
        if len(self._goals) and count:
            direct, self._first_goal = self._direct(region.vertices, self._goals)
        # Dijkstra from a virtual source (index V) joined to each vertex c by min_{g sees c} |cg|; scipy reads
        # a zero weight as "no edge", so a vertex standing on a goal gets the smallest positive weight
        a, b, lengths = region.edges
        seen = np.flatnonzero(np.isfinite(direct))
        graph = csr_matrix(
            (
                np.concatenate([lengths, lengths, np.maximum(direct[seen], np.finfo(float).tiny)]),
                (np.concatenate([a, b, np.full(len(seen), count)]), np.concatenate([b, a, seen])),
            ),
            shape=(count + 1, count + 1),
        )
        distances, self._previous = dijkstra(graph, directed=True, indices=count, return_predecessors=True)
        self._vertex_distance = distances[:count]
        """D_G(c) of each reflex vertex (cell units)."""

    def _direct(self, points: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(min_{t seen} |pt|, index of that t or -1) for each (u, w) point p over ``targets`` [T, 2]."""
        a = np.repeat(points, len(targets), axis=0)
        b = np.tile(targets, (len(points), 1))
        lengths = row_norms(a - b)
        lengths[~self._region.clear(a, b)] = np.inf
        lengths = lengths.reshape(len(points), len(targets))
        index = np.argmin(lengths, axis=1)
        best = lengths[np.arange(len(points)), index]
        return best, np.where(np.isfinite(best), index, -1)

    def _best(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d(p, G) in cell units, the first step) of each (u, w) point: the first step is a goal index g
        (straight to goal g) or |G| + c (to reflex vertex c first), -1 when no goal is reachable."""
        region = self._region
        # targets: the goals (reached directly), then the vertices (and on from there)
        targets = np.concatenate([self._goals, region.vertices])
        if len(targets) == 0:
            return np.full(len(points), np.inf), np.full(len(points), -1)
        offsets = np.concatenate([np.zeros(len(self._goals)), self._vertex_distance])
        a = np.repeat(points, len(targets), axis=0)
        b = np.tile(targets, (len(points), 1))
        lengths = row_norms(a - b) + np.tile(offsets, len(points))
        # a path bends at its first vertex c only if the line pc does not cut into c's blocked quadrant
        signs = np.tile(
            np.concatenate([np.zeros((len(self._goals), 2), np.int64), region.signs]), (len(points), 1)
        )
        direction = np.sign(b - a).astype(np.int64)
        cuts = (direction == signs).all(1) | (direction == -signs).all(1)
        candidate = np.flatnonzero(np.isfinite(lengths) & ~cuts)
        lengths[np.setdiff1d(np.arange(len(a)), candidate)] = np.inf
        lengths[candidate[~region.clear(a[candidate], b[candidate])]] = np.inf
        lengths = lengths.reshape(len(points), len(targets))
        first = np.argmin(lengths, axis=1)  # ties: a goal (listed first) before a vertex
        best = lengths[np.arange(len(points)), first]
        return best, np.where(np.isfinite(best), first, -1)

    def straight_line(self, positions: np.ndarray) -> np.ndarray:
        """float64 [N] min_g |p - g| (m) between the same (moved into the region) points that
        :meth:`distance` measures: a lower bound of it."""
        region = self._region
        points = region.snap(region.to_cells(positions))
        if len(self._goals) == 0:
            return np.full(len(points), np.inf)
        gaps = np.linalg.norm(points[:, None, :] - self._goals[None, :, :], axis=2).min(axis=1)
        return gaps * float(self.navmap.resolution)

    def distance(self, positions: np.ndarray) -> np.ndarray:
        """float64 [N] d(p, G) of each position (m); inf if no goal is reachable."""
        region = self._region
        return self._best(region.snap(region.to_cells(positions)))[0] * float(self.navmap.resolution)

    def path_from(self, position: np.ndarray) -> ShortestPath:
        """The shortest path from ``position`` (moved into the region if outside) to its nearest goal: the
        position, the reflex vertices it bends at, the goal."""
        region = self._region
        point = region.snap(region.to_cells(position))[0]
        distances, firsts = self._best(point[None])
        distance, first = float(distances[0]), int(firsts[0])
        if first < 0:
            return ShortestPath(np.zeros((0, 3)), math.inf)
        corners, goals = [point], len(self._goals)
        vertex = first - goals if first >= goals else None
        goal = first if first < goals else -1
        while vertex is not None:
            corners.append(region.vertices[vertex])
            previous = int(self._previous[vertex])
            if previous == len(region.vertices):  # the virtual source: the path leaves for a goal here
                goal, vertex = int(self._first_goal[vertex]), None
            else:
                vertex = previous
        corners.append(self._goals[goal])
        return ShortestPath(region.to_world(np.array(corners)), distance * float(self.navmap.resolution))


def geodesic_distance(navmap: NavMap, start_xyz: np.ndarray, goals_xyz: np.ndarray) -> float:
    """Exact geodesic distance (m) from ``start_xyz`` [3] to the nearest of ``goals_xyz`` [N, 3]; inf if none
    is reachable or there are no goals."""
    goals = np.asarray(goals_xyz, dtype=np.float64).reshape(-1, 3)
    if len(goals) == 0:
        return math.inf
    return float(GoalDistance(navmap, goals).distance(start_xyz)[0])


def shortest_path(navmap: NavMap, start: np.ndarray, goal: np.ndarray) -> ShortestPath:
    """The exact shortest path from ``start`` [3] to ``goal`` [3] and its length."""
    return GoalDistance(navmap, np.asarray(goal, dtype=np.float64).reshape(1, 3)).path_from(start)


def polyline_length(navmap: NavMap, positions: np.ndarray) -> float:
    """L = sum_i d(p_i, p_i+1) (m) over consecutive positions [N, 3]: each step a straight segment where it
    stays in the region, else the exact geodesic between its ends (the one metric of L and L*)."""
    points = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if len(points) < 2:
        return 0.0
    region = _region(navmap)
    cells = region.snap(region.to_cells(points))
    steps = np.linalg.norm(np.diff(cells, axis=0), axis=1) * float(navmap.resolution)
    for index in np.flatnonzero(~region.clear(cells[:-1], cells[1:])):
        steps[index] = GoalDistance(navmap, points[index + 1]).distance(points[index])[0]
    return float(steps.sum())
