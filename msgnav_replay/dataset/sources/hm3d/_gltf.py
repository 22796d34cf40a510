"""Reading a binary glTF (.glb), HM3D's render and semantic meshes, into flat arrays in the y-up world.

What is read (glTF 2.0): the default scene's node tree (each node's matrix or translation-rotation-scale,
composed parent first), every triangle primitive's POSITION, indices, the TEXCOORD_n of its base-colour
texture and COLOR_0, and its material's base-colour factor and texture image (PNG or JPEG, in the file or
beside it). Accessors are decoded as the specification defines them: byte stride, normalised integers,
sparse substitution. Then HM3D's axis swap: its .glb vertices are z-up (the stage config says up = +z,
front = +y), so world = (x, z, -y), applied after the node transforms (shared/formats/goat_hm3d.md,
section 4; habitat-sim applies node transforms in ``flattenImportedMeshAndBuildSemantic``).

Each texture is baked with its material's base-colour factor and all are packed into one flat texel array;
a primitive without a texture carries its colour per vertex (COLOR_0 times the factor, or the factor
alone), so shading a ray hit is one texel lookup or one vertex-colour interpolation.
"""

from __future__ import annotations

import io
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pygltflib
from PIL import Image
from scipy.spatial.transform import Rotation

from ..._lfs import reject_lfs_pointer
from ..._types import DatasetError
from ._srgb import linear_to_srgb_bytes, scaled_srgb_table

_COMPONENT_DTYPES = {
    5120: np.dtype(np.int8),
    5121: np.dtype(np.uint8),
    5122: np.dtype(np.int16),
    5123: np.dtype(np.uint16),
    5125: np.dtype(np.uint32),
    5126: np.dtype(np.float32),
}
_TYPE_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}
_TRIANGLES = 4
_SURFACELESS_MODES = (0, 1, 2, 3)
"""Points and lines: no surface to render, skipped."""
_SUPPORTED_REQUIRED_EXTENSIONS = frozenset({"KHR_mesh_quantization", "KHR_materials_unlit"})
_BASIS_HINT = (
    "its textures are Basis Universal (KHR_texture_basisu), which cannot be decoded here; put the plain "
    "<scene>.glb of HM3D's glb download (hm3d-<split>-glb-v0.2.tar) beside it"
)

MAX_TEXTURE_SIDE = 32766
"""Largest texture side the shading samples (OpenCV's remap takes images below 2^15 - 1 a side; GPUs
stop at 16384)."""

Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Rotation taking HM3D file coordinates (z-up) to the y-up world: (x, y, z) -> (x, z, -y)."""


@dataclass(frozen=True)
class PackedTextures:
    """Several images stored one after another, row-major, in one flat texel array."""

    texels: np.ndarray
    """[N, C] (or [N]) texel values of every image."""
    offsets: np.ndarray
    """int64 [K] index in ``texels`` of each image's top-left texel."""
    widths: np.ndarray
    """int64 [K]."""
    heights: np.ndarray
    """int64 [K]."""

    def image(self, index: int) -> np.ndarray:
        """Image ``index`` as [H, W, ...] (a view)."""
        start, width, height = self.offsets[index], self.widths[index], self.heights[index]
        return self.texels[start : start + width * height].reshape(height, width, *self.texels.shape[1:])


@dataclass(frozen=True)
class TexturedMesh:
    """One triangle mesh of a whole scene with its textures, in the y-up world."""

    vertices: np.ndarray
    """float32 [V, 3] world coordinates (m)."""
    triangles: np.ndarray
    """uint32 [T, 3] vertex indices."""
    uvs: np.ndarray
    """float32 [V, 2] glTF texture coordinates of the base-colour texture: (0, 0) is the image's top-left
    corner, u runs right and v down; zeros where a primitive has none."""
    vertex_colours: np.ndarray
    """uint8 [V, 3] sRGB colour of untextured primitives' vertices (COLOR_0 times the base-colour factor,
    or the factor)."""
    triangle_texture: np.ndarray
    """int32 [T] index of each triangle's texture in ``textures``, -1 = untextured (vertex colours)."""
    textures: PackedTextures
    """uint8 RGB (sRGB bytes) texels, the material's base-colour factor baked in."""


