"""Reading a dataset (DESIGN.md section 3).

Tables and episodes are read when a dataset or scene is opened; images are
read only when a frame is loaded, so a scene with thousands of frames costs
its metadata, not its pixels. Every failure is a :class:`DatasetError` naming
the file, row and field. The full check of a dataset is ``validate_dataset``.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Sequence
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import check_dataset_folder
from . import _schema as schema
from ._lfs import reject_lfs_pointer
from ._types import (
    DatasetError,
    DatasetInfo,
    Episode,
    Frame,
    FrameRecord,
    Goal,
    NavMap,
    ObjectRecord,
    Station,
    Subtask,
)

JSON_EXCERPT_CHARS = 30
FRAME_CACHE_BYTES = 128 << 20
"""Decoded frames a process keeps (every scene's together), least recently loaded dropped first: a replay
decodes a frame to observe it and loads it again for each prompt that shows it."""


class _DecodedFrames:
    """The process's decoded frames by (scene folder, frame id), at most :data:`FRAME_CACHE_BYTES` of them."""

    def __init__(self) -> None:
        self._frames: OrderedDict[tuple[Path, int], Frame] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()  # a worker's episodes load frames from several threads

    def get(self, key: tuple[Path, int], record: FrameRecord) -> Frame | None:
        """The frame decoded for this very record, or None."""
        with self._lock:
            frame = self._frames.get(key)
            if frame is None or frame.record is not record:
                return None
            self._frames.move_to_end(key)
            return frame

    def keep(self, key: tuple[Path, int], frame: Frame) -> None:
        """Keep a decoded frame (its arrays made read-only), dropping the least recently loaded beyond the
        budget."""
        for image in (frame.rgb, frame.depth, frame.instances):
            if image is not None:
                image.flags.writeable = False
        with self._lock:
            replaced = self._frames.pop(key, None)
            if replaced is not None:
                self._bytes -= _frame_bytes(replaced)
            self._frames[key] = frame
            self._bytes += _frame_bytes(frame)
            while self._bytes > FRAME_CACHE_BYTES and len(self._frames) > 1:
                self._bytes -= _frame_bytes(self._frames.popitem(last=False)[1])


_decoded_frames = _DecodedFrames()
"""Characters shown either side of where a line of JSON goes wrong."""


@lru_cache(maxsize=256)
def _resolved(root: Path) -> Path:
    """``root.resolve()``, once per folder: resolving is half the cost of checking a dataset's files."""
    return root.resolve()


def resolve_inside(root: Path, relative: str, *, file: str | Path, row: int | None, field: str) -> Path:
    """The path ``root / relative``, refused if it is absolute or, symlinks resolved, leaves ``root``."""
    if not isinstance(relative, str) or not relative:
        raise DatasetError(file, "path must be a non-empty string", row=row, field=field)
    if Path(relative).is_absolute():
        raise DatasetError(file, f"absolute path '{relative}' is not allowed", row=row, field=field)
    candidate = (root / relative).resolve()
    if not candidate.is_relative_to(_resolved(root)):
        raise DatasetError(file, f"path '{relative}' escapes {root}", row=row, field=field)
    return candidate


def read_dataset_info(root: Path) -> DatasetInfo:
    """Parse and check ``dataset.json``."""
    path = root / schema.DATASET_JSON
    if not path.is_file():
        raise DatasetError(path, "missing (not a msgnav-replay dataset folder?)")
    reject_lfs_pointer(path)
    try:
        raw = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise DatasetError(path, f"not valid JSON ({error})") from None
    if not isinstance(raw, dict):
        raise DatasetError(path, "must hold a JSON object")
    _check_fields(raw, schema.DATASET_FIELDS, file=path, row=None)
    if raw["format"] != schema.FORMAT_NAME:
        raise DatasetError(path, f"expected '{schema.FORMAT_NAME}', got '{raw['format']}'", field="format")
    if raw["version"] != schema.FORMAT_VERSION:
        raise DatasetError(
            path,
            f"unsupported version {raw['version']} (this tool reads {schema.FORMAT_VERSION})",
            field="version",
        )
    if not all(isinstance(s, str) and s for s in raw["scenes"]):
        raise DatasetError(path, "must be a list of scene ids", field="scenes")
    if raw["success_distance"] <= 0:
        raise DatasetError(path, "must be positive", field="success_distance")
    return DatasetInfo(
        name=raw["name"],
        success_distance=float(raw["success_distance"]),
        scenes=tuple(raw["scenes"]),
        camera_height=float(raw.get("camera_height", schema.DEFAULT_CAMERA_HEIGHT)),
        license=raw.get("license"),
        source=raw.get("source"),
    )


def _check_fields(raw: dict, fields: dict, *, file: str | Path, row: int | None, prefix: str = "") -> None:
    for name, (types, required) in fields.items():
        if name not in raw:
            if required:
                raise DatasetError(file, "missing", row=row, field=prefix + name)
            continue
        value = raw[name]
        if isinstance(value, bool) or not isinstance(value, types):
            expected = " or ".join(t.__name__ for t in types)
            raise DatasetError(
                file, f"expected {expected}, got {type(value).__name__}", row=row, field=prefix + name
            )


def _vector3(value: object, *, file: str | Path, row: int, field: str) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64) if isinstance(value, list) else None
    if array is None or array.shape != (3,) or not np.all(np.isfinite(array)):
        raise DatasetError(file, f"expected 3 finite numbers, got {value!r}", row=row, field=field)
    return array


