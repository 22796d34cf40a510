"""Incremental construction of the M3DSG: S_t = M(S_{t-1}, I_t) (paper 3.2, eq. 1-4).

A frame's path (it arrives as the sensor observed it: the replay applies the
perception plugin's ``observe`` once, where a frame enters): the plugin
detects objects of the current vocabulary, the detections get the frame's room
(``perception._rooms``: recognised from the frame, the plugin's ground truth, or
none, by ``PerceptionConfig.rooms``), the detections are lifted to world
points (``_lifting``), matched to the global objects and merged into them or
added as new ones (``_association``), and the frame's objects gain their
edges (``_edges``). Every ``merge_interval`` frames, rarely seen objects are
dropped and overlapping same-category objects merged (``_association``).

Bad input (no depth, all-zero depth, NaN pose, a mask of the wrong size, a
detection with no valid depth) is skipped and counted in ``warnings``.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Sequence

from ..config import GraphConfig, PerceptionConfig, RoomSource
from ..dataset import Frame
from ..perception import Detection, Perception, RoomRecogniser, extend_vocabulary, frame_room, with_rooms
from ._association import match_detections, merge_detections, merge_overlapping, stale_objects
from ._edges import add_frame_edges
from ._lifting import LiftedDetection, LiftedFrame, frame_problem, lift_detections
from ._m3dsg import SceneGraph

logger = logging.getLogger(__name__)


class GraphBuilder:
    """Builds a :class:`SceneGraph` frame by frame (``add_frame``) and re-detects stored frames
    (``redetect``, AVU)."""

    def __init__(
        self,
        config: GraphConfig,
        perception: Perception,
        vocabulary: Sequence[str],
        *,
        rooms: RoomSource = "observed",
        room_recogniser: RoomRecogniser | None = None,
        reference_overlap: bool = False,
    ):
        """Args:
        config: graph hyperparameters (variant, theta, voxel size, thresholds).
        perception: a plugin with ``detect(frame, vocabulary)``.
        vocabulary: the initial detection vocabulary (copied; AVU grows ``graph.vocabulary``).
        rooms: where the detections' rooms come from (``PerceptionConfig.rooms``, resolved).
        room_recogniser: recognises a frame's room for ``observed`` when the plugin does not (default: the
            embedded one with ``PerceptionConfig``'s room types).
        reference_overlap: match by the literal per-point nearest neighbour against every object (no
            bounding-box pre-check, no KD-tree); for benchmarks and tests only.
        """
        self.config = config
        self.perception = perception
        self.graph = SceneGraph(vocabulary=list(vocabulary))
        self.reference_overlap = reference_overlap
        self.rooms: RoomSource = rooms
        self.room_recogniser = room_recogniser or RoomRecogniser(
            PerceptionConfig.room_types, PerceptionConfig.room_margin
        )
        self.warnings: Counter[str] = Counter()
        """Skipped bad inputs by reason."""
        self.filtered: Counter[str] = Counter()
        """Detections dropped by design (too few points after denoising), by reason."""
        self.steps = 0
        """Frames given to ``add_frame`` so far."""
        self._integrated: set[int] = set()

    def add_frame(self, frame: Frame) -> list[int]:
        """Integrate one frame; returns the sorted ids of the graph objects detected in it (after
        association).

        A frame already integrated is not integrated again (its objects are returned)."""
        return self.add_lifted(frame.frame_id, lambda: self.lift_frame(frame))

    def lift_frame(self, frame: Frame) -> LiftedFrame:
        """What a frame brings before association: its detections of the current vocabulary, with rooms,
        lifted to world points. A function of the frame, the perception and graph configuration and the
        vocabulary alone (not of the graph), so a replay may reuse it (``replay._replay_cache``)."""
        problem = frame_problem(frame)
        if problem is not None:
            return LiftedFrame(problem=problem)
        return lift_detections(frame, self._detect(frame), self.config)

    def add_lifted(self, frame_id: int, lift: Callable[[], LiftedFrame]) -> list[int]:
        """:meth:`add_frame` of a frame whose :meth:`lift_frame` ``lift`` gives (asked only when the frame
        is not yet integrated)."""
        self.steps += 1
        if frame_id in self._integrated:
            return self.objects_in_frame(frame_id)
        lifted = lift()
        if lifted.problem is not None:
            self._warn(lifted.problem, frame_id)
            return []
        self._count(lifted, frame_id)
        object_ids = self._associate(frame_id, lifted.detections, already_detected=set())
        self._mark_integrated(frame_id)
        if self.config.merge_interval > 0 and self.steps % self.config.merge_interval == 0:
            remap = self.consolidate()
            object_ids = sorted({remap.get(i, i) for i in object_ids} & set(self.graph.objects))
        return object_ids

    def redetect(self, frame: Frame, categories: Sequence[str]) -> list[int]:
        """Adaptive Vocabulary Update: add ``categories`` to the vocabulary, detect them again in ``frame``
        and integrate what is found (new objects, edges with the frame's other objects). Returns the sorted
        ids of the objects of those categories detected in the frame."""
        extend_vocabulary(self.graph.vocabulary, list(categories))
        wanted = {category.strip() for category in categories}
        problem = frame_problem(frame)
        if problem is not None:
            self._warn(problem, frame.frame_id)
            return []
        detections = [d for d in self._detect(frame) if d.category in wanted]
        lifted = lift_detections(frame, detections, self.config)
        self._count(lifted, frame.frame_id)
        already = set(self.objects_in_frame(frame.frame_id))
        object_ids = self._associate(frame.frame_id, lifted.detections, already_detected=already)
        self._mark_integrated(frame.frame_id)
        return object_ids

    def _detect(self, frame: Frame) -> list[Detection]:
        """The plugin's detections of the current vocabulary, with their rooms by ``rooms``: the frame's
        room (recognised over all of them) for ``observed``, the plugin's for ``ground-truth``, none for
        ``none``."""
        detections = self.perception.detect(frame, list(self.graph.vocabulary))
        room = (
            frame_room(self.perception, self.room_recogniser, frame, detections)
            if self.rooms == "observed"
            else None
        )
        return with_rooms(detections, self.rooms, room)

    def objects_in_frame(self, frame_id: int) -> list[int]:
        """Sorted ids of the objects detected in a frame."""
        return sorted(i for i, obj in self.graph.objects.items() if frame_id in obj.boxes)

    def consolidate(self) -> dict[int, int]:
        """Periodic clean-up: drop old objects with fewer than ``min_detections`` detections, then merge
        pairs of same-category objects whose overlap (either direction) is at least ``merge_overlap`` into
        the lower id. Returns {removed id: surviving id} for merged objects."""
        for object_id in stale_objects(self.graph.objects, self.steps, self.config):
            self.graph.remove_object(object_id)
        return merge_overlapping(self.graph, self.config)

    def _associate(
        self, frame_id: int, lifted: Sequence[LiftedDetection], already_detected: set[int]
    ) -> list[int]:
        """Associate and merge a frame's lifted detections, then add the frame's edges; the ids detected."""
        targets = match_detections(lifted, self.graph.objects, self.config, reference=self.reference_overlap)
        merged = merge_detections(
            self.graph,
            lifted,
            targets,
            frame_id=frame_id,
            step=self.steps,
            already_detected=already_detected,
            config=self.config,
        )
        detected = set(merged)
        add_frame_edges(self.graph, sorted(detected | already_detected), frame_id, self.config)
        return sorted(detected)

    def _count(self, lifted: LiftedFrame, frame_id: int) -> None:
        """Count the detections that did not lift: bad input in ``warnings``, by design in ``filtered``."""
        for reason in lifted.bad_input:
            self._warn(reason, frame_id)
        self.filtered.update(lifted.filtered)

    def _mark_integrated(self, frame_id: int) -> None:
        if frame_id not in self._integrated:
            self._integrated.add(frame_id)
            self.graph.frame_ids.append(frame_id)

    def _warn(self, reason: str, frame_id: int) -> None:
        self.warnings[reason] += 1
        log = logger.warning if self.warnings[reason] == 1 else logger.debug
        log("frame %s: %s (skipped; %d so far)", frame_id, reason, self.warnings[reason])
