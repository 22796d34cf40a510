"""GOAT-Bench episode files as typed records (shared/formats/goat_hm3d.md, sections 1-3).

A split folder holds ``<split>.json.gz`` (usually without episodes) and one ``content/<hash>.json.gz`` per
scene with ``{"episodes": [...], "goals": {...}}``, as habitat-lab's ``PointNavDatasetV1`` and goat-bench's
``GoatDatasetV1`` read them. An episode has a start pose (position and [x, y, z, w] quaternion in
Habitat's y-up world) and its subtasks in order: ``[category, "object", _]``,
``[category, "description", object_id]`` or ``[category, "image", object_id, k]``. Goals are listed per
category under ``f"{basename(scene_id)}_{category}"`` (categories may contain spaces; the key is split after
``.glb_``); each names its instance (``object_id`` = ``"<raw category>_<semantic.txt id>"``) and carries
the view points success is measured to, the description text and the image-goal cameras.

Real files' quirks are accepted: ``hm3d/val//...`` in scene ids, a null ``lang_desc``, missing optional
fields (``children_object_categories``, ``image_goals``, ``position``, ``iou``, coverages). Anything else
wrong is one ``DatasetError`` naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import gzip
import json
import math
import posixpath
import zlib
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..._lfs import reject_lfs_pointer
from ..._types import DatasetError
from ...build._render import Camera, intrinsics_from_hfov
from ._files import normalise_scene_id, scene_hash
from ._habitat import habitat_camera_pose, heading_yaw_deg, is_unit_quaternion

GoatTaskType = Literal["object", "description", "image"]
TASK_TYPES: tuple[GoatTaskType, ...] = ("object", "description", "image")
GOAL_KEY_SEPARATOR = ".glb_"
MAX_DESCRIPTION_WORDS = 55
"""goat-bench drops, on load, the episodes whose description has more words than this."""


@dataclasses.dataclass(frozen=True)
class ViewPoint:
    """A navigable agent pose from which the goal's object is seen (success is measured to these)."""

    position: np.ndarray
    """float64 [3] agent base on the floor, world frame (m)."""
    rotation: np.ndarray
    """float64 [4] yaw-only [x, y, z, w] facing the object."""
    iou: float | None


@dataclasses.dataclass(frozen=True)
class ImageGoal:
    """The camera of an image goal: a world pose of its own, with its own field of view and size."""

    position: np.ndarray
    """float64 [3] camera centre, world frame (m)."""
    rotation: np.ndarray
    """float64 [4] camera rotation [x, y, z, w] (Habitat camera axes: looks along -z, y up)."""
    hfov_deg: float
    height: int
    width: int
    """``image_dimensions`` is [height, width]."""
    frame_coverage: float | None
    object_coverage: float | None

    def camera(self) -> Camera:
        """The pinhole camera (camera-to-world pose with OpenCV axes; fx = fy = (W / 2) / tan(hfov / 2))."""
        fx, fy, cx, cy = intrinsics_from_hfov(self.width, self.height, self.hfov_deg)
        return Camera(
            habitat_camera_pose(self.position, self.rotation), fx, fy, cx, cy, self.width, self.height
        )


@dataclasses.dataclass(frozen=True)
class GoatGoal:
    """One instance of a goal category."""

    object_category: str
    """GOAT's (mapped) category, the goals key's category."""
    object_id: str
    """``"<raw semantic.txt category>_<semantic.txt id>"``."""
    semantic_id: int
    """The numeric suffix of ``object_id``: the instance's line in semantic.txt and its id in the instance
    images."""
    position: np.ndarray | None
    """float64 [3] centre of the instance's box, world frame (m)."""
    children_categories: tuple[str, ...]
    view_points: tuple[ViewPoint, ...]
    lang_desc: str | None
    image_goals: tuple[ImageGoal, ...]


@dataclasses.dataclass(frozen=True)
class GoatTask:
    """One subtask: what is asked, and for description and image goals which instance."""

    category: str
    goal_type: GoatTaskType
    object_id: str | None
    """The instance of a description or image goal (None for object goals: any instance counts)."""
    image_index: int | None
    """Index into that goal's ``image_goals`` (image goals only)."""