def parse_goal(raw: object, *, file: str | Path, row: int, field: str) -> Goal:
    """A goal dict -> :class:`Goal`; its payload field must be present for its type."""
    if not isinstance(raw, dict):
        raise DatasetError(file, "expected an object", row=row, field=field)
    goal_type = raw.get("type")
    if goal_type not in schema.GOAL_TYPES:
        raise DatasetError(
            file,
            f"unknown goal type {goal_type!r} (expected one of {', '.join(schema.GOAL_TYPES)})",
            row=row,
            field=f"{field}.type",
        )
    for name in {"category", schema.GOAL_PAYLOAD_FIELD[goal_type]}:
        if not isinstance(raw.get(name), str) or not raw[name]:
            raise DatasetError(file, "missing or not a non-empty string", row=row, field=f"{field}.{name}")
    return Goal(type=goal_type, category=raw["category"], text=raw.get("text"), image=raw.get("image"))


def parse_episode(raw: object, *, file: str | Path, row: int) -> Episode:
    """One line of ``episodes.jsonl`` (already JSON-decoded) -> :class:`Episode`.

    Checks structure and types; cross-references (stations, targets, files)
    are checked by the validator, which knows the scenes."""
    if not isinstance(raw, dict):
        raise DatasetError(file, "expected a JSON object", row=row)
    _check_fields(raw, schema.EPISODE_FIELDS, file=file, row=row)
    if not raw["subtasks"]:
        raise DatasetError(file, "an episode needs at least one subtask", row=row, field="subtasks")
    subtasks = []
    for index, sub in enumerate(raw["subtasks"]):
        prefix = f"subtasks[{index}]."
        if not isinstance(sub, dict):
            raise DatasetError(file, "expected an object", row=row, field=prefix.rstrip("."))
        _check_fields(sub, schema.SUBTASK_FIELDS, file=file, row=row, prefix=prefix)
        goal = parse_goal(sub["goal"], file=file, row=row, field=prefix + "goal")
        if not sub["target_ids"] or not all(
            isinstance(t, int) and not isinstance(t, bool) for t in sub["target_ids"]
        ):
            raise DatasetError(
                file, "expected a non-empty list of integers", row=row, field=prefix + "target_ids"
            )
        if not sub["viewpoints"]:
            raise DatasetError(file, "expected at least one viewpoint", row=row, field=prefix + "viewpoints")
        viewpoints = np.stack(
            [
                _vector3(v, file=file, row=row, field=f"{prefix}viewpoints[{i}]")
                for i, v in enumerate(sub["viewpoints"])
            ]
        )
        route = sub.get("route")
        if route is not None:
            if not route or not all(isinstance(s, int) and not isinstance(s, bool) for s in route):
                raise DatasetError(
                    file, "expected a non-empty list of station ids", row=row, field=prefix + "route"
                )
            route = tuple(route)
        subtasks.append(
            Subtask(goal=goal, target_ids=tuple(sub["target_ids"]), viewpoints=viewpoints, route=route)
        )
    return Episode(
        episode_id=raw["episode_id"],
        scene=raw["scene"],
        start_station=raw["start_station"],
        subtasks=tuple(subtasks),
    )


