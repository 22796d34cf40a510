"""A top-down picture (PNG) of a scene graph: object footprints, image edges and the camera path.

The view looks down the world's y axis: x to the right, z downwards, as the
nav map's rows and columns (DESIGN.md section 3). Edge thickness grows with
the number of images on the edge.
"""

from __future__ import annotations

import zlib
from pathlib import Path

import cv2
import numpy as np

from ..dataset import NavMap
from ._m3dsg import SceneGraph


def category_color(category: str) -> tuple[int, int, int]:
    """A stable BGR colour per category (from its CRC32)."""
    code = zlib.crc32(category.encode())
    return 64 + (code & 0x7F), 64 + ((code >> 8) & 0x7F), 64 + ((code >> 16) & 0x7F)


def render_top_down(
    graph: SceneGraph,
    camera_positions: np.ndarray | None = None,
    *,
    navmap: NavMap | None = None,
    size_px: int = 1024,
    margin_m: float = 0.5,
) -> np.ndarray:
    """uint8 [H, W, 3] BGR picture of objects (footprints + ids), edges and the camera path (x-z plane)."""
    xz = [np.stack([o.bbox_min[[0, 2]], o.bbox_max[[0, 2]]]) for o in graph.objects.values()]
    if camera_positions is not None and len(camera_positions):
        xz.append(np.asarray(camera_positions)[:, [0, 2]])
    if navmap is not None:
        extent = np.array(navmap.navigable.shape[::-1]) * navmap.resolution
        xz.append(np.stack([navmap.origin, navmap.origin + extent]))
    corners = np.concatenate(xz) if xz else np.zeros((1, 2))
    low, high = corners.min(axis=0) - margin_m, corners.max(axis=0) + margin_m
    scale = size_px / float(max(high - low))
    width, height = (np.ceil((high - low) * scale).astype(int) + 1).tolist()
    canvas = np.full((height, width, 3), 255, dtype=np.uint8)

    def to_px(points: np.ndarray) -> np.ndarray:
        return np.round((np.asarray(points)[..., :2] - low) * scale).astype(np.int32)

    if navmap is not None:
        rows, cols = np.nonzero(navmap.navigable)
        cells = navmap.cell_to_world(np.stack([rows, cols], axis=1))
        for x, y in to_px(cells).tolist():
            cv2.circle(canvas, (x, y), max(1, int(navmap.resolution * scale / 2)), (235, 235, 235), -1)
    centers = {i: to_px(o.center[[0, 2]]) for i, o in graph.objects.items()}
    for (a, b), frames in sorted(graph.edges.items()):
        thickness = 1 + int(np.log2(len(frames))) // 2
        cv2.line(canvas, tuple(centers[a].tolist()), tuple(centers[b].tolist()), (205, 205, 205), thickness)
    for object_id in sorted(graph.objects):
        obj = graph.objects[object_id]
        color = category_color(obj.category)
        corner_low, corner_high = to_px(obj.bbox_min[[0, 2]]), to_px(obj.bbox_max[[0, 2]])
        cv2.rectangle(canvas, tuple(corner_low.tolist()), tuple(corner_high.tolist()), color, 2)
        cv2.putText(
            canvas,
            str(object_id),
            tuple(centers[object_id].tolist()),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            color,
            1,
            cv2.LINE_AA,
        )
    if camera_positions is not None and len(camera_positions) > 1:
        path = to_px(np.asarray(camera_positions)[:, [0, 2]]).reshape(-1, 1, 2)
        cv2.polylines(canvas, [path], False, (40, 40, 220), 2)
    return canvas


def save_top_down(
    graph: SceneGraph,
    path: str | Path,
    camera_positions: np.ndarray | None = None,
    *,
    navmap: NavMap | None = None,
    size_px: int = 1024,
) -> Path:
    """Write :func:`render_top_down` as a PNG file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), render_top_down(graph, camera_positions, navmap=navmap, size_px=size_px)):
        raise OSError(f"{path}: cannot write PNG")
    return path