@dataclasses.dataclass(frozen=True)
class GoatEpisode:
    index: int
    """Position in its file; goat-bench's loader overwrites ``episode_id`` with it."""
    episode_id: str
    """As written in the file."""
    scene_id: str
    """Normalised (``hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb``)."""
    start_position: np.ndarray
    """float64 [3] agent base on the floor, world frame (m)."""
    start_rotation: np.ndarray
    """float64 [4] [x, y, z, w]."""
    tasks: tuple[GoatTask, ...]

    @property
    def scene_hash(self) -> str:
        return scene_hash(self.scene_id)

    @property
    def start_yaw_deg(self) -> float:
        """Heading of the start pose in the format's yaw convention (0 = +z, 90 = +x)."""
        return heading_yaw_deg(self.start_rotation)


@dataclasses.dataclass(frozen=True)
class GoatContent:
    """One episode file: its episodes and goals."""

    path: str
    episodes: tuple[GoatEpisode, ...]
    goals: dict[str, tuple[GoatGoal, ...]]
    """By key ``f"{basename(scene_id)}_{category}"``."""

    def category_goals(self, episode: GoatEpisode, category: str) -> tuple[GoatGoal, ...]:
        """The goals of ``category`` in the episode's scene (empty when the file lists none)."""
        return self.goals.get(goal_key(episode.scene_id, category), ())


def goal_key(scene_id: str, category: str) -> str:
    """``f"{basename(scene_id)}_{category}"``, e.g. ``TEEsavR23oF.basis.glb_kitchen cabinet``."""
    return f"{posixpath.basename(normalise_scene_id(scene_id))}_{category}"


def semantic_id_of(object_id: str) -> int | None:
    """The numeric suffix of an HM3D object id (``"fridge_14"`` -> 14), None if it has none."""
    _, separator, suffix = object_id.rpartition("_")
    return int(suffix) if separator and suffix.isdigit() else None


def description_words(text: str) -> int:
    """Number of whitespace-separated words."""
    return len(text.split())


class _Fields:
    """Typed access to one JSON file's values; every failure names the file and the field."""

    def __init__(self, path: str):
        self.path = path

    def fail(self, field: str, message: str) -> DatasetError:
        return DatasetError(self.path, message, field=field)

    def vector(self, value: Any, size: int, field: str) -> np.ndarray:
        if not isinstance(value, list) or len(value) != size or not all(_is_number(v) for v in value):
            raise self.fail(field, f"expected {size} numbers, got {_short(value)}")
        vector = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(vector)):
            raise self.fail(field, f"not finite: {_short(value)}")
        return vector

    def quaternion(self, value: Any, field: str) -> np.ndarray:
        quaternion = self.vector(value, 4, field)
        if not is_unit_quaternion(quaternion):
            raise self.fail(field, f"not a unit quaternion [x, y, z, w]: {_short(value)}")
        return quaternion / np.linalg.norm(quaternion)

    def text(self, value: Any, field: str, optional: bool = False) -> str | None:
        if value is None and optional:
            return None
        if not isinstance(value, str):
            raise self.fail(field, f"expected a string, got {_short(value)}")
        return value

    def number(self, value: Any, field: str, optional: bool = False) -> float | None:
        if value is None and optional:
            return None
        if not _is_number(value) or not math.isfinite(value):
            raise self.fail(field, f"expected a number, got {_short(value)}")
        return float(value)

    def items(self, value: Any, field: str, optional: bool = False) -> list:
        if value is None and optional:
            return []
        if not isinstance(value, list):
            raise self.fail(field, f"expected a list, got {_short(value)}")
        return value

    def record(self, value: Any, field: str) -> dict:
        if not isinstance(value, dict):
            raise self.fail(field, f"expected an object, got {_short(value)}")
        return value


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _view_point(fields: _Fields, value: Any, field: str) -> ViewPoint:
    record = fields.record(value, field)
    state = fields.record(record.get("agent_state"), f"{field}.agent_state")
    return ViewPoint(
        position=fields.vector(state.get("position"), 3, f"{field}.agent_state.position"),
        rotation=fields.quaternion(state.get("rotation"), f"{field}.agent_state.rotation"),
        iou=fields.number(record.get("iou"), f"{field}.iou", optional=True),
    )