def parse_episode_line(line: str, *, file: str | Path, row: int) -> Episode:
    """One raw line of ``episodes.jsonl`` (``row``: its 1-based line number) -> :class:`Episode`."""
    if not line.strip():
        raise DatasetError(file, "empty line", row=row)
    try:
        raw = json.loads(line)
    except json.JSONDecodeError as error:
        raise DatasetError(file, json_error_message(line, error), row=row) from None
    return parse_episode(raw, file=file, row=row)


def json_error_message(line: str, error: json.JSONDecodeError, context: int = JSON_EXCERPT_CHARS) -> str:
    """What is wrong with a line of JSON and where: the decoder's complaint, the 1-based column of
    ``error.pos``, whether the line ends before its JSON does (cut short: the complaint is at the end of
    the line, or about a string never closed), and the ``context`` characters either side."""
    column, complaint = error.pos + 1, error.msg.removesuffix(" at")  # "Unterminated string starting at"
    if error.pos >= len(line.rstrip()):
        where = f"at column {column}, the end of the line: cut short?"
    elif complaint.startswith("Unterminated string"):
        where = f"at column {column} of {len(line)}, and never closed: cut short?"
    else:
        where = f"at column {column} of {len(line)}"
    start, end = max(0, error.pos - context), min(len(line), error.pos + context)
    excerpt = ("..." if start else "") + line[start:end] + ("..." if end < len(line) else "")
    return f"not valid JSON: {complaint} {where} (near {excerpt!r})"


def read_episodes(root: Path) -> list[Episode]:
    path = root / schema.EPISODES_JSONL
    if not path.is_file():
        raise DatasetError(path, "missing")
    reject_lfs_pointer(path)
    return [
        parse_episode_line(line, file=path, row=row)
        for row, line in enumerate(path.read_text().splitlines(), 1)
    ]


def read_table(path: Path, expected: pa.Schema) -> pa.Table:
    """A parquet table, with every column of ``expected`` present and of its type."""
    if not path.is_file():
        raise DatasetError(path, "missing")
    reject_lfs_pointer(path)
    try:
        table = pq.read_table(path)
    except Exception as error:  # pyarrow raises several unrelated types for a corrupt file
        raise DatasetError(path, f"unreadable parquet ({error})") from None
    for column in expected:
        if column.name not in table.schema.names:
            raise DatasetError(path, "missing column", field=column.name)
        actual = table.schema.field(column.name).type
        if not _compatible(actual, column.type, nullable=column.nullable):
            raise DatasetError(path, f"expected type {column.type}, got {actual}", field=column.name)
        if not column.nullable and table.column(column.name).null_count:
            first_null = table.column(column.name).is_null().to_pylist().index(True)
            raise DatasetError(path, "null value in a required column", row=first_null, field=column.name)
    return table


def _compatible(actual: pa.DataType, expected: pa.DataType, *, nullable: bool) -> bool:
    """Equal types; a fixed-size list also accepts a variable list of its values (length checked per row);
    a nullable column also accepts the type ``null`` (all values null, as pandas and pyarrow write a column
    of None)."""
    if actual == expected:
        return True
    if nullable and pa.types.is_null(actual):
        return True
    if pa.types.is_fixed_size_list(expected) and (pa.types.is_list(actual) or pa.types.is_large_list(actual)):
        return actual.value_type == expected.value_type
    return False