def item(items: list, index: int | None, where: str, field: str):
    """``items[index]``, or a DatasetError naming the reference that points past its list."""
    if index is None or not 0 <= index < len(items):
        raise DatasetError(where, f"refers to {index}, but there are {len(items)}", field=field)
    return items[index]


def read_accessor(gltf: pygltflib.GLTF2, buffers: list[bytes], index: int, where: str) -> np.ndarray:
    """The values [count, n] of accessor ``index`` (n = 1 for SCALAR).

    Element i starts at view.byteOffset + accessor.byteOffset + i * stride (stride = the view's byteStride,
    else the element size). Normalised integers become c / (2^b - 1) (unsigned) or max(c / (2^(b-1) - 1),
    -1) (signed), as float32. A sparse accessor starts from those values (zeros without a buffer view) and
    replaces rows ``indices`` by ``values``."""
    accessor = item(gltf.accessors, index, where, "accessors")
    field = f"accessors[{index}]"
    dtype = _COMPONENT_DTYPES.get(accessor.componentType)
    width = _TYPE_WIDTHS.get(accessor.type)
    if dtype is None or width is None:
        raise DatasetError(
            where, f"unsupported accessor {accessor.componentType}/{accessor.type}", field=field
        )
    if accessor.bufferView is None:
        values = np.zeros((accessor.count, width), dtype=dtype)
    else:
        values = _strided(gltf, buffers, accessor, dtype, width, where, field)
    if accessor.sparse is not None and accessor.sparse.count:
        sparse = accessor.sparse
        index_dtype = _COMPONENT_DTYPES.get(sparse.indices.componentType)
        if index_dtype is None:
            raise DatasetError(where, "unsupported sparse index type", field=field)
        rows = _packed(gltf, buffers, sparse.indices, index_dtype, sparse.count, where).astype(np.int64)
        replacement = _packed(gltf, buffers, sparse.values, dtype, sparse.count * width, where)
        if rows.size and (rows.min() < 0 or rows.max() >= accessor.count):
            raise DatasetError(where, "sparse index outside the accessor", field=field)
        values = values.copy()
        values[rows] = replacement.reshape(-1, width)
    if accessor.normalized and dtype.kind in "iu":
        scale = float(np.iinfo(dtype).max)
        return np.maximum(values.astype(np.float32) / scale, -1.0).astype(np.float32)
    return values


def _view_bytes(gltf: pygltflib.GLTF2, buffers: list[bytes], view_index: int, where: str) -> memoryview:
    view = item(gltf.bufferViews, view_index, where, "bufferViews")
    data = item(buffers, view.buffer, where, f"bufferViews[{view_index}].buffer")
    start = view.byteOffset or 0
    if start + view.byteLength > len(data):
        raise DatasetError(where, "runs past the end of its buffer", field=f"bufferViews[{view_index}]")
    return memoryview(data)[start : start + view.byteLength]


def _packed(gltf, buffers, part, dtype: np.dtype, count: int, where: str) -> np.ndarray:
    """``count`` tightly packed values of ``dtype`` of a sparse accessor's ``indices`` or ``values``."""
    data = _view_bytes(gltf, buffers, part.bufferView, where)
    offset = part.byteOffset or 0
    if offset + count * dtype.itemsize > len(data):
        raise DatasetError(
            where, "sparse data runs past its buffer view", field=f"bufferViews[{part.bufferView}]"
        )
    return np.frombuffer(data, dtype=dtype, count=count, offset=offset)


def _strided(gltf, buffers, accessor, dtype: np.dtype, width: int, where: str, field: str) -> np.ndarray:
    """The [count, width] elements of an accessor stored in a buffer view, ``byteStride`` apart."""
    data = _view_bytes(gltf, buffers, accessor.bufferView, where)
    offset = accessor.byteOffset or 0
    element = dtype.itemsize * width
    stride = gltf.bufferViews[accessor.bufferView].byteStride or element
    if accessor.count and offset + (accessor.count - 1) * stride + element > len(data):
        raise DatasetError(where, "runs past the end of its buffer view", field=field)
    raw = np.frombuffer(data, dtype=np.uint8, count=len(data) - offset, offset=offset)
    rows = np.lib.stride_tricks.as_strided(raw, shape=(accessor.count, element), strides=(stride, 1))
    return np.ascontiguousarray(rows).view(dtype).reshape(accessor.count, width)


