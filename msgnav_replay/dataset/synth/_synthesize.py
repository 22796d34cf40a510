"""The generator: apartments -> mesh -> nav map and stations -> rendered views -> viewpoints -> episodes.

Writes a format-v1 dataset (DESIGN.md section 3) through the schemas of
``dataset/_schema.py``. Every random draw comes from a numpy Generator seeded by
(seed, scene index, stage), so the same config gives byte-identical files.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import _schema as schema
from .._types import NavMap
from ._config import SynthConfig
from ._episodes import PlannedSubtask, RoutePlanner, SceneTargets, describe, plan_episode
from ._furniture import SceneObject, furnish
from ._layout import generate_apartment
from ._mesh import SceneMesh, build_scene_mesh
from ._render import Camera, intrinsics_from_hfov, look_pose, render
from ._stations import StationGraph, build_navmap, place_stations
from ._viewpoints import object_viewpoints
from ._writer import write_jpeg, write_json, write_jsonl, write_npz, write_png, write_table

_STAGE_LAYOUT, _STAGE_VIEWPOINTS, _STAGE_EPISODES, _STAGE_NOVEL = 0, 1, 2, 3


@dataclass(frozen=True)
class SceneSummary:
    scene_id: str
    objects: int
    categories: int
    stations: int
    frames: int
    episodes: int


def view_yaws(config: SynthConfig) -> np.ndarray:
    """Yaws (degrees) of a station's views, ``view_step_deg`` apart and centred on 0 (+z)."""
    return (np.arange(config.views_per_station) - (config.views_per_station - 1) / 2.0) * config.view_step_deg


def _record_frames(
    scene_dir: Path, mesh: SceneMesh, stations: StationGraph, config: SynthConfig, object_count: int
) -> tuple[list[dict], dict[int, set[int]]]:
    """Render and write every station's views; frame rows and, per instance, the stations that see it well."""
    fx, fy, cx, cy = intrinsics_from_hfov(config.width, config.height, config.hfov_deg)
    for folder in (schema.RGB_DIR, schema.DEPTH_DIR, schema.INSTANCES_DIR):
        (scene_dir / folder).mkdir(parents=True, exist_ok=True)
    min_pixels = config.station_sight_fraction * config.width * config.height
    rows, seen_from = [], {}
    for station_id, position in enumerate(stations.positions):
        eye = position + np.array([0.0, config.camera_height, 0.0])
        best = np.zeros(object_count + 1, dtype=np.int64)
        for view, yaw in enumerate(view_yaws(config)):
            frame_id = station_id * config.views_per_station + view
            pose = look_pose(eye, float(yaw), config.pitch_deg)
            image = render(mesh, Camera(pose, fx, fy, cx, cy, config.width, config.height), config.max_depth)
            names = {
                kind: f"{kind}/{frame_id:06d}.{ext}"
                for kind, ext in (
                    (schema.RGB_DIR, "jpg"),
                    (schema.DEPTH_DIR, "png"),
                    (schema.INSTANCES_DIR, "png"),
                )
            }
            write_jpeg(scene_dir / names[schema.RGB_DIR], image.rgb, config.jpeg_quality)
            write_png(scene_dir / names[schema.DEPTH_DIR], image.depth_mm)
            write_png(scene_dir / names[schema.INSTANCES_DIR], image.instances)
            best = np.maximum(best, np.bincount(image.instances.ravel(), minlength=object_count + 1))
            rows.append(
                {
                    "frame_id": frame_id,
                    "station_id": station_id,
                    "rgb": names[schema.RGB_DIR],
                    "depth": names[schema.DEPTH_DIR],
                    "instances": names[schema.INSTANCES_DIR],
                    "pose": [float(v) for v in pose.ravel()],
                    "fx": fx,
                    "fy": fy,
                    "cx": cx,
                    "cy": cy,
                    "width": config.width,
                    "height": config.height,
                    "depth_scale": 1000.0,
                }
            )
        for instance_id in np.flatnonzero(best[1:] >= min_pixels) + 1:
            seen_from.setdefault(int(instance_id), set()).add(station_id)
    return rows, seen_from


def _goal_image(
    path: Path,
    mesh: SceneMesh,
    target: SceneObject,
    viewpoints: np.ndarray,
    fractions: np.ndarray,
    config: SynthConfig,
    rng: np.random.Generator,
) -> None:
    """A picture of the target from one of its best viewpoints, looking at its centre."""
    best = np.argsort(-fractions, kind="stable")[:5]
    viewpoint = viewpoints[best[int(rng.integers(len(best)))]]
    eye = viewpoint + np.array([0.0, config.camera_height, 0.0])
    offset = target.center - eye
    yaw = np.degrees(np.arctan2(offset[0], offset[2]))
    pitch = np.clip(np.degrees(np.arctan2(offset[1], np.hypot(offset[0], offset[2]))), -60.0, 15.0)
    fx, fy, cx, cy = intrinsics_from_hfov(config.width, config.height, config.goal_hfov_deg)
    camera = Camera(look_pose(eye, float(yaw), float(pitch)), fx, fy, cx, cy, config.width, config.height)
    write_jpeg(path, render(mesh, camera, config.max_depth).rgb, config.jpeg_quality)


def _subtask_json(planned: PlannedSubtask, image: str | None) -> dict:
    goal: dict = {"type": planned.goal_type, "category": planned.category}
    if planned.text is not None:
        goal["text"] = planned.text
    if image is not None:
        goal["image"] = image
    return {
        "goal": goal,
        "target_ids": list(planned.target_ids),
        "viewpoints": [[round(float(v), 3) for v in point] for point in planned.viewpoints],
        "route": list(planned.route),
    }


