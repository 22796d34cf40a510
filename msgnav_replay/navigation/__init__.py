"""Stage 5: navigation geometry (paper section 3.3): explored area, frontiers, geodesics, VVD."""

from ._explored import ExploredMap, backproject, voxel_downsample
from ._frontiers import FREE, OCCUPIED, UNKNOWN, Frontier, StoredView, frontier_clusters, frontier_mask
from ._geodesic import (
    DistanceField,
    NoNavigableCellError,
    ShortestPath,
    geodesic_distance,
    nearest_navigable,
    shortest_path,
    snap_counts,
)
from .vvd import (
    ViewpointDecision,
    candidate_viewpoints,
    choose_viewpoint,
    nearest_viewpoint,
    visibility_scores,
    visibility_scores_reference,
)

__all__ = [
    "FREE",
    "OCCUPIED",
    "UNKNOWN",
    "DistanceField",
    "ExploredMap",
    "Frontier",
    "NoNavigableCellError",
    "ShortestPath",
    "StoredView",
    "ViewpointDecision",
    "backproject",
    "candidate_viewpoints",
    "choose_viewpoint",
    "frontier_clusters",
    "frontier_mask",
    "geodesic_distance",
    "nearest_navigable",
    "nearest_viewpoint",
    "shortest_path",
    "snap_counts",
    "visibility_scores",
    "visibility_scores_reference",
    "voxel_downsample",
]
