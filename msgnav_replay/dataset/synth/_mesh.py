"""Triangle meshes of the synthetic scenes: boxes and cylinders with per-triangle labels.

Every surface of a scene is a convex part (an axis-aligned box or a vertical
elliptic cylinder). Parts are triangulated with outward normals and packed into
one mesh whose triangles carry the instance id (0 for walls, floor and
ceiling), a base colour and a texture pattern; the renderer looks these up by
the primitive id that open3d's RaycastingScene returns.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import open3d as o3d


class Pattern(IntEnum):
    """Procedural texture of a surface (evaluated at the hit point by the renderer)."""

    PLAIN = 0
    STRIPES = 1
    GRAIN = 2
    CHECKER = 3
    PLANKS = 10
    TILES = 11
    PAINT = 12


@dataclass(frozen=True)
class Part:
    """A convex solid: ``box`` (the axis-aligned box lo..hi) or ``cylinder`` (vertical, inscribed in it)."""

    kind: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


@dataclass(frozen=True)
class Surface:
    """Parts sharing a label: an object instance (id >= 1) or structure (id 0)."""

    instance_id: int
    parts: tuple[Part, ...]
    colour: tuple[float, float, float]
    """Linear RGB in [0, 1]."""
    pattern: Pattern


@dataclass(frozen=True)
class SceneMesh:
    """One triangle mesh of a whole scene with per-triangle labels, and its ray-casting scene."""

    vertices: np.ndarray
    """float32 [V, 3] world coordinates (m)."""
    triangles: np.ndarray
    """uint32 [T, 3]."""
    normals: np.ndarray
    """float32 [T, 3] outward unit normals."""
    instance: np.ndarray
    """uint16 [T] instance id of each triangle (0 = structure)."""
    colour: np.ndarray
    """float32 [T, 3] base colour."""
    pattern: np.ndarray
    """int16 [T] Pattern value."""
    raycasting: o3d.t.geometry.RaycastingScene

    def triangles_of(self, instance_id: int) -> np.ndarray:
        """Indices of the triangles of one instance."""
        return np.flatnonzero(self.instance == instance_id)


_BOX_FACES = np.array(
    [
        [0, 1, 3],
        [0, 3, 2],
        [4, 6, 7],
        [4, 7, 5],
        [0, 4, 5],
        [0, 5, 1],
        [2, 3, 7],
        [2, 7, 6],
        [0, 2, 6],
        [0, 6, 4],
        [1, 5, 7],
        [1, 7, 3],
    ],
    dtype=np.int64,
)
_CYLINDER_SEGMENTS = 16


def triangulate_part(part: Part) -> tuple[np.ndarray, np.ndarray]:
    """Vertices float64 [V, 3] and triangles int64 [T, 3] of one part (winding not yet fixed)."""
    lo, hi = np.asarray(part.lo, dtype=np.float64), np.asarray(part.hi, dtype=np.float64)
    if part.kind == "box":
        corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], dtype=np.float64)
        return lo + corners * (hi - lo), _BOX_FACES
    if part.kind != "cylinder":
        raise ValueError(f"unknown part kind {part.kind!r}")
    angle = np.arange(_CYLINDER_SEGMENTS) * (2.0 * np.pi / _CYLINDER_SEGMENTS)
    centre, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    ring_x, ring_z = centre[0] + half[0] * np.cos(angle), centre[2] + half[2] * np.sin(angle)
    bottom = np.stack([ring_x, np.full_like(ring_x, lo[1]), ring_z], axis=1)
    top = np.stack([ring_x, np.full_like(ring_x, hi[1]), ring_z], axis=1)
    caps = np.array([[centre[0], lo[1], centre[2]], [centre[0], hi[1], centre[2]]])
    vertices = np.concatenate([bottom, top, caps])
    n = _CYLINDER_SEGMENTS
    i, j = np.arange(n), (np.arange(n) + 1) % n
    sides = np.concatenate([np.stack([i, j, n + j], 1), np.stack([i, n + j, n + i], 1)])
    bottom_cap = np.stack([np.full(n, 2 * n), j, i], 1)
    top_cap = np.stack([np.full(n, 2 * n + 1), n + i, n + j], 1)
    return vertices, np.concatenate([sides, bottom_cap, top_cap])


def _outward(
    vertices: np.ndarray, triangles: np.ndarray, centre: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Flip triangles whose normal points toward the part's centre (parts are convex); unit normals."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    inward = np.einsum("ij,ij->i", normals, (a + b + c) / 3.0 - centre) < 0
    triangles = triangles.copy()
    triangles[inward] = triangles[inward][:, [0, 2, 1]]
    normals[inward] *= -1.0
    return triangles, normals / np.linalg.norm(normals, axis=1, keepdims=True)


def build_scene_mesh(surfaces: list[Surface]) -> SceneMesh:
    """Pack surfaces into one labelled mesh and build its RaycastingScene."""
    vertex_blocks, triangle_blocks, normal_blocks, labels = [], [], [], []
    offset = 0
    for surface in surfaces:
        for part in surface.parts:
            vertices, triangles = triangulate_part(part)
            centre = (np.asarray(part.lo) + np.asarray(part.hi)) / 2.0
            triangles, normals = _outward(vertices, triangles, centre)
            vertex_blocks.append(vertices)
            triangle_blocks.append(triangles + offset)
            normal_blocks.append(normals)
            labels.append((len(triangles), surface))
            offset += len(vertices)
    counts = np.array([count for count, _ in labels])
    vertices = np.concatenate(vertex_blocks).astype(np.float32)
    triangles = np.concatenate(triangle_blocks).astype(np.uint32)
    raycasting = o3d.t.geometry.RaycastingScene()
    raycasting.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
    # The first query builds the BVH: do it now, so that concurrent queries (render bands) only read it.
    raycasting.cast_rays(o3d.core.Tensor(np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]], dtype=np.float32)))
    return SceneMesh(
        vertices=vertices,
        triangles=triangles,
        normals=np.concatenate(normal_blocks).astype(np.float32),
        instance=np.repeat([s.instance_id for _, s in labels], counts).astype(np.uint16),
        colour=np.repeat(np.array([s.colour for _, s in labels], dtype=np.float32), counts, axis=0),
        pattern=np.repeat([int(s.pattern) for _, s in labels], counts).astype(np.int16),
        raycasting=raycasting,
    )


def sample_surface(
    mesh: SceneMesh, instance_id: int, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points drawn uniformly by area on an instance's triangles, with their outward normals.

    p = a + u (b - a) + v (c - a) with (u, v) folded into the triangle (u + v <= 1)."""
    tri = mesh.triangles_of(instance_id)
    a, b, c = (mesh.vertices[mesh.triangles[tri, k]].astype(np.float64) for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    chosen = rng.choice(len(tri), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    fold = u + v > 1.0
    u[fold], v[fold] = 1.0 - u[fold], 1.0 - v[fold]
    points = a[chosen] + u[:, None] * (b[chosen] - a[chosen]) + v[:, None] * (c[chosen] - a[chosen])
    return points, mesh.normals[tri[chosen]].astype(np.float64)
