"""Shading ray hits on HM3D's meshes: RGB by texture lookup, instance ids by the semantic texture's colour.

A hit from open3d's ``RaycastingScene.cast_rays`` names its triangle (``primitive_ids``; 2^32 - 1 for a
miss; any index >= the triangle count counts as a miss, so the pipeline's ``RayHits.triangle`` convention
works too) and its barycentric coordinates (u, v) = ``primitive_uvs``: the hit point is
p = (1 - u - v) p0 + u p1 + v p2, and any per-vertex value interpolates the same way. Texture coordinates
follow glTF ((0, 0) the image's top-left corner, v down) and wrap around (glTF's default REPEAT).

RGB: the interpolated UV looked up in the triangle's texture (nearest texel or bilinear), or, for an
untextured triangle, the interpolated vertex colour. Instance ids (HM3D-Sem v0.2 paints each instance's
semantic.txt HEX into the semantic mesh's base-colour texture; habitat-sim reads it with nearest filtering):
each texel's colour is mapped to its id once, then a hit takes the nearest texel's id; an untextured
triangle takes the id of its nearest vertex's colour (COLOR_0). Unknown colours give 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from ._gltf import PackedTextures, TexturedMesh
from ._semantic_table import SemanticTable

TextureFilter = Literal["nearest", "bilinear"]
_REMAP_SIDE = 32766
"""The longest side of an image or a coordinate map that cv2.remap takes (it needs them below 32767)."""
_REMAP_COLUMNS = 1024
"""Width of the coordinate maps handed to cv2.remap."""


@dataclass(frozen=True)
class SemanticMesh:
    """The semantic mesh's geometry with instance ids in place of its colours."""

    vertices: np.ndarray
    """float32 [V, 3] world coordinates (m)."""
    triangles: np.ndarray
    """uint32 [T, 3]."""
    uvs: np.ndarray
    """float32 [V, 2] glTF texture coordinates."""
    triangle_texture: np.ndarray
    """int32 [T] texture of each triangle, -1 = untextured (ids from ``vertex_ids``)."""
    id_textures: PackedTextures
    """uint16 [N] instance id of every texel."""
    vertex_ids: np.ndarray
    """uint16 [V] instance id of each vertex's colour."""


def semantic_mesh(mesh: TexturedMesh, table: SemanticTable) -> SemanticMesh:
    """Map every texel and vertex colour of a semantic mesh to its instance id (0 = not in the table)."""
    textures = mesh.textures
    return SemanticMesh(
        vertices=mesh.vertices,
        triangles=mesh.triangles,
        uvs=mesh.uvs,
        triangle_texture=mesh.triangle_texture,
        id_textures=PackedTextures(
            texels=table.instance_ids_of_colours(textures.texels),
            offsets=textures.offsets,
            widths=textures.widths,
            heights=textures.heights,
        ),
        vertex_ids=table.instance_ids_of_colours(mesh.vertex_colours),
    )


def hit_triangles(triangle_ids: np.ndarray, triangle_count: int) -> tuple[np.ndarray, np.ndarray]:
    """(hit mask, triangle index as intp with misses set to 0): a hit names a triangle < triangle_count."""
    triangle_ids = np.asarray(triangle_ids)
    hit = triangle_ids < triangle_count
    return hit, np.where(hit, triangle_ids, 0).astype(np.intp)


def interpolate_vertices(
    values: np.ndarray, triangles: np.ndarray, triangle: np.ndarray, barycentric: np.ndarray
) -> np.ndarray:
    """float32 [N, C] per-vertex ``values`` [V, C] at the hits: (1 - u - v) a + u b + v c."""
    corners = np.take(triangles, triangle, axis=0)
    u, v = barycentric[:, 0:1].astype(np.float32), barycentric[:, 1:2].astype(np.float32)
    a, b, c = (np.take(values, corners[:, k], axis=0).astype(np.float32) for k in range(3))
    return (1.0 - u - v) * a + u * b + v * c


def nearest_vertex(triangles: np.ndarray, triangle: np.ndarray, barycentric: np.ndarray) -> np.ndarray:
    """intp [N] vertex of largest barycentric weight (1 - u - v, u, v) at each hit."""
    weights = np.stack([1.0 - barycentric[:, 0] - barycentric[:, 1], barycentric[:, 0], barycentric[:, 1]], 1)
    return triangles[triangle, np.argmax(weights, axis=1)].astype(np.intp)


