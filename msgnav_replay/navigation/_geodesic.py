"""Distance fields on the nav map's 8-connected grid: the replay's guidance (frontier distances to the goal,
the station nearest a position, the part of the map the agent can reach). The metrics (L, L*, distance to
goal) use the exact geodesics of :mod:`._any_angle`.

The nav map's navigable cells are the nodes of an 8-connected grid graph:
a straight step costs ``res`` and a diagonal step ``sqrt(2) * res``; a
diagonal step is allowed only when both cells it cuts past are navigable, so a
path never slips through the corner of an obstacle. Distances are between
cell centres (Dijkstra, ``scipy.sparse.csgraph``). A position off the map or
on a non-navigable cell is snapped to the nearest navigable cell centre: the
snap is logged and counted in :data:`snap_counts`, never raised.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from ..dataset import NavMap

logger = logging.getLogger(__name__)

snap_counts: Counter[str] = Counter()
"""How often a position was snapped, by reason ("off the map", "not navigable")."""

_NEIGHBOUR_STEPS = ((0, 1), (1, 0), (1, 1), (1, -1))
"""Half of the 8-neighbourhood (row, col); the graph is symmetric."""


class NoNavigableCellError(ValueError):
    """The nav map has no navigable cell at all (a broken scene, not a replay condition)."""


@dataclass(frozen=True)
class _GridGraph:
    """The nav map's navigable cells as a sparse graph, with a KD-tree of their centres."""

    navmap: NavMap
    node_of_cell: np.ndarray
    """int64 [H, W]: node index of each navigable cell, -1 elsewhere."""
    cell_of_node: np.ndarray
    """int64 [N, 2]: (row, col) of each node."""
    adjacency: csr_matrix

    @cached_property
    def centres(self) -> cKDTree:
        """KD-tree over the nodes' (x, z) cell centres (built on the first snap)."""
        return cKDTree(self.navmap.cell_to_world(self.cell_of_node))


_graph_cache: list[_GridGraph] = []
_GRAPH_CACHE_SIZE = 4


