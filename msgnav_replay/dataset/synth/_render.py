"""Vectorised CPU rendering of RGB, depth and instance ids by ray casting (open3d RaycastingScene).

One ray per pixel through the pixel centre, d_cam = ((u - cx) / fx, (v - cy) / fy, 1) with OpenCV's
pixel convention (integer (u, v) is a pixel's centre), in OpenCV camera axes, rotated to the world by
the camera-to-world pose. Because d_cam has unit z, the hit distance t along the
ray is the z-depth. The three images come from the same rays, so they line up
pixel for pixel. Shading is Lambertian from the hit triangle's normal (a sun
from above plus a headlight) times the object's colour and a procedural
texture, tabulated once over a tileable 2.56 m period and looked up at the hit
point projected onto the triangle's dominant plane.

Every per-pixel step is a float32 numpy array operation or a gather from a
per-triangle table (with one extra row for rays that hit nothing). The image is
cut into bands of rows rendered on a small thread pool: open3d and numpy release
the GIL, and each pixel's value does not depend on the banding.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import open3d as o3d

from ._mesh import Pattern, SceneMesh

_SUN = (np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])).astype(np.float32)
_TEXEL = 0.01
"""Texture-table cell size (m)."""
_TEXTURE_SIZE = 256
"""Texels per period (a power of two, so wrapping is a bitwise and): the textures repeat every 2.56 m."""
_TEXEL_OFFSET = 65536.0
"""Added to texel coordinates (a multiple of the period) so that truncation toward zero is a floor."""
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


def _value_noise(i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Value noise in [0, 1) per integer cell (i, j): ((73856093 i) ^ (19349663 j)) mod 1024 / 1024."""
    mixed = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663)
    return (mixed & 1023) / 1024.0


def _parity(count: np.ndarray) -> np.ndarray:
    """+1 for even integers, -1 for odd ones."""
    return 1.0 - 2.0 * (count.astype(np.int64) % 2)


