"""The pipeline: a scene source -> nav map -> stations -> frames -> viewpoints -> episodes -> files.

``build_dataset(out, sources, config, ...)`` turns each :class:`SceneSource` into a format-v1 scene
(DESIGN.md section 3) and writes the dataset through the schemas of ``dataset/_schema.py`` into a
staging folder that replaces ``out`` at the end. Every random draw of the pipeline comes from a numpy
Generator seeded by (seed, the source's stream key, stage), stages 1 (viewpoints) and 2 (episodes);
sources use other stage numbers for their own draws. The same sources and config give byte-identical
files.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import _schema as schema
from .._reader import read_image
from .._types import NavMap
from ._config import BuildConfig, BuildError
from ._episodes import (
    GraphRoutePlanner,
    PlannedSubtask,
    RecordedRoutePlanner,
    RoutePlanner,
    SceneTargets,
    describe,
    plan_episode,
)
from ._frames import FrameLog, FrameProgress, frame_paths, write_recorded_frames, write_rendered_views
from ._goals import crop_goal_image, render_goal_image
from ._navmap import navmap_from_mesh, snap_to_navmap
from ._render import render
from ._source import GivenEpisode, ObjectAnnotation, SceneSource
from ._stations import (
    StationGraph,
    add_stations,
    grid_candidates,
    stations_from_candidates,
    stations_from_trajectory,
)
from ._viewpoints import object_viewpoints
from ._writer import staged_dataset, write_jpeg, write_json, write_jsonl, write_npz, write_table

STAGE_VIEWPOINTS, STAGE_EPISODES = 1, 2


@dataclass(frozen=True)
class SceneSummary:
    """What one scene became."""

    scene_id: str
    objects: int
    categories: int
    stations: int
    frames: int
    episodes: int
    subtasks: dict[str, int]
    """Subtasks by goal type."""
    skipped_frames: dict[str, int] = field(default_factory=dict)
    """Recorded frames not imported, by reason."""
    notes: tuple[str, ...] = ()
    """Missing optional input, fallbacks and positions moved onto the nav map."""
    dropped_targets: int = 0
    """Instances of object goals' categories that are no target of those goals: no goal viewpoint the
    stations reach (or, from a source's episodes, none on the episode's floor)."""

    def line(self) -> str:
        return (
            f"{self.scene_id}: {self.objects} objects ({self.categories} categories), "
            f"{self.stations} stations, {self.frames} frames, {self.episodes} episodes"
        )


@dataclass(frozen=True)
class BuildSummary:
    """What a dataset build wrote."""

    path: Path
    scenes: tuple[SceneSummary, ...]
    kept: tuple[str, ...] = ()
    """Units (scans, HM3D scenes) a resumed build kept from before."""
    peak_memory_mb: dict[str, float] = field(default_factory=dict)
    """Peak resident memory (MB) of the process that converted each unit converted now."""

    def lines(self) -> list[str]:
        """Totals, subtasks by goal type, frames skipped and why, and the notes of every scene."""
        subtasks = Counter()
        skipped = Counter()
        for scene in self.scenes:
            subtasks.update(scene.subtasks)
            skipped.update(scene.skipped_frames)
        by_type = ", ".join(f"{goal_type} {subtasks[goal_type]}" for goal_type in schema.GOAL_TYPES)
        reasons = ", ".join(f"{count} {reason}" for reason, count in sorted(skipped.items())) or "none"
        lines = [
            f"wrote {self.path}",
            f"  scenes    {len(self.scenes)}",
            f"  stations  {sum(s.stations for s in self.scenes)}",
            f"  frames    {sum(s.frames for s in self.scenes)} (skipped: {reasons})",
            f"  objects   {sum(s.objects for s in self.scenes)}",
            f"  episodes  {sum(s.episodes for s in self.scenes)}",
            f"  subtasks  {sum(subtasks.values())} ({by_type})",
        ]
        dropped = sum(s.dropped_targets for s in self.scenes)
        if dropped:
            lines.append(f"  dropped   {dropped} object-goal instances without a reachable goal viewpoint")
        if self.kept:
            lines.append(f"  kept      {len(self.kept)} converted before: {', '.join(self.kept)}")
        if self.peak_memory_mb:
            peaks = ", ".join(f"{name} {mb:.0f} MB" for name, mb in self.peak_memory_mb.items())
            lines.append(f"  memory    peak per worker: {peaks}")
        lines += [f"  note: {scene.scene_id}: {note}" for scene in self.scenes for note in scene.notes]
        return lines


def write_scene_tables(
    scene_dir: Path, navmap: NavMap, stations: StationGraph, objects: Sequence[ObjectAnnotation]
) -> None:
    """navmap.npz, stations.parquet and objects.parquet (with each object's description)."""
    write_npz(
        scene_dir / schema.NAVMAP_NPZ,
        {
            "navigable": navmap.navigable,
            "origin": navmap.origin.astype(np.float64),
            "resolution": np.float64(navmap.resolution),
            "floor_y": np.float64(navmap.floor_y),
        },
    )
    write_table(
        scene_dir / schema.STATIONS_PARQUET,
        [
            {"station_id": i, "position": [float(v) for v in p], "neighbors": list(stations.neighbors[i])}
            for i, p in enumerate(stations.positions)
        ],
        schema.STATIONS_SCHEMA,
    )
    write_table(
        scene_dir / schema.OBJECTS_PARQUET,
        [
            {
                "instance_id": o.instance_id,
                "category": o.category,
                "room": o.room,
                "center": [float(v) for v in o.center],
                "bbox_min": [float(v) for v in o.bbox_min],
                "bbox_max": [float(v) for v in o.bbox_max],
                "description": o.description if o.description is not None else describe(o, objects),
            }
            for o in objects
        ],
        schema.OBJECTS_SCHEMA,
    )


@dataclass
class _Snapped:
    """Goal viewpoints moved onto the nav map: how many, and the farthest move (m)."""

    count: int = 0
    distance: float = 0.0

    def note(self) -> str:
        return f"{self.count} goal viewpoints moved onto the nav map (at most {self.distance:.2f} m)"


def _rounded_on_map(viewpoints: np.ndarray, navmap: NavMap, snapped: _Snapped) -> list[list[float]]:
    """Viewpoints rounded to the millimetre, each then off the nav map (a fraction of a cell outside it)
    moved to the nearest navigable cell centre, counted in ``snapped``."""
    rounded = [[round(float(v), 3) for v in point] for point in viewpoints]
    xz = np.array([[x, z] for x, _, z in rounded]).reshape(-1, 2)
    on_map, moved = snap_to_navmap(navmap, xz)
    for index in np.flatnonzero(moved):
        rounded[index][0], rounded[index][2] = (
            round(float(on_map[index, 0]), 3),
            round(float(on_map[index, 1]), 3),
        )
    if moved.any():
        snapped.count += int(moved.sum())
        snapped.distance = max(snapped.distance, float(np.linalg.norm(on_map - xz, axis=1).max()))
    return rounded


def _subtask_json(planned: PlannedSubtask, image: str | None, viewpoints: list[list[float]]) -> dict:
    goal: dict = {"type": planned.goal_type, "category": planned.category}
    if planned.text is not None:
        goal["text"] = planned.text
    if image is not None:
        goal["image"] = image
    return {
        "goal": goal,
        "target_ids": list(planned.target_ids),
        "viewpoints": viewpoints,
        "route": list(planned.route),
    }


def _crop_from_best_view(scene_dir: Path, frames: FrameLog, instance_id: int) -> np.ndarray:
    """The cropped picture of an instance from the written frame that shows it best."""
    names = frame_paths(frames.best_views.frame[instance_id])
    rgb = read_image(scene_dir / names[schema.RGB_DIR], kind="rgb")
    instances = read_image(scene_dir / names[schema.INSTANCES_DIR], kind="instances")
    return crop_goal_image(rgb, instances, instance_id)


@dataclass(frozen=True)
class _Stations:
    """A scene's stations, how routes are planned on them and the frames written at them."""

    graph: StationGraph
    planner: RoutePlanner
    frames: FrameLog
    starts: dict[str, int]
    """Station of each given episode's start (those that joined the nav graph)."""
    notes: list[str]


def _floor_stations(
    source: SceneSource, navmap: NavMap, config: BuildConfig
) -> tuple[StationGraph, dict[str, int], list[str]]:
    """Stations on the floor (the source's candidates or a grid), plus one at each given episode's start
    facing its heading; the graph, each joined episode's start station and notes."""
    candidates = source.station_candidates
    if candidates is None:
        candidates = grid_candidates(navmap, config.station_spacing)
    stations = stations_from_candidates(candidates, navmap, config.station_spacing, source.room_of)
    if source.episodes is None:
        return stations, {}, []
    added = add_stations(
        stations,
        np.array([episode.start for episode in source.episodes]).reshape(-1, 2),
        np.array([episode.start_yaw_deg for episode in source.episodes]),
        navmap,
        config.station_spacing,
        source.room_of,
    )
    starts = {
        episode.episode_id: station
        for episode, station in zip(source.episodes, added.station, strict=True)
        if station is not None
    }
    notes = []
    if added.snapped:
        notes.append(
            f"{added.snapped} episode starts moved onto the nav map (at most {added.snap_distance:.2f} m)"
        )
    if len(starts) < len(source.episodes):
        notes.append(
            f"{len(source.episodes) - len(starts)} episodes dropped: no straight free floor from their start "
            "to a station"
        )
    return added.graph, starts, notes


def _stations_and_frames(
    scene_dir: Path, source: SceneSource, navmap: NavMap, config: BuildConfig, progress: FrameProgress | None
) -> _Stations:
    """Place the stations (from the recording, else on the floor), write the scene's tables and frames."""
    instance_count = max((o.instance_id for o in source.objects), default=0)
    recording = source.recording
    if recording is None:
        stations, starts, notes = _floor_stations(source, navmap, config)
        write_scene_tables(scene_dir, navmap, stations, source.objects)
        frames = write_rendered_views(scene_dir, source.mesh, stations, config, instance_count, progress)
        return _Stations(stations, GraphRoutePlanner(stations), frames, starts, notes)
    notes = []
    cameras = np.stack([frame.pose[:3, 3] for frame in recording.frames])
    times = np.array([frame.time for frame in recording.frames])
    grouped = stations_from_trajectory(
        cameras, times, navmap, config.station_spacing, recording.station_window, source.room_of
    )
    if grouped.snapped:
        notes.append(f"{grouped.snapped} stations moved onto the nav map (camera above no free floor)")
    write_scene_tables(scene_dir, navmap, grouped.graph, source.objects)
    frames = write_recorded_frames(
        scene_dir, source.mesh, recording, grouped.frame_station, config, instance_count
    )
    if frames.rendered_instances:
        notes.append(f"instance images of {frames.rendered_instances} frames rendered from the mesh")
    planner = RecordedRoutePlanner(len(grouped.graph.positions))
    return _Stations(grouped.graph, planner, frames, {}, notes)


def _goal_viewpoints(
    source: SceneSource, navmap: NavMap, config: BuildConfig
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Per targetable instance with any: its goal viewpoints and their visible fractions."""
    view_rng = np.random.default_rng([config.seed, source.stream, STAGE_VIEWPOINTS])
    viewpoints, fractions = {}, {}
    for obj in source.objects:
        if not obj.targetable:
            continue
        positions, fraction = object_viewpoints(source.mesh, navmap, obj, config, view_rng)
        if len(positions):
            viewpoints[obj.instance_id], fractions[obj.instance_id] = positions, fraction
    return viewpoints, fractions


def _episodes(
    out_dir: Path,
    scene_dir: Path,
    source: SceneSource,
    targets: SceneTargets,
    planner: RoutePlanner,
    frames: FrameLog,
    navmap: NavMap,
    config: BuildConfig,
) -> tuple[list[dict], Counter, _Snapped, set[int]]:
    """Plan the scene's episodes and write their image goals; the episode lines, subtasks by goal type,
    the goal viewpoints moved onto the nav map and the instances left out of object goals (no reachable
    goal viewpoint)."""
    episode_rng = np.random.default_rng([config.seed, source.stream, STAGE_EPISODES])
    by_id = {o.instance_id: o for o in source.objects}
    crop = source.recording is not None and config.recorded_goal_images == "crop"
    (out_dir / schema.GOALS_DIR).mkdir(exist_ok=True)
    lines, subtasks, snapped, left_out = [], Counter(), _Snapped(), set()
    for episode_index in range(config.episodes_per_scene):
        episode_id = f"{source.scene_id}-e{episode_index}"
        start = planner.start(episode_rng)
        count = int(episode_rng.integers(config.subtasks_min, config.subtasks_max + 1))
        plan = plan_episode(
            targets,
            planner,
            start,
            count,
            episode_rng,
            novel_categories=source.novel_categories,
            novel_fraction=config.novel_goal_fraction,
        )
        episode_subtasks = []
        for k, planned in enumerate(plan):
            image = None
            if planned.image_target is not None:
                image = f"{schema.GOALS_DIR}/{episode_id}-{k}.jpg"
                target = planned.image_target
                if crop:
                    picture = _crop_from_best_view(scene_dir, frames, target)
                else:
                    picture = render_goal_image(
                        source.mesh,
                        by_id[target],
                        targets.viewpoints[target],
                        targets.fractions[target],
                        config,
                        episode_rng,
                    )
                write_jpeg(out_dir / image, picture, config.jpeg_quality)
            points = _rounded_on_map(planned.viewpoints, navmap, snapped)
            episode_subtasks.append(_subtask_json(planned, image, points))
            subtasks[planned.goal_type] += 1
            left_out.update(planned.left_out)
        episode = {"episode_id": episode_id, "scene": source.scene_id, "start_station": start}
        lines.append({**episode, "subtasks": episode_subtasks})
    return lines, subtasks, snapped, left_out


def _given_episodes(
    out_dir: Path,
    source: SceneSource,
    episodes: Sequence[GivenEpisode],
    stations: _Stations,
    seen_from: dict[int, set[int]],
    navmap: NavMap,
    config: BuildConfig,
) -> tuple[list[dict], Counter, _Snapped, list[str]]:
    """The source's episodes whose start joined the nav graph, each subtask routed from where the previous
    ended to a station that sees a target (else the station nearest a viewpoint) and its image goal
    rendered from its camera; the episode lines, subtasks by goal type, the viewpoints moved onto the nav
    map and notes."""
    episode_rng = np.random.default_rng([config.seed, source.stream, STAGE_EPISODES])
    positions = stations.graph.positions
    (out_dir / schema.GOALS_DIR).mkdir(exist_ok=True)
    lines, subtasks, snapped, unseen = [], Counter(), _Snapped(), 0
    for episode in episodes:
        if episode.episode_id not in stations.starts:
            continue
        start = current = stations.starts[episode.episode_id]
        episode_subtasks = []
        for k, given in enumerate(episode.subtasks):
            points = _rounded_on_map(given.viewpoints, navmap, snapped)
            goal_stations = set().union(*(seen_from.get(t, set()) for t in given.target_ids))
            if not goal_stations:
                unseen += 1
                nearest = np.linalg.norm(positions[:, None, :] - np.array(points)[None], axis=-1).min(axis=1)
                goal_stations = {int(np.argmin(nearest))}
            route = stations.planner.route(current, goal_stations, np.array(points), episode_rng)
            image = None
            if given.image_camera is not None:
                image = f"{schema.GOALS_DIR}/{episode.episode_id}-{k}.jpg"
                picture = render(source.mesh, given.image_camera, config.max_depth).rgb
                write_jpeg(out_dir / image, picture, config.jpeg_quality)
            planned = PlannedSubtask(
                goal_type=given.goal_type,
                category=given.category,
                target_ids=given.target_ids,
                viewpoints=given.viewpoints,
                route=route,
                text=given.text,
            )
            episode_subtasks.append(_subtask_json(planned, image, points))
            subtasks[given.goal_type] += 1
            current = route[-1]
        episode_line = {"episode_id": episode.episode_id, "scene": source.scene_id, "start_station": start}
        lines.append({**episode_line, "subtasks": episode_subtasks})
    if not lines:
        raise BuildError(f"scene {source.scene_id}: no episode's start joins the station graph")
    notes = []
    if unseen:
        notes.append(
            f"{unseen} subtasks whose targets no station's views show well: routed to the station nearest "
            "a viewpoint"
        )
    return lines, subtasks, snapped, notes


def build_scene(
    out_dir: Path, source: SceneSource, config: BuildConfig, progress: FrameProgress | None = None
) -> tuple[list[dict], SceneSummary]:
    """Build and write one scene; its episode lines and a summary (``progress`` follows its rendered
    views)."""
    scene_dir = out_dir / schema.SCENES_DIR / source.scene_id
    scene_dir.mkdir(parents=True, exist_ok=True)
    navmap = source.navmap if source.navmap is not None else navmap_from_mesh(source.mesh, config)
    if not navmap.navigable.any():
        raise BuildError(f"scene {source.scene_id}: no navigable floor (check the mesh's up axis and floor)")
    stations = _stations_and_frames(scene_dir, source, navmap, config, progress)
    frames, notes = stations.frames, stations.notes
    write_table(scene_dir / schema.FRAMES_PARQUET, frames.rows, schema.FRAMES_SCHEMA)
    seen_from = frames.seen_from(config.station_sight_fraction * config.width * config.height)
    left_out: set[int] = set()
    if source.episodes is not None:
        lines, subtasks, snapped, episode_notes = _given_episodes(
            out_dir, source, source.episodes, stations, seen_from, navmap, config
        )
        notes += episode_notes
    else:
        viewpoints, fractions = _goal_viewpoints(source, navmap, config)
        if not any(seen_from.get(i) for i in viewpoints):
            raise BuildError(
                f"scene {source.scene_id}: no object has both viewpoints and a station that sees it"
            )
        targets = SceneTargets(list(source.objects), stations.graph, viewpoints, fractions, seen_from)
        lines, subtasks, snapped, left_out = _episodes(
            out_dir, scene_dir, source, targets, stations.planner, frames, navmap, config
        )
    if snapped.count:
        notes.append(snapped.note())
    if left_out:
        listed = ", ".join(str(i) for i in sorted(left_out)[:8]) + (" ..." if len(left_out) > 8 else "")
        notes.append(
            f"{len(left_out)} instances of object-goal categories are no target: no reachable goal "
            f"viewpoint (instance {listed})"
        )
    summary = SceneSummary(
        scene_id=source.scene_id,
        objects=len(source.objects),
        categories=len({o.category for o in source.objects}),
        stations=len(stations.graph.positions),
        frames=len(frames.rows),
        episodes=len(lines),
        subtasks=dict(subtasks),
        skipped_frames=dict(source.skipped_frames),
        notes=(*source.notes, *notes),
        dropped_targets=len(left_out) + source.dropped_targets,
    )
    return lines, summary


def build_dataset(
    out_dir: str | Path,
    sources: Iterable[SceneSource],
    config: BuildConfig,
    *,
    license: str,
    origin: str,
    overwrite: bool = False,
    progress: Callable[[SceneSummary], None] | None = None,
    frame_progress: Callable[[str, int, int], None] | None = None,
) -> BuildSummary:
    """Build every scene of ``sources`` (read one at a time) into a format-v1 dataset at ``out_dir``.

    Refuses a non-empty folder unless ``overwrite``, which replaces a previous dataset there (only a folder
    holding a dataset.json). Writes into a staging folder beside ``out_dir``, moved into place when every
    scene is done; on any error nothing is left in ``out_dir``.

    Args:
        license: dataset.json's ``license``.
        origin: dataset.json's ``source`` (where the scenes come from).
        progress: told each scene's summary when it is written.
        frame_progress: told (scene id, frames written, frames in all) as rendered views are written.
    """
    out = Path(out_dir)
    with staged_dataset(out, overwrite=overwrite) as staging:
        episodes, summaries = [], []
        for source in sources:
            views = None
            if frame_progress is not None:
                views = functools.partial(frame_progress, source.scene_id)
            lines, summary = build_scene(staging, source, config, views)
            episodes += lines
            summaries.append(summary)
            if progress is not None:
                progress(summary)
        write_jsonl(staging / schema.EPISODES_JSONL, episodes)
        write_json(
            staging / schema.DATASET_JSON,
            {
                "format": schema.FORMAT_NAME,
                "version": schema.FORMAT_VERSION,
                "name": config.name,
                "success_distance": config.success_distance,
                "scenes": [summary.scene_id for summary in summaries],
                "camera_height": config.camera_height,
                "license": license,
                "source": origin,
            },
        )
    return BuildSummary(out, tuple(summaries))
