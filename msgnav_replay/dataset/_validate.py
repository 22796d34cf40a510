"""The full check of a dataset folder (DESIGN.md section 3), collecting every problem.

The reader stops at the first problem of a file; the validator runs the same
reader functions row by row and line by line, keeps going, and adds what the
reader cannot see alone: cross-references (stations, neighbours, routes,
targets, viewpoints on the nav map), duplicate ids, and the image files.

Images are checked from their bytes without decoding where possible: the PNG
chunk structure (IHDR for size, bit depth and colour type; every chunk's CRC;
IEND present, so a truncated file is caught) or the JPEG markers (SOF for the
size, EOI at the end). The full check then decodes each image with the
reader's ``read_image`` and checks its pixels (instance ids exist in
``objects.parquet``); ``quick=True`` skips decoding.
"""

from __future__ import annotations

import re
import struct
import time
import zlib
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

import numpy as np

from . import _schema as schema
from ._lfs import LFSPointerError, files_under, lfs_pointer_error
from ._reader import (
    Dataset,
    frame_errors,
    parse_episode_line,
    parse_frame,
    parse_object,
    parse_station,
    read_dataset_info,
    read_image,
    read_navmap,
    read_table,
    resolve_inside,
)
from ._types import DatasetError, DatasetInfo, Episode, FrameRecord, NavMap, ObjectRecord, Station

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}
"""PNG colour type -> channels once decoded (type 3, palette, decodes to RGB)."""
JPEG_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
MAX_PROBLEMS_PER_KIND = 20

T = TypeVar("T")


@dataclass(frozen=True)
class ImageHeader:
    """What an image file says about itself, read without decoding its pixels."""

    container: str
    """'png' or 'jpeg'."""
    width: int
    height: int
    bits: int
    """Bits per sample."""
    channels: int


@dataclass(frozen=True)
class SceneCounts:
    """What one scene holds, for the validation summary."""

    stations: int
    frames: int
    objects: int


@dataclass
class ValidationReport:
    """Problems found in a dataset and, for the summary, what it holds."""

    root: Path
    quick: bool
    problems: list[DatasetError] = field(default_factory=list)
    info: DatasetInfo | None = None
    scenes: dict[str, SceneCounts] = field(default_factory=dict)
    episodes: int = 0
    subtasks_by_goal_type: dict[str, int] = field(default_factory=dict)
    images_checked: int = 0
    """Frame image files checked (each image-goal file is checked too)."""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.problems

    def problem_lines(self, max_per_kind: int = MAX_PROBLEMS_PER_KIND) -> list[str]:
        """One line per problem; past ``max_per_kind`` of one file and field, one '... and N more' line."""
        kinds = Counter(_problem_kind(problem) for problem in self.problems)
        shown: Counter = Counter()
        lines = []
        for problem in self.problems:
            kind = _problem_kind(problem)
            shown[kind] += 1
            if shown[kind] <= max_per_kind:
                lines.append(problem.describe())
            elif shown[kind] == kinds[kind]:
                field_note = f" field '{kind[1]}'" if kind[1] else ""
                lines.append(f"{kind[0]}{field_note}: ... and {kinds[kind] - max_per_kind} more like this")
        return lines

    def summary_lines(self, max_scenes: int = 10) -> list[str]:
        """A one-screen summary: counts per scene (up to ``max_scenes``), totals, subtasks by goal type."""
        name = self.info.name if self.info else "?"
        lines = [
            f"{self.root}: dataset '{name}' (format {schema.FORMAT_NAME} v{schema.FORMAT_VERSION}) is valid"
        ]
        for scene_id, scene in list(self.scenes.items())[:max_scenes]:
            lines.append(
                f"  scene {scene_id}: {scene.stations} stations, {scene.frames} frames, "
                f"{scene.objects} objects"
            )
        if len(self.scenes) > max_scenes:
            lines.append(f"  ... and {len(self.scenes) - max_scenes} more scenes")
        by_type = ", ".join(
            f"{goal_type} {self.subtasks_by_goal_type.get(goal_type, 0)}" for goal_type in schema.GOAL_TYPES
        )
        lines += [
            f"  scenes    {len(self.scenes)}",
            f"  stations  {sum(s.stations for s in self.scenes.values())}",
            f"  frames    {sum(s.frames for s in self.scenes.values())}",
            f"  episodes  {self.episodes}",
            f"  subtasks  {sum(self.subtasks_by_goal_type.values())} ({by_type})",
            f"  images    {self.images_checked} frame and {self.subtasks_by_goal_type.get('image', 0)} goal"
            f" images checked ({'headers, --quick' if self.quick else 'decoded'}) in {self.seconds:.2f} s",
        ]
        return lines