def _next_wrapped(index: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(index + 1) mod size for index in [0, size)."""
    following = index + 1
    following[following == size] = 0
    return following


def sample_nearest(textures: PackedTextures, texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Texel values at UVs: the texel containing (u W, v H), column floor(u W) mod W, row floor(v H) mod H
    (REPEAT wrapping)."""
    width, height = np.take(textures.widths, texture), np.take(textures.heights, texture)
    column = np.mod(np.floor(uv[:, 0] * width).astype(np.int64), width)
    row = np.mod(np.floor(uv[:, 1] * height).astype(np.int64), height)
    return np.take(textures.texels, np.take(textures.offsets, texture) + row * width + column, axis=0)


def sample_bilinear(textures: PackedTextures, texture: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """float32 [N, C] bilinear texel values at UVs, texel centres at ((i + 0.5) / W, (j + 0.5) / H): the
    texel coordinates (x, y) = (u W - 0.5, v H - 0.5) looked up by :func:`bilinear_at_texels`."""
    width, height = np.take(textures.widths, texture), np.take(textures.heights, texture)
    return bilinear_at_texels(textures, texture, uv[:, 0] * width - 0.5, uv[:, 1] * height - 0.5)


def bilinear_at_texels(
    textures: PackedTextures, texture: np.ndarray, x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """float32 [N, C] bilinear texel values at texel coordinates (x, y) (texel centres at integers):
    i = floor(x), a = x - i (same for y, j, b);
    value = (1-a)(1-b) t[j, i] + a(1-b) t[j, i+1] + (1-a) b t[j+1, i] + a b t[j+1, i+1], indices wrapped
    (REPEAT)."""
    width, height = np.take(textures.widths, texture), np.take(textures.heights, texture)
    column, row = np.floor(x), np.floor(y)
    a, b = (x - column).astype(np.float32)[:, None], (y - row).astype(np.float32)[:, None]
    column0 = np.mod(column.astype(np.int64), width)
    row0 = np.mod(row.astype(np.int64), height)
    column1, row1 = _next_wrapped(column0, width), _next_wrapped(row0, height)
    offset = np.take(textures.offsets, texture)
    top, bottom = offset + row0 * width, offset + row1 * width

    def texel(flat_index: np.ndarray) -> np.ndarray:
        return np.take(textures.texels, flat_index, axis=0).astype(np.float32)

    upper = (1 - a) * texel(top + column0) + a * texel(top + column1)
    lower = (1 - a) * texel(bottom + column0) + a * texel(bottom + column1)
    return (1 - b) * upper + b * lower


def shade_rgb(
    mesh: TexturedMesh,
    primitive_ids: np.ndarray,
    primitive_uvs: np.ndarray,
    texture_filter: TextureFilter = "bilinear",
) -> np.ndarray:
    """uint8 [N, 3] colour of each hit (black for a miss): texture at the interpolated UV, or the
    interpolated vertex colour for untextured triangles."""
    hit, triangle = hit_triangles(primitive_ids, len(mesh.triangles))
    rgb = np.zeros((len(triangle), 3), dtype=np.uint8)
    texture = mesh.triangle_texture[triangle]
    textured = hit & (texture >= 0)
    if textured.any():
        uv = interpolate_vertices(mesh.uvs, mesh.triangles, triangle[textured], primitive_uvs[textured])
        if texture_filter == "nearest":
            rgb[textured] = sample_nearest(mesh.textures, texture[textured], uv)
        else:
            values = sample_bilinear(mesh.textures, texture[textured], uv)
            rgb[textured] = np.clip(np.rint(values), 0, 255).astype(np.uint8)
    plain = hit & (texture < 0)
    if plain.any():
        values = interpolate_vertices(
            mesh.vertex_colours, mesh.triangles, triangle[plain], primitive_uvs[plain]
        )
        rgb[plain] = np.clip(np.rint(values), 0, 255).astype(np.uint8)
    return rgb


def shade_instances(
    semantic: SemanticMesh, primitive_ids: np.ndarray, primitive_uvs: np.ndarray
) -> np.ndarray:
    """uint16 [N] instance id of each hit on the semantic mesh (0 for a miss or an unknown colour):
    nearest texel of the interpolated UV, or the nearest vertex's id for untextured triangles."""
    hit, triangle = hit_triangles(primitive_ids, len(semantic.triangles))
    ids = np.zeros(len(triangle), dtype=np.uint16)
    texture = semantic.triangle_texture[triangle]
    textured = hit & (texture >= 0)
    if textured.any():
        uv = interpolate_vertices(
            semantic.uvs, semantic.triangles, triangle[textured], primitive_uvs[textured]
        )
        ids[textured] = sample_nearest(semantic.id_textures, texture[textured], uv)
    plain = hit & (texture < 0)
    if plain.any():
        ids[plain] = semantic.vertex_ids[
            nearest_vertex(semantic.triangles, triangle[plain], primitive_uvs[plain])
        ]
    return ids


def texel_maps(mesh: TexturedMesh) -> np.ndarray:
    """float64 [T, 6] per triangle (a, b, c), each (x, y): the texel coordinates of the point at barycentric
    (u, v) are q = a + u b + v c, with q_k = (uv_k W - 0.5, uv_k H - 0.5) at its corners k (texel centres
    at integers, as ``sample_bilinear`` places them) and a = q_0, b = q_1 - q_0, c = q_2 - q_0; zeros for
    untextured triangles."""
    maps = np.zeros((len(mesh.triangles), 6))
    textured = np.flatnonzero(mesh.triangle_texture >= 0)
    texture = mesh.triangle_texture[textured]
    size = np.stack([mesh.textures.widths[texture], mesh.textures.heights[texture]], axis=1)
    corners = mesh.uvs[mesh.triangles[textured]].astype(np.float64) * size[:, None, :] - 0.5
    maps[textured] = np.concatenate(
        [corners[:, 0], corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]], axis=1
    )
    return maps


@dataclass(frozen=True)
class TexturePages:
    """The textures as images ``cv2.remap`` takes, without a copy: a page is a run of textures of one width
    that lie one after another in the flat texel array, so that stacked they are one image (a view) of at
    most ``_REMAP_SIDE`` rows."""

    images: tuple[np.ndarray, ...]
    """[rows, W, C] each page's image."""
    page: np.ndarray
    """int32 [K] page of each texture."""
    first_row: np.ndarray
    """int64 [K] row of each texture's top texel row in its page."""


def texture_pages(textures: PackedTextures, max_rows: int = _REMAP_SIDE) -> TexturePages:
    """Consecutive textures grouped into pages: a texture starts a new page when its width differs from the
    previous one's, its texels do not follow the previous texture's, or the page would pass ``max_rows``."""
    widths, heights, offsets = textures.widths, textures.heights, textures.offsets
    page = np.zeros(len(widths), dtype=np.int32)
    first_row = np.zeros(len(widths), dtype=np.int64)
    starts: list[int] = []
    rows = 0
    for k in range(len(widths)):
        follows = (
            k > 0
            and widths[k] == widths[k - 1]
            and offsets[k] == offsets[k - 1] + widths[k - 1] * heights[k - 1]
        )
        if not (follows and rows + heights[k] <= max_rows):
            starts.append(k)
            rows = 0
        page[k], first_row[k] = len(starts) - 1, rows
        rows += int(heights[k])
    images = []
    for first, end in zip(starts, [*starts[1:], len(widths)], strict=True):
        texels = textures.texels[offsets[first] : offsets[end - 1] + widths[end - 1] * heights[end - 1]]
        images.append(texels.reshape(-1, int(widths[first]), *textures.texels.shape[1:]))
    return TexturePages(tuple(images), page, first_row)


def remap_points(image: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """[N, C] bilinear values of ``image`` at the points (x, y) (texel centres at integers, columns and
    rows wrapped), by cv2.remap over the points laid out in rows of ``_REMAP_COLUMNS``."""
    count = len(x)
    rows = -(-count // _REMAP_COLUMNS)
    if count % _REMAP_COLUMNS:  # padded to whole rows
        grid = np.zeros((2, rows * _REMAP_COLUMNS), dtype=np.float32)
        grid[0, :count], grid[1, :count] = x, y
        x, y = grid
    map_x, map_y = (np.asarray(c, np.float32).reshape(rows, _REMAP_COLUMNS) for c in (x, y))
    looked_up = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return looked_up.reshape(rows * _REMAP_COLUMNS, -1)[:count]


def _rounded(values: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


@dataclass(frozen=True)
class TextureShading:
    """The render mesh's colour model as the scene -> dataset pipeline calls it: ``shade(hits)`` with
    ``hits.triangle`` (misses >= the triangle count) and ``hits.barycentric`` [N, 2]. Textures hold the
    scene's captured light, so no lighting is added.

    The same colours as :func:`shade_rgb`, faster: each triangle's UV -> texel map is prepared once
    (:func:`texel_maps`), each hit's texel coordinates q = a + u b + v c are wrapped into its texture
    (q - floor(q / size) size, REPEAT), moved to its row in its page (:func:`texture_pages`) and looked up
    by one ``cv2.remap`` per page (weights in 1/32 texel steps, so a colour may move by up to 255 / 64
    levels from the exact blend). Hits on a texture's last texel row, whose bilinear neighbours below lie
    in its first row and not in the page's next row, take the exact lookup (:func:`bilinear_at_texels`)."""

    mesh: TexturedMesh
    texture_filter: TextureFilter = "bilinear"
    maps: np.ndarray = field(init=False, repr=False)
    """float32 [6, T + 1] :func:`texel_maps` transposed (a row per coefficient, so that each hit's are
    gathered into arrays of their own), zeros for misses."""
    texture_of: np.ndarray = field(init=False, repr=False)
    """intp [T + 1] texture of each triangle, -1 for untextured triangles and misses."""
    pages: TexturePages = field(init=False, repr=False)
    texture_table: np.ndarray = field(init=False, repr=False)
    """float32 [4, K + 1] per texture its width, height, first row in its page and page (texture -1, the
    last column: width and height 1, page -1)."""

    def __post_init__(self) -> None:
        maps = np.zeros((6, len(self.mesh.triangles) + 1), dtype=np.float32)
        maps[:, :-1] = texel_maps(self.mesh).T
        pages = texture_pages(self.mesh.textures)
        textures = self.mesh.textures
        table = np.array([[1.0], [1.0], [0.0], [-1.0]], dtype=np.float32).repeat(len(textures.widths) + 1, 1)
        table[:, :-1] = [textures.widths, textures.heights, pages.first_row, pages.page]
        object.__setattr__(self, "maps", maps)
        object.__setattr__(self, "texture_of", np.append(self.mesh.triangle_texture, -1).astype(np.intp))
        object.__setattr__(self, "pages", pages)
        object.__setattr__(self, "texture_table", table)

    def shade(self, hits) -> np.ndarray:
        """uint8 [N, 3] RGB of each ray hit (black for misses)."""
        if self.texture_filter != "bilinear":
            return shade_rgb(self.mesh, hits.triangle, hits.barycentric, self.texture_filter)
        count = len(self.mesh.triangles)
        triangle = np.minimum(hits.triangle, count)
        texture = np.take(self.texture_of, triangle)
        width, height, first_row = (_at_textures(row, texture) for row in self.texture_table[:3])
        a_x, a_y, b_x, b_y, c_x, c_y = (np.take(row, triangle) for row in self.maps)
        u, v = hits.barycentric[:, 0], hits.barycentric[:, 1]
        x = a_x + u * b_x + v * c_x
        y = a_y + u * b_y + v * c_y
        x -= np.floor(x / width) * width
        y -= np.floor(y / height) * height
        rgb = self._page_lookup(x, y + first_row, texture)
        untextured = texture < 0
        seam = ((y >= height - 1) | (y < 0)) & ~untextured
        if seam.any():
            rgb[seam] = _rounded(bilinear_at_texels(self.mesh.textures, texture[seam], x[seam], y[seam]))
        if untextured.any():
            rgb[untextured] = 0
            plain = untextured & (triangle < count)
            if plain.any():
                values = interpolate_vertices(
                    self.mesh.vertex_colours, self.mesh.triangles, triangle[plain], hits.barycentric[plain]
                )
                rgb[plain] = _rounded(values)
        return rgb

    def _page_lookup(self, x: np.ndarray, y: np.ndarray, texture: np.ndarray) -> np.ndarray:
        """uint8 [N, 3] bilinear colours at page coordinates (x, y) on each hit's texture's page: one remap
        of every hit when the hits lie on one page (untextured hits and misses get any colour), else one per
        page over its hits."""
        images = self.pages.images
        if len(images) <= 1:
            return remap_points(images[0] if images else np.zeros((1, 1, 3), np.uint8), x, y)
        page = np.take(self.texture_table[3], texture).astype(np.intp)
        pages_hit = np.flatnonzero(np.bincount(page + 1, minlength=len(images) + 1)[1:])
        if len(pages_hit) == 1:
            return remap_points(images[pages_hit[0]], x, y)
        rgb = np.zeros((len(x), 3), dtype=np.uint8)
        for index in pages_hit:
            chosen = np.flatnonzero(page == index)
            rgb[chosen] = remap_points(images[index], x[chosen], y[chosen])
        return rgb


def _at_textures(values: np.ndarray, texture: np.ndarray) -> np.ndarray | np.float32:
    """``values`` (one per texture, then one for texture -1) at each hit's texture, or their one value when
    all textures share it (a hit with texture -1 then takes it too)."""
    known = values[:-1]
    if len(known) and known.min() == known.max():
        return known[0]
    return np.take(values, texture)
