"""What the agent has observed of a scene during one episode (DESIGN.md section 4): the stations' recorded
views replayed into the scene graph (M3DSG, paper 3.2) and the explored map (paper 3.3), once per station.
Lifelong: all of it persists across the episode's subtasks.

A recorded frame enters the replay here, through the perception plugin's sensor model
(``perception.observe``: depth noise, pose drift), once: the graph, the explored map (frontiers, the VVD's
occluders) and every later look at the frame (AVU re-detection, prompt images) see the same observed frame.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

from ..config import MSGNavConfig, with_room_source
from ..dataset import DatasetInfo, Frame, FrameRecord, Scene
from ..graph import GraphBuilder, LiftedFrame
from ..navigation import ExploredMap, FrameContribution
from ..perception import RoomRecogniser, initial_vocabulary, load_perception, observe, perception_source
from ..vlm import provider_info
from ._ground_truth import visible_instances
from ._replay_cache import CONTRIBUTION, INSTANCES, LIFTED, Codec, ReplayCache, frame_work_key


def views_of_last_stations(scene: Scene, path_stations: Sequence[int], count: int) -> list[int]:
    """Frame ids of the last ``count`` distinct stations of a path, oldest first (the verification views)."""
    stations: list[int] = []
    for station in reversed(path_stations):
        if station not in stations:
            stations.append(station)
        if len(stations) == count:
            break
    return [r.frame_id for s in reversed(stations) for r in scene.frames_by_station.get(s, [])]


def resolve_rooms(config: MSGNavConfig) -> MSGNavConfig:
    """``config`` with ``perception.rooms`` resolved for its model (``config.with_room_source``: what the
    model declares, ``sees_ground_truth``, decides the default)."""
    if config.perception.rooms is not None:
        return config
    return with_room_source(config, provider_info(config.vlm.model).sees_ground_truth)


RECORDED_INCLUSION_RADIUS = 3.5
"""``graph.inclusion_radius`` on a recorded dataset when unset (m): the public code's ``obj_include_dist``."""


def is_procedural(info: DatasetInfo) -> bool:
    """Whether a dataset was made by this project's generator (``datasets synth``: its ``source`` says so),
    not recorded (an imported scan, GOAT-Bench scenes, one's own data)."""
    return (info.source or "").startswith("msgnav-replay synth")


def resolve_admission(config: MSGNavConfig, info: DatasetInfo) -> MSGNavConfig:
    """``config`` with ``graph.inclusion_radius`` resolved for the dataset when unset: none on a procedural
    dataset (its views are clean to ``graph.depth_max``), :data:`RECORDED_INCLUSION_RADIUS` on a recorded one,
    where far detections are the noisiest (a copy; ``config`` is not changed)."""
    if config.graph.inclusion_radius is not None or is_procedural(info):
        return config
    graph = dataclasses.replace(config.graph, inclusion_radius=RECORDED_INCLUSION_RADIUS)
    return dataclasses.replace(config, graph=graph)


def scene_vocabulary(scene: Scene, background: Sequence[str]) -> list[str]:
    """The categories of the scene's annotated objects, sorted, background categories left out (the
    ``scene`` initial vocabulary: ground truth of what the scene holds)."""
    return sorted({o.category for o in scene.objects.values()} - set(background))


def graph_builder(config: MSGNavConfig, perception, scene: Scene | None = None) -> GraphBuilder:
    """The graph builder of a resolved ``config`` over ``perception``, from the initial vocabulary
    (``graph.initial_vocabulary``: ScanNet-200, or the ``scene``'s own categories, which needs ``scene``)."""
    rooms = config.perception
    if config.graph.initial_vocabulary == "scene":
        if scene is None:
            raise ValueError("graph.initial_vocabulary=scene needs the scene")
        vocabulary = scene_vocabulary(scene, config.graph.background_categories)
    else:
        vocabulary = initial_vocabulary()
    return GraphBuilder(
        config.graph,
        perception,
        vocabulary,
        rooms=rooms.rooms,
        room_recogniser=RoomRecogniser(rooms.room_types, rooms.room_margin),
    )