def _problem_kind(problem: DatasetError) -> tuple[str, str]:
    """(file, field with list indices blanked): problems counted together when capping repetition."""
    return problem.file, re.sub(r"\[\d+\]", "[]", problem.field or "")


class _Problems:
    """Collects problems; ``attempt`` runs a reader function and records its DatasetError."""

    def __init__(self) -> None:
        self.items: list[DatasetError] = []

    def add(self, *errors: DatasetError) -> None:
        self.items.extend(errors)

    def attempt(self, function: Callable[..., T], *args, **kwargs) -> T | None:
        try:
            return function(*args, **kwargs)
        except DatasetError as error:
            self.items.append(error)
            return None


@dataclass
class _SceneFacts:
    """What the episode checks need to know about a scene (None where its file failed)."""

    stations: dict[int, Station] | None
    objects: dict[int, ObjectRecord] | None
    navmap: NavMap | None


def validate_dataset(root: str | Path, *, quick: bool = False, workers: int = 4) -> ValidationReport:
    """Check a dataset folder completely; never raises for a problem in the data.

    Args:
        root: the dataset folder.
        quick: check images from their headers and chunk structure only, without decoding pixels.
        workers: threads checking image files (decoding releases the GIL).
    """
    started = time.perf_counter()
    root = Path(root)
    report = ValidationReport(root=root, quick=quick)
    problems = _Problems()
    if not root.is_dir():
        problems.add(DatasetError(root, "dataset folder not found"))
    elif pointers := lfs_pointers(root):
        problems.add(*pointers)  # the other checks would only list the same files as broken
    else:
        report.info = problems.attempt(read_dataset_info, root)
    if report.info is not None:
        scenes = {}
        for index, scene_id in enumerate(report.info.scenes):
            if scene_id in scenes:
                problems.add(
                    DatasetError(
                        root / schema.DATASET_JSON,
                        f"scene '{scene_id}' listed twice",
                        field=f"scenes[{index}]",
                    )
                )
                continue
            facts, counts, images = _check_scene(root, scene_id, problems, quick=quick, workers=workers)
            scenes[scene_id] = facts
            if counts is not None:
                report.scenes[scene_id] = counts
            report.images_checked += images
        episodes = _check_episodes(root, scenes, problems, quick=quick)
        report.episodes = len(episodes)
        goal_types = Counter(sub.goal.type for episode in episodes for sub in episode.subtasks)
        report.subtasks_by_goal_type = {goal_type: goal_types[goal_type] for goal_type in schema.GOAL_TYPES}
    report.problems = problems.items
    report.seconds = time.perf_counter() - started
    return report


def lfs_pointers(root: Path) -> list[LFSPointerError]:
    """One error per file under ``root`` that is a Git LFS pointer (in path order)."""
    return [error for path in files_under(root) if (error := lfs_pointer_error(path))]


def count_replay_images(dataset: Dataset, episodes: Sequence[Episode]) -> int:
    """How many image files :func:`check_replay_images` checks for ``episodes``."""
    frames = sum(
        _frame_image_count(record)
        for scene_id in dict.fromkeys(e.scene for e in episodes)
        for record in dataset.scene(scene_id).frames.values()
    )
    return frames + sum(s.goal.type == "image" for e in episodes for s in e.subtasks)


