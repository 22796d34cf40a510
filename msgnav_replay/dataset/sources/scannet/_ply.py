"""Reading ScanNet's ``_vh_clean_2.ply``: a binary little-endian PLY of coloured vertices and triangles.

ScanNet writes (README; ScanNet200 ``utils.py`` reads colours from columns 3:6):
``element vertex N`` with ``float x, y, z`` and ``uchar red, green, blue, alpha``, then
``element face M`` with ``property list uchar int vertex_indices``. The header is read property by
property, so other scalar types, extra vertex properties or a missing alpha are accepted; faces must be
triangles. Every fault is a :class:`SourceError` naming the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..._lfs import reject_lfs_pointer
from ...build import SourceError

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "<i2",
    "int16": "<i2",
    "ushort": "<u2",
    "uint16": "<u2",
    "int": "<i4",
    "int32": "<i4",
    "uint": "<u4",
    "uint32": "<u4",
    "float": "<f4",
    "float32": "<f4",
    "double": "<f8",
    "float64": "<f8",
}


@dataclass(frozen=True)
class PlyMesh:
    vertices: np.ndarray
    """float64 [V, 3] x, y, z as stored (ScanNet: metres, z up)."""
    colours: np.ndarray | None
    """uint8 [V, 3] red, green, blue; None when the file has no vertex colours."""
    faces: np.ndarray
    """int64 [F, 3] vertex indices."""


@dataclass(frozen=True)
class _Element:
    name: str
    count: int
    dtype: np.dtype
    list_property: str | None
    """Name of the element's list property (faces), else None."""


def _header(path: Path, data: bytes) -> tuple[list[_Element], int]:
    """The elements and the byte offset where the body starts."""
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise SourceError(path, "not a PLY file (no 'ply' ... 'end_header' header)")
    body = data.index(b"\n", end) + 1
    lines = data[:end].decode("ascii", errors="replace").splitlines()
    elements: list[_Element] = []
    fields: list[tuple] = []
    name, count, list_property = None, 0, None

    def close() -> None:
        if name is not None:
            elements.append(_Element(name, count, np.dtype(fields), list_property))

    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            if words[1:2] != ["binary_little_endian"]:
                raise SourceError(path, f"expected 'format binary_little_endian', got '{line.strip()}'")
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            close()
            name, count, fields, list_property = words[1], int(words[2]), [], None
        elif words[0] == "property" and len(words) == 3 and words[1] in _TYPES and name is not None:
            fields.append((words[2], _TYPES[words[1]]))
        elif words[0] == "property" and len(words) == 5 and words[1] == "list" and name is not None:
            if words[2] not in _TYPES or words[3] not in _TYPES or list_property is not None:
                raise SourceError(path, f"unsupported list property '{line.strip()}'")
            # Faces are triangles: the list is read as its count and three indices.
            fields += [(f"{words[4]}_count", _TYPES[words[2]]), (words[4], _TYPES[words[3]], (3,))]
            list_property = words[4]
        else:
            raise SourceError(path, f"unsupported header line '{line.strip()}'")
    close()
    return elements, body


def read_ply(path: Path) -> PlyMesh:
    """Vertices, colours and triangles of a binary little-endian PLY."""
    reject_lfs_pointer(path)
    try:
        data = path.read_bytes()
    except OSError as error:
        raise SourceError(path, f"unreadable ({error.strerror})") from None
    elements, offset = _header(path, data)
    arrays = {}
    for element in elements:
        size = element.count * element.dtype.itemsize
        if offset + size > len(data):
            raise SourceError(
                path, f"truncated: the '{element.name}' element needs {size} bytes after the header"
            )
        arrays[element.name] = (np.frombuffer(data, element.dtype, element.count, offset), element)
        offset += size
    if "vertex" not in arrays or "face" not in arrays:
        raise SourceError(path, "needs a 'vertex' and a 'face' element")
    vertex, _ = arrays["vertex"]
    missing = [axis for axis in "xyz" if axis not in vertex.dtype.names]
    if missing:
        raise SourceError(path, f"vertex element lacks {', '.join(missing)}")
    face, face_element = arrays["face"]
    if face_element.list_property is None:
        raise SourceError(path, "face element has no list of vertex indices")
    counts = face[f"{face_element.list_property}_count"]
    if len(counts) and (counts != 3).any():
        first = int(np.argmax(counts != 3))
        raise SourceError(path, f"faces must be triangles; face {first} has {counts[first]} vertices")
    faces = face[face_element.list_property].astype(np.int64)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertex)):
        raise SourceError(path, f"a face refers to a vertex outside 0..{len(vertex) - 1}")
    has_colour = all(channel in vertex.dtype.names for channel in ("red", "green", "blue"))
    return PlyMesh(
        vertices=np.stack([vertex[axis].astype(np.float64) for axis in "xyz"], axis=1),
        colours=np.stack([vertex[c] for c in ("red", "green", "blue")], axis=1).astype(np.uint8)
        if has_colour
        else None,
        faces=faces,
    )