def node_matrix(node: pygltflib.Node) -> np.ndarray:
    """Local 4x4 transform of a node: its column-major ``matrix``, else T R S with R from the unit
    quaternion [x, y, z, w] (glTF's order, as scipy's)."""
    if node.matrix is not None:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    matrix = np.eye(4)
    if node.rotation is not None:
        matrix[:3, :3] = Rotation.from_quat(node.rotation).as_matrix()
    matrix[:3, :3] *= np.asarray(node.scale if node.scale is not None else (1.0, 1.0, 1.0))
    matrix[:3, 3] = node.translation if node.translation is not None else (0.0, 0.0, 0.0)
    return matrix


def mesh_instances(gltf: pygltflib.GLTF2, where: str) -> list[tuple[int, np.ndarray]]:
    """(mesh index, 4x4 file-frame transform) of every node carrying a mesh, depth first from the default
    scene's roots (all parentless nodes when the file has no scene); transform = parent's @ local."""
    if gltf.scenes:
        roots = list(gltf.scenes[gltf.scene or 0].nodes or [])
    else:
        children = {child for node in gltf.nodes for child in node.children or []}
        roots = [i for i in range(len(gltf.nodes)) if i not in children]
    instances, stack, visited = [], [(i, np.eye(4)) for i in reversed(roots)], set()
    while stack:
        index, parent = stack.pop()
        if index in visited:
            raise DatasetError(where, "node tree has a cycle", field=f"nodes[{index}]")
        visited.add(index)
        node = item(gltf.nodes, index, where, "nodes")
        try:
            world = parent @ node_matrix(node)
        except ValueError as exc:
            raise DatasetError(where, f"bad transform ({exc})", field=f"nodes[{index}]") from None
        if node.mesh is not None:
            instances.append((node.mesh, world))
        stack.extend((child, world) for child in reversed(node.children or []))
    return instances


def _load_gltf(path: Path) -> tuple[pygltflib.GLTF2, list[bytes]]:
    try:
        gltf = pygltflib.GLTF2.load(str(path))
    except (OSError, ValueError, KeyError, TypeError, AttributeError, struct.error) as exc:
        raise DatasetError(path, f"not a readable glTF file ({exc})") from None
    if gltf is None:
        raise DatasetError(path, "not a readable glTF file (no JSON chunk)")
    if "KHR_texture_basisu" in (gltf.extensionsRequired or []):
        raise DatasetError(path, _BASIS_HINT, field="extensionsRequired")
    unsupported = sorted(set(gltf.extensionsRequired or []) - _SUPPORTED_REQUIRED_EXTENSIONS)
    if unsupported:
        raise DatasetError(
            path, f"requires unsupported extensions {', '.join(unsupported)}", field="extensionsRequired"
        )
    buffers = []
    for index, buffer in enumerate(gltf.buffers):
        try:
            data = gltf.get_data_from_buffer_uri(buffer.uri)
        except OSError as exc:
            raise DatasetError(path, f"buffer not readable ({exc})", field=f"buffers[{index}]") from None
        if data is None or len(data) < (buffer.byteLength or 0):
            raise DatasetError(
                path, "buffer missing or shorter than its byteLength", field=f"buffers[{index}]"
            )
        buffers.append(bytes(data))
    return gltf, buffers