def check_replay_images(
    dataset: Dataset,
    episodes: Sequence[Episode],
    *,
    workers: int = 4,
    checked: Callable[[int], object] | None = None,
) -> dict[str, list[DatasetError]]:
    """Every image file ``episodes`` can read, checked as ``validate_dataset(quick=True)`` checks it (same
    code): the frame images of their scenes (an explore-mode agent may observe any station, and every step
    walked off the nav graph sees the station nearest it) and their goal images, each from its header and
    structure: present, a PNG with every chunk's CRC and IEND, a JPEG ending in its end-of-image marker (a
    truncated file has none), of the frame's size. Headers only: a fraction of the time decoding takes.

    Args:
        checked: called with 1 as each image file is checked (a progress bar).

    Returns:
        {episode_id: its problems}, only for episodes with any (in ``episodes``' order).
    """
    per_scene: dict[str, list[DatasetError]] = {}
    for scene_id in dict.fromkeys(e.scene for e in episodes):
        scene = dataset.scene(scene_id)
        problems = _Problems()
        frames = {frame_id: (row, record) for row, (frame_id, record) in enumerate(scene.frames.items())}
        _check_frame_images(scene.root, frames, None, problems, quick=True, workers=workers, checked=checked)
        per_scene[scene_id] = problems.items
    path = dataset.root / schema.EPISODES_JSONL
    line_of = {episode.episode_id: line for line, episode in enumerate(dataset.episodes, start=1)}
    broken: dict[str, list[DatasetError]] = {}
    for episode in episodes:
        problems = _Problems()
        for index, subtask in enumerate(episode.subtasks):
            if subtask.goal.type == "image":
                row, field_name = line_of[episode.episode_id], f"subtasks[{index}].goal.image"
                image = subtask.goal.image
                _check_goal_image(dataset.root, path, row, field_name, image, problems, quick=True)
                if checked is not None:
                    checked(1)
        if per_scene[episode.scene] or problems.items:
            broken[episode.episode_id] = per_scene[episode.scene] + problems.items
    return broken


# ---------------------------------------------------------------- scenes


def _check_scene(root: Path, scene_id: str, problems: _Problems, *, quick: bool, workers: int):
    """Check one scene folder: its facts, its counts (None if the folder is missing), images checked."""
    scene_root = problems.attempt(
        resolve_inside,
        root,
        f"{schema.SCENES_DIR}/{scene_id}",
        file=root / schema.DATASET_JSON,
        row=None,
        field="scenes",
    )
    if scene_root is None:
        return _SceneFacts(None, None, None), None, 0
    if not scene_root.is_dir():
        problems.add(
            DatasetError(root / schema.SCENES_DIR / scene_id, "scene folder missing", field="scenes")
        )
        return _SceneFacts(None, None, None), None, 0
    scene_dir = root / schema.SCENES_DIR / scene_id  # as the user named it, for messages
    stations = _rows(
        scene_dir / schema.STATIONS_PARQUET, schema.STATIONS_SCHEMA, "station_id", parse_station, problems
    )
    frames = _frame_rows(scene_dir / schema.FRAMES_PARQUET, problems)
    objects_path = scene_dir / schema.OBJECTS_PARQUET
    objects = (
        _rows(objects_path, schema.OBJECTS_SCHEMA, "instance_id", parse_object, problems)
        if objects_path.exists()
        else {}
    )
    navmap = problems.attempt(read_navmap, scene_dir / schema.NAVMAP_NPZ)
    if stations is not None:
        _check_station_links(scene_dir / schema.STATIONS_PARQUET, stations, navmap, problems)
    images = 0
    if frames is not None:
        if stations is not None:
            for row, record in frames.values():
                if record.station_id not in stations:
                    problems.add(
                        DatasetError(
                            scene_dir / schema.FRAMES_PARQUET,
                            f"unknown station {record.station_id}",
                            row=row,
                            field="station_id",
                        )
                    )
        images = _check_frame_images(scene_dir, frames, objects, problems, quick=quick, workers=workers)
    counts = SceneCounts(stations=len(stations or {}), frames=len(frames or {}), objects=len(objects or {}))
    station_records = None if stations is None else {i: record for i, (_, record) in stations.items()}
    object_records = None if objects is None else {i: record for i, (_, record) in objects.items()}
    return _SceneFacts(station_records, object_records, navmap), counts, images


def _rows(path: Path, table_schema, id_column: str, parse: Callable, problems: _Problems) -> dict | None:
    """{id: (row, record)} of a table parsed row by row; every bad row and duplicate id is a problem."""
    table = problems.attempt(read_table, path, table_schema)
    if table is None:
        return None
    records: dict = {}
    for row, item in enumerate(table.to_pylist()):
        record = problems.attempt(parse, item, file=path, row=row)
        if record is not None:
            _keep_unique(records, item[id_column], row, record, path, id_column, problems)
    return records


