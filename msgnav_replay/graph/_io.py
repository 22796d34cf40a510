"""Saving and loading a scene graph (one Parquet file, no pickle), at any step of a replay.

The objects are rows of a table (points flattened to float32 lists); the
graph-level data (format version, vocabulary, E, text relations, frame
order, next id) is JSON in the table's schema metadata. H is the inverse of
E and is rebuilt on loading.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ._m3dsg import SceneGraph
from ._objects import GraphObject

GRAPH_FORMAT = "msgnav-replay-graph"
GRAPH_VERSION = 1
_METADATA_KEY = b"msgnav_graph"

OBJECTS_SCHEMA = pa.schema(
    [
        pa.field("object_id", pa.int64(), nullable=False),
        pa.field("category", pa.string(), nullable=False),
        pa.field("points", pa.list_(pa.float32()), nullable=False),
        pa.field("feature", pa.list_(pa.float32()), nullable=True),
        pa.field("room", pa.string(), nullable=True),
        pa.field("num_detections", pa.int64(), nullable=False),
        pa.field("boxes", pa.list_(pa.list_(pa.int64(), 5)), nullable=False),
        pa.field("category_votes", pa.string(), nullable=False),
        pa.field("room_votes", pa.string(), nullable=False),
        pa.field("first_step", pa.int64(), nullable=False),
    ]
)


class GraphFileError(ValueError):
    """A graph file that cannot be read, naming the file and field."""

    def __init__(self, file: str | Path, message: str, *, field: str | None = None):
        where = f"{file}" + (f" field '{field}'" if field else "")
        super().__init__(f"{where}: {message}")


def save_graph(graph: SceneGraph, path: str | Path) -> Path:
    """Write ``graph`` to ``path`` (a .parquet file; parent folders are created). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    objects = [graph.objects[i] for i in sorted(graph.objects)]
    columns = {
        "object_id": [o.object_id for o in objects],
        "category": [o.category for o in objects],
        "points": [o.points.astype(np.float32).ravel() for o in objects],
        "feature": [None if o.feature is None else o.feature.astype(np.float32) for o in objects],
        "room": [o.room for o in objects],
        "num_detections": [o.num_detections for o in objects],
        "boxes": [[[frame_id, *o.boxes[frame_id]] for frame_id in sorted(o.boxes)] for o in objects],
        "category_votes": [json.dumps(o.category_votes) for o in objects],
        "room_votes": [json.dumps(o.room_votes) for o in objects],
        "first_step": [o.first_step for o in objects],
    }
    header = {
        "format": GRAPH_FORMAT,
        "version": GRAPH_VERSION,
        "vocabulary": graph.vocabulary,
        "edges": [[a, b, sorted(frames)] for (a, b), frames in sorted(graph.edges.items())],
        "relations": [[a, b, list(relation)] for (a, b), relation in sorted(graph.relations.items())],
        "frame_ids": graph.frame_ids,
        "next_object_id": graph.next_object_id,
    }
    table = pa.table(
        columns, schema=OBJECTS_SCHEMA.with_metadata({_METADATA_KEY: json.dumps(header).encode()})
    )
    pq.write_table(table, path)
    return path


def load_graph(path: str | Path) -> SceneGraph:
    """Read a graph written by :func:`save_graph`; H is rebuilt from E."""
    path = Path(path)
    try:
        table = pq.read_table(path)
    except Exception as error:  # pyarrow raises several unrelated types for missing or corrupt files
        raise GraphFileError(path, f"unreadable graph file ({error})") from None
    metadata = table.schema.metadata or {}
    if _METADATA_KEY not in metadata:
        raise GraphFileError(path, "not a scene graph file (no graph metadata)")
    header = json.loads(metadata[_METADATA_KEY])
    if header.get("format") != GRAPH_FORMAT or header.get("version") != GRAPH_VERSION:
        raise GraphFileError(
            path, f"unsupported graph format {header.get('format')} v{header.get('version')}", field="version"
        )
    for column in OBJECTS_SCHEMA.names:
        if column not in table.schema.names:
            raise GraphFileError(path, "missing column", field=column)
    objects = {}
    for row in table.to_pylist():
        points = np.asarray(row["points"], dtype=np.float32)
        if points.size == 0 or points.size % 3:
            raise GraphFileError(
                path, f"object {row['object_id']}: points must be a non-empty multiple of 3", field="points"
            )
        boxes = {int(b[0]): (int(b[1]), int(b[2]), int(b[3]), int(b[4])) for b in row["boxes"]}
        objects[row["object_id"]] = GraphObject(
            object_id=row["object_id"],
            category=row["category"],
            points=points.reshape(-1, 3),
            feature=None if row["feature"] is None else np.asarray(row["feature"], dtype=np.float32),
            room=row["room"],
            num_detections=row["num_detections"],
            frame_ids=sorted(boxes),
            boxes=boxes,
            category_votes=json.loads(row["category_votes"]),
            room_votes=json.loads(row["room_votes"]),
            first_step=row["first_step"],
        )
    edges = {(a, b): set(frames) for a, b, frames in header["edges"]}
    frame_pairs: dict[int, set[tuple[int, int]]] = {}
    for pair, frames in edges.items():
        for frame_id in frames:
            frame_pairs.setdefault(frame_id, set()).add(pair)
    relations = {(a, b): (int(r[0]), str(r[1]), int(r[2])) for a, b, r in header["relations"]}
    return SceneGraph(
        objects=objects,
        edges=edges,
        frame_pairs=frame_pairs,
        vocabulary=list(header["vocabulary"]),
        relations=relations,
        frame_ids=list(header["frame_ids"]),
        next_object_id=int(header["next_object_id"]),
    )
