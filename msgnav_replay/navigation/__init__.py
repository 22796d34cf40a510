"""Stage 4, navigation geometry beside the graph (paper section 3.3): explored area, frontiers, geodesics on
the nav map, shortest paths over the station graph, and the Visibility-based Viewpoint Decision (VVD)."""

from ._any_angle import GoalDistance, geodesic_distance, polyline_length, shortest_path
from ._explored import ExploredMap, FrameContribution, depth_points, snap_to_voxels
from ._frontiers import FREE, OCCUPIED, UNKNOWN, Frontier, StoredView, frontier_clusters, frontier_mask
from ._geodesic import (
    DistanceField,
    NoNavigableCellError,
    ShortestPath,
    nearest_navigable,
    snap_counts,
)
from ._stations import station_distance, station_path, station_tree
from .vvd import (
    ViewpointDecision,
    candidate_viewpoints,
    choose_viewpoint,
    nearest_viewpoint,
    visibility_scores,
    visibility_scores_reference,
    with_camera_height,
)

__all__ = [
    "FREE",
    "OCCUPIED",
    "UNKNOWN",
    "DistanceField",
    "ExploredMap",
    "FrameContribution",
    "Frontier",
    "GoalDistance",
    "NoNavigableCellError",
    "ShortestPath",
    "StoredView",
    "ViewpointDecision",
    "candidate_viewpoints",
    "choose_viewpoint",
    "with_camera_height",
    "depth_points",
    "frontier_clusters",
    "frontier_mask",
    "geodesic_distance",
    "nearest_navigable",
    "nearest_viewpoint",
    "polyline_length",
    "shortest_path",
    "snap_counts",
    "snap_to_voxels",
    "station_distance",
    "station_path",
    "station_tree",
    "visibility_scores",
    "visibility_scores_reference",
]