def _grid_edges(navigable: np.ndarray, resolution: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Edges (a, b, cost) in flat cell indices: straight cost res, diagonal sqrt(2)*res, no corner cutting."""
    height, width = navigable.shape
    flat = np.arange(height * width).reshape(height, width)
    sources, targets, costs = [], [], []
    for d_row, d_col in _NEIGHBOUR_STEPS:
        rows, rows_to = slice(0, height - d_row), slice(d_row, height)
        cols, cols_to = (
            slice(max(0, -d_col), width - max(0, d_col)),
            slice(max(0, d_col), width - max(0, -d_col)),
        )
        ok = navigable[rows, cols] & navigable[rows_to, cols_to]
        if d_row and d_col:  # diagonal: both cells it passes between must be navigable
            ok &= navigable[rows_to, cols] & navigable[rows, cols_to]
        sources.append(flat[rows, cols][ok])
        targets.append(flat[rows_to, cols_to][ok])
        cost = resolution * (math.sqrt(2.0) if d_row and d_col else 1.0)
        costs.append(np.full(int(ok.sum()), cost))
    return np.concatenate(sources), np.concatenate(targets), np.concatenate(costs)


def _grid_graph(navmap: NavMap) -> _GridGraph:
    """The (cached) graph of ``navmap``; built once per nav map object."""
    for cached in _graph_cache:
        if cached.navmap is navmap:
            return cached
    navigable = np.asarray(navmap.navigable, dtype=bool)
    if not navigable.any():
        raise NoNavigableCellError("nav map has no navigable cell")
    cell_of_node = np.argwhere(navigable)
    node_of_cell = np.full(navigable.shape, -1, dtype=np.int64)
    node_of_cell[cell_of_node[:, 0], cell_of_node[:, 1]] = np.arange(len(cell_of_node))
    flat_a, flat_b, costs = _grid_edges(navigable, float(navmap.resolution))
    width = navigable.shape[1]
    node_a = node_of_cell[flat_a // width, flat_a % width]
    node_b = node_of_cell[flat_b // width, flat_b % width]
    n = len(cell_of_node)
    adjacency = csr_matrix(
        (
            np.concatenate([costs, costs]),
            (np.concatenate([node_a, node_b]), np.concatenate([node_b, node_a])),
        ),
        shape=(n, n),
    )
    graph = _GridGraph(navmap, node_of_cell, cell_of_node, adjacency)
    _graph_cache.insert(0, graph)
    del _graph_cache[_GRAPH_CACHE_SIZE:]
    return graph


def _snap_nodes(graph: _GridGraph, positions: np.ndarray) -> np.ndarray:
    """Node of each [N, 3] position: its own cell if navigable, else the nearest navigable cell (counted)."""
    navmap = graph.navmap
    xz = np.asarray(positions, dtype=np.float64).reshape(-1, 3)[:, [0, 2]]
    cells = navmap.world_to_cell(xz)
    inside = navmap.in_bounds(cells)
    nodes = np.full(len(xz), -1, dtype=np.int64)
    nodes[inside] = graph.node_of_cell[cells[inside, 0], cells[inside, 1]]
    off_map = ~inside
    not_navigable = inside & (nodes < 0)
    for mask, reason in ((off_map, "off the map"), (not_navigable, "not navigable")):
        if mask.any():
            snap_counts[reason] += int(mask.sum())
            logger.debug(
                "%d position(s) %s snapped to the nearest navigable cell: %s",
                int(mask.sum()),
                reason,
                np.round(positions.reshape(-1, 3)[mask][:3], 3).tolist(),
            )
    snap = nodes < 0
    if snap.any():
        nodes[snap] = graph.centres.query(xz[snap])[1]
    return nodes


def _node_positions(graph: _GridGraph, nodes: np.ndarray) -> np.ndarray:
    """Floor points (x, floor_y, z) of the nodes' cell centres, float64 [N, 3]."""
    xz = graph.navmap.cell_to_world(graph.cell_of_node[nodes])
    return np.column_stack([xz[:, 0], np.full(len(xz), graph.navmap.floor_y), xz[:, 1]])


def nearest_navigable(navmap: NavMap, position: np.ndarray) -> np.ndarray:
    """The floor point of each position: itself (y set to the floor) when its cell is navigable, else the
    centre of the nearest navigable cell (Euclidean in the xz plane). float64 [3] for a position [3],
    [N, 3] for positions [N, 3]."""
    points = np.asarray(position, dtype=np.float64)
    flat = points.reshape(-1, 3)
    graph = _grid_graph(navmap)
    floor = np.column_stack([flat[:, 0], np.full(len(flat), navmap.floor_y), flat[:, 2]])
    off = ~np.asarray(navmap.is_navigable(flat[:, [0, 2]]), dtype=bool)
    if off.any():
        floor[off] = _node_positions(graph, _snap_nodes(graph, flat[off]))
    return floor[0] if points.ndim == 1 else floor


class ShortestPath(NamedTuple):
    positions: np.ndarray
    """float64 [M, 3] floor points from start to goal (the corners it bends at between); [0, 3] if
    unreachable."""
    length: float
    """Sum of the straight pieces (m); inf if unreachable."""


class DistanceField:
    """Geodesic distance from the nearest of one or many sources to every navigable cell.

    d(cell) = min over sources s of the shortest 8-connected path length (Dijkstra).
    Build once, then query many positions (:meth:`distance`).
    """

    def __init__(self, navmap: NavMap, sources: np.ndarray):
        """Args:
        navmap: the scene's nav map.
        sources: float [N, 3] or [3] world positions; each snaps to the nearest navigable cell.
        """
        self.navmap = navmap
        self._graph = _grid_graph(navmap)
        source_nodes = np.unique(_snap_nodes(self._graph, np.asarray(sources, dtype=np.float64)))
        self._distances = dijkstra(  # directed: the adjacency holds both directions (undirected would
            self._graph.adjacency,  # add its transpose again); the same distances
            directed=True,
            indices=source_nodes,
            min_only=True,
        )

    @property
    def grid(self) -> np.ndarray:
        """float64 [H, W] distance of every cell (inf where not navigable or unreachable)."""
        grid = np.full(self.navmap.navigable.shape, np.inf)
        cells = self._graph.cell_of_node
        grid[cells[:, 0], cells[:, 1]] = self._distances
        return grid

    def distance(self, positions: np.ndarray) -> np.ndarray:
        """float64 [N] distance of each (snapped) position to the nearest source; inf if unreachable."""
        return self._distances[_snap_nodes(self._graph, np.asarray(positions, dtype=np.float64))]