def parse_station(item: dict, *, file: str | Path, row: int) -> Station:
    """A ``stations.parquet`` row (as from ``Table.to_pylist``) -> :class:`Station`."""
    position = _vector3(item["position"], file=file, row=row, field="position")
    return Station(item["station_id"], position, tuple(item["neighbors"] or ()))


def pose_errors(pose: np.ndarray, *, file: str | Path, row: int, field: str = "pose") -> list[DatasetError]:
    """Problems of a 4x4 camera-to-world pose: non-finite, R^T R != I or det R != +1
    (within ``schema.POSE_TOLERANCE``), last row not [0, 0, 0, 1]."""
    if not np.all(np.isfinite(pose)):
        return [DatasetError(file, "pose has non-finite values", row=row, field=field)]
    errors = []
    rotation = pose[:3, :3]
    orthogonality = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if orthogonality > schema.POSE_TOLERANCE:
        errors.append(
            DatasetError(
                file,
                f"rotation is not orthonormal (max |R^T R - I| = {orthogonality:.2g})",
                row=row,
                field=field,
            )
        )
    elif abs(np.linalg.det(rotation) - 1.0) > schema.POSE_TOLERANCE:
        errors.append(DatasetError(file, "rotation is a reflection (det R = -1)", row=row, field=field))
    if np.abs(pose[3] - (0.0, 0.0, 0.0, 1.0)).max() > schema.POSE_TOLERANCE:
        errors.append(
            DatasetError(file, f"last row must be [0, 0, 0, 1], got {pose[3].tolist()}", row=row, field=field)
        )
    return errors


def frame_errors(item: dict, *, file: str | Path, row: int) -> list[DatasetError]:
    """Every problem of one ``frames.parquet`` row: pose (16 finite numbers, rigid), image size
    (width, height > 0), intrinsics (fx, fy > 0, principal point 0 <= cx <= width, 0 <= cy <= height)
    and depth_scale (finite, >= 0)."""
    errors = []
    pose = np.asarray(item["pose"], dtype=np.float64)
    if pose.shape != (16,):
        errors.append(DatasetError(file, f"expected 16 numbers, got {pose.size}", row=row, field="pose"))
    else:
        errors += pose_errors(pose.reshape(4, 4), file=file, row=row)
    for name in ("width", "height"):
        if item[name] <= 0:
            errors.append(DatasetError(file, f"must be positive, got {item[name]}", row=row, field=name))
    for name in ("fx", "fy"):
        if not (np.isfinite(item[name]) and item[name] > 0):
            errors.append(
                DatasetError(
                    file, f"focal length must be positive and finite, got {item[name]}", row=row, field=name
                )
            )
    for name, size_name in (("cx", "width"), ("cy", "height")):
        if not (np.isfinite(item[name]) and 0 <= item[name] <= item[size_name]):
            errors.append(
                DatasetError(
                    file,
                    f"principal point {item[name]} outside the image (0..{size_name} = {item[size_name]})",
                    row=row,
                    field=name,
                )
            )
    if not (np.isfinite(item["depth_scale"]) and item["depth_scale"] >= 0):
        errors.append(
            DatasetError(
                file, f"must be finite and >= 0, got {item['depth_scale']}", row=row, field="depth_scale"
            )
        )
    return errors


def parse_frame(item: dict, *, file: str | Path, row: int) -> FrameRecord:
    """A ``frames.parquet`` row -> :class:`FrameRecord`; raises the first of :func:`frame_errors`."""
    errors = frame_errors(item, file=file, row=row)
    if errors:
        raise errors[0]
    return FrameRecord(
        frame_id=item["frame_id"],
        station_id=item["station_id"],
        rgb=item["rgb"],
        depth=item["depth"],
        instances=item["instances"],
        pose=np.asarray(item["pose"], dtype=np.float64).reshape(4, 4),
        fx=item["fx"],
        fy=item["fy"],
        cx=item["cx"],
        cy=item["cy"],
        width=item["width"],
        height=item["height"],
        depth_scale=item["depth_scale"],
    )


