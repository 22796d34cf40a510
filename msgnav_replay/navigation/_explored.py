"""The explored area from replayed depth: a floor occupancy grid and a voxelised scene point cloud.

Each integrated frame's depth is back-projected with its intrinsics and
camera-to-world pose (OpenCV axes, y-up world): a pixel (u, v) at depth d is
p_cam = (d (u - cx) / fx, d (v - cy) / fy, d) and p_world = R p_cam + t.

- Occupancy (a 2D grid on the floor, aligned with the nav map's extent):
  points lower than ``obstacle_height_min`` above the floor mark their cell
  free, points in the obstacle band mark it occupied, and every cell the floor
  projection of the ray camera -> point (floor or obstacle) passes over before
  its end cell is free. Occupied wins over free; cells never seen are unknown.
- Scene points (the scene point cloud PC of the VVD, paper Algorithm 2): the
  occupancy voxel grid of the observed surfaces, as the set of voxel keys
  floor(p / voxel), so memory grows with the area seen, not with the number of
  frames; points are the voxel centres. The depth is sampled every
  ``depth_stride`` pixels, which leaves gaps wider than a voxel on far or
  oblique surfaces: each triangle of neighbouring samples on one surface is
  filled (:func:`surface_point_chunks`), so a wall is a closed sheet of voxels and no
  VVD ray passes through it.

Frontiers on the grid are described in :mod:`._frontiers`.
"""

from __future__ import annotations

import functools
import logging
from collections import Counter
from collections.abc import Collection, Iterator
from dataclasses import dataclass, field

import numpy as np

from ..config import NavigationConfig
from ..dataset import Frame, FrameRecord, NavMap
from ..perception import backproject, index_centres, voxel_centres, voxel_indices, voxel_keys
from ..perception._lifting import packed_keys, point_voxels, unique_rows
from ..perception._rows import column_max, column_min, finite_rows, last_axis_all, last_axis_max, row_norms
from ._frontiers import FREE, OCCUPIED, UNKNOWN, Frontier, StoredView, best_view, frontier_clusters

logger = logging.getLogger(__name__)


