"""The nav map, the stations on the free floor and the nav graph between them.

Nav map: floor cells (room interiors and doorway gaps) at ``nav_resolution``,
minus every cell that touches an object footprint, minus every cell closer
than the agent radius to a blocked cell (clearance = EDT * res - res * sqrt(2) / 2,
a lower bound of the distance from a cell centre to anything inside the nearest
blocked cell), restricted to the largest 4-connected component.
Stations: a lattice about ``station_spacing`` apart in every room plus one at
every doorway, each snapped to the nearest navigable cell; nav-graph links join
stations up to 1.5 spacings apart whose straight segment stays on navigable
cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from .._types import NavMap
from ._config import SynthConfig
from ._furniture import SceneObject
from ._layout import Apartment, Rect

_FLAT_OBJECT = 0.03
"""Objects lower than this (mats, m) do not block the agent."""


def _rasterise(
    navmap_shape: tuple[int, int], origin: np.ndarray, res: float, rects: list[Rect]
) -> np.ndarray:
    """bool [H, W]: cells whose centre lies in any rectangle."""
    rows, cols = navmap_shape
    x = origin[0] + (np.arange(cols) + 0.5) * res
    z = origin[1] + (np.arange(rows) + 0.5) * res
    mask = np.zeros(navmap_shape, dtype=bool)
    for r in rects:
        mask[np.ix_((z >= r.z0) & (z <= r.z1), (x >= r.x0) & (x <= r.x1))] = True
    return mask


def build_navmap(apartment: Apartment, objects: list[SceneObject], config: SynthConfig) -> NavMap:
    """Navigable floor cells: floor minus obstacles dilated by the agent radius, largest component."""
    res = config.nav_resolution
    e = apartment.extent
    origin = np.array([e.x0 - 0.25, e.z0 - 0.25])
    shape = (int(np.ceil((e.z1 - e.z0 + 0.5) / res)), int(np.ceil((e.x1 - e.x0 + 0.5) / res)))
    floor = _rasterise(
        shape,
        origin,
        res,
        [room.interior for room in apartment.rooms] + [door.gap for door in apartment.doorways],
    )
    grow = res / 2.0  # a cell is blocked when it touches the footprint, not only when its centre is inside
    obstacles = [
        Rect(o.bbox_min[0] - grow, o.bbox_min[2] - grow, o.bbox_max[0] + grow, o.bbox_max[2] + grow)
        for o in objects
        if o.bbox_min[1] < config.camera_height and o.bbox_max[1] > _FLAT_OBJECT
    ]
    free = floor & ~_rasterise(shape, origin, res, obstacles)
    clearance = ndimage.distance_transform_edt(free) * res - res * np.sqrt(2.0) / 2.0
    navigable = free & (clearance >= config.agent_radius)
    labels, count = ndimage.label(navigable)
    if count > 1:
        sizes = np.bincount(labels.ravel())[1:]
        navigable = labels == 1 + int(np.argmax(sizes))
    return NavMap(navigable=navigable, origin=origin, resolution=float(res), floor_y=0.0)


def segment_clear(navmap: NavMap, a: np.ndarray, b: np.ndarray, step: float = 0.025) -> bool:
    """True when every point a + s (b - a) (x, z), sampled every ``step`` m, is on a navigable cell."""
    count = max(2, int(np.ceil(np.linalg.norm(b - a) / step)) + 1)
    s = np.linspace(0.0, 1.0, count)[:, None]
    return bool(navmap.is_navigable(a + s * (b - a)).all())


@dataclass(frozen=True)
class StationGraph:
    positions: np.ndarray
    """float64 [N, 3] (x, floor_y, z)."""
    neighbors: tuple[tuple[int, ...], ...]
    rooms: tuple[str, ...]


def _lattice(rect: Rect, spacing: float) -> np.ndarray:
    """Points (x, z) centred in a rectangle, about ``spacing`` apart."""
    nx = max(1, int(round((rect.x1 - rect.x0) / spacing)))
    nz = max(1, int(round((rect.z1 - rect.z0) / spacing)))
    xs = rect.x0 + (np.arange(nx) + 0.5) * (rect.x1 - rect.x0) / nx
    zs = rect.z0 + (np.arange(nz) + 0.5) * (rect.z1 - rect.z0) / nz
    return np.stack(np.meshgrid(xs, zs), axis=-1).reshape(-1, 2)


def place_stations(apartment: Apartment, navmap: NavMap, config: SynthConfig) -> StationGraph:
    """Stations on the free floor about ``station_spacing`` apart, linked where straight passage is clear."""
    spacing = config.station_spacing
    candidates = [np.array([door.centre for door in apartment.doorways])]
    candidates += [_lattice(room.interior, spacing) for room in apartment.rooms]
    points = np.concatenate(candidates)
    # Snap each point to the nearest navigable cell (within 0.45 spacings).
    _, (near_row, near_col) = ndimage.distance_transform_edt(~navmap.navigable, return_indices=True)
    cells = navmap.world_to_cell(points)
    inside = navmap.in_bounds(cells)
    points, cells = points[inside], cells[inside]
    snapped_cells = np.stack([near_row[cells[:, 0], cells[:, 1]], near_col[cells[:, 0], cells[:, 1]]], axis=1)
    snapped = navmap.cell_to_world(snapped_cells)
    keep = np.linalg.norm(snapped - points, axis=1) <= 0.45 * spacing
    kept: list[np.ndarray] = []
    for point in snapped[keep]:
        if all(np.linalg.norm(point - other) >= 0.55 * spacing for other in kept):
            kept.append(point)
    xz = np.array(sorted(kept, key=lambda p: (round(p[1], 6), round(p[0], 6))))
    distance = np.linalg.norm(xz[:, None] - xz[None], axis=-1)
    edges = {
        (i, j)
        for i in range(len(xz))
        for j in range(i + 1, len(xz))
        if distance[i, j] <= 1.5 * spacing and segment_clear(navmap, xz[i], xz[j])
    }
    edges = _join_components(xz, edges, distance, navmap, spacing)
    adjacency = csr_matrix(
        (np.ones(len(edges)), ([i for i, _ in edges], [j for _, j in edges])), shape=(len(xz),) * 2
    )
    _, labels = connected_components(adjacency, directed=False)
    main = np.flatnonzero(labels == np.bincount(labels).argmax())
    renumber = {int(old): new for new, old in enumerate(main)}
    neighbors: list[set[int]] = [set() for _ in main]
    for i, j in edges:
        if i in renumber and j in renumber:
            neighbors[renumber[i]].add(renumber[j])
            neighbors[renumber[j]].add(renumber[i])
    positions = np.stack([xz[main, 0], np.full(len(main), navmap.floor_y), xz[main, 1]], axis=1)
    rooms = tuple(apartment.room_at(x, z) or "corridor" for x, _, z in positions)
    return StationGraph(
        positions=positions, neighbors=tuple(tuple(sorted(n)) for n in neighbors), rooms=rooms
    )


def _join_components(
    xz: np.ndarray, edges: set[tuple[int, int]], distance: np.ndarray, navmap: NavMap, spacing: float
) -> set[tuple[int, int]]:
    """Add the shortest clear links (up to 2.5 spacings) between nav-graph components while any joins."""
    edges = set(edges)
    while True:
        rows = [i for i, _ in edges]
        cols = [j for _, j in edges]
        graph = csr_matrix((np.ones(len(edges)), (rows, cols)), shape=(len(xz),) * 2)
        count, labels = connected_components(graph, directed=False)
        if count == 1:
            return edges
        pairs = sorted(
            (distance[i, j], i, j)
            for i in range(len(xz))
            for j in range(i + 1, len(xz))
            if labels[i] != labels[j] and distance[i, j] <= 2.5 * spacing
        )
        link = next(((i, j) for _, i, j in pairs if segment_clear(navmap, xz[i], xz[j])), None)
        if link is None:
            return edges
        edges.add(link)
