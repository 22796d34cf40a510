"""Room recognition per frame from what the frame shows (paper supplementary: "YOLO-World is applied for
object detection and room recognition"; the public code names each frame's room too).

A frame's room is recognised from its detections alone: each detected category votes for the room types it
is typical of, weighted by its mask area (:func:`recognise_room`). "Typical of" is the sentence-embedding
cosine between the category and the room type (the bundled all-MiniLM-L6-v2) with the general closeness of
words removed (:func:`room_affinity`). A plugin that recognises rooms itself (a detector prompted with room
types) supplies the frame's room instead, through an optional ``recognise_room(frame, detections)``
(:func:`frame_room`). The room is given to every detection of the frame; an object's room is the majority
over the frames that saw it (the graph's room votes).
"""

from __future__ import annotations

import dataclasses
import threading
from collections.abc import Sequence

import numpy as np

from ..config import RoomSource
from ..dataset import Frame
from ._types import Detection
from ._vocabulary import initial_vocabulary


def room_affinity(similarity: np.ndarray, room_bias: np.ndarray) -> np.ndarray:
    """a[r, c] = (s[r, c] - b[r]) - mean_r' (s[r', c] - b[r']): how much more category c points to room r
    than to the other room types, once each room type's closeness to words in general, b[r] (its mean
    cosine over a reference vocabulary), is taken off. ``similarity`` float [R, C], ``room_bias`` [R]."""
    shifted = similarity - room_bias[:, None]
    return shifted - shifted.mean(axis=0, keepdims=True)


def recognise_room(
    room_types: Sequence[str], affinity: np.ndarray, areas: np.ndarray, margin: float
) -> str | None:
    """The frame's room: r* = argmax_r score(r), score(r) = sum_i A_i a[r, c_i] / sum_i A_i over the frame's
    detections i (category c_i, mask area A_i, ``affinity`` float [R, N] has column i for detection i), or
    None when there is no detection or score(r*) - max_{r != r*} score(r) < ``margin`` (unsure). Ties go to
    the first room type."""
    areas = np.asarray(areas, dtype=np.float64)
    if len(room_types) == 0 or areas.size == 0 or areas.sum() <= 0:
        return None
    scores = affinity @ areas / areas.sum()
    order = np.argsort(-scores, kind="stable")
    if len(order) > 1 and scores[order[0]] - scores[order[1]] < margin:
        return None
    return room_types[int(order[0])]


class RoomRecogniser:
    """:func:`recognise_room` over sentence embeddings (``msgnav_plugins._text_embedding``: the shipped
    table for the initial vocabulary and the default room types, the model only for other texts), the room
    bias b taken over the initial vocabulary (ScanNet-200)."""

    def __init__(self, room_types: Sequence[str], margin: float):
        self.room_types = tuple(room_types)
        self.margin = margin
        self._lock = threading.Lock()
        self._bias: np.ndarray | None = None

    def __call__(self, detections: Sequence[Detection]) -> str | None:
        if not detections or not self.room_types:
            return None
        from msgnav_plugins._text_embedding import embed

        rooms = embed(self.room_types)
        with self._lock:
            if self._bias is None:
                self._bias = (rooms @ embed(initial_vocabulary()).T).mean(axis=1)
        similarity = rooms @ embed([d.category for d in detections]).T
        areas = np.array([np.count_nonzero(d.mask) for d in detections], dtype=np.float64)
        return recognise_room(self.room_types, room_affinity(similarity, self._bias), areas, self.margin)


def frame_room(
    perception: object, recogniser: RoomRecogniser, frame: Frame, detections: Sequence[Detection]
) -> str | None:
    """The frame's observed room: ``perception.recognise_room(frame, detections)`` if the plugin has one,
    else ``recogniser(detections)``."""
    hook = getattr(perception, "recognise_room", None)
    return hook(frame, detections) if callable(hook) else recogniser(detections)


def with_rooms(detections: Sequence[Detection], source: RoomSource, room: str | None) -> list[Detection]:
    """The detections with their rooms by ``source``: ``ground-truth`` as the plugin gave them, ``observed``
    the frame's ``room``, ``none`` none."""
    if source == "ground-truth":
        return list(detections)
    room = room if source == "observed" else None
    return [d if d.room == room else dataclasses.replace(d, room=room) for d in detections]
