"""Lifting 2D masks to 3D world points (paper 3.2, Object Update: point cloud PC of each frame-level object).

Pinhole back-projection with OpenCV camera axes (x right, y down, z forward),
pixel (u, v) = (column, row) with integer coordinates at pixel centres, then
the 4x4 camera-to-world pose. Points are then voxel down-sampled and denoised
by DBSCAN keeping the largest cluster, as ConceptGraphs does (open3d's DBSCAN
is kept as the reference the tests compare against).
"""

from __future__ import annotations

import numpy as np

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
    pixel_index = np.flatnonzero(mask)
    z = depth_m.ravel()[pixel_index]
    in_range = (z >= depth_min) & (z <= depth_max)
    pixel_index, z = pixel_index[in_range], z[in_range]
    v, u = np.divmod(pixel_index, mask.shape[1])
    return backproject(u, v, z, intrinsics, camera_to_world)


def voxel_keys(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One int64 per point naming its voxel: floor(p / voxel_size) packed as three 21-bit fields."""
    index = np.floor(points / voxel_size).astype(np.int64) + _KEY_OFFSET
    return (index[:, 0] << (2 * _KEY_BITS)) | (index[:, 1] << _KEY_BITS) | index[:, 2]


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
    if len(points) == 0:
        return points.astype(np.float32).reshape(0, 3)
    unique_keys, inverse = np.unique(voxel_keys(points, voxel_size), return_inverse=True)
    counts = np.bincount(inverse, minlength=len(unique_keys)).astype(np.float64)
    means = np.stack(
        [np.bincount(inverse, weights=points[:, axis], minlength=len(unique_keys)) for axis in range(3)],
        axis=1,
    )
    return (means / counts[:, None]).astype(np.float32)


def connected_components(edges: np.ndarray, count: int) -> np.ndarray:
    """Component label per node (the smallest node index in its component) of an undirected graph given as
    [E, 2] edges: min-label propagation over the edges with pointer jumping, until no label changes."""
    labels = np.arange(count)
    first, second = edges[:, 0], edges[:, 1]
    while True:
        smaller = np.minimum(labels[first], labels[second])
        updated = labels.copy()
        np.minimum.at(updated, first, smaller)
        np.minimum.at(updated, second, smaller)
        updated = updated[updated]
        if np.array_equal(updated, labels):
            return labels
        labels = updated


def dbscan_labels(points: np.ndarray, eps: float, min_points: int) -> np.ndarray:
    """DBSCAN cluster label per point (-1 = noise), single-threaded with a KD-tree.

    A point is core if at least ``min_points`` points (itself included) lie within ``eps``; clusters are the
    connected components of core points linked within ``eps``; a border point joins the cluster of its
    lowest-index core neighbour. Labels match open3d's ``cluster_dbscan`` up to renumbering (and the choice
    for border points between two clusters), without its OpenMP threads, which stall on a shared machine."""
    count = len(points)
    labels = np.full(count, -1, dtype=np.int64)
    if count == 0:
        return labels
    from scipy.spatial import cKDTree  # imported on first use: loading a config must not pay for scipy

    pairs = cKDTree(points).query_pairs(eps, output_type="ndarray")
    core = np.bincount(pairs.ravel(), minlength=count) + 1 >= min_points
    if not core.any():
        return labels
    components = connected_components(pairs[core[pairs[:, 0]] & core[pairs[:, 1]]], count)
    labels[core] = components[core]
    mixed = pairs[core[pairs[:, 0]] != core[pairs[:, 1]]]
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
    labels = dbscan_labels(points, eps, min_points)
    clustered = labels >= 0
    if not clustered.any():
        return points[:0]
    return points[labels == np.argmax(np.bincount(labels[clustered]))]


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
