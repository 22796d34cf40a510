"""Lifting 2D masks to 3D world points (paper 3.2, Object Update: point cloud PC of each frame-level object).

Pinhole back-projection with OpenCV camera axes (x right, y down, z forward),
pixel (u, v) = (column, row) with integer coordinates at pixel centres, then
the 4x4 camera-to-world pose. Points are then voxel down-sampled and denoised
by DBSCAN keeping the largest cluster, as ConceptGraphs does (open3d's DBSCAN
is kept as the reference the tests compare against).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ._rows import column_max, column_min

_KEY_BITS = 21
_KEY_OFFSET = 1 << (_KEY_BITS - 1)
_KEY_MASK = (1 << _KEY_BITS) - 1
"""Voxel indices are packed into one int64 as three 21-bit fields, valid for |index| < 2^20."""


def backproject(
    u: np.ndarray,
    v: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: np.ndarray,
    camera_to_world: np.ndarray,
    *,
    dtype: type = np.float32,
) -> np.ndarray:
    """World points of pixels: p_cam = ((u - cx) z / fx, (v - cy) z / fy, z); p_world = R p_cam + t.

    Args:
        u, v: pixel column and row, [N].
        depth_m: depth along the optical axis (m), [N].
        intrinsics: K, [3, 3].
        camera_to_world: [4, 4] pose, OpenCV camera axes.

        dtype: of the result (computed in float64).

    Returns:
        [N, 3] world points.
    """
    fx, fy, cx, cy = intrinsics[0, 0], intrinsics[1, 1], intrinsics[0, 2], intrinsics[1, 2]
    z = depth_m.astype(np.float64)
    camera = np.stack([(u - cx) * z / fx, (v - cy) * z / fy, z], axis=1)
    world = camera @ camera_to_world[:3, :3].T + camera_to_world[:3, 3]
    return world.astype(dtype)


def lift_mask(
    mask: np.ndarray,
    depth_m: np.ndarray,
    intrinsics: np.ndarray,
    camera_to_world: np.ndarray,
    *,
    depth_min: float,
    depth_max: float,
) -> np.ndarray:
    """World points of the mask's pixels whose depth lies in [depth_min, depth_max] (m); float32 [N, 3]."""
    v, u = np.nonzero(mask)
    z = depth_m[v, u]
    in_range = (z >= depth_min) & (z <= depth_max)
    return backproject(u[in_range], v[in_range], z[in_range], intrinsics, camera_to_world)


