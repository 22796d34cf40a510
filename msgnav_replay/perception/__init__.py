"""Stage 2: perception (paper 3.2, Object Update): plugins turn frames into detections; masks are lifted to
3D."""

from ._lifting import (
    backproject,
    index_centres,
    largest_cluster,
    largest_clusters,
    lift_mask,
    mask_box,
    voxel_centres,
    voxel_downsample,
    voxel_downsample_clouds,
    voxel_indices,
    voxel_keys,
)
from ._registry import (
    ENTRY_POINT_GROUP,
    Perception,
    PerceptionError,
    available_perception,
    load_perception,
    observe,
    perception_source,
)
from ._rooms import RoomRecogniser, frame_room, recognise_room, room_affinity, with_rooms
from ._types import Detection
from ._vocabulary import extend_vocabulary, initial_vocabulary

__all__ = [
    "ENTRY_POINT_GROUP",
    "Detection",
    "Perception",
    "PerceptionError",
    "RoomRecogniser",
    "available_perception",
    "backproject",
    "extend_vocabulary",
    "frame_room",
    "initial_vocabulary",
    "largest_cluster",
    "largest_clusters",
    "lift_mask",
    "load_perception",
    "mask_box",
    "observe",
    "perception_source",
    "recognise_room",
    "room_affinity",
    "index_centres",
    "voxel_centres",
    "voxel_indices",
    "voxel_downsample",
    "voxel_downsample_clouds",
    "voxel_keys",
    "with_rooms",
]
