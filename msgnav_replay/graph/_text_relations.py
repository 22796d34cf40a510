"""Text relations between nearby objects, computed geometrically (the `text` ablation of paper Table 4).

ConceptGraphs labels object pairs with words (on, under, next to, near)
instead of images. Here the words come from the objects' axis-aligned boxes
in the y-up world frame, with no model call:

- footprints (x-z rectangles) overlap by at least half the smaller one and the
  boxes are vertically stacked: the upper one is "on" the lower if the gap
  between them is at most ``contact``, otherwise the lower one is "under" the
  upper one;
- otherwise the footprints are at most ``next_to`` apart: "next to";
- otherwise: "near".
"""

from __future__ import annotations

import numpy as np

from ._objects import GraphObject

RELATIONS = ("on", "under", "next to", "near")


def footprint_overlap(a: GraphObject, b: GraphObject) -> float:
    """Area of the x-z intersection of the two boxes / the smaller footprint area (0 when either is
    degenerate)."""
    axes = [0, 2]
    low = np.maximum(a.bbox_min[axes], b.bbox_min[axes])
    high = np.minimum(a.bbox_max[axes], b.bbox_max[axes])
    intersection = float(np.prod(np.clip(high - low, 0.0, None)))
    smaller = min(
        float(np.prod(a.bbox_max[axes] - a.bbox_min[axes])),
        float(np.prod(b.bbox_max[axes] - b.bbox_min[axes])),
    )
    return intersection / smaller if smaller > 0 else 0.0


def footprint_gap(a: GraphObject, b: GraphObject) -> float:
    """Euclidean distance between the x-z rectangles (0 when they touch or overlap), m."""
    axes = [0, 2]
    gap = np.maximum(
        0.0, np.maximum(a.bbox_min[axes] - b.bbox_max[axes], b.bbox_min[axes] - a.bbox_max[axes])
    )
    return float(np.linalg.norm(gap))


def text_relation(
    a: GraphObject, b: GraphObject, *, contact: float = 0.1, next_to: float = 0.5
) -> tuple[int, str, int]:
    """(subject id, relation, object id) of the pair, by the rules in the module docstring (y is up)."""
    if footprint_overlap(a, b) >= 0.5:
        upper, lower = (a, b) if a.center[1] >= b.center[1] else (b, a)
        vertical_gap = upper.bbox_min[1] - lower.bbox_max[1]
        if vertical_gap >= -contact:
            if vertical_gap <= contact:
                return upper.object_id, "on", lower.object_id
            return lower.object_id, "under", upper.object_id
    if footprint_gap(a, b) <= next_to:
        return a.object_id, "next to", b.object_id
    return a.object_id, "near", b.object_id