def _image_bytes(gltf: pygltflib.GLTF2, buffers: list[bytes], texture_index: int, path: Path) -> bytes:
    """Encoded bytes of a texture's source image."""
    texture = item(gltf.textures, texture_index, str(path), "textures")
    field = f"textures[{texture_index}]"
    if texture.source is None:
        basis = "KHR_texture_basisu" in (texture.extensions or {})
        raise DatasetError(path, _BASIS_HINT if basis else "texture has no source image", field=field)
    image = item(gltf.images, texture.source, str(path), f"{field}.source")
    field = f"images[{texture.source}]"
    if image.mimeType == "image/ktx2" or (image.uri or "").endswith((".ktx2", ".basis")):
        raise DatasetError(path, _BASIS_HINT, field=field)
    if image.bufferView is not None:
        return bytes(_view_bytes(gltf, buffers, image.bufferView, str(path)))
    if image.uri is None:
        raise DatasetError(path, "image has neither bufferView nor uri", field=field)
    if image.uri.startswith("data:"):
        return gltf.decode_data_uri(image.uri)
    reject_lfs_pointer(path.parent / image.uri)
    try:
        return (path.parent / image.uri).read_bytes()
    except OSError as exc:
        raise DatasetError(path, f"image file not readable ({exc})", field=field) from None


def _pack_textures(
    gltf: pygltflib.GLTF2,
    buffers: list[bytes],
    keys: list[tuple[int, tuple[float, float, float]]],
    path: Path,
) -> PackedTextures:
    """Decode each (texture index, linear RGB factor) once into one flat uint8 [N, 3] array.

    Images are opened lazily (PIL reads the size from the header), the flat array is allocated, then each
    image is decoded into its block: the decoded texels are held once, not twice."""
    images = []
    for texture, _ in keys:
        try:
            images.append(Image.open(io.BytesIO(_image_bytes(gltf, buffers, texture, path))))
        except (OSError, ValueError) as exc:
            raise DatasetError(
                path, f"texture image not readable ({exc})", field=f"textures[{texture}]"
            ) from None
    for (texture, _), image in zip(keys, images, strict=True):
        if max(image.width, image.height) > MAX_TEXTURE_SIDE:
            raise DatasetError(
                path,
                f"texture image is {image.width}x{image.height}, more than {MAX_TEXTURE_SIDE} texels a side",
                field=f"textures[{texture}]",
            )
    widths = np.array([image.width for image in images], dtype=np.int64)
    heights = np.array([image.height for image in images], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(widths * heights)[:-1]]).astype(np.int64)
    texels = np.empty((int((widths * heights).sum()), 3), dtype=np.uint8)
    for k, ((texture, factor), image) in enumerate(zip(keys, images, strict=True)):
        block = texels[offsets[k] : offsets[k] + widths[k] * heights[k]]
        try:
            block[:] = np.asarray(image.convert("RGB")).reshape(-1, 3)
        except (OSError, ValueError) as exc:
            raise DatasetError(
                path, f"texture image not decodable ({exc})", field=f"textures[{texture}]"
            ) from None
        images[k] = None  # drop the decoder and its encoded bytes
        for channel, scale in enumerate(factor):
            if scale != 1.0:
                block[:, channel] = scaled_srgb_table(scale)[block[:, channel]]
    return PackedTextures(texels=texels, offsets=offsets, widths=widths, heights=heights)