def _image_goal(fields: _Fields, value: Any, field: str) -> ImageGoal:
    record = fields.record(value, field)
    dimensions = fields.vector(record.get("image_dimensions"), 2, f"{field}.image_dimensions")
    if np.any(dimensions < 1) or np.any(dimensions != np.round(dimensions)):
        raise fields.fail(
            f"{field}.image_dimensions", f"expected [height, width] in pixels, got {dimensions}"
        )
    hfov = fields.number(record.get("hfov"), f"{field}.hfov")
    if not 0.0 < hfov < 180.0:
        raise fields.fail(f"{field}.hfov", f"horizontal field of view {hfov} is not in (0, 180) degrees")
    return ImageGoal(
        position=fields.vector(record.get("position"), 3, f"{field}.position"),
        rotation=fields.quaternion(record.get("rotation"), f"{field}.rotation"),
        hfov_deg=hfov,
        height=int(dimensions[0]),
        width=int(dimensions[1]),
        frame_coverage=fields.number(record.get("frame_coverage"), f"{field}.frame_coverage", optional=True),
        object_coverage=fields.number(
            record.get("object_coverage"), f"{field}.object_coverage", optional=True
        ),
    )


def _goal(fields: _Fields, value: Any, field: str) -> GoatGoal:
    record = fields.record(value, field)
    object_id = fields.text(record.get("object_id"), f"{field}.object_id")
    semantic_id = semantic_id_of(object_id)
    if semantic_id is None:
        raise fields.fail(f"{field}.object_id", f"{object_id!r} does not end in _<semantic id>")
    position = record.get("position")
    children = fields.items(
        record.get("children_object_categories"), f"{field}.children_object_categories", True
    )
    return GoatGoal(
        object_category=fields.text(record.get("object_category"), f"{field}.object_category"),
        object_id=object_id,
        semantic_id=semantic_id,
        position=None if position is None else fields.vector(position, 3, f"{field}.position"),
        children_categories=tuple(
            fields.text(c, f"{field}.children_object_categories[{k}]") for k, c in enumerate(children)
        ),
        view_points=tuple(
            _view_point(fields, v, f"{field}.view_points[{k}]")
            for k, v in enumerate(fields.items(record.get("view_points"), f"{field}.view_points", True))
        ),
        lang_desc=fields.text(record.get("lang_desc"), f"{field}.lang_desc", optional=True),
        image_goals=tuple(
            _image_goal(fields, v, f"{field}.image_goals[{k}]")
            for k, v in enumerate(fields.items(record.get("image_goals"), f"{field}.image_goals", True))
        ),
    )


def _task(fields: _Fields, value: Any, field: str) -> GoatTask:
    task = fields.items(value, field)
    if len(task) < 2:
        raise fields.fail(field, f"expected [category, type, object_id(, image index)], got {_short(value)}")
    category = fields.text(task[0], f"{field}[0]")
    goal_type = task[1]
    if goal_type not in TASK_TYPES:
        raise fields.fail(
            f"{field}[1]", f"task type {_short(goal_type)} is not one of {', '.join(TASK_TYPES)}"
        )
    if goal_type == "object":
        return GoatTask(category=category, goal_type="object", object_id=None, image_index=None)
    object_id = fields.text(task[2] if len(task) > 2 else None, f"{field}[2]")
    image_index = None
    if goal_type == "image":
        if len(task) < 4 or not isinstance(task[3], int) or isinstance(task[3], bool) or task[3] < 0:
            raise fields.fail(f"{field}[3]", f"an image task needs its image index, got {_short(value)}")
        image_index = task[3]
    return GoatTask(category=category, goal_type=goal_type, object_id=object_id, image_index=image_index)


def _episode(fields: _Fields, value: Any, index: int) -> GoatEpisode:
    field = f"episodes[{index}]"
    record = fields.record(value, field)
    episode_id = record.get("episode_id", index)
    return GoatEpisode(
        index=index,
        episode_id=str(episode_id),
        scene_id=normalise_scene_id(fields.text(record.get("scene_id"), f"{field}.scene_id")),
        start_position=fields.vector(record.get("start_position"), 3, f"{field}.start_position"),
        start_rotation=fields.quaternion(record.get("start_rotation"), f"{field}.start_rotation"),
        tasks=tuple(
            _task(fields, t, f"{field}.tasks[{k}]")
            for k, t in enumerate(fields.items(record.get("tasks"), f"{field}.tasks"))
        ),
    )