def parse_object(item: dict, *, file: str | Path, row: int) -> ObjectRecord:
    """An ``objects.parquet`` row -> :class:`ObjectRecord`."""
    return ObjectRecord(
        instance_id=item["instance_id"],
        category=item["category"],
        room=item["room"],
        center=_vector3(item["center"], file=file, row=row, field="center"),
        bbox_min=_vector3(item["bbox_min"], file=file, row=row, field="bbox_min"),
        bbox_max=_vector3(item["bbox_max"], file=file, row=row, field="bbox_max"),
        description=item["description"],
    )


def read_navmap(path: Path) -> NavMap:
    if not path.is_file():
        raise DatasetError(path, "missing")
    reject_lfs_pointer(path)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except Exception as error:
        raise DatasetError(path, f"unreadable npz ({error})") from None
    for name, (kind, ndim) in schema.NAVMAP_ARRAYS.items():
        if name not in arrays:
            raise DatasetError(path, "missing array", field=name)
        if arrays[name].dtype.kind != kind or arrays[name].ndim != ndim:
            raise DatasetError(
                path,
                f"expected dtype kind '{kind}' with {ndim} dims, "
                f"got {arrays[name].dtype} {arrays[name].shape}",
                field=name,
            )
    if arrays["origin"].shape != (2,):
        raise DatasetError(path, "expected 2 values (x, z)", field="origin")
    if not float(arrays["resolution"]) > 0:
        raise DatasetError(path, "must be positive", field="resolution")
    return NavMap(
        navigable=arrays["navigable"].astype(bool),
        origin=arrays["origin"].astype(np.float64),
        resolution=float(arrays["resolution"]),
        floor_y=float(arrays["floor_y"]),
    )


def read_image(path: Path, *, kind: str) -> np.ndarray:
    """kind 'rgb' -> uint8 [H, W, 3] RGB; 'depth' / 'instances' -> uint16 [H, W] as stored."""
    import cv2  # here, not at the top: opening a dataset (a command's first check) decodes nothing

    flags = cv2.IMREAD_COLOR if kind == "rgb" else cv2.IMREAD_UNCHANGED
    image = cv2.imread(str(path), flags) if path.is_file() else None
    if image is None:
        reject_lfs_pointer(path)
        raise DatasetError(path, "missing or unreadable image", field=kind)
    if kind == "rgb":
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    if image.dtype != np.uint16 or image.ndim != 2:
        raise DatasetError(
            path, f"expected a single-channel uint16 image, got {image.dtype} {image.shape}", field=kind
        )
    return image


