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
from collections.abc import Sequence

from ..config import GraphConfig, PerceptionConfig, RoomSource
from ..dataset import Frame
from ..perception import Detection, Perception, RoomRecogniser, extend_vocabulary, frame_room, with_rooms
from ._association import match_detections, merge_detection, merge_overlapping, stale_objects
from ._edges import add_frame_edges
from ._lifting import LiftedDetection, frame_problem, lift_detection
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
        self.steps += 1
        if frame.frame_id in self._integrated:
            return self.objects_in_frame(frame.frame_id)
        observed = self._observed(frame)
        if observed is None:
            return []
        detections = self._detect(observed)
        object_ids = self._integrate(observed, detections, already_detected=set())
        self._mark_integrated(frame.frame_id)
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
        observed = self._observed(frame)
        if observed is None:
            return []
        detections = [d for d in self._detect(observed) if d.category in wanted]
        already = set(self.objects_in_frame(frame.frame_id))
        object_ids = self._integrate(observed, detections, already_detected=already)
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

    def _integrate(
        self, frame: Frame, detections: Sequence[Detection], already_detected: set[int]
    ) -> list[int]:
        """Lift, associate and merge a frame's detections, then add the frame's edges; the ids detected."""
        lifted = self._lift_all(frame, detections)
        targets = match_detections(lifted, self.graph.objects, self.config, reference=self.reference_overlap)
        detected: set[int] = set()
        for detection, target in zip(lifted, targets, strict=True):
            object_id = merge_detection(
                self.graph,
                detection,
                target,
                frame_id=frame.frame_id,
                step=self.steps,
                already_detected=already_detected,
                config=self.config,
            )
            detected.add(object_id)
        add_frame_edges(self.graph, sorted(detected | already_detected), frame.frame_id, self.config)
        return sorted(detected)

    def _lift_all(self, frame: Frame, detections: Sequence[Detection]) -> list[LiftedDetection]:
        """The detections that lift; the others counted (bad input in ``warnings``, by design in
        ``filtered``)."""
        lifted = []
        for detection in detections:
            result = lift_detection(frame, detection, self.config)
            if isinstance(result, LiftedDetection):
                lifted.append(result)
            elif result.bad_input:
                self._warn(result.reason, frame.frame_id)
            else:
                self.filtered[result.reason] += 1
        return lifted

    def _observed(self, frame: Frame) -> Frame | None:
        """The frame, or None (counted) when it cannot be lifted. Frames come already observed (the sensor
        model, ``perception.observe``, is applied once where a frame enters: the replay's world)."""
        problem = frame_problem(frame)
        if problem is not None:
            self._warn(problem, frame.frame_id)
            return None
        return frame

    def _mark_integrated(self, frame_id: int) -> None:
        if frame_id not in self._integrated:
            self._integrated.add(frame_id)
            self.graph.frame_ids.append(frame_id)

    def _warn(self, reason: str, frame_id: int) -> None:
        self.warnings[reason] += 1
        log = logger.warning if self.warnings[reason] == 1 else logger.debug
        log("frame %s: %s (skipped; %d so far)", frame_id, reason, self.warnings[reason])
