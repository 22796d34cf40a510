"""Stage 3: the multi-modal 3D scene graph M3DSG (paper 3.2): objects, image edges E and H, variants, I/O."""

from ._association import majority, point_overlap, point_overlap_reference, semantic_similarity
from ._builder import GraphBuilder
from ._io import GraphFileError, load_graph, save_graph
from ._lifting import LiftedDetection, LiftedFrame, automatic_stride, crop_intrinsics, frame_problem
from ._m3dsg import Pair, SceneGraph, ordered_pair
from ._objects import GraphObject
from ._picture import render_top_down, save_top_down
from ._stats import (
    AssociationQuality,
    GroundTruthMatcher,
    association_quality,
    count_instance_views,
    graph_statistics,
    match_to_ground_truth,
)
from ._text_relations import RELATIONS, text_relation

__all__ = [
    "RELATIONS",
    "AssociationQuality",
    "GraphBuilder",
    "GraphFileError",
    "GraphObject",
    "GroundTruthMatcher",
    "LiftedDetection",
    "LiftedFrame",
    "Pair",
    "SceneGraph",
    "association_quality",
    "automatic_stride",
    "crop_intrinsics",
    "count_instance_views",
    "frame_problem",
    "graph_statistics",
    "load_graph",
    "majority",
    "match_to_ground_truth",
    "ordered_pair",
    "point_overlap",
    "point_overlap_reference",
    "render_top_down",
    "save_graph",
    "save_top_down",
    "semantic_similarity",
    "text_relation",
]