def write_scene(
    scene_dir: Path,
    mesh: SceneMesh,
    navmap: NavMap,
    stations: StationGraph,
    objects: list[SceneObject],
    config: SynthConfig,
) -> dict[int, set[int]]:
    """Write a scene's nav map, stations, objects and rendered frames; return, per instance id, the
    stations whose views show it (``_record_frames``)."""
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
                "description": describe(o, objects),
            }
            for o in objects
        ],
        schema.OBJECTS_SCHEMA,
    )
    frame_rows, seen_from = _record_frames(scene_dir, mesh, stations, config, len(objects))
    write_table(scene_dir / schema.FRAMES_PARQUET, frame_rows, schema.FRAMES_SCHEMA)
    return seen_from


def synthesize_scene(out_dir: Path, scene_index: int, config: SynthConfig) -> tuple[list[dict], SceneSummary]:
    """Generate, render and write one scene; its episode lines and a summary."""
    scene_id = f"s{scene_index}"
    scene_dir = out_dir / schema.SCENES_DIR / scene_id
    scene_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([config.seed, scene_index, _STAGE_LAYOUT])
    apartment = generate_apartment(rng)
    novel = frozenset(config.novel_categories)
    novel_rng = np.random.default_rng([config.seed, scene_index, _STAGE_NOVEL])
    objects = furnish(apartment, rng, novel_rng, novel, config.novel_probability)
    mesh = build_scene_mesh(list(apartment.surfaces) + [o.surface() for o in objects])
    navmap = build_navmap(apartment, objects, config)
    stations = place_stations(apartment, navmap, config)

    seen_from = write_scene(scene_dir, mesh, navmap, stations, objects, config)

    view_rng = np.random.default_rng([config.seed, scene_index, _STAGE_VIEWPOINTS])
    viewpoints, fractions = {}, {}
    for obj in objects:
        positions, fraction = object_viewpoints(mesh, navmap, obj, config, view_rng)
        if len(positions):
            viewpoints[obj.instance_id], fractions[obj.instance_id] = positions, fraction
    targets = SceneTargets(objects, stations, viewpoints, fractions, seen_from)
    if not any(seen_from.get(i) for i in viewpoints):
        raise RuntimeError(f"scene {scene_id}: no object has both viewpoints and a station that sees it")

    episode_rng = np.random.default_rng([config.seed, scene_index, _STAGE_EPISODES])
    planner = RoutePlanner(stations)
    by_id = {o.instance_id: o for o in objects}
    (out_dir / schema.GOALS_DIR).mkdir(exist_ok=True)
    lines = []
    for episode_index in range(config.episodes_per_scene):
        episode_id = f"{scene_id}-e{episode_index}"
        start = int(episode_rng.integers(len(stations.positions)))
        count = int(episode_rng.integers(config.subtasks_min, config.subtasks_max + 1))
        plan = plan_episode(
            targets,
            planner,
            start,
            count,
            episode_rng,
            novel_categories=novel,
            novel_fraction=config.novel_goal_fraction,
        )
        subtasks = []
        for k, planned in enumerate(plan):
            image = None
            if planned.image_target is not None:
                image = f"{schema.GOALS_DIR}/{episode_id}-{k}.jpg"
                target = planned.image_target
                _goal_image(
                    out_dir / image,
                    mesh,
                    by_id[target],
                    viewpoints[target],
                    fractions[target],
                    config,
                    episode_rng,
                )
            subtasks.append(_subtask_json(planned, image))
        lines.append(
            {"episode_id": episode_id, "scene": scene_id, "start_station": start, "subtasks": subtasks}
        )
    summary = SceneSummary(
        scene_id,
        len(objects),
        len({o.category for o in objects}),
        len(stations.positions),
        len(stations.positions) * len(view_yaws(config)),
        len(lines),
    )
    return lines, summary


def synthesize(
    out_dir: str | Path,
    config: SynthConfig,
    *,
    overwrite: bool = False,
    progress: Callable[[SceneSummary], None] | None = None,
) -> Path:
    """Write a synthetic format-v1 dataset to ``out_dir`` and return its path.

    Refuses a non-empty folder unless ``overwrite``, which first removes a previous
    dataset there (only a folder holding a dataset.json is removed)."""
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise FileExistsError(f"{out} is not empty (use overwrite to replace a dataset there)")
        if not (out / schema.DATASET_JSON).is_file():
            raise FileExistsError(f"{out} is not empty and holds no {schema.DATASET_JSON}; not removing it")
        for name in (schema.SCENES_DIR, schema.GOALS_DIR):
            shutil.rmtree(out / name, ignore_errors=True)
        for name in (schema.DATASET_JSON, schema.EPISODES_JSONL):
            (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    episodes, scene_ids = [], []
    for scene_index in range(config.scenes):
        lines, summary = synthesize_scene(out, scene_index, config)
        episodes += lines
        scene_ids.append(summary.scene_id)
        if progress is not None:
            progress(summary)
    write_jsonl(out / schema.EPISODES_JSONL, episodes)
    write_json(
        out / schema.DATASET_JSON,
        {
            "format": schema.FORMAT_NAME,
            "version": schema.FORMAT_VERSION,
            "name": config.name,
            "success_distance": config.success_distance,
            "scenes": scene_ids,
            "camera_height": config.camera_height,
            "license": "CC0-1.0",
            "source": f"msgnav-replay synth, seed {config.seed}",
        },
    )
    return out