class ReplayWorld:
    """The scene graph and explored map grown from the views of the stations observed so far."""

    def __init__(
        self,
        scene: Scene,
        config: MSGNavConfig,
        *,
        track_visibility: bool = False,
        replay_cache: ReplayCache | None = None,
        dataset_hash: str | None = None,
    ):
        """``config``'s rooms are resolved here if they are not yet (:func:`resolve_rooms`).

        Args:
            replay_cache: where a frame's work is reused from (``_replay_cache``); None computes it.
            dataset_hash: the dataset's content hash, part of the replay cache's keys (needed with it).
        """
        config = resolve_rooms(config)
        self.scene = scene
        self.config = config
        self.perception = load_perception(config.perception.plugin, config.perception, scene)
        self.builder = graph_builder(config, self.perception, scene)
        self.explored = ExploredMap(scene.navmap, config.navigation)
        self.observed_stations: set[int] = set()
        self.frames_seen: list[int] = []
        """Integrated frames, in the order they were observed."""
        self.track_visibility = track_visibility
        self.visible_instances: dict[int, frozenset[int]] = {}
        """Ground-truth instances each observed frame shows (``track_visibility``: for a provider that sees
        ground truth, where a target can be seen)."""
        if replay_cache is not None and dataset_hash is None:
            raise ValueError("a replay cache needs the dataset's content hash")
        self.replay_cache = replay_cache
        self._frame_key_material = {
            "dataset": dataset_hash,
            "scene": scene.scene_id,
            "perception": dataclasses.asdict(config.perception),
            "plugin": dataclasses.asdict(perception_source(config.perception.plugin)),
        }
        """What every frame's work is a function of besides the frame (the replay cache's key)."""
        self._graph_material = dataclasses.asdict(config.graph)
        self._explored_material = {
            "navigation": dataclasses.asdict(config.navigation),
            "grid": {"origin": self.explored.origin.tolist(), "shape": list(self.explored.shape)},
        }

    @property
    def graph(self):
        return self.builder.graph

    def load_frame(self, frame_id: int) -> Frame:
        """A recorded frame as the agent's sensor observed it (the plugin's noise is seeded per frame, so a
        frame read again is the same observed frame)."""
        return observe(self.perception, self.scene.load_frame(frame_id))

    def observe(self, station_id: int) -> list[int]:
        """Integrate a station's views into the graph and explored map (once per station); its frame ids.

        Raises:
            DatasetError: a view's image cannot be read (named): nothing of the station is integrated, so
                every subtask that reaches it fails, and with them the episode, rather than replaying a
                world with a view silently missing.
        """
        records = self.scene.frames_by_station.get(station_id, [])
        if station_id in self.observed_stations:
            return [record.frame_id for record in records]
        work = [self._frame_work(record) for record in records]  # every image read before anything is added
        self.observed_stations.add(station_id)
        for record, (lifted, contribution, visible) in zip(records, work, strict=True):
            self.builder.add_lifted(record.frame_id, lambda lifted=lifted: lifted)
            self.explored.add(record, contribution)
            self.frames_seen.append(record.frame_id)
            if visible is not None:
                self.visible_instances[record.frame_id] = visible
        return [record.frame_id for record in records]

    def _frame_work(
        self, record: FrameRecord
    ) -> tuple[LiftedFrame, FrameContribution, frozenset[int] | None]:
        """A frame's lifted detections, explored-map contribution and (``track_visibility``) visible
        instances: reused from the replay cache, else computed from the frame, read only then."""
        frame = functools.cache(lambda: self.load_frame(record.frame_id))
        vocabulary = list(self.builder.graph.vocabulary)
        lifted = self._reuse(
            "lifted",
            record,
            LIFTED,
            lambda: self.builder.lift_frame(frame()),
            graph=self._graph_material,
            vocabulary=vocabulary,
        )
        contribution = self._reuse(
            "explored",
            record,
            CONTRIBUTION,
            lambda: self.explored.contribution(frame()),
            **self._explored_material,
        )
        visible = None
        if self.track_visibility:
            visible = self._reuse("visible", record, INSTANCES, lambda: self._visible(frame()))
        return lifted, contribution, visible

    def _visible(self, frame: Frame) -> frozenset[int] | None:
        if frame.instances is None:
            return None
        return visible_instances(frame.instances, self.config.perception.min_mask_pixels)

    def _reuse(
        self, kind: str, record: FrameRecord, codec: Codec, compute: Callable[[], Any], **material: Any
    ) -> Any:
        if self.replay_cache is None:
            return compute()
        key = frame_work_key(kind, frame=record.frame_id, **self._frame_key_material, **material)
        return self.replay_cache.fetch(key, codec, compute)

    def frames_showing(self, instance_ids: set[int]) -> list[int]:
        """Observed frames whose instance image shows one of ``instance_ids`` (needs ``track_visibility``)."""
        return [f for f in self.frames_seen if self.visible_instances.get(f, frozenset()) & instance_ids]