def read_glb(path: str | Path) -> TexturedMesh:
    """Read a glTF mesh (HM3D's z-up frame) into one TexturedMesh in the y-up world.

    A vertex p of a primitive instanced by a node with file-frame transform M lands at
    Z_UP_TO_Y_UP (M p), i.e. world (x, z, -y) of the transformed file coordinates."""
    path = Path(path)
    reject_lfs_pointer(path)
    gltf, buffers = _load_gltf(path)
    texture_keys: dict[tuple[int, tuple[float, float, float]], int] = {}
    vertex_blocks, triangle_blocks, uv_blocks, colour_blocks, texture_blocks = [], [], [], [], []
    vertex_count = 0
    for mesh_index, transform in mesh_instances(gltf, str(path)):
        mesh = item(gltf.meshes, mesh_index, str(path), "nodes[].mesh")
        for primitive_index, primitive in enumerate(mesh.primitives):
            where = f"meshes[{mesh_index}].primitives[{primitive_index}]"
            mode = _TRIANGLES if primitive.mode is None else primitive.mode
            if mode in _SURFACELESS_MODES:
                continue
            if mode != _TRIANGLES:
                raise DatasetError(path, f"unsupported primitive mode {mode} (triangles only)", field=where)
            attributes = primitive.attributes
            if getattr(attributes, "POSITION", None) is None:
                raise DatasetError(path, "primitive has no POSITION", field=where)
            positions = read_accessor(gltf, buffers, attributes.POSITION, str(path)).astype(np.float64)
            if positions.shape[1] != 3:
                raise DatasetError(path, "POSITION is not VEC3", field=where)
            if primitive.indices is None:
                triangles = np.arange(len(positions), dtype=np.int64).reshape(-1, 3)
            else:
                triangles = read_accessor(gltf, buffers, primitive.indices, str(path)).astype(np.int64)
                triangles = triangles.reshape(-1, 3)
            if triangles.size and (triangles.min() < 0 or triangles.max() >= len(positions)):
                raise DatasetError(path, "index outside the vertex range", field=where)
            file_frame = positions @ transform[:3, :3].T + transform[:3, 3]
            vertex_blocks.append((file_frame @ Z_UP_TO_Y_UP.T).astype(np.float32))
            triangle_blocks.append(triangles + vertex_count)
            uvs, colours, texture = _primitive_shading(
                gltf, buffers, primitive, len(positions), texture_keys, path
            )
            uv_blocks.append(uvs)
            colour_blocks.append(colours)
            texture_blocks.append(np.full(len(triangles), texture, dtype=np.int32))
            vertex_count += len(positions)
    if not triangle_blocks or sum(len(t) for t in triangle_blocks) == 0:
        raise DatasetError(path, "no triangles in the default scene", field="meshes")
    if vertex_count > np.iinfo(np.uint32).max:
        raise DatasetError(path, "more vertices than uint32 indices can address", field="meshes")
    return TexturedMesh(
        vertices=np.concatenate(vertex_blocks),
        triangles=np.concatenate(triangle_blocks).astype(np.uint32),
        uvs=np.concatenate(uv_blocks),
        vertex_colours=np.concatenate(colour_blocks),
        triangle_texture=np.concatenate(texture_blocks),
        textures=_pack_textures(gltf, buffers, list(texture_keys), path),
    )


def _primitive_shading(
    gltf: pygltflib.GLTF2,
    buffers: list[bytes],
    primitive: pygltflib.Primitive,
    vertex_count: int,
    texture_keys: dict[tuple[int, tuple[float, float, float]], int],
    path: Path,
) -> tuple[np.ndarray, np.ndarray, int]:
    """UVs float32 [V, 2], sRGB vertex colours uint8 [V, 3] and the texture slot (-1 = none) of one
    primitive; a new (texture, factor) pair gets the next slot in ``texture_keys``."""
    factor = np.ones(3)
    texture_info = None
    if primitive.material is not None:
        material = item(gltf.materials, primitive.material, str(path), "primitives[].material")
        pbr = material.pbrMetallicRoughness
        if pbr is not None:
            factor = np.asarray((pbr.baseColorFactor or [1.0, 1.0, 1.0, 1.0])[:3], dtype=np.float64)
            texture_info = pbr.baseColorTexture
    uvs = np.zeros((vertex_count, 2), dtype=np.float32)
    slot = -1
    if texture_info is not None and texture_info.index is not None:
        uv_accessor = getattr(primitive.attributes, f"TEXCOORD_{texture_info.texCoord or 0}", None)
        if uv_accessor is not None:
            uvs = read_accessor(gltf, buffers, uv_accessor, str(path)).astype(np.float32)[:, :2]
        key = (int(texture_info.index), (float(factor[0]), float(factor[1]), float(factor[2])))
        slot = texture_keys.setdefault(key, len(texture_keys))
    colour_accessor = getattr(primitive.attributes, "COLOR_0", None)
    linear = np.broadcast_to(factor, (vertex_count, 3))
    if colour_accessor is not None:
        colour = read_accessor(gltf, buffers, colour_accessor, str(path))
        if colour.dtype.kind in "iu":  # integer colours must be normalised (glTF 3.7.2.1); read them so
            colour = colour / float(np.iinfo(colour.dtype).max)
        linear = colour[:, :3] * factor
    return uvs, linear_to_srgb_bytes(linear), slot