class Scene:
    """One scene folder: stations, frame metadata, ground-truth objects and nav map."""

    def __init__(self, root: Path, scene_id: str):
        self.scene_id = scene_id
        self.root = root / schema.SCENES_DIR / scene_id
        if not self.root.is_dir():
            raise DatasetError(self.root, "scene folder missing", field="scenes")
        self._paths: dict[str, Path] = {}
        """Image paths resolved inside the scene (resolving a path is a third of reading a small image)."""

    @cached_property
    def stations(self) -> dict[int, Station]:
        path = self.root / schema.STATIONS_PARQUET
        rows = read_table(path, schema.STATIONS_SCHEMA).to_pylist()
        stations = (parse_station(item, file=path, row=row) for row, item in enumerate(rows))
        return {station.station_id: station for station in stations}

    @cached_property
    def frames(self) -> dict[int, FrameRecord]:
        path = self.root / schema.FRAMES_PARQUET
        rows = read_table(path, schema.FRAMES_SCHEMA).to_pylist()
        records = (parse_frame(item, file=path, row=row) for row, item in enumerate(rows))
        return {record.frame_id: record for record in records}

    @cached_property
    def frames_by_station(self) -> dict[int, list[FrameRecord]]:
        """Frames of each station in frame-id order."""
        by_station: dict[int, list[FrameRecord]] = {}
        for frame_id in sorted(self.frames):
            record = self.frames[frame_id]
            by_station.setdefault(record.station_id, []).append(record)
        return by_station

    @cached_property
    def objects(self) -> dict[int, ObjectRecord]:
        """Ground-truth instances; empty when the scene has no objects.parquet."""
        path = self.root / schema.OBJECTS_PARQUET
        if not path.exists():
            return {}
        rows = read_table(path, schema.OBJECTS_SCHEMA).to_pylist()
        objects = (parse_object(item, file=path, row=row) for row, item in enumerate(rows))
        return {record.instance_id: record for record in objects}

    @cached_property
    def navmap(self) -> NavMap:
        return read_navmap(self.root / schema.NAVMAP_NPZ)

    def path_of(self, relative: str, *, field: str, row: int | None = None) -> Path:
        path = self._paths.get(relative)
        if path is None:
            path = resolve_inside(
                self.root, relative, file=self.root / schema.FRAMES_PARQUET, row=row, field=field
            )
            self._paths[relative] = path
        return path

    def load_frame(self, record: FrameRecord | int) -> Frame:
        """A frame's images: RGB, depth in metres (None when depth_scale is 0), instance ids; read-only
        arrays, decoded once while the frame stays among the last :data:`FRAME_CACHE_BYTES` loaded."""
        if not isinstance(record, FrameRecord):
            record = self.frames[record]
        key = (self.root, record.frame_id)
        frame = _decoded_frames.get(key, record)
        if frame is None:
            frame = self.read_frame(record)
            _decoded_frames.keep(key, frame)
        return frame

    def read_frame(self, record: FrameRecord) -> Frame:
        """Decode a frame's images (:meth:`load_frame` without the cache)."""
        rgb = read_image(self.path_of(record.rgb, field="rgb"), kind="rgb")
        depth = None
        if record.depth_scale > 0:
            raw = read_image(self.path_of(record.depth, field="depth"), kind="depth")
            depth = raw.astype(np.float32) / np.float32(record.depth_scale)
        instances = None
        if record.instances:
            instances = read_image(self.path_of(record.instances, field="instances"), kind="instances")
        return Frame(record=record, rgb=rgb, depth=depth, instances=instances)


def _frame_bytes(frame: Frame) -> int:
    """Bytes of a frame's images."""
    return sum(image.nbytes for image in (frame.rgb, frame.depth, frame.instances) if image is not None)


class Dataset:
    """A dataset folder: ``dataset.json``, ``episodes.jsonl`` and its scenes (opened on first use)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        check_dataset_folder(self.root)
        self.info = read_dataset_info(self.root)
        self._scenes: dict[str, Scene] = {}

    @cached_property
    def episodes(self) -> list[Episode]:
        return read_episodes(self.root)

    def scene(self, scene_id: str) -> Scene:
        if scene_id not in self.info.scenes:
            raise DatasetError(self.root / schema.DATASET_JSON, f"unknown scene '{scene_id}'", field="scenes")
        if scene_id not in self._scenes:
            self._scenes[scene_id] = Scene(self.root, scene_id)
        return self._scenes[scene_id]

    def check_files_exist(self, episodes: Sequence[Episode]) -> None:
        """The tables and nav maps of the scenes ``episodes`` play in exist and read (their images are
        checked by ``check_replay_images``, with ``datasets validate``'s code).

        Raises:
            DatasetError: the first missing (or unreadable) table.
        """
        for scene_id in dict.fromkeys(episode.scene for episode in episodes):
            scene = self.scene(scene_id)
            _ = scene.stations, scene.navmap, scene.objects, scene.frames  # read now: a missing table fails

    def goal_image_path(self, goal: Goal) -> Path:
        """The image of an image goal, inside the dataset folder."""
        return resolve_inside(
            self.root, goal.image or "", file=self.root / schema.EPISODES_JSONL, row=None, field="goal.image"
        )

    def load_goal_image(self, goal: Goal) -> np.ndarray:
        return read_image(self.goal_image_path(goal), kind="rgb")