def snap_to_voxels(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """float32 [M, 3]: centres of the voxels the finite points fall in (by key), as in the scene cloud."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return voxel_centres(np.unique(voxel_keys(points[finite_rows(points)], voxel_size)), voxel_size)


def depth_points(
    depth: np.ndarray,
    intrinsics: np.ndarray,
    pose: np.ndarray,
    *,
    stride: int,
    depth_min: float,
    depth_max: float,
) -> np.ndarray:
    """World points float64 [N, 3] of every ``stride``-th pixel with depth in [depth_min, depth_max] (m)
    (the valid points of :func:`sample_grid`)."""
    samples = sample_grid(depth, intrinsics, pose, stride=stride, depth_min=depth_min, depth_max=depth_max)
    return samples[finite_rows(samples)]


def sample_grid(
    depth: np.ndarray,
    intrinsics: np.ndarray,
    pose: np.ndarray,
    *,
    stride: int,
    depth_min: float,
    depth_max: float,
) -> np.ndarray:
    """World points float64 [R, C, 3] of every ``stride``-th pixel (rows, columns), NaN where the depth is
    outside [depth_min, depth_max] (m)."""
    rows = np.arange(0, depth.shape[0], stride)
    cols = np.arange(0, depth.shape[1], stride)
    d = depth[np.ix_(rows, cols)].astype(np.float64)
    valid = np.isfinite(d) & (d >= depth_min) & (d <= depth_max)
    v, u = np.meshgrid(rows, cols, indexing="ij")
    grid = np.full((len(rows), len(cols), 3), np.nan)
    grid[valid] = backproject(u[valid], v[valid], d[valid], intrinsics, pose, dtype=np.float64)
    return grid


def surface_point_chunks(
    samples: np.ndarray, footprint: np.ndarray, *, spacing: float, max_stretch: float
) -> Iterator[np.ndarray]:
    """The depth surface between neighbouring samples, as points float64 [N, 3] at most ``spacing`` apart, in
    chunks of at most about :data:`FILL_CHUNK` points (a large new array costs its page faults; a chunk's
    voxels are found while it is in cache).

    Each 2x2 block of the sample grid [R, C, 3] is cut into the triangles (a, b, d) and (a, d, c) (a, b on
    the block's first row, c, d on its second). A triangle whose three samples are valid lies on one
    surface when its longest edge is at most ``max_stretch`` times the smallest ``footprint`` [R, C] of its
    samples (the spacing of samples on a surface facing the camera, stride * depth / focal: the edge of a
    surface tilted by theta from facing it is footprint / cos theta, a depth edge much longer). Such a
    triangle is filled with the points a + (i / k)(b - a) + (j / k)(c - a), i + j <= k, k = ceil(longest edge
    / spacing), so neighbouring points are at most ``spacing`` apart (the samples are among them)."""
    corners = [(slice(None, -1), slice(None, -1)), (slice(None, -1), slice(1, None))]
    corners += [(slice(1, None), slice(None, -1)), (slice(1, None), slice(1, None))]
    a, b, c, d = (samples[rows, cols].reshape(-1, 3) for rows, cols in corners)
    fa, fb, fc, fd = (footprint[rows, cols].ravel() for rows, cols in corners)
    triangles = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])  # [T, 3 corners, 3]
    scale = np.concatenate([np.minimum(np.minimum(fa, fb), fd), np.minimum(np.minimum(fa, fd), fc)])
    edges = last_axis_max(row_norms(triangles - np.roll(triangles, 1, axis=1)))
    keep = np.isfinite(edges) & np.isfinite(scale) & (edges <= max_stretch * scale)
    triangles, edges = triangles[keep], edges[keep]
    yield samples[finite_rows(samples)]
    divisions = np.ceil(edges / spacing - 1e-9).astype(np.int64)
    order = np.argsort(divisions, kind="stable")  # the triangles of each k together, in their order
    divisions, triangles = divisions[order], triangles[order]
    starts = np.flatnonzero(np.r_[True, divisions[1:] != divisions[:-1]]) if len(divisions) else []
    for start, stop in zip(starts, [*starts[1:], len(divisions)], strict=True):
        k = int(divisions[start])
        if k > 1:  # k = 1: the samples alone
            weights = fill_weights(k)
            step = max(1, FILL_CHUNK // len(weights))
            for first in range(start, stop, step):
                group = triangles[first : min(first + step, stop)]  # [T, 3 corners, 3]
                yield np.matmul(weights, group).reshape(-1, 3)  # [T, S, 3]: weights @ corners


FILL_CHUNK = 8192
""":func:`surface_point_chunks` hands out the fill points about this many at a time."""


@functools.cache
def fill_weights(k: int) -> np.ndarray:
    """Barycentric weights float64 [S, 3] (1 - (i + j) / k, i / k, j / k) of the points i + j <= k, i and j
    from 0, by i then j (read-only)."""
    i, j = np.nonzero(np.add.outer(np.arange(k + 1), np.arange(k + 1)) <= k)
    weights = np.stack([1.0 - (i + j) / k, i / k, j / k], axis=1)
    weights.flags.writeable = False
    return weights


def floor_cells_along(start_xz: np.ndarray, ends_xz: np.ndarray, cell_size: float) -> np.ndarray:
    """int64 [S, 2] (row, col) grid positions (in cells, relative to the grid origin) passed over by the
    segments start -> end, end cells excluded: samples at t = 0, step, 2 step, ... < |end - start| - step
    with step = cell_size / 2."""
    step = cell_size / 2.0
    offsets = ends_xz - start_xz
    lengths = row_norms(offsets)
    counts = np.maximum(np.ceil(lengths / step).astype(np.int64) - 1, 0)
    if counts.sum() == 0:
        return np.zeros((0, 2), dtype=np.int64)
    ray = np.repeat(np.arange(len(ends_xz)), counts)
    first = np.cumsum(counts) - counts
    t = (np.arange(counts.sum()) - np.repeat(first, counts)) * step
    directions = offsets / np.maximum(lengths, 1e-12)[:, None]
    cells = np.empty((len(t), 2), dtype=np.int64)
    for begin in range(0, len(t), FILL_CHUNK):  # a coordinate and a chunk at a time, in cache
        part = slice(begin, begin + FILL_CHUNK)
        for axis in range(2):  # sample p = start + d t; its cell (row, col) = floor((z, x) / cell)
            along = start_xz[axis] + directions[ray[part], axis] * t[part]
            cells[part, 1 - axis] = np.floor(along / cell_size)
    return cells


class VoxelSet:
    """A set of voxels given by packed keys (``perception.voxel_keys``), held as a boolean grid over the box
    of those added so far, grown (by ``GROWTH`` voxels more on a side that grows) when a key falls outside
    it: adding costs one pass over the keys, no sort, and :meth:`indices` come in key order, the order of
    ``np.unique`` of the keys."""

    GROWTH = 32

    def __init__(self) -> None:
        self._grid = np.zeros((0, 0, 0), dtype=bool)
        self._low = np.zeros(3, dtype=np.int64)

    def add(self, keys: np.ndarray) -> None:
        if len(keys) == 0:
            return
        index = voxel_indices(keys)
        low, high = column_min(index), column_max(index) + 1
        grid_high = self._low + self._grid.shape
        if self._grid.size == 0 or (low < self._low).any() or (high > grid_high).any():
            self._grow(low, high)
        self._grid[tuple((index - self._low).T)] = True

    def _grow(self, low: np.ndarray, high: np.ndarray) -> None:
        if self._grid.size == 0:
            new_low, new_high = low, high
        else:
            grid_high = self._low + self._grid.shape
            new_low = np.where(low < self._low, low - self.GROWTH, self._low)
            new_high = np.where(high > grid_high, high + self.GROWTH, grid_high)
        grid = np.zeros(tuple(int(n) for n in new_high - new_low), dtype=bool)
        if self._grid.size:
            start = self._low - new_low
            stop = start + self._grid.shape
            grid[start[0] : stop[0], start[1] : stop[1], start[2] : stop[2]] = self._grid
        self._grid, self._low = grid, new_low

    def indices(self) -> np.ndarray:
        """int64 [N, 3] voxel indices (``perception.voxel_indices``) of the set, in key order."""
        return np.argwhere(self._grid) + self._low

    def __len__(self) -> int:
        return int(np.count_nonzero(self._grid))


@dataclass(frozen=True)
class FrameContribution:
    """What one frame adds to the explored map (:meth:`ExploredMap.contribution`)."""

    skipped: str | None = None
    """Why the frame adds nothing (no depth, a non-finite pose, a non-positive focal length), or None."""
    voxel_keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Sorted unique packed keys of the scene voxels its surfaces fill."""
    free_cells: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Sorted unique flat indices (row * cols + col) of the grid cells it marks free."""
    occupied_cells: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Sorted unique flat indices of the grid cells it marks occupied."""


class ExploredMap:
    """What the agent has seen so far: occupancy on the floor, scene voxels, and the views it stored."""

    def __init__(self, navmap: NavMap, config: NavigationConfig):
        self.navmap = navmap
        self.config = config
        self.resolution = float(config.occupancy_resolution)
        extent = np.array(navmap.navigable.shape, dtype=np.float64) * navmap.resolution
        self.shape = tuple(int(n) for n in np.ceil(extent / self.resolution - 1e-9))
        """(rows along z, cols along x) of the explored grid; cell [0, 0]'s corner is the nav map's origin."""
        self.origin = np.asarray(navmap.origin, dtype=np.float64)
        self._free = np.zeros(self.shape, dtype=bool)
        """Cells some frame marked free; ``_occupied`` those some frame marked occupied."""
        self._occupied = np.zeros(self.shape, dtype=bool)
        self._scene_voxels = VoxelSet()
        self.views: dict[int, StoredView] = {}
        """Integrated frames' viewpoints, by frame id (the candidates for frontier images)."""
        self.skipped: Counter[str] = Counter()
        """Frames not integrated, by reason."""

    # -- integration ---------------------------------------------------------------------------------------
    def integrate(self, frame: Frame) -> bool:
        """Add one frame's depth to the grid and the scene voxels; False (counted, logged) if skipped."""
        return self.add(frame.record, self.contribution(frame))

    def contribution(self, frame: Frame) -> FrameContribution:
        """What one frame adds to the map (see the module docstring), or why it cannot add anything: a
        function of the frame, the navigation configuration and the grid alone, so a replay may reuse it."""
        reason = _unusable(frame)
        if reason is not None:
            return FrameContribution(skipped=reason)
        record, config = frame.record, self.config
        samples = sample_grid(
            frame.depth,
            record.intrinsics,
            record.pose,
            stride=config.depth_stride,
            depth_min=config.depth_min,
            depth_max=config.depth_max,
        )
        points = samples[finite_rows(samples)]
        footprint = (
            config.depth_stride * _sample_depths(frame.depth, config.depth_stride) / min(record.fx, record.fy)
        )
        chunks = surface_point_chunks(
            samples, footprint, spacing=config.surface_fill_spacing, max_stretch=config.surface_max_stretch
        )
        surface_voxels = np.concatenate([point_voxels(chunk, config.scene_voxel_size) for chunk in chunks])
        free, occupied = self._floor_cells(record.pose[:3, 3], points)
        return FrameContribution(
            voxel_keys=packed_keys(unique_rows(surface_voxels)),
            free_cells=free,
            occupied_cells=occupied,
        )

    def add(self, record: FrameRecord, contribution: FrameContribution) -> bool:
        """Add a frame's :meth:`contribution`; False (counted, logged) when it was skipped."""
        if contribution.skipped is not None:
            self.skipped[contribution.skipped] += 1
            logger.warning("frame %s skipped by the explored map: %s", record.frame_id, contribution.skipped)
            return False
        self._scene_voxels.add(contribution.voxel_keys)
        self._free.flat[contribution.free_cells] = True
        self._occupied.flat[contribution.occupied_cells] = True
        self.views[record.frame_id] = _stored_view(record)
        return True

    def _floor_cells(self, camera: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The flat indices of the grid cells one frame's points mark free and occupied (see the module
        docstring), each sorted and unique."""
        height = points[:, 1] - self.navmap.floor_y
        floor = height < self.config.obstacle_height_min
        obstacle = ~floor & (height <= self.config.obstacle_height_max)
        floor_cells = self._unique_cells(points[floor][:, [0, 2]])
        obstacle_cells = self._unique_cells(points[obstacle][:, [0, 2]])
        ends = np.concatenate([floor_cells, obstacle_cells])
        start_xz = camera[[0, 2]] - self.origin
        ends_xz = (ends[:, ::-1] + 0.5) * self.resolution
        passed = floor_cells_along(start_xz, ends_xz, self.resolution)
        camera_cell = np.floor(start_xz[::-1] / self.resolution).astype(np.int64)[None]
        free = self._flat_inside(np.concatenate([floor_cells, passed, camera_cell]))
        return free, self._flat_inside(obstacle_cells)

    def _unique_cells(self, xz: np.ndarray) -> np.ndarray:
        """Unique int64 [n, 2] (row, col) grid cells of world (x, z) positions (may lie off the grid)."""
        cells = np.floor((xz - self.origin)[:, ::-1] / self.resolution).astype(np.int64)
        return unique_rows(cells)

    def _flat_inside(self, cells: np.ndarray) -> np.ndarray:
        """Sorted unique flat indices (row * cols + col) of the (row, col) cells that lie on the grid (marked
        on a grid of the map's shape and read back in order)."""
        inside = last_axis_all(cells >= 0) & (cells[:, 0] < self.shape[0]) & (cells[:, 1] < self.shape[1])
        marked = np.zeros(self.shape[0] * self.shape[1], dtype=bool)
        marked[cells[inside, 0] * self.shape[1] + cells[inside, 1]] = True
        return np.flatnonzero(marked)

    # -- queries -------------------------------------------------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """uint8 [rows, cols]: UNKNOWN (0), FREE (1) or OCCUPIED (2); occupied wins over free."""
        states = np.full(self.shape, UNKNOWN, dtype=np.uint8)
        states[self._free] = FREE
        states[self._occupied] = OCCUPIED
        return states

    def cell_to_world(self, cells: np.ndarray) -> np.ndarray:
        """Floor points float64 [N, 3] of grid cell centres."""
        cells = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
        xz = self.origin + (cells[:, ::-1] + 0.5) * self.resolution
        return np.column_stack([xz[:, 0], np.full(len(xz), self.navmap.floor_y), xz[:, 1]])

    def scene_points(self) -> np.ndarray:
        """float32 [N, 3] voxel centres of everything seen (the VVD's scene cloud), in key order."""
        return index_centres(self._scene_voxels.indices(), self.config.scene_voxel_size)

    def frontiers(
        self, agent_position: np.ndarray, frames_seen: Collection[int] | None = None
    ) -> list[Frontier]:
        """The frontiers, nearest to ``agent_position`` (straight line, xz) first.

        Args:
            agent_position: float [3] world position of the agent.
            frames_seen: frame ids the frontier images may be chosen from (default: every integrated frame).
        """
        views = (
            self.views if frames_seen is None else {i: self.views[i] for i in frames_seen if i in self.views}
        )
        agent_xz = np.asarray(agent_position, dtype=np.float64)[[0, 2]]
        found = []
        for cells in frontier_clusters(self.states, self.config.frontier_min_cells):
            centres = self.cell_to_world(cells)
            centroid = centres.mean(axis=0)
            position = centres[np.argmin(np.linalg.norm(centres - centroid, axis=1))]
            found.append((float(np.linalg.norm(position[[0, 2]] - agent_xz)), position, cells))
        found.sort(key=lambda item: item[0])  # stable: ties keep the clusters' row-major order
        return [
            Frontier(index, position, cells, len(cells), best_view(position[[0, 2]], views))
            for index, (_, position, cells) in enumerate(found)
        ]


def _sample_depths(depth: np.ndarray, stride: int) -> np.ndarray:
    """float64 [R, C] the depth (m) of every ``stride``-th pixel, as :func:`sample_grid` samples them."""
    return depth[::stride, ::stride].astype(np.float64)


def _unusable(frame: Frame) -> str | None:
    """Why a frame cannot be integrated, or None."""
    record = frame.record
    if frame.depth is None:
        return "no depth"
    if not np.isfinite(record.pose).all():
        return "non-finite pose"
    if not (record.fx > 0 and record.fy > 0):
        return "non-positive focal length"
    return None


def _stored_view(record: FrameRecord) -> StoredView:
    """Camera position and floor-projected viewing direction (camera z axis) of a frame."""
    forward = record.pose[:3, 2][[0, 2]]
    norm = float(np.linalg.norm(forward))
    return StoredView(
        frame_id=record.frame_id,
        camera_xz=record.pose[:3, 3][[0, 2]].astype(np.float64),
        forward_xz=forward / norm if norm > 1e-9 else np.zeros(2),
        half_hfov=float(np.arctan(record.width / (2.0 * record.fx))),
    )
