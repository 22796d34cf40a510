"""What the agent has observed of a scene during one episode (DESIGN.md section 4): the stations' recorded
views replayed into the scene graph (M3DSG, paper 3.2) and the explored map (paper 3.3), once per station.
Lifelong: all of it persists across the episode's subtasks.

A recorded frame enters the replay here, through the perception plugin's sensor model
(``perception.observe``: depth noise, pose drift), once: the graph, the explored map (frontiers, the VVD's
occluders) and every later look at the frame (AVU re-detection, prompt images) see the same observed frame.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

from ..config import MSGNavConfig, with_room_source
from ..dataset import DatasetInfo, Frame, Scene
from ..graph import GraphBuilder
from ..navigation import ExploredMap
from ..perception import RoomRecogniser, initial_vocabulary, load_perception, observe
from ..vlm import provider_info
from ._ground_truth import visible_instances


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

    def __init__(self, scene: Scene, config: MSGNavConfig, *, track_visibility: bool = False):
        """``config``'s rooms are resolved here if they are not yet (:func:`resolve_rooms`)."""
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
        frames = [self.load_frame(record.frame_id) for record in records]
        self.observed_stations.add(station_id)
        for record, frame in zip(records, frames, strict=True):
            self.builder.add_frame(frame)
            self.explored.integrate(frame)
            self.frames_seen.append(record.frame_id)
            if self.track_visibility and frame.instances is not None:
                self.visible_instances[record.frame_id] = visible_instances(
                    frame.instances, self.config.perception.min_mask_pixels
                )
        return [record.frame_id for record in records]

    def frames_showing(self, instance_ids: set[int]) -> list[int]:
        """Observed frames whose instance image shows one of ``instance_ids`` (needs ``track_visibility``)."""
        return [f for f in self.frames_seen if self.visible_instances.get(f, frozenset()) & instance_ids]