def _frame_rows(path: Path, problems: _Problems) -> dict[int, tuple[int, FrameRecord]] | None:
    """{frame_id: (row, record)}, with every problem of every row (``frame_errors``) recorded."""
    table = problems.attempt(read_table, path, schema.FRAMES_SCHEMA)
    if table is None:
        return None
    records: dict = {}
    for row, item in enumerate(table.to_pylist()):
        errors = frame_errors(item, file=path, row=row)
        problems.add(*errors)
        if not errors:
            _keep_unique(
                records,
                item["frame_id"],
                row,
                parse_frame(item, file=path, row=row),
                path,
                "frame_id",
                problems,
            )
    return records


def _keep_unique(
    records: dict, key, row: int, record, path: Path, id_column: str, problems: _Problems
) -> None:
    if key in records:
        problems.add(
            DatasetError(
                path, f"duplicate id {key} (first at row {records[key][0]})", row=row, field=id_column
            )
        )
    else:
        records[key] = (row, record)


def _check_station_links(
    path: Path, stations: dict[int, tuple[int, Station]], navmap: NavMap | None, problems: _Problems
) -> None:
    """Neighbours exist, are not the station itself and link back (the nav graph is undirected);
    stations stand on navigable cells."""
    for station_id, (row, station) in stations.items():
        for neighbor in station.neighbors:
            if neighbor == station_id:
                problems.add(
                    DatasetError(path, f"station {station_id} lists itself", row=row, field="neighbors")
                )
            elif neighbor not in stations:
                problems.add(DatasetError(path, f"unknown station {neighbor}", row=row, field="neighbors"))
            elif station_id not in stations[neighbor][1].neighbors:
                problems.add(
                    DatasetError(
                        path,
                        f"asymmetric link: station {station_id} lists {neighbor}, but station {neighbor} "
                        f"(row {stations[neighbor][0]}) does not list {station_id}",
                        row=row,
                        field="neighbors",
                    )
                )
    if navmap is not None and stations:
        rows = [row for row, _ in stations.values()]
        positions = np.stack([station.position for _, station in stations.values()])
        for row, on_map in zip(rows, navmap.is_navigable(positions[:, [0, 2]]), strict=True):
            if not on_map:
                problems.add(
                    DatasetError(
                        path, "station is not on a navigable cell of navmap.npz", row=row, field="position"
                    )
                )


# ---------------------------------------------------------------- images


def read_image_header(path: Path) -> ImageHeader:
    """Size, bits per sample and channels of a PNG or JPEG, from its bytes, checking its structure.

    PNG: signature, IHDR first, every chunk complete with a matching CRC-32, IDAT present, IEND last.
    JPEG: SOI, a SOF segment, EOI at the end. Raises ValueError describing the first structural fault."""
    data = path.read_bytes()
    if data.startswith(PNG_SIGNATURE):
        return _png_header(data)
    if data.startswith(b"\xff\xd8"):
        return _jpeg_header(data)
    raise ValueError("neither a PNG nor a JPEG file")


def _png_header(data: bytes) -> ImageHeader:
    offset, header, has_idat = len(PNG_SIGNATURE), None, False
    while offset < len(data):
        if offset + 12 > len(data):
            raise ValueError("truncated PNG (incomplete chunk)")
        length, chunk_type = struct.unpack(">I4s", data[offset : offset + 8])
        end = offset + 12 + length
        if end > len(data):
            raise ValueError(f"truncated PNG ({chunk_type.decode('latin-1')} chunk cut short)")
        (crc,) = struct.unpack(">I", data[end - 4 : end])
        if zlib.crc32(data[offset + 4 : end - 4]) != crc:
            raise ValueError(f"corrupt PNG (bad CRC in {chunk_type.decode('latin-1')} chunk)")
        if header is None:
            if chunk_type != b"IHDR" or length != 13:
                raise ValueError("corrupt PNG (first chunk is not IHDR)")
            width, height, bits, colour_type = struct.unpack(">IIBB", data[offset + 8 : offset + 18])
            if colour_type not in PNG_CHANNELS:
                raise ValueError(f"corrupt PNG (colour type {colour_type})")
            header = ImageHeader("png", width, height, bits, PNG_CHANNELS[colour_type])
        has_idat |= chunk_type == b"IDAT"
        if chunk_type == b"IEND":
            if not has_idat:
                raise ValueError("corrupt PNG (no IDAT chunk)")
            return header
        offset = end
    raise ValueError("truncated PNG (no IEND chunk)")