def pattern_brightness(pattern: Pattern, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Brightness multiplier of a surface pattern at plane coordinates (u, v) in [0, 2.56) m.

    All patterns: n = 1 + 0.08 (noise(4 cm cells) - 0.5). STRIPES: n (1 + 0.09 parity(floor((u + v) / 4 cm)));
    GRAIN: n (1 + 0.07 sin(2 pi u / 6.4 cm + 3 sin(2 pi v / 32 cm))); CHECKER: n (1 + 0.12 parity of the
    8 cm cell); PLANKS (16 cm wide along u): 0.82 + 0.25 noise(plank) + 0.04 sin(2 pi u / 16 cm + plank),
    x 0.6 on the 5 % seam; TILES (32 cm): 0.7 on the 4 % grout, else 0.96 + 0.08 noise(tile). Every period
    divides 2.56 m, so the table tiles seamlessly."""
    base = 1.0 + 0.08 * (_value_noise(np.floor(u / 0.04), np.floor(v / 0.04)) - 0.5)
    if pattern == Pattern.STRIPES:
        return base * (1.0 + 0.09 * _parity(np.floor((u + v) / 0.04)))
    if pattern == Pattern.GRAIN:
        return base * (1.0 + 0.07 * np.sin(2 * np.pi * u / 0.064 + 3.0 * np.sin(2 * np.pi * v / 0.32)))
    if pattern == Pattern.CHECKER:
        return base * (1.0 + 0.12 * _parity(np.floor(u / 0.08) + np.floor(v / 0.08)))
    if pattern == Pattern.PLANKS:
        plank = np.floor(v / 0.16)
        seam = v / 0.16 - plank < 0.05
        grain = 0.82 + 0.25 * _value_noise(plank, plank) + 0.04 * np.sin(2 * np.pi * u / 0.16 + plank)
        return grain * np.where(seam, 0.6, 1.0)
    if pattern == Pattern.TILES:
        tile_u, tile_v = np.floor(u / 0.32), np.floor(v / 0.32)
        grout = (u / 0.32 - tile_u < 0.04) | (v / 0.32 - tile_v < 0.04)
        return np.where(grout, 0.7, 0.96 + 0.08 * _value_noise(tile_u, tile_v))
    return base


@lru_cache(maxsize=1)
def texture_table() -> np.ndarray:
    """float32 [len(Pattern) * 256 * 256]: each pattern's brightness at the texel centres of one period,
    pattern-major, then v, then u."""
    centres = (np.arange(_TEXTURE_SIZE) + 0.5) * _TEXEL
    u, v = np.meshgrid(centres, centres)
    return np.concatenate([pattern_brightness(p, u, v).ravel() for p in Pattern]).astype(np.float32)


@dataclass(frozen=True)
class _TriangleTables:
    """Per-triangle shading inputs, with a last row for rays that hit nothing (black, instance 0)."""

    colour: np.ndarray
    """float32 [3, T + 1] 255 sqrt(base colour) per channel: the stored gamma of 2 applied to the colour."""
    texture_base: np.ndarray
    """int32 [T + 1] offset of the triangle's pattern in the texture table."""
    dominant_axis: np.ndarray
    """uint8 [T + 1] axis (0 x, 1 y, 2 z) of the largest normal component; texture in the other two."""
    instance: np.ndarray
    """uint16 [T + 1]."""


def _triangle_tables(mesh: SceneMesh) -> _TriangleTables:
    """The tables of one mesh (O(T), well under a millisecond for a scene of a few thousand triangles)."""
    pattern_row = np.zeros(max(Pattern) + 1, dtype=np.int32)
    pattern_row[list(Pattern)] = np.arange(len(Pattern))
    return _TriangleTables(
        colour=np.hstack([255.0 * np.sqrt(mesh.colour.T), np.zeros((3, 1))]).astype(np.float32),
        texture_base=np.append(pattern_row[mesh.pattern] * _TEXTURE_SIZE**2, 0).astype(np.int32),
        dominant_axis=np.append(np.argmax(np.abs(mesh.normals), axis=1), 0).astype(np.uint8),
        instance=np.append(mesh.instance, 0).astype(np.uint16),
    )


def _texel(coordinate: np.ndarray) -> np.ndarray:
    """int32 texel index in [0, 256) of a world coordinate (m): floor(c / 1 cm) mod 256."""
    scaled = coordinate * np.float32(1.0 / _TEXEL) + np.float32(_TEXEL_OFFSET)
    return scaled.astype(np.int32) & (_TEXTURE_SIZE - 1)


def _render_band(
    mesh: SceneMesh, tables: _TriangleTables, camera: Camera, max_depth: float, rows: slice, out: View
) -> None:
    """Render image rows ``rows`` into ``out``.

    Linear RGB = colour * texture * (0.25 + 0.35 max(0, n.sun) + 0.45 |n.d| / |d|) / (1 + 0.02 t^2), with n
    turned toward the camera (n.sun times -sign(n.d), so the normal's sign does not matter); stored as
    255 sqrt(RGB) = 255 sqrt(colour) sqrt(the rest), rounded and clipped at 255."""
    directions, inverse_length = _band_directions(camera, rows)
    hits = mesh.raycasting.cast_rays(o3d.core.Tensor.from_numpy(_rays(camera, directions)))
    miss_row = len(tables.instance) - 1
    # Misses carry the id 2^32 - 1: clamped to the miss row. Pointer-sized indices make the gathers fastest.
    triangle = np.minimum(hits["primitive_ids"].numpy(), np.uint32(miss_row)).astype(np.intp)
    hit = triangle < miss_row
    depth = np.where(hit, hits["t_hit"].numpy(), np.float32(0.0))
    normals = hits["primitive_normals"].numpy()

    x, y, z = (np.float32(camera.pose[k, 3]) + directions[k] * depth for k in range(3))
    axis = tables.dominant_axis[triangle]
    u = np.where(axis == 0, z, x)
    v = np.where(axis == 1, z, y)
    brightness = np.take(texture_table(), tables.texture_base[triangle] + (_texel(v) << 8) + _texel(u))

    facing = normals[:, 0] * directions[0] + normals[:, 1] * directions[1] + normals[:, 2] * directions[2]
    sun = (normals[:, 0] * _SUN[0] + normals[:, 1] * _SUN[1] + normals[:, 2] * _SUN[2]) * -np.sign(facing)
    light = np.float32(0.25) + np.float32(0.35) * np.maximum(sun, np.float32(0.0))
    light += np.float32(0.45) * np.abs(facing) * inverse_length
    light *= brightness / (np.float32(1.0) + np.float32(0.02) * depth * depth)
    gamma = np.sqrt(light)

    first, last, _ = rows.indices(camera.height)
    band = (last - first, camera.width)
    rgb = out.rgb[first:last]
    for channel in range(3):
        value = tables.colour[channel][triangle] * gamma + np.float32(0.5)
        rgb[..., channel] = np.minimum(value, np.float32(255.0)).astype(np.uint8).reshape(band)
    millimetres = np.where(depth < max_depth, depth * np.float32(1000.0) + np.float32(0.5), np.float32(0.0))
    out.depth_mm[first:last] = millimetres.astype(np.uint16).reshape(band)
    out.instances[first:last] = tables.instance[triangle].reshape(band)


@lru_cache(maxsize=1)
def _pool(process_id: int) -> ThreadPoolExecutor:
    """The band threads of one process (keyed by its id: threads do not survive a fork)."""
    return ThreadPoolExecutor(max_workers=_BANDS, thread_name_prefix="synth-render")


def render(mesh: SceneMesh, camera: Camera, max_depth: float) -> View:
    """RGB, z-depth (mm) and instance ids of one view, from one ray per pixel."""
    out = View(
        rgb=np.empty((camera.height, camera.width, 3), dtype=np.uint8),
        depth_mm=np.empty((camera.height, camera.width), dtype=np.uint16),
        instances=np.empty((camera.height, camera.width), dtype=np.uint16),
    )
    tables = _triangle_tables(mesh)
    edges = np.linspace(0, camera.height, min(_BANDS, camera.height) + 1).astype(int)
    bands = [slice(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True)]
    for job in [
        _pool(os.getpid()).submit(_render_band, mesh, tables, camera, max_depth, rows, out) for rows in bands
    ]:
        job.result()
    return out
