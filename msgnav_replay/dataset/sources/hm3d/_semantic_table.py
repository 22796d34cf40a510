"""HM3D-Sem's instance table ``<hash>.semantic.txt`` and the colour -> instance id mapping.

The first line contains ``HM3D Semantic Annotations``; every further line is ``id,HEX,"raw category",region``
(e.g. ``313,23694C,"refrigerator cabinet",9``). The category is quoted and may contain commas, so a line is
split on ``"`` as habitat-sim's ``HM3DSemanticScene::buildHM3DHouse`` does. HEX is the instance's colour as
six hexadecimal RGB digits (sRGB bytes, the colour painted in the semantic mesh's texture). Id 0 is the
implicit "unknown" (unpainted, black) and is not listed (shared/formats/goat_hm3d.md, section 5).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..._lfs import reject_lfs_pointer
from ..._types import DatasetError

HEADER = "HM3D Semantic Annotations"
UNKNOWN_ID = 0
MAX_INSTANCE_ID = 65535
"""Instance images are uint16 PNGs (DESIGN.md section 3)."""
_COLOUR_CHUNK = 1 << 22


@dataclass(frozen=True)
class SemanticInstance:
    """One line of semantic.txt."""

    instance_id: int
    colour: tuple[int, int, int]
    """sRGB bytes (the HEX)."""
    category: str
    """HM3D's raw category (before any mapping to a goal category)."""
    region: int
    """HM3D's region (room) number."""


@dataclass(frozen=True)
class SemanticTable:
    """Every instance of one scene, by id."""

    path: str
    instances: dict[int, SemanticInstance]

    def instance_ids_of_colours(self, rgb: np.ndarray) -> np.ndarray:
        """uint16 [...] instance id of each sRGB colour uint8 [..., 3]; colours not in the table give 0.

        key = (r << 16) | (g << 8) | b, looked up by binary search in the table's sorted keys; a texture's
        colours are taken _COLOUR_CHUNK at a time so the temporaries stay small."""
        keys = np.array(
            [(r << 16) | (g << 8) | b for r, g, b in (i.colour for i in self.instances.values())],
            dtype=np.uint32,
        )
        ids = np.array(list(self.instances), dtype=np.uint16)
        order = np.argsort(keys)
        keys, ids = keys[order], ids[order]
        flat = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
        result = np.zeros(len(flat), dtype=np.uint16)
        if len(keys) == 0:
            return result.reshape(np.shape(rgb)[:-1])
        for start in range(0, len(flat), _COLOUR_CHUNK):
            chunk = flat[start : start + _COLOUR_CHUNK].astype(np.uint32)
            query = (chunk[:, 0] << 16) | (chunk[:, 1] << 8) | chunk[:, 2]
            position = np.minimum(np.searchsorted(keys, query), len(keys) - 1)
            result[start : start + len(chunk)] = np.where(keys[position] == query, ids[position], UNKNOWN_ID)
        return result.reshape(np.shape(rgb)[:-1])


def parse_semantic_line(line: str, path: str, line_number: int) -> SemanticInstance:
    """One ``id,HEX,"category",region`` line: split on the quotes, the first part gives id and HEX, the
    last the region, everything between them is the category."""
    parts = line.split('"')
    if len(parts) < 3:
        raise DatasetError(path, f'expected id,HEX,"category",region, got {line!r}', row=line_number)
    head = parts[0].split(",")
    tail = parts[-1].strip()
    category = '"'.join(parts[1:-1])
    if len(head) != 3 or head[2].strip() or not tail.startswith(","):
        raise DatasetError(path, f'expected id,HEX,"category",region, got {line!r}', row=line_number)
    try:
        instance_id = int(head[0])
    except ValueError:
        raise DatasetError(path, f"id {head[0]!r} is not an integer", row=line_number, field="id") from None
    if not 1 <= instance_id <= MAX_INSTANCE_ID:
        raise DatasetError(
            path, f"id {instance_id} outside 1..{MAX_INSTANCE_ID}", row=line_number, field="id"
        )
    hex_colour = head[1].strip()
    if len(hex_colour) != 6 or any(c not in "0123456789abcdefABCDEF" for c in hex_colour):
        raise DatasetError(path, f"{hex_colour!r} is not six hex digits", row=line_number, field="HEX")
    try:
        region = int(tail[1:])
    except ValueError:
        raise DatasetError(
            path, f"region {tail[1:]!r} is not an integer", row=line_number, field="region"
        ) from None
    value = int(hex_colour, 16)
    return SemanticInstance(
        instance_id=instance_id,
        colour=((value >> 16) & 255, (value >> 8) & 255, value & 255),
        category=category.strip(),
        region=region,
    )


def read_semantic_table(path: str | Path) -> SemanticTable:
    """Parse a semantic.txt; errors name the file and line. Ids and colours must be unique."""
    path = Path(path)
    reject_lfs_pointer(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(path, f"not readable ({exc})") from None
    if not lines or HEADER not in lines[0]:
        raise DatasetError(path, f"first line must contain {HEADER!r}", row=1)
    instances: dict[int, SemanticInstance] = {}
    colour_lines: dict[tuple[int, int, int], int] = {}
    for line_number, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        instance = parse_semantic_line(line, str(path), line_number)
        if instance.instance_id in instances:
            raise DatasetError(path, f"id {instance.instance_id} listed twice", row=line_number, field="id")
        if instance.colour in colour_lines:
            raise DatasetError(
                path,
                f"colour also used on line {colour_lines[instance.colour]}",
                row=line_number,
                field="HEX",
            )
        instances[instance.instance_id] = instance
        colour_lines[instance.colour] = line_number
    return SemanticTable(path=str(path), instances=instances)