def _jpeg_header(data: bytes) -> ImageHeader:
    if not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise ValueError("truncated JPEG (no end-of-image marker)")
    offset = 2
    while offset + 4 <= len(data) and data[offset] == 0xFF:
        marker = data[offset + 1]
        (length,) = struct.unpack(">H", data[offset + 2 : offset + 4])
        if marker in JPEG_SOF_MARKERS and offset + 10 <= len(data):
            bits, height, width, channels = struct.unpack(">BHHB", data[offset + 4 : offset + 10])
            return ImageHeader("jpeg", width, height, bits, channels)
        if marker == 0xDA:  # start of scan before any frame header
            break
        offset += 2 + length
    raise ValueError("corrupt JPEG (no frame header)")


def _image_kind_problem(header: ImageHeader, kind: str) -> str | None:
    """What ``read_image(kind=...)`` accepts: rgb an 8-bit colour PNG or JPEG; depth and instances a
    single-channel 16-bit PNG (decoded as uint16 [H, W])."""
    if kind == "rgb":
        if header.bits != 8 or header.channels < 3:
            return f"expected an 8-bit colour image, got {header.bits}-bit with {header.channels} channel(s)"
        return None
    if header.container != "png" or header.bits != 16 or header.channels != 1:
        return (
            f"expected a single-channel uint16 PNG, got a {header.container.upper()} with "
            f"{header.channels} channel(s) of {header.bits} bits"
        )
    return None


@dataclass(frozen=True)
class _ImageCheck:
    """One image file to check and where it is referenced."""

    path: Path
    kind: str
    file: Path
    row: int | None
    field: str
    relative: str


def _check_image(
    check: _ImageCheck, *, quick: bool, valid_ids: np.ndarray | None
) -> tuple[list[DatasetError], ImageHeader | None]:
    """Problems of one image file and its header (None when it could not be read)."""

    def problem(message: str) -> DatasetError:
        return DatasetError(check.file, f"'{check.relative}': {message}", row=check.row, field=check.field)

    if not check.path.is_file():
        return [problem("image file missing")], None
    try:
        header = read_image_header(check.path)
    except (OSError, ValueError) as error:
        return [problem(str(error))], None
    kind_problem = _image_kind_problem(header, check.kind)
    if kind_problem:
        return [problem(kind_problem)], header
    if quick:
        return [], header
    try:
        pixels = read_image(check.path, kind=check.kind)
    except DatasetError as error:
        return [problem(error.message)], header
    if pixels.shape[:2] != (header.height, header.width):
        return [
            problem(
                f"decodes to {pixels.shape[1]}x{pixels.shape[0]}, header says {header.width}x{header.height}"
            )
        ], header
    if valid_ids is not None:
        present = np.flatnonzero(np.bincount(pixels.ravel()))  # ids in the image, O(pixels)
        unknown = np.setdiff1d(present, valid_ids)
        if unknown.size:
            listed = ", ".join(str(i) for i in unknown[:10]) + (" ..." if unknown.size > 10 else "")
            return [problem(f"instance ids {listed} are not in objects.parquet")], header
    return [], header


def _frame_image_count(record: FrameRecord) -> int:
    """The image files of a frame: rgb, depth unless depth_scale is 0, instances if named."""
    return 1 + (record.depth_scale > 0) + bool(record.instances)


