"""Vectorised CPU rendering of RGB, depth and instance ids by ray casting (open3d RaycastingScene).

One ray per pixel through the pixel centre, d_cam = ((u + 0.5 - cx) / fx,
(v + 0.5 - cy) / fy, 1) in OpenCV camera axes, rotated to the world by the
camera-to-world pose. Because d_cam has unit z, the hit distance t along the
ray is the z-depth. The three images come from the same rays, so they line up
pixel for pixel. Shading is Lambertian from the hit triangle's normal (a sun
from above plus a headlight) times the object's colour and a procedural
texture evaluated at the hit point.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from ._mesh import Pattern, SceneMesh

_SUN = (np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])).astype(np.float32)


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
    """fx = fy = (W / 2) / tan(hfov / 2), principal point at the image centre (square pixels)."""
    focal = (width / 2.0) / np.tan(np.radians(hfov_deg) / 2.0)
    return float(focal), float(focal), width / 2.0, height / 2.0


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
    """float32 [H*W, 3] camera-frame directions ((u + 0.5 - cx) / fx, (v + 0.5 - cy) / fy, 1), row-major."""
    grid_u, grid_v = np.meshgrid((np.arange(width) + 0.5 - cx) / fx, (np.arange(height) + 0.5 - cy) / fy)
    return np.stack([grid_u, grid_v, np.ones_like(grid_u)], axis=-1).reshape(-1, 3).astype(np.float32)


def camera_rays(camera: Camera) -> np.ndarray:
    """float32 [H*W, 6] rays (origin, direction) through the pixel centres, row-major."""
    local = _pixel_directions(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy)
    rays = np.empty((len(local), 6), dtype=np.float32)
    rays[:, :3] = camera.pose[:3, 3]
    rotation = camera.pose[:3, :3].astype(np.float32)
    # d_world = R d_cam, written out per column (a 3x3 product needs no BLAS threads).
    rays[:, 3:] = (
        local[:, :1] * rotation[:, 0] + local[:, 1:2] * rotation[:, 1] + local[:, 2:] * rotation[:, 2]
    )
    return rays


def _hash(cells: np.ndarray) -> np.ndarray:
    """Value noise in [0, 1) per cell: ((73856093 i) ^ (19349663 j) ^ (83492791 k)) mod 1024 / 1024."""
    c = cells.astype(np.int64)
    mixed = (c[:, 0] * 73856093) ^ (c[:, 1] * 19349663) ^ (c[:, 2] * 83492791)
    return ((mixed & 1023) / 1024.0).astype(np.float32)


def texture(pattern: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Brightness multiplier of each hit from its surface pattern and world position (m)."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    value = (1.0 + 0.08 * (_hash(np.floor(points / 0.05)) - 0.5)).astype(np.float32)
    stripes = pattern == Pattern.STRIPES
    value[stripes] *= 1.0 + 0.09 * np.sign(np.sin(2 * np.pi * (x + y + z)[stripes] / 0.07))
    grain = pattern == Pattern.GRAIN
    value[grain] *= 1.0 + 0.07 * np.sin(2 * np.pi * (x + z)[grain] / 0.045 + 3.0 * np.sin(y[grain] * 9.0))
    checker = pattern == Pattern.CHECKER
    parity = (np.floor(points[checker] / 0.1).sum(axis=1) % 2) * 2 - 1
    value[checker] *= 1.0 + 0.12 * parity
    planks = pattern == Pattern.PLANKS
    plank = np.floor(z[planks] / 0.16)
    seam = np.modf(z[planks] / 0.16)[0] < 0.05
    value[planks] = (
        0.82
        + 0.25 * _hash(np.stack([plank, plank * 0.0, plank], 1))
        + 0.04 * np.sin(x[planks] * 40.0 + plank)
    ) * np.where(seam, 0.6, 1.0)
    tiles = pattern == Pattern.TILES
    fx, fz = np.modf(np.abs(x[tiles]) / 0.3)[0], np.modf(np.abs(z[tiles]) / 0.3)[0]
    grout = (fx < 0.04) | (fz < 0.04)
    cells = np.stack([np.floor(x[tiles] / 0.3), np.zeros(grout.shape), np.floor(z[tiles] / 0.3)], 1)
    value[tiles] = np.where(grout, 0.7, 0.96 + 0.08 * _hash(cells))
    return value


def shade(
    mesh: SceneMesh, triangle: np.ndarray, points: np.ndarray, directions: np.ndarray, depth: np.ndarray
) -> np.ndarray:
    """Linear RGB of hits: colour * texture * (0.25 + 0.35 max(0, n.sun) + 0.45 |n.view|) / (1 + 0.02 t^2),
    with n turned toward the camera. Stored images apply a gamma of 2 (sqrt)."""
    normals = mesh.normals[triangle]
    facing = np.einsum("ij,ij->i", normals, directions) / np.sqrt(
        np.einsum("ij,ij->i", directions, directions)
    )
    sun = (normals @ _SUN) * -np.sign(facing)
    light = 0.25 + 0.35 * np.clip(sun, 0.0, None) + 0.45 * np.abs(facing)
    light *= texture(mesh.pattern[triangle], points) / (1.0 + 0.02 * depth**2)
    return mesh.colour[triangle] * light[:, None]


def render(mesh: SceneMesh, camera: Camera, max_depth: float) -> View:
    """RGB, z-depth (mm) and instance ids of one view, from one ray per pixel."""
    rays = camera_rays(camera)
    hits = mesh.raycasting.cast_rays(o3d.core.Tensor(rays))
    t_hit = hits["t_hit"].numpy()
    hit = np.isfinite(t_hit)
    triangle = np.where(hit, hits["primitive_ids"].numpy(), 0)
    depth = np.where(hit, t_hit, 0.0).astype(np.float32)
    points = rays[:, :3] + rays[:, 3:] * depth[:, None]
    rgb = shade(mesh, triangle, points, rays[:, 3:], depth) * hit[:, None]
    depth_mm = np.where(hit & (depth < max_depth), np.round(depth * 1000.0), 0.0).astype(np.uint16)
    instances = np.where(hit, mesh.instance[triangle], 0).astype(np.uint16)
    shape = (camera.height, camera.width)
    return View(
        rgb=(np.sqrt(np.clip(rgb, 0.0, 1.0)) * 255.0 + 0.5).astype(np.uint8).reshape(*shape, 3),
        depth_mm=depth_mm.reshape(shape),
        instances=instances.reshape(shape),
    )