def voxel_keys(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One int64 per point naming its voxel: floor(p / voxel_size) packed as three 21-bit fields."""
    return packed_keys(point_voxels(points, voxel_size))


def point_voxels(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """int64 [N, 3] voxel indices floor(p / voxel_size) + offset of points (what :func:`voxel_keys`
    packs)."""
    scaled = np.floor(points / voxel_size)
    index = scaled.astype(np.int64)
    index += _KEY_OFFSET  # in place: a large array's every new temporary costs its page faults
    return index


def packed_keys(index: np.ndarray) -> np.ndarray:
    """int64 [N] keys of voxel indices (:func:`point_voxels`), three 21-bit fields: the inverse of
    :func:`voxel_indices`; keys order the indices as rows do (by x, then y, then z)."""
    return (index[:, 0] << (2 * _KEY_BITS)) | (index[:, 1] << _KEY_BITS) | index[:, 2]


def unique_rows(index: np.ndarray) -> np.ndarray:
    """``np.unique(index, axis=0)`` of int64 [N, D] rows (lexicographic order), without sorting the rows where
    their bounding box is small.

    The rows are numbered row-major within their box, n = ((r_0 - l_0) s_1 + (r_1 - l_1)) s_2 + ... (l the
    box's low corner, s its spans), which orders them as ``np.unique`` does. Where the box has at most
    ``DENSE_FACTOR`` N + ``DENSE_MIN`` cells, each row marks its cell in a boolean grid and the marked cells
    are read back in order (a pass over the rows and one over the box); otherwise the numbers are sorted."""
    index = np.asarray(index, dtype=np.int64)
    if len(index) == 0:
        return index.reshape(0, index.shape[1])
    low = column_min(index)
    spans = column_max(index) - low + 1
    cells = math.prod(int(n) for n in spans)
    if cells >= 1 << 62:
        return np.unique(index, axis=0)
    number = index[:, 0] - low[0]
    for axis in range(1, index.shape[1]):
        number = number * spans[axis] + (index[:, axis] - low[axis])
    if cells <= DENSE_FACTOR * len(index) + DENSE_MIN:
        marked = np.zeros(cells, dtype=bool)
        marked[number] = True
        number = np.flatnonzero(marked)
    else:
        number = np.unique(number)
    return np.stack(np.unravel_index(number, tuple(int(n) for n in spans)), axis=1) + low


DENSE_FACTOR = 16
DENSE_MIN = 1 << 16
""":func:`unique_rows` marks a grid rather than sorting where the rows' box has at most 16 N + 65536 cells
(a sort of N numbers costs about log2 N passes over them)."""


def voxel_indices(keys: np.ndarray) -> np.ndarray:
    """int64 [N, 3] voxel indices floor(p / voxel_size) + offset of packed keys (:func:`voxel_keys`)."""
    keys = np.asarray(keys, dtype=np.int64)
    return np.stack(
        [(keys >> (2 * _KEY_BITS)) & _KEY_MASK, (keys >> _KEY_BITS) & _KEY_MASK, keys & _KEY_MASK], 1
    )


def voxel_centres(keys: np.ndarray, voxel_size: float) -> np.ndarray:
    """float32 [N, 3] centres (index + 0.5) * voxel of packed voxel keys (:func:`voxel_keys`)."""
    return index_centres(voxel_indices(keys), voxel_size)


def index_centres(index: np.ndarray, voxel_size: float) -> np.ndarray:
    """float32 [N, 3] centres of voxels by their :func:`voxel_indices`."""
    return ((index - _KEY_OFFSET + 0.5) * voxel_size).astype(np.float32)


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """The mean of the points in each occupied voxel, in voxel-key order; float32 [M, 3], M <= N."""
    return voxel_downsample_clouds([points], voxel_size)[0]


def voxel_downsample_clouds(clouds: Sequence[np.ndarray], voxel_size: float) -> list[np.ndarray]:
    """:func:`voxel_downsample` of each cloud, in one pass over all of them.

    Each point is numbered by its cloud and its voxel within the cloud's box, row-major (so within a cloud
    the numbers order voxels as their keys do); the numbers are counted on a grid of all the boxes' cells
    where those are few (:data:`DENSE_FACTOR`), sorted otherwise; a voxel's mean is the sum of its points,
    added in their order, over their count."""
    empty = np.zeros((0, 3), dtype=np.float32)
    filled = [cloud for cloud in clouds if len(cloud)]
    if not filled:
        return [empty for _ in clouds]
    if len({cloud.dtype for cloud in filled}) > 1:  # one dtype, so each point's voxel is worked out as alone
        return [voxel_downsample_clouds([cloud], voxel_size)[0] for cloud in clouds]
    points = np.concatenate(filled)
    sizes = np.array([len(cloud) for cloud in filled])
    starts = np.cumsum(sizes) - sizes
    index = point_voxels(points, voxel_size)
    low = np.stack([np.minimum.reduceat(index[:, axis], starts) for axis in range(3)], axis=1)
    spans = np.stack([np.maximum.reduceat(index[:, axis], starts) for axis in range(3)], axis=1) - low + 1
    volumes = [math.prod(int(n) for n in span) for span in spans]
    cells = sum(volumes)
    if cells >= 1 << 62:
        return [voxel_downsample_sorted(cloud, voxel_size) if len(cloud) else empty for cloud in clouds]
    offsets = np.cumsum(volumes) - np.array(volumes)
    # each cloud's constants repeated over its points: a repeat copies runs (a third of the time of a gather)
    local = index - np.repeat(low, sizes, axis=0)
    span_y, span_z, offset = (np.repeat(column, sizes) for column in (spans[:, 1], spans[:, 2], offsets))
    number = (local[:, 0] * span_y + local[:, 1]) * span_z + local[:, 2] + offset
    if cells <= DENSE_FACTOR * len(number) + DENSE_MIN:
        occupied = np.bincount(number, minlength=cells) > 0
        inverse = (np.cumsum(occupied) - 1)[number]
        voxels = np.flatnonzero(occupied)
    else:
        voxels, inverse = np.unique(number, return_inverse=True)
    means = voxel_means(points, inverse, len(voxels))
    bounds = np.searchsorted(voxels, [*offsets, cells])
    parts = iter(means[bounds[i] : bounds[i + 1]].copy() for i in range(len(filled)))  # no view keeps all
    return [next(parts) if len(cloud) else empty for cloud in clouds]


def voxel_downsample_sorted(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """:func:`voxel_downsample` of a non-empty cloud by sorting its keys (voxels too far apart to number in
    an int64)."""
    keys, inverse = np.unique(voxel_keys(points, voxel_size), return_inverse=True)
    return voxel_means(points, inverse, len(keys))


def voxel_means(points: np.ndarray, inverse: np.ndarray, voxels: int) -> np.ndarray:
    """float32 [voxels, 3]: the mean of the points of each voxel (``inverse`` names each point's), its sum
    added in float64 in the points' order."""
    counts = np.bincount(inverse, minlength=voxels).astype(np.float64)
    sums = np.stack([np.bincount(inverse, weights=points[:, axis], minlength=voxels) for axis in range(3)], 1)
    return (sums / counts[:, None]).astype(np.float32)


def connected_components(edges: np.ndarray, count: int) -> np.ndarray:
    """Component label per node (the smallest node index in its component) of an undirected graph given as
    [E, 2] edges, by hooking: while an edge joins two trees, the higher root is hooked under the lowest
    root it is joined to, then every node jumps to its root (a parent is never above its child, so the
    last root of a component is its smallest node)."""
    parent = np.arange(count)
    first, second = edges[:, 0], edges[:, 1]
    while True:
        a, b = parent[first], parent[second]
        apart = a != b
        if not apart.any():
            return parent
        a, b = a[apart], b[apart]
        np.minimum.at(parent, np.maximum(a, b), np.minimum(a, b))
        while True:
            jumped = parent[parent]
            if np.array_equal(jumped, parent):
                break
            parent = jumped


def dbscan_labels(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """DBSCAN cluster label per point (-1 = noise), single-threaded with a KD-tree.

    A point is core if at least ``min_points`` points (itself included) lie within ``eps``; clusters are the
    connected components of core points linked within ``eps``; a border point joins the cluster of its
    lowest-index core neighbour. Labels match open3d's ``cluster_dbscan`` up to renumbering (and the choice
    for border points between two clusters), without its OpenMP threads, which stall on a shared machine.
    One cloud at a time: the reference :func:`largest_clusters` is tested against."""
    from scipy.spatial import cKDTree  # imported on first use: loading a config must not pay for scipy

    if len(points) == 0:
        return np.zeros(0, dtype=np.int64)
    return labels_of_pairs(cKDTree(points).query_pairs(eps, output_type="ndarray"), len(points), min_points)


def labels_of_pairs(pairs: np.ndarray, count: int, min_points: int) -> np.ndarray:
    """:func:`dbscan_labels` of ``count`` points from their [E, 2] pairs within eps (each pair once)."""
    labels = np.full(count, -1, dtype=np.int64)
    core = np.bincount(pairs.ravel(), minlength=count) + 1 >= min_points
    if not core.any():
        return labels
    core_first, core_second = core[pairs[:, 0]], core[pairs[:, 1]]
    components = connected_components(pairs[core_first & core_second], count)
    labels[core] = components[core]
    mixed = pairs[core_first != core_second]
    if len(mixed):
        border_first = ~core[mixed[:, 0]]
        border = np.where(border_first, mixed[:, 0], mixed[:, 1])
        anchor = np.where(border_first, mixed[:, 1], mixed[:, 0])
        order = np.lexsort((anchor, border))
        border, anchor = border[order], anchor[order]
        first = np.r_[True, border[1:] != border[:-1]]
        labels[border[first]] = components[anchor[first]]
    return labels


def largest_cluster(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """The points of the largest DBSCAN cluster (radius ``eps`` m, ``min_points``); empty if all are noise."""
    return largest_clusters([points], eps, min_points)[0]


def largest_clusters(clouds: Sequence[np.ndarray], eps: float, min_points: int) -> list[np.ndarray]:
    """:func:`largest_cluster` of each cloud: the pairs within ``eps`` found cloud by cloud (a KD-tree each:
    smaller trees are faster to search than one over all), then one DBSCAN over all clouds, whose pairs never
    join two of them; a cluster's label (its smallest point index) orders a cloud's clusters as alone."""
    from scipy.spatial import cKDTree  # imported on first use: loading a config must not pay for scipy

    sizes = [len(cloud) for cloud in clouds]
    starts = np.cumsum(sizes) - sizes
    pairs = [
        cKDTree(cloud, balanced_tree=False, compact_nodes=False).query_pairs(eps, output_type="ndarray")
        + start
        for cloud, start in zip(clouds, starts.tolist(), strict=True)
        if len(cloud)
    ]
    if not pairs:
        return [cloud[:0] for cloud in clouds]
    labels = labels_of_pairs(np.concatenate(pairs), sum(sizes), min_points)
    members = np.bincount(labels[labels >= 0], minlength=len(labels))
    kept = []
    for cloud, start, size in zip(clouds, starts.tolist(), sizes, strict=True):
        cluster_sizes = members[start : start + size]
        if size == 0 or cluster_sizes.max() == 0:
            kept.append(cloud[:0])
        else:
            kept.append(cloud[labels[start : start + size] == start + int(np.argmax(cluster_sizes))])
    return kept


def largest_cluster_open3d(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """The same with open3d's ``cluster_dbscan`` (the reference for tests)."""
    import open3d as o3d  # only the reference needs it; the replay path stays free of open3d's import cost

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
    labels = np.asarray(cloud.cluster_dbscan(eps=eps, min_points=min_points, print_progress=False))
    clustered = labels >= 0
    if not clustered.any():
        return points[:0]
    return points[labels == np.argmax(np.bincount(labels[clustered]))]


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Pixel box (x0, y0, x1, y1) of a non-empty mask: min column/row, max column/row + 1 (so ``rgb[y0:y1,
    x0:x1]``)."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1
