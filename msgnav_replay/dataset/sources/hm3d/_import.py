"""``import_goat_hm3d``: GOAT-Bench episodes on HM3D scenes -> one format-v1 dataset through the pipeline.

:func:`open_goat_hm3d` reads and checks every episode file of the split and locates every scene's files
before anything is converted. Then, one scene at a time (:func:`scene_sources`):

- the render mesh with the instance id of each triangle (``_scene``), shaded by its textures;
- objects: every instance painted on the mesh, with its box in the y-up world; its category is that of
  the GOAT goal naming it (GOAT's mapped name), else semantic.txt's raw one, its description the goal's
  ``lang_desc``; no room (semantic.txt gives only a region number);
- storeys: HM3D buildings have several floors and a nav map holds one, so the episodes are grouped by
  their start's height (a gap of more than STOREY_GAP begins a storey) and each storey becomes a dataset
  scene (``<hash>``, or ``<hash>-floor<k>`` counted from the lowest when there are several) whose nav map
  is built from the mesh at the floor found near its starts;
- episodes (id ``<hash>-<index>``: goat-bench replaces ``episode_id`` by the index in its file) keep their
  subtasks in order: object goals target the instances of their category (and children categories) that have
  view points on the storey's floor, as GOAT-Bench keeps only instances with view points (the others counted),
  description and image goals their instance; goal viewpoints are the goals' view points (children categories'
  too, as goat-bench measures success to them) on the storey's floor, at its height; image goals are rendered
  from the goal's own camera. Dropped and counted: episodes goat-bench drops on load (a description over 55
  words), and subtasks whose description is null, whose goals have no view points, whose view points all lie
  on another floor or whose targets are painted nowhere on the mesh; episodes left with no subtask.
"""

from __future__ import annotations

import functools
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal
from zlib import crc32

import numpy as np

from ...build import (
    BuildError,
    BuildSummary,
    BuildUnit,
    FrameEvents,
    GivenEpisode,
    GivenSubtask,
    ObjectAnnotation,
    SceneSource,
    SourceError,
    UnitResult,
    build_units,
    is_structure,
    navmap_from_mesh,
)
from ._config import GoatHM3DConfig
from ._files import HM3DSceneFiles, find_scene_files, scene_hash
from ._goat import GoatContent, GoatEpisode, read_goat_split, split_folder
from ._instances import instance_boxes
from ._scene import HM3DScene, load_hm3d_scene
from ._targets import exceeds_description_limit, goals_by_instance, object_id_mismatches, resolve_subtask

STOREY_GAP = 1.0
"""Episode starts whose heights (sorted) are further apart than this stand on different storeys (m)."""
STOREY_TOLERANCE = 0.5
"""A start or view point is on a storey's floor when within this height of it (m)."""
_LISTED = 5
"""Examples listed in a note."""


@dataclass(frozen=True)
class GoatScene:
    """One HM3D scene's GOAT episodes and its files."""

    scene_hash: str
    scene_id: str
    """As the episodes name it, normalised (``hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb``)."""
    content: GoatContent
    """The episode file its episodes and goals come from."""
    episodes: tuple[GoatEpisode, ...]
    files: HM3DSceneFiles


def _hash_of(scene: str) -> str:
    """A scene named by hash, folder name or scene id: ``00800-TEEsavR23oF`` -> ``TEEsavR23oF``."""
    return scene_hash(scene).rpartition("-")[2]


def open_goat_hm3d(
    scenes_root: Path, goat_dir: Path, split: str, scenes: Sequence[str] | None = None
) -> list[GoatScene]:
    """Every scene with episodes in the split (only ``scenes`` when given: hashes or ``00800-<hash>``), in
    hash order, with its files found under ``scenes_root``; a :class:`SourceError` (or the reader's
    ``DatasetError``) naming the file for anything missing or malformed."""
    if not scenes_root.is_dir():
        raise SourceError(scenes_root, "not a folder (the HM3D scenes, e.g. data/scene_datasets)")
    folder = split_folder(goat_dir, split)
    wanted = {_hash_of(scene) for scene in scenes} if scenes else None
    by_scene: dict[str, tuple[GoatContent, list[GoatEpisode]]] = {}
    for content in read_goat_split(folder, wanted):
        for episode in content.episodes:
            first, episodes = by_scene.setdefault(episode.scene_hash, (content, []))
            if first is not content:
                raise SourceError(
                    content.path, f"episodes of scene {episode.scene_hash} are also in {first.path}"
                )
            episodes.append(episode)
    missing = sorted((wanted or set()) - set(by_scene))
    if missing:
        raise SourceError(folder, f"no episodes for scene {missing[0]}")
    opened = []
    for name in sorted(by_scene):
        content, episodes = by_scene[name]
        files = find_scene_files(scenes_root, episodes[0].scene_id)
        files.reject_lfs_pointers()
        for path, kind in ((files.semantic_glb, "semantic.glb"), (files.semantic_txt, "semantic.txt")):
            if path is None:
                raise SourceError(
                    files.render_glbs[0].parent / f"{name}.{kind}",
                    "missing (GOAT's targets are HM3D-Sem v0.2 instances: hm3d-<split>-semantic-annots-v0.2)",
                )
        opened.append(GoatScene(name, episodes[0].scene_id, content, tuple(episodes), files))
    return opened


