"""Vectorised CPU rendering of RGB, depth and instance ids by ray casting (open3d RaycastingScene).

One ray per pixel through the pixel centre, d_cam = ((u - cx) / fx, (v - cy) / fy, 1) with OpenCV's
pixel convention (integer (u, v) is a pixel's centre), in OpenCV camera axes, rotated to the world by
the camera-to-world pose. Because d_cam has unit z, the hit distance t along the
ray is the z-depth. The three images come from the same rays, so they line up
pixel for pixel: depth and instance ids come from the hit and the mesh's
per-triangle ids, the colour from the mesh's shading (its colour model), which
gets the hit triangles, their barycentric coordinates and the ray geometry.

The image is cut into bands of rows rendered on a small thread pool: open3d and
numpy release the GIL, and each pixel's value does not depend on the banding.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from ._mesh import RayHits, SceneMesh

_BANDS = max(1, min(4, os.cpu_count() or 1))
"""Bands of rows rendered in parallel."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: 4x4 camera-to-world pose (OpenCV axes) and intrinsics in pixels."""

    pose: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


@dataclass(frozen=True)
class View:
    rgb: np.ndarray
    """uint8 [H, W, 3] RGB."""
    depth_mm: np.ndarray
    """uint16 [H, W] z-depth in millimetres, 0 = no hit or beyond range."""
    instances: np.ndarray
    """uint16 [H, W] instance id, 0 = structure or no hit."""


def intrinsics_from_hfov(width: int, height: int, hfov_deg: float) -> tuple[float, float, float, float]:
    """fx = fy = (W / 2) / tan(hfov / 2); principal point at the image centre, which in OpenCV's pixel
    convention (pixel centres at integer coordinates) is cx = (W - 1) / 2, cy = (H - 1) / 2."""
    focal = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return float(focal), float(focal), (width - 1) / 2.0, (height - 1) / 2.0


def look_pose(position: np.ndarray, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """Camera-to-world pose at ``position`` looking along yaw (0 = +z, 90 = +x) and pitch (negative = down).

    forward f = (cos p sin y, sin p, cos p cos y); right = f x up; down = f x right
    (OpenCV: x right, y down, z forward, det R = +1)."""
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    forward = np.array([np.cos(pitch) * np.sin(yaw), np.sin(pitch), np.cos(pitch) * np.cos(yaw)])
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = right, down, forward, position
    return pose


@lru_cache(maxsize=8)
def _pixel_directions(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """float32 [3, H*W], row-major pixels: the camera-frame direction d_cam = ((u - cx) / fx,
    (v - cy) / fy, 1) as its first two components, and 1 / |d_cam| (a rotation keeps the length,
    so it is also 1 / |d_world|)."""
    grid_u, grid_v = np.meshgrid((np.arange(width) - cx) / fx, (np.arange(height) - cy) / fy)
    inverse_length = 1.0 / np.sqrt(grid_u**2 + grid_v**2 + 1.0)
    return np.stack([grid_u.ravel(), grid_v.ravel(), inverse_length.ravel()]).astype(np.float32)


def _band_directions(camera: Camera, rows: slice) -> tuple[np.ndarray, np.ndarray]:
    """World ray directions float32 [3, h*W] of image rows ``rows`` and their 1 / length [h*W].

    d_world = R d_cam, written out per component (elementwise, so no BLAS kernel decides the rounding)."""
    first, last, _ = rows.indices(camera.height)
    local = _pixel_directions(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
    grid_u, grid_v, inverse_length = local[:, first * camera.width : last * camera.width]
    rotation = camera.pose[:3, :3].astype(np.float32)
    directions = np.empty((3, len(grid_u)), dtype=np.float32)
    for k in range(3):
        directions[k] = grid_u * rotation[k, 0] + grid_v * rotation[k, 1] + rotation[k, 2]
    return directions, inverse_length


def _rays(camera: Camera, directions: np.ndarray) -> np.ndarray:
    """float32 [N, 6] (origin, direction) rows as open3d takes them."""
    rays = np.empty((directions.shape[1], 6), dtype=np.float32)
    for k in range(3):
        rays[:, k] = camera.pose[k, 3]
        rays[:, 3 + k] = directions[k]
    return rays


def camera_rays(camera: Camera, rows: slice = slice(None)) -> np.ndarray:
    """float32 [h*W, 6] rays (origin, direction) through the pixel centres of rows ``rows``, row-major."""
    return _rays(camera, _band_directions(camera, rows)[0])


def _render_band(mesh: SceneMesh, camera: Camera, max_depth: float, rows: slice, out: View) -> None:
    """Render image rows ``rows`` into ``out``: depth in millimetres (0 beyond ``max_depth``), the hit
    triangles' instance ids and the shading's colours."""
    directions, inverse_length = _band_directions(camera, rows)
    hits = mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(_rays(camera, directions)))
    miss_row = len(mesh.triangles)
    # Misses carry the id 2^32 - 1: clamped to the miss row. Pointer-sized indices make the gathers fastest.
    triangle = np.minimum(hits["primitive_ids"].numpy(), np.uint32(miss_row)).astype(np.intp)
    depth = np.where(triangle < miss_row, hits["t_hit"].numpy(), np.float32(0.0))
    ray_hits = RayHits(
        origin=camera.pose[:3, 3].astype(np.float32),
        directions=directions,
        inverse_length=inverse_length,
        depth=depth,
        triangle=triangle,
        barycentric=hits["primitive_uvs"].numpy(),
        normals=hits["primitive_normals"].numpy(),
    )
    first, last, _ = rows.indices(camera.height)
    band = (last - first, camera.width)
    out.rgb[first:last] = mesh.shading.shade(ray_hits).reshape(*band, 3)
    millimetres = np.where(depth < max_depth, depth * np.float32(1000.0) + np.float32(0.5), np.float32(0.0))
    out.depth_mm[first:last] = millimetres.astype(np.uint16).reshape(band)
    out.instances[first:last] = np.take(mesh.hit_instance, triangle).reshape(band)


@lru_cache(maxsize=1)
def _pool(process_id: int) -> ThreadPoolExecutor:
    """The band threads of one process (keyed by its id: threads do not survive a fork)."""
    return ThreadPoolExecutor(max_workers=_BANDS, thread_name_prefix="render")


def render(mesh: SceneMesh, camera: Camera, max_depth: float) -> View:
    """RGB, z-depth (mm) and instance ids of one view, from one ray per pixel."""
    out = View(
        rgb=np.empty((camera.height, camera.width, 3), dtype=np.uint8),
        depth_mm=np.empty((camera.height, camera.width), dtype=np.uint16),
        instances=np.empty((camera.height, camera.width), dtype=np.uint16),
    )
    edges = np.linspace(0, camera.height, min(_BANDS, camera.height) + 1).astype(int)
    bands = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    for job in [
        _pool(os.getpid()).submit(_render_band, mesh, camera, max_depth, rows, out) for rows in bands
    ]:
        job.result()
    return out


def render_instances(mesh: SceneMesh, camera: Camera) -> np.ndarray:
    """uint16 [H, W] instance ids of one view (0 = structure or no hit), from the rays :func:`render`
    casts (so the same ids) in one cast, with no colour or depth worked out."""
    hits = mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(camera_rays(camera)))
    triangle = np.minimum(hits["primitive_ids"].numpy(), np.uint32(len(mesh.triangles)))
    return np.take(mesh.hit_instance, triangle).reshape(camera.height, camera.width)
