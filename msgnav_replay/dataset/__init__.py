"""Stage 1: the dataset format v1 (DESIGN.md section 3): reading, validation, synthesis."""

from ._lfs import LFSPointerError, files_under, lfs_pointer_size, reject_lfs_pointer, reject_lfs_pointers
from ._reader import Dataset, Scene, parse_episode, read_dataset_info, read_image, resolve_inside
from ._schema import GOAL_TYPES
from ._types import (
    DatasetError,
    DatasetInfo,
    Episode,
    Frame,
    FrameRecord,
    Goal,
    GoalType,
    NavMap,
    ObjectRecord,
    Station,
    Subtask,
)
from ._validate import ValidationReport, check_replay_images, count_replay_images, validate_dataset

__all__ = [
    "GOAL_TYPES",
    "Dataset",
    "DatasetError",
    "DatasetInfo",
    "Episode",
    "Frame",
    "FrameRecord",
    "Goal",
    "GoalType",
    "LFSPointerError",
    "NavMap",
    "ObjectRecord",
    "Scene",
    "Station",
    "Subtask",
    "files_under",
    "lfs_pointer_size",
    "parse_episode",
    "read_dataset_info",
    "read_image",
    "reject_lfs_pointer",
    "reject_lfs_pointers",
    "resolve_inside",
    "ValidationReport",
    "check_replay_images",
    "count_replay_images",
    "validate_dataset",
]