def scene_objects(scene: HM3DScene, goat: GoatScene) -> tuple[ObjectAnnotation, ...]:
    """One object per instance painted on the mesh (ascending id): box of its triangles, category and
    description from the GOAT goal naming it, else semantic.txt's category; structure is never a goal."""
    goals = goals_by_instance(goat.content, goat.scene_id)
    boxes = instance_boxes(scene.render_mesh.vertices, scene.render_mesh.triangles, scene.triangle_ids)
    objects = []
    for instance_id, box in boxes.items():
        goal = goals.get(instance_id)
        category = goal.object_category if goal else scene.table.instances[instance_id].category
        objects.append(
            ObjectAnnotation(
                instance_id=instance_id,
                category=category,
                room=None,
                bbox_min=box.bbox_min,
                bbox_max=box.bbox_max,
                targetable=not is_structure(category),
                description=goal.lang_desc if goal else None,
            )
        )
    return tuple(objects)


def storeys(heights: np.ndarray) -> list[np.ndarray]:
    """Indices of the heights on each storey, lowest first: sorted, a new storey wherever consecutive
    heights differ by more than STOREY_GAP."""
    order = np.argsort(heights, kind="stable")
    breaks = np.flatnonzero(np.diff(heights[order]) > STOREY_GAP) + 1
    return [np.sort(group) for group in np.split(order, breaks)]


@dataclass
class _Dropped:
    """What was left out of a scene, by reason."""

    episodes: Counter
    subtasks: Counter
    instances: set[int]
    """Instances of object goals' categories painted on the mesh but no target: no view point on the
    floor."""

    def notes(self) -> list[str]:
        notes = [f"{n} episodes dropped: {why}" for why, n in sorted(self.episodes.items())] + [
            f"{n} subtasks dropped: {why}" for why, n in sorted(self.subtasks.items())
        ]
        if self.instances:
            listed = ", ".join(str(i) for i in sorted(self.instances)[:_LISTED])
            more = " ..." if len(self.instances) > _LISTED else ""
            notes.append(
                f"{len(self.instances)} instances of object goals' categories are no target: no view point "
                f"on the episode's floor (instance {listed}{more})"
            )
        return notes


def given_subtask(
    goat: GoatScene,
    episode: GoatEpisode,
    index: int,
    scene: HM3DScene,
    objects: dict[int, ObjectAnnotation],
    floor_y: float,
    dropped: _Dropped,
) -> GivenSubtask | str:
    """Subtask ``index`` of the episode on a storey whose floor is at ``floor_y``, or why it is dropped.
    An object goal targets the instances with a view point on the floor (as GOAT-Bench keeps only
    instances with view points); the category's other instances are counted in ``dropped``."""
    resolved = resolve_subtask(goat.content, episode, index, scene.table)
    if resolved.goal_type == "description" and resolved.text is None:
        return "its description text is null"
    if len(resolved.viewpoints) == 0:
        return "its goals have no view points"
    kept = np.abs(resolved.viewpoints[:, 1] - floor_y) <= STOREY_TOLERANCE
    on_floor = resolved.viewpoints[kept]
    if len(on_floor) == 0:
        return "its view points are on another floor than the episode's start"
    if resolved.goal_type == "object":
        viewed = {int(i) for i in resolved.viewpoint_targets[kept]}
        targets = tuple(i for i in sorted(viewed) if i in objects)
        dropped.instances.update(
            i for i, o in objects.items() if o.category == resolved.category and i not in viewed
        )
    else:
        targets = tuple(i for i in resolved.target_ids if i in objects)
    if not targets:
        return "its targets are painted nowhere on the mesh"
    return GivenSubtask(
        goal_type=resolved.goal_type,
        category=resolved.category if resolved.goal_type == "object" else objects[targets[0]].category,
        target_ids=targets,
        viewpoints=np.column_stack([on_floor[:, 0], np.full(len(on_floor), floor_y), on_floor[:, 2]]),
        text=resolved.text,
        image_camera=resolved.image_goal.camera() if resolved.image_goal is not None else None,
    )