def _check_references(fields: _Fields, content: GoatContent) -> None:
    """Every subtask's category has goals in its scene; a description or image subtask's object_id is one
    of them, and an image subtask's index is within that goal's image goals."""
    for episode in content.episodes:
        for k, task in enumerate(episode.tasks):
            field = f"episodes[{episode.index}].tasks[{k}]"
            goals = content.category_goals(episode, task.category)
            if not goals:
                raise fields.fail(
                    f"{field}[0]", f"no goals under {goal_key(episode.scene_id, task.category)!r}"
                )
            if task.object_id is None:
                continue
            goal = next((g for g in goals if g.object_id == task.object_id), None)
            if goal is None:
                raise fields.fail(
                    f"{field}[2]", f"{task.object_id!r} is not among the {task.category!r} goals"
                )
            if task.image_index is not None and task.image_index >= len(goal.image_goals):
                raise fields.fail(
                    f"{field}[3]",
                    f"image index {task.image_index}, but {task.object_id!r} has "
                    f"{len(goal.image_goals)} image goals",
                )


def _read_json_gz(path: Path) -> Any:
    reject_lfs_pointer(path)
    try:
        with gzip.open(path, "rt", encoding="utf-8") as handle:
            return json.load(handle)
    except (OSError, EOFError, zlib.error, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(path, f"not a gzip-compressed JSON file ({exc})") from None


def parse_goat_content(data: Any, path: str) -> GoatContent:
    """Records of one decoded episode file (``{"episodes": [...], "goals": {...}}``)."""
    fields = _Fields(path)
    record = fields.record(data, "(top level)")
    goals = {}
    for key, values in fields.record(record.get("goals", {}), "goals").items():
        if GOAL_KEY_SEPARATOR not in key:
            raise fields.fail(f"goals[{key!r}]", "key is not <scene>.glb_<category>")
        goals[key] = tuple(
            _goal(fields, v, f"goals[{key!r}][{k}]")
            for k, v in enumerate(fields.items(values, f"goals[{key!r}]"))
        )
    episodes = tuple(
        _episode(fields, e, i) for i, e in enumerate(fields.items(record.get("episodes"), "episodes"))
    )
    content = GoatContent(path=path, episodes=episodes, goals=goals)
    _check_references(fields, content)
    return content


def read_goat_content(path: str | Path) -> GoatContent:
    """Read one ``<hash>.json.gz`` (or a split file holding episodes)."""
    return parse_goat_content(_read_json_gz(Path(path)), str(path))


def split_folder(goat_dir: str | Path, split: str) -> Path:
    """``goat_dir/<split>``, or ``goat_dir`` itself when it is the split's folder (holds ``content/``)."""
    goat_dir = Path(goat_dir)
    for folder in (goat_dir / split, goat_dir):
        if (folder / "content").is_dir() or (folder / f"{split}.json.gz").is_file():
            return folder
    raise DatasetError(
        goat_dir,
        f"no GOAT-Bench split {split!r}: neither {goat_dir / split}/content nor {goat_dir}/content exists",
    )


def read_goat_split(folder: str | Path, scene_hashes: set[str] | None = None) -> list[GoatContent]:
    """Every episode file of a split folder, as habitat-lab loads it: the split file ``<split>.json.gz``
    when it holds episodes, then each ``content/*.json.gz`` in name order. ``scene_hashes`` keeps only
    content files named by those hashes (``<hash>.json.gz``; the name before the first dot)."""
    folder = Path(folder)
    contents = []
    split_file = folder / f"{folder.name}.json.gz"
    if split_file.is_file():
        split_data = _read_json_gz(split_file)
        if isinstance(split_data, dict) and split_data.get("episodes"):
            content = parse_goat_content(split_data, str(split_file))
            if scene_hashes is not None:
                kept = tuple(e for e in content.episodes if e.scene_hash in scene_hashes)
                content = dataclasses.replace(content, episodes=kept)
            contents.append(content)
    for path in sorted((folder / "content").glob("*.json.gz")):
        if scene_hashes is None or path.name.split(".")[0] in scene_hashes:
            contents.append(read_goat_content(path))
    if not contents:
        which = "" if scene_hashes is None else f" for scenes {', '.join(sorted(scene_hashes))}"
        raise DatasetError(
            folder, f"no episodes{which}: neither {split_file.name} nor content/*.json.gz holds any"
        )
    return contents