def _check_frame_images(
    scene_dir: Path,
    frames: dict[int, tuple[int, FrameRecord]],
    objects: dict | None,
    problems: _Problems,
    *,
    quick: bool,
    workers: int,
    checked: Callable[[int], object] | None = None,
) -> int:
    """Check every image of every frame (in frame row order); returns the number of image files checked.
    ``checked`` (if given) is called with 1 after each file."""
    frames_path = scene_dir / schema.FRAMES_PARQUET
    valid_ids = None if not objects else np.array([0, *sorted(objects)], dtype=np.int64)
    per_frame: list[tuple[int, FrameRecord, list[_ImageCheck]]] = []
    for row, record in sorted(frames.values(), key=lambda entry: entry[0]):
        checks = []
        for kind, relative in (
            ("rgb", record.rgb),
            ("depth", record.depth if record.depth_scale > 0 else None),
            ("instances", record.instances or None),
        ):
            if relative is None:
                continue
            path = problems.attempt(
                resolve_inside, scene_dir, relative, file=frames_path, row=row, field=kind
            )
            if path is not None:
                checks.append(_ImageCheck(path, kind, frames_path, row, kind, relative))
        per_frame.append((row, record, checks))
    flat = [
        (check, valid_ids if check.kind == "instances" else None)
        for _, _, checks in per_frame
        for check in checks
    ]

    def check(job: tuple[_ImageCheck, np.ndarray | None]) -> tuple[list[DatasetError], ImageHeader | None]:
        outcome = _check_image(job[0], quick=quick, valid_ids=job[1])
        if checked is not None:
            checked(1)
        return outcome

    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        results = iter(list(pool.map(check, flat)))
    for row, record, checks in per_frame:
        sizes = {}
        for check in checks:
            errors, header = next(results)
            problems.add(*errors)
            if header is not None and not errors:
                sizes[check.kind] = (check, header.width, header.height)
        _check_frame_size(frames_path, row, record, sizes, problems)
    return len(flat)


def _check_frame_size(path: Path, row: int, record: FrameRecord, sizes: dict, problems: _Problems) -> None:
    """Every image of a frame is ``width`` x ``height``; if all differ alike, the record is at fault."""
    expected = (record.width, record.height)
    wrong = {kind: (w, h) for kind, (_, w, h) in sizes.items() if (w, h) != expected}
    if not wrong:
        return
    if len(wrong) == len(sizes) and len(set(wrong.values())) == 1:
        width, height = next(iter(wrong.values()))
        name = "width" if width != record.width else "height"
        problems.add(
            DatasetError(
                path,
                f"width x height {record.width}x{record.height} does not match its "
                f"images, which are {width}x{height}",
                row=row,
                field=name,
            )
        )
        return
    for kind, (width, height) in wrong.items():
        problems.add(
            DatasetError(
                path,
                f"'{sizes[kind][0].relative}' is {width}x{height}, the frame's width x "
                f"height is {record.width}x{record.height}",
                row=row,
                field=kind,
            )
        )


# ---------------------------------------------------------------- episodes


def _check_episodes(
    root: Path, scenes: dict[str, _SceneFacts], problems: _Problems, *, quick: bool
) -> list[Episode]:
    """Parse every line of episodes.jsonl and check it against its scene; returns the episodes that parsed."""
    path = root / schema.EPISODES_JSONL
    if not path.is_file():
        problems.add(DatasetError(path, "missing"))
        return []
    try:
        lines = path.read_text().splitlines()
    except (OSError, UnicodeDecodeError) as error:
        problems.add(DatasetError(path, f"unreadable ({error})"))
        return []
    if not lines:
        problems.add(DatasetError(path, "holds no episodes"))
    episodes, first_row = [], {}
    for row, line in enumerate(lines, start=1):
        episode = problems.attempt(parse_episode_line, line, file=path, row=row)
        if episode is None:
            continue
        episodes.append(episode)
        if episode.episode_id in first_row:
            problems.add(
                DatasetError(
                    path,
                    f"duplicate episode id '{episode.episode_id}' (first at line "
                    f"{first_row[episode.episode_id]})",
                    row=row,
                    field="episode_id",
                )
            )
        else:
            first_row[episode.episode_id] = row
        if episode.scene not in scenes:
            problems.add(
                DatasetError(
                    path, f"unknown scene '{episode.scene}' (not in dataset.json)", row=row, field="scene"
                )
            )
            continue
        _check_episode(root, path, row, episode, scenes[episode.scene], problems, quick=quick)
    return episodes