def _storey_episodes(
    goat: GoatScene,
    episodes: Sequence[GoatEpisode],
    scene: HM3DScene,
    objects: dict[int, ObjectAnnotation],
    floor_y: float,
    dropped: _Dropped,
) -> list[GivenEpisode]:
    """The episodes of one storey with the subtasks they keep (what is left out counted in ``dropped``)."""
    given = []
    for episode in episodes:
        if abs(episode.start_position[1] - floor_y) > STOREY_TOLERANCE:
            dropped.episodes["their start is off the floor found near the storey's starts"] += 1
            continue
        subtasks = []
        for k in range(len(episode.tasks)):
            subtask = given_subtask(goat, episode, k, scene, objects, floor_y, dropped)
            if isinstance(subtask, str):
                dropped.subtasks[subtask] += 1
            else:
                subtasks.append(subtask)
        if not subtasks:
            dropped.episodes["no subtask left"] += 1
            continue
        episode_id = f"{goat.scene_hash}-{episode.index}"
        start = episode.start_position[[0, 2]]
        given.append(GivenEpisode(episode_id, start, episode.start_yaw_deg, tuple(subtasks)))
    return given


def scene_sources(goat: GoatScene, config: GoatHM3DConfig) -> list[SceneSource]:
    """Load one scene and hand it over as one source per storey with episodes left (the scene's notes on
    the first)."""
    scene = load_hm3d_scene(goat.files, config.texture_filter)
    mesh = scene.scene_mesh()
    objects = scene_objects(scene, goat)
    by_id = {o.instance_id: o for o in objects}
    kept = [e for e in goat.episodes if not exceeds_description_limit(goat.content, e)]
    dropped = _Dropped(Counter(), Counter(), set())
    if len(kept) < len(goat.episodes):
        dropped.episodes["a description has more than 55 words (goat-bench drops them)"] = len(
            goat.episodes
        ) - len(kept)
    groups = storeys(np.array([e.start_position[1] for e in kept])) if kept else []
    storey_scenes = []
    for storey, members in enumerate(groups):
        heights = [kept[i].start_position[1] for i in members]
        navmap = navmap_from_mesh(mesh, config, floor_near=float(np.median(heights)))
        members_episodes = [kept[i] for i in members]
        episodes = _storey_episodes(goat, members_episodes, scene, by_id, navmap.floor_y, dropped)
        if episodes:
            scene_id = goat.scene_hash if len(groups) == 1 else f"{goat.scene_hash}-floor{storey}"
            storey_scenes.append((scene_id, navmap, episodes))
    notes = _mismatch_notes(goat, scene) + dropped.notes()
    if not storey_scenes:
        raise BuildError(
            f"scene {goat.scene_hash}: no episode left ({'; '.join(notes) or 'none in the file'})"
        )
    return [
        SceneSource(
            scene_id=scene_id,
            mesh=mesh,
            objects=objects,
            stream=crc32(scene_id.encode()),
            navmap=navmap,
            notes=(*(notes if k == 0 else ()), f"floor at height {navmap.floor_y:.2f} m"),
            episodes=tuple(episodes),
            dropped_targets=len(dropped.instances) if k == 0 else 0,
        )
        for k, (scene_id, navmap, episodes) in enumerate(storey_scenes)
    ]


def _mismatch_notes(goat: GoatScene, scene: HM3DScene) -> list[str]:
    mismatches = object_id_mismatches(goat.content, scene.table)
    if not mismatches:
        return []
    listed = "; ".join(mismatches[:_LISTED]) + (" ..." if len(mismatches) > _LISTED else "")
    return [
        f"{len(mismatches)} goals' object_id names another category than semantic.txt ({listed}): "
        "episodes and scene from different HM3D-Sem versions?"
    ]


def import_goat_hm3d(
    scenes: Sequence[GoatScene],
    out_dir: str | Path,
    config: GoatHM3DConfig,
    *,
    overwrite: bool = False,
    workers: int | None = 1,
    progress: Callable[[UnitResult], None] | None = None,
    frame_events: FrameEvents | None = None,
    executor: Literal["local", "ray"] = "local",
    ray_address: str | None = None,
) -> BuildSummary:
    """Convert opened scenes (:func:`open_goat_hm3d`) into a dataset at ``out_dir``, each scene a unit of a
    resumable build (``build_units``: ``workers`` scenes at once, each in its own process when more than
    one, or as Ray tasks on the cluster at ``ray_address`` with ``executor="ray"``; a scene converted
    before with the same settings is kept)."""
    units = [BuildUnit(goat.scene_hash, functools.partial(scene_sources, goat, config)) for goat in scenes]
    names = ", ".join(goat.scene_hash for goat in scenes)
    return build_units(
        out_dir,
        units,
        config,
        license="HM3D and GOAT-Bench terms of use (the scenes' and episodes' licences apply to this dataset)",
        origin=f"GOAT-Bench {config.split} episodes on HM3D scenes {names}, imported by msgnav-replay",
        overwrite=overwrite,
        workers=workers,
        progress=progress,
        frame_events=frame_events,
        executor=executor,
        ray_address=ray_address,
    )
