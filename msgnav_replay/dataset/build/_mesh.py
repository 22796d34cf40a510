"""A scene's triangle mesh as the pipeline takes it: y-up world, an instance id per triangle, a colour model.

Every source hands its scene over as one :class:`SceneMesh`: vertices in the
format's y-up world (metres), triangles, the instance id of each triangle
(``objects.parquet``'s ``instance_id``, 0 for structure or unannotated
surfaces) and a :class:`Shading`, the colour model the renderer asks for the
colour of each ray hit. A shading gets the hit triangles and their barycentric
coordinates (and the ray geometry, for lighting), so a per-vertex colour
(:class:`VertexColourShading`, ScanNet), a texture looked up at interpolated UVs
(HM3D) or a procedural pattern (the synthetic apartments) all plug in alike.
The mesh owns its open3d ``RaycastingScene``, used for rendering, nav maps and
viewpoint visibility.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Protocol

import numpy as np
import open3d as o3d


@dataclass(frozen=True)
class RayHits:
    """One batch of rays cast into a mesh (N rays), as the renderer hands it to a shading."""

    origin: np.ndarray
    """float32 [3] the camera centre (all rays start there)."""
    directions: np.ndarray
    """float32 [3, N] world directions d = R d_cam, with d_cam = ((u - cx) / fx, (v - cy) / fy, 1)."""
    inverse_length: np.ndarray
    """float32 [N] 1 / |d|."""
    depth: np.ndarray
    """float32 [N] ray parameter t of the hit (= z-depth, since d_cam has unit z); 0 for misses."""
    triangle: np.ndarray
    """intp [N] hit triangle index; the mesh's triangle count for misses."""
    barycentric: np.ndarray
    """float32 [N, 2] (u, v) of the hit inside its triangle: p = (1 - u - v) a + u b + v c."""
    normals: np.ndarray
    """float32 [N, 3] the hit triangles' unit normals (as open3d orients them)."""


class Shading(Protocol):
    """A mesh's colour model: the colour of each ray hit."""

    def shade(self, hits: RayHits) -> np.ndarray:
        """uint8 [N, 3] RGB of each ray (misses included: their triangle is the miss index)."""


@dataclass(frozen=True)
class VertexColourShading:
    """Colours stored per vertex (a scanned mesh's), interpolated across each triangle:
    rgb = (1 - u - v) c_a + u c_b + v c_c, black where a ray hits nothing. No lighting is added: a scan's
    vertex colours already hold the light of the scene."""

    colours: np.ndarray
    """uint8 [V, 3] RGB of each vertex."""
    triangles: np.ndarray
    """uint32 [T, 3] the mesh's triangles (vertex indices)."""
    corner_colours: np.ndarray = field(init=False, repr=False)
    """uint8 [3, T + 1, 3] per corner k the colour of each triangle's corner k, then black for misses."""

    def __post_init__(self) -> None:
        corners = np.zeros((3, len(self.triangles) + 1, 3), dtype=np.uint8)
        corners[:, :-1] = self.colours[self.triangles.T]
        object.__setattr__(self, "corner_colours", corners)

    def shade(self, hits: RayHits) -> np.ndarray:
        triangle = np.minimum(hits.triangle, len(self.triangles))
        a, b, c = (np.take(colours, triangle, axis=0) for colours in self.corner_colours)
        u, v = hits.barycentric[:, 0:1], hits.barycentric[:, 1:2]
        return np.clip((1.0 - u - v) * a + u * b + v * c + 0.5, 0.0, 255.0).astype(np.uint8)


@dataclass(frozen=True)
class SceneMesh:
    """One triangle mesh of a whole scene with per-triangle labels, its colour model and ray-casting scene."""

    vertices: np.ndarray
    """float32 [V, 3] world coordinates (m), y up."""
    triangles: np.ndarray
    """uint32 [T, 3]."""
    normals: np.ndarray
    """float32 [T, 3] unit normals, (b - a) x (c - a) normalised (outward when the winding is)."""
    instance: np.ndarray
    """uint16 [T] instance id of each triangle (0 = structure or unannotated)."""
    shading: Shading
    raycasting: o3d.t.geometry.RaycastingScene

    @classmethod
    def build(
        cls, vertices: np.ndarray, triangles: np.ndarray, instance: np.ndarray, shading: Shading
    ) -> SceneMesh:
        """A mesh from vertices [V, 3] (float64 preferred: normals are computed before rounding to
        float32), triangles [T, 3], instance ids [T] and a shading; builds the ray-casting scene."""
        triangles = np.asarray(triangles).astype(np.uint32)
        normals = triangle_normals(vertices, triangles)
        vertices = np.asarray(vertices).astype(np.float32)
        raycasting = o3d.t.geometry.RaycastingScene()
        raycasting.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(triangles))
        # The first query builds the BVH: do it now, so that concurrent queries (render bands) only read it.
        raycasting.cast_rays(o3d.core.Tensor(np.array([[0.0, 0.0, 0.0, 0.0, 1.0, 0.0]], dtype=np.float32)))
        return cls(
            vertices=vertices,
            triangles=triangles,
            normals=normals,
            instance=np.asarray(instance).astype(np.uint16),
            shading=shading,
            raycasting=raycasting,
        )

    @cached_property
    def hit_instance(self) -> np.ndarray:
        """uint16 [T + 1] instance id of each triangle, then 0 for a ray that hits nothing (the renderer's
        miss index T)."""
        return np.append(self.instance, 0).astype(np.uint16)

    def triangles_of(self, instance_id: int) -> np.ndarray:
        """Indices of the triangles of one instance."""
        return np.flatnonzero(self.instance == instance_id)


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """float32 [T, 3] unit normals n = (b - a) x (c - a) / |(b - a) x (c - a)|, computed in the vertices'
    precision (0 for degenerate triangles)."""
    vertices = np.asarray(vertices)
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    normals = np.cross(b - a, c - a)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return (normals / np.where(length > 0, length, 1.0)).astype(np.float32)


def sample_surface(
    mesh: SceneMesh, instance_id: int, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``count`` points drawn uniformly by area on an instance's triangles, with their normals (none when its
    triangles have no area).

    p = a + u (b - a) + v (c - a) with (u, v) folded into the triangle (u + v <= 1)."""
    tri = mesh.triangles_of(instance_id)
    a, b, c = (mesh.vertices[mesh.triangles[tri, k]].astype(np.float64) for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    if not area.sum() > 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    chosen = rng.choice(len(tri), size=count, p=area / area.sum())
    u, v = rng.random(count), rng.random(count)
    fold = u + v > 1.0
    u[fold], v[fold] = 1.0 - u[fold], 1.0 - v[fold]
    points = a[chosen] + u[:, None] * (b[chosen] - a[chosen]) + v[:, None] * (c[chosen] - a[chosen])
    return points, mesh.normals[tri[chosen]].astype(np.float64)