def _check_episode(
    root: Path,
    path: Path,
    row: int,
    episode: Episode,
    scene: _SceneFacts,
    problems: _Problems,
    *,
    quick: bool,
) -> None:
    stations = scene.stations
    start = episode.start_station
    if stations is not None and start not in stations:
        problems.add(DatasetError(path, f"unknown station {start}", row=row, field="start_station"))
        start = None
    for index, subtask in enumerate(episode.subtasks):
        prefix = f"subtasks[{index}]."
        goal = subtask.goal
        if goal.type == "image":
            _check_goal_image(root, path, row, prefix + "goal.image", goal.image, problems, quick=quick)
        _check_targets(path, row, prefix, subtask.target_ids, goal, scene.objects, problems)
        if scene.navmap is not None:
            on_map = scene.navmap.is_navigable(subtask.viewpoints[:, [0, 2]])
            for viewpoint_index in np.flatnonzero(~on_map):
                problems.add(
                    DatasetError(
                        path,
                        f"viewpoint {subtask.viewpoints[viewpoint_index].tolist()} is not on a navigable "
                        "cell of navmap.npz",
                        row=row,
                        field=f"{prefix}viewpoints[{viewpoint_index}]",
                    )
                )
        if subtask.route is not None:
            if stations is not None:
                _check_route(path, row, prefix + "route", subtask.route, start, stations, problems)
            start = subtask.route[-1]
        else:
            start = None  # where an unrecorded subtask ends is up to the agent


def _check_goal_image(
    root: Path,
    path: Path,
    row: int,
    field_name: str,
    relative: str | None,
    problems: _Problems,
    *,
    quick: bool,
) -> None:
    image_path = problems.attempt(resolve_inside, root, relative, file=path, row=row, field=field_name)
    if image_path is not None:
        check = _ImageCheck(image_path, "rgb", path, row, field_name, relative)
        problems.add(*_check_image(check, quick=quick, valid_ids=None)[0])


def _check_targets(
    path: Path,
    row: int,
    prefix: str,
    target_ids: tuple[int, ...],
    goal,
    objects: dict | None,
    problems: _Problems,
) -> None:
    """Targets exist and have the goal's category; an object goal names every instance of its category."""
    if objects is None:
        return
    for index, target in enumerate(target_ids):
        if target not in objects:
            note = "" if objects else " (the scene has no objects.parquet)"
            problems.add(
                DatasetError(
                    path,
                    f"target {target} is not in objects.parquet{note}",
                    row=row,
                    field=f"{prefix}target_ids[{index}]",
                )
            )
        elif objects[target].category != goal.category:
            problems.add(
                DatasetError(
                    path,
                    f"target {target} is a '{objects[target].category}', the goal's "
                    f"category is '{goal.category}'",
                    row=row,
                    field=f"{prefix}target_ids[{index}]",
                )
            )
    if goal.type == "object" and objects:
        same_category = {i for i, record in objects.items() if record.category == goal.category}
        missing = sorted(same_category - set(target_ids))
        if missing:
            problems.add(
                DatasetError(
                    path,
                    f"an object goal names every instance of '{goal.category}'; missing {missing}",
                    row=row,
                    field=prefix + "target_ids",
                )
            )


def _check_route(
    path: Path,
    row: int,
    field_name: str,
    route: tuple[int, ...],
    start: int | None,
    stations: dict[int, Station],
    problems: _Problems,
) -> None:
    """Stations exist, the route starts where the subtask starts, and each step is a nav-graph edge."""
    if start is not None and route[0] != start:
        problems.add(
            DatasetError(
                path,
                f"starts at station {route[0]}, but the subtask starts at station {start}",
                row=row,
                field=field_name,
            )
        )
    for index, station_id in enumerate(route):
        if station_id not in stations:
            problems.add(
                DatasetError(path, f"unknown station {station_id}", row=row, field=f"{field_name}[{index}]")
            )
        elif (
            index and route[index - 1] in stations and station_id not in stations[route[index - 1]].neighbors
        ):
            problems.add(
                DatasetError(
                    path,
                    f"stations {route[index - 1]} and {station_id} are not neighbours",
                    row=row,
                    field=f"{field_name}[{index}]",
                )
            )
