"""Adaptive Vocabulary Update (paper section 3.3.2): ``V_t = V_{t-1} ∪ V̂_t``.

When the find-target answer is ``Image i, <category>`` (the target is visible in a stored image but is not
one of the graph's objects), the category joins the detection vocabulary, detection re-runs on that stored
image with it (``GraphBuilder.redetect``), and the object it yields joins the graph and becomes the target
candidate. Every update is kept in a :class:`VocabularyLog`, the per-episode record of the vocabulary's
growth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from ..perception import extend_vocabulary

if TYPE_CHECKING:
    from ..dataset import Frame
    from ..graph import SceneGraph


@dataclass(frozen=True)
class VocabularyUpdate:
    """One AVU: the proposed category, whether it was new, and what re-detection found."""

    step: int
    frame_id: int
    category: str
    added: bool
    """True when the category was not in the vocabulary before."""
    detected_object_ids: tuple[int, ...]
    """Objects re-detection returned for this category in the frame (new or matched to existing ones)."""
    new_object_ids: tuple[int, ...]
    """Of those, the objects that did not exist before the re-detection."""
    candidate_id: int | None
    """The target candidate: the category's largest detection in the frame; None when nothing was found."""


@dataclass
class VocabularyLog:
    """The vocabulary's growth over one episode (the graph and vocabulary persist across its subtasks)."""

    initial_size: int = 0
    updates: list[VocabularyUpdate] = field(default_factory=list)

    @property
    def added_categories(self) -> list[str]:
        """Categories added to the vocabulary, in the order they were added."""
        return [update.category for update in self.updates if update.added]

    def to_dict(self) -> dict:
        return {
            "initial_size": self.initial_size,
            "added": self.added_categories,
            "updates": [
                {
                    "step": u.step,
                    "frame_id": u.frame_id,
                    "category": u.category,
                    "added": u.added,
                    "detected_object_ids": list(u.detected_object_ids),
                    "new_object_ids": list(u.new_object_ids),
                    "candidate_id": u.candidate_id,
                }
                for u in self.updates
            ],
        }


def normalise_category(text: str) -> str:
    """Lower case, single spaces, no quotes or end punctuation: ``' Potted  Plant.'`` -> ``potted plant``."""
    return " ".join(text.lower().strip().strip("\"'.,;:!?").split())


def box_area(box: tuple[int, int, int, int]) -> int:
    """``(x1 - x0) * (y1 - y0)`` of a pixel box (x1, y1 exclusive), 0 when degenerate."""
    x0, y0, x1, y1 = box
    return max(x1 - x0, 0) * max(y1 - y0, 0)


def choose_candidate(graph: SceneGraph, object_ids: list[int], category: str, frame_id: int) -> int | None:
    """Of ``object_ids`` of ``category``, the largest box in ``frame_id`` (smallest id on ties)."""
    matching = [
        object_id
        for object_id in object_ids
        if object_id in graph.objects and graph.objects[object_id].category == category
    ]
    if not matching:
        return None
    return min(matching, key=lambda i: (-box_area(graph.objects[i].boxes.get(frame_id, (0, 0, 0, 0))), i))


def adaptive_vocabulary_update(builder, frame: Frame, category: str, *, step: int) -> VocabularyUpdate:
    """Add ``category`` to the vocabulary (if new), re-detect ``frame`` with it, and pick the candidate.

    Args:
        builder: the ``GraphBuilder`` whose graph (and vocabulary) grows;
            ``builder.redetect(frame, categories)``
            returns the ids of the objects detected in the frame for those categories.
        frame: the stored image the answer named.
        category: the proposed category (normalised here).
        step: the decision step, for the log.
    """
    category = normalise_category(category)
    graph = builder.graph
    before = set(graph.objects)
    added = bool(extend_vocabulary(graph.vocabulary, [category]))
    detected = [int(i) for i in builder.redetect(frame, [category])]
    return VocabularyUpdate(
        step=step,
        frame_id=frame.frame_id,
        category=category,
        added=added,
        detected_object_ids=tuple(detected),
        new_object_ids=tuple(i for i in detected if i not in before),
        candidate_id=choose_candidate(graph, detected, category, frame.frame_id),
    )
