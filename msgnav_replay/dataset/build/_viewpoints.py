"""Ground-truth goal viewpoints, GOAT-Bench style, by exact ray casting against the scene mesh.

Candidates are navigable nav-map cells, taken every ``viewpoint_step`` m,
within ``viewpoint_radius`` of the object's footprint (its bbox in x, z). The
camera stands at ``camera_height`` above a candidate. Surface points are
sampled on the object by area; a point is *exposed* if a short ray along its
outward normal is free (it is not pressed against a wall, the floor or another
object). From a camera c, a point p counts when its face looks toward the camera,
n . (c - p) > 0, and it is *seen* when the segment c -> p is unoccluded and p
lies in the vertical field of view the agent can reach by turning (between
looking straight down and pitch + vfov / 2). The visible fraction is
seen / facing; a candidate is a viewpoint when it reaches ``visible_fraction``
(relaxed to 0.35 if no candidate does). This is independent of VVD. The nav map is one connected
region (``navigable_floor``), so every viewpoint is reachable: an object in a corner cut off by furniture
has none, and is no target of a goal.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from .._types import NavMap
from ._config import BuildConfig
from ._mesh import SceneMesh, sample_surface
from ._source import ObjectAnnotation

_RELAXED_FRACTION = 0.35
_MIN_FACING = 6
_EXPOSURE_RAY = 0.05


def exposed_samples(mesh: SceneMesh, instance_id: int, count: int, rng: np.random.Generator):
    """Surface points of an object whose outward normal ray is free for 5 cm, with their normals."""
    points, normals = sample_surface(mesh, instance_id, count, rng)
    rays = np.concatenate([points + normals * 1e-3, normals], axis=1).astype(np.float32)
    blocked = mesh.raycasting.test_occlusions(o3d.core.Tensor(rays), tnear=0.0, tfar=_EXPOSURE_RAY).numpy()
    return points[~blocked], normals[~blocked]


def visible_fraction(
    mesh: SceneMesh, cameras: np.ndarray, points: np.ndarray, normals: np.ndarray, config: BuildConfig
) -> np.ndarray:
    """For each camera centre [C, 3], seen / facing over the surface points [P, 3] (0 when < 6 face it)."""
    offsets = points[None, :, :] - cameras[:, None, :]
    facing = np.einsum("cpk,pk->cp", -offsets, normals) > 0
    length = np.linalg.norm(offsets, axis=-1)
    elevation = np.degrees(np.arcsin(np.clip(offsets[..., 1] / np.maximum(length, 1e-9), -1.0, 1.0)))
    in_view = elevation <= config.view_top_deg
    # Direction scaled so that t = 1 stops 1 cm before the point: its own face does not occlude it.
    shortened = offsets * (1.0 - 0.01 / np.maximum(length, 1e-9))[..., None]
    rays = np.concatenate([np.broadcast_to(cameras[:, None, :], offsets.shape), shortened], axis=-1)
    occluded = (
        mesh.raycasting.test_occlusions(
            o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)), tnear=0.0, tfar=1.0
        )
        .numpy()
        .reshape(length.shape)
    )
    seen = facing & in_view & ~occluded
    count = facing.sum(axis=1)
    return np.where(count >= _MIN_FACING, seen.sum(axis=1) / np.maximum(count, 1), 0.0)


def candidate_positions(navmap: NavMap, obj: ObjectAnnotation, config: BuildConfig) -> np.ndarray:
    """(x, z) of navigable cells every ``viewpoint_step`` within ``viewpoint_radius`` of the footprint."""
    stride = max(1, int(round(config.viewpoint_step / navmap.resolution)))
    rows, cols = np.nonzero(navmap.navigable)
    keep = (rows % stride == 0) & (cols % stride == 0)
    xz = navmap.cell_to_world(np.stack([rows[keep], cols[keep]], axis=1))
    lo, hi = obj.bbox_min[[0, 2]], obj.bbox_max[[0, 2]]
    gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo - xz, xz - hi)), axis=1)
    return xz[gap <= config.viewpoint_radius]


def object_viewpoints(
    mesh: SceneMesh, navmap: NavMap, obj: ObjectAnnotation, config: BuildConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Viewpoints [N, 3] (x, floor_y, z) from which the object is well seen, and their visible fractions."""
    xz = candidate_positions(navmap, obj, config)
    points, normals = exposed_samples(mesh, obj.instance_id, config.surface_samples, rng)
    if len(xz) == 0 or len(points) < _MIN_FACING:
        return np.zeros((0, 3)), np.zeros(0)
    cameras = np.stack([xz[:, 0], np.full(len(xz), navmap.floor_y + config.camera_height), xz[:, 1]], axis=1)
    fraction = visible_fraction(mesh, cameras, points, normals, config)
    keep = fraction >= config.visible_fraction
    if not keep.any():
        keep = fraction >= _RELAXED_FRACTION
    positions = np.stack([xz[keep, 0], np.full(int(keep.sum()), navmap.floor_y), xz[keep, 1]], axis=1)
    return positions, fraction[keep]
