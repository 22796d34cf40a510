"""ScanNet's object annotation: over-segmentation, aggregation into instances, and the label map.

- ``_vh_clean_2.0.010000.segs.json``: ``segIndices``, one (arbitrary, non-contiguous) segment id per
  vertex of ``_vh_clean_2.ply``;
- ``.aggregation.json``: ``segGroups``, each an object with ``objectId`` (from 0), its ``segments`` and
  ``label`` (the raw annotation name). **Instance id = objectId + 1, 0 = unannotated** (ScanNet's
  evaluation scripts and 2-D projections); a vertex whose segment two groups claim goes to the later one,
  as ScanNet's ``export_train_mesh_for_evaluation.py`` assigns them;
- ``scannetv2-labels.combined.tsv`` (optional, 17 tab-separated columns): rows looked up by
  ``raw_category``; its ``category`` column holds the ScanNet-200 class names ("couch", "kitchen
  cabinet", "book"), the vocabulary MSGNav starts from. A label missing from the map keeps its raw name.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..._lfs import reject_lfs_pointer
from ...build import SourceError

LABEL_MAP_COLUMNS = ("raw_category", "category")
"""Columns of the label map that the import reads: from the annotation's label to the category."""
UNNAMED_CATEGORIES = frozenset({"object"})
"""ScanNet's label for an object annotators did not name: listed, never a goal."""


@dataclass(frozen=True)
class SegmentGroup:
    object_id: int
    label: str
    segments: tuple[int, ...]


def _read_json(path: Path) -> dict:
    reject_lfs_pointer(path)
    try:
        value = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as error:
        raise SourceError(path, f"unreadable ({error})") from None
    except json.JSONDecodeError as error:
        raise SourceError(path, f"not valid JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(value, dict):
        raise SourceError(path, "must hold a JSON object")
    return value


def read_segments(path: Path, vertex_count: int) -> np.ndarray:
    """int64 [V] segment id of every vertex."""
    raw = _read_json(path).get("segIndices")
    if not isinstance(raw, list) or not all(isinstance(s, int) and not isinstance(s, bool) for s in raw):
        raise SourceError(path, "expected a list of integer segment ids", field="segIndices")
    if len(raw) != vertex_count:
        raise SourceError(
            path, f"has {len(raw)} entries, the mesh has {vertex_count} vertices", field="segIndices"
        )
    return np.asarray(raw, dtype=np.int64)


def read_aggregation(path: Path) -> list[SegmentGroup]:
    """The annotated objects, in file order."""
    raw = _read_json(path).get("segGroups")
    if not isinstance(raw, list):
        raise SourceError(path, "expected a list of objects", field="segGroups")
    groups, seen = [], set()
    for index, group in enumerate(raw):
        where = f"segGroups[{index}]"
        if not isinstance(group, dict):
            raise SourceError(path, "expected an object", field=where)
        object_id, label, segments = group.get("objectId"), group.get("label"), group.get("segments")
        if not isinstance(object_id, int) or isinstance(object_id, bool) or not 0 <= object_id < 65535:
            raise SourceError(
                path, f"expected an integer in 0..65534, got {object_id!r}", field=f"{where}.objectId"
            )
        if object_id in seen:
            raise SourceError(path, f"objectId {object_id} appears twice", field=f"{where}.objectId")
        if not isinstance(label, str):
            raise SourceError(path, f"expected a string, got {label!r}", field=f"{where}.label")
        if not isinstance(segments, list) or not all(isinstance(s, int) for s in segments):
            raise SourceError(path, "expected a list of segment ids", field=f"{where}.segments")
        seen.add(object_id)
        groups.append(SegmentGroup(object_id, label.strip(), tuple(segments)))
    return groups


def vertex_instances(segments: np.ndarray, groups: list[SegmentGroup]) -> np.ndarray:
    """int64 [V] instance id of every vertex: objectId + 1 of the (last) group holding its segment, else 0."""
    instance = np.zeros(len(segments), dtype=np.int64)
    for group in groups:
        instance[np.isin(segments, group.segments)] = group.object_id + 1
    return instance


def triangle_instances(vertex_instance: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """int64 [F] instance of each triangle: the id at least two of its vertices share, else its first
    vertex's."""
    a, b, c = (vertex_instance[faces[:, k]] for k in range(3))
    return np.where((b == c) & (a != b), b, a)


def read_label_map(path: Path) -> dict[str, str]:
    """raw_category -> category of a ScanNet label map TSV (rows with an empty category are left out; the
    released file's CRLF line endings are read as line ends)."""
    reject_lfs_pointer(path)
    try:
        with path.open(newline="") as handle:
            reader = csv.DictReader(handle, delimiter="\t")
            missing = [c for c in LABEL_MAP_COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise SourceError(
                    path,
                    f"header lacks column(s) {', '.join(missing)} (is it scannetv2-labels.combined.tsv?)",
                )
            rows = list(reader)
    except (OSError, UnicodeDecodeError) as error:
        raise SourceError(path, f"unreadable ({error})") from None
    mapping = {}
    for row in rows:
        raw, category = (row.get("raw_category") or "").strip(), (row.get("category") or "").strip()
        if raw and category:
            mapping.setdefault(raw, category)
    return mapping
