"""What an embedded provider may read besides a question's text and images (``ProviderRequest.context``).

A decision step knows facts about what it shows (which object each box is, which frame an image is,
which frontier): :class:`QuestionContext` carries them to local providers such as the embedding baseline,
which cannot read the images the way a VLM does. Only a provider that declares ``sees_ground_truth``
(``local/oracle``) also gets :class:`OracleTruth`. Remote models never receive either. Both records are
part of the reply cache key of local providers, so renaming a field changes every local key:
``tests/test_cache.py`` pins one.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

NormalisedBox = tuple[float, float, float, float]
"""(x0 / W, y0 / H, x1 / W, y1 / H) of a pixel box in an image of width W and height H."""


@dataclass(frozen=True)
class OracleTruth:
    """Ground truth of the current subtask, read afresh at every question (AVU can add the target to the
    graph within a step)."""

    target_object_ids: tuple[int, ...]
    """Graph objects matched to the subtask's target instances."""
    target_category: str
    """The target's category."""
    frontier_goal_distances: dict[int, float] = field(default_factory=dict)
    """{``Frontier.index``: geodesic distance (m) from the frontier to the nearest goal viewpoint}."""
    target_frame_ids: tuple[int, ...] = ()
    """Observed frames whose instance image shows a target instance (for AVU answers)."""
    beside_target_object_ids: tuple[int, ...] = ()
    """Graph objects detected in those frames, those seen in most such frames first."""
    target_viewpoint_distances: dict[int, float] = field(default_factory=dict)
    """{target graph object id: horizontal distance (m) from its centre to the subtask's nearest goal
    viewpoint}: a target no viewpoint is near (in a corner no one reaches) is a poor one to go to."""


@dataclass(frozen=True)
class QuestionContext:
    """Facts the decision step knows about one question's images and objects."""

    image_boxes: dict[int, dict[int, NormalisedBox]] = field(default_factory=dict)
    """{image position: {object id: its box in that image}}."""
    image_frame_ids: dict[int, int] = field(default_factory=dict)
    """{image position: frame id} of the scene images."""
    object_neighbors: dict[int, tuple[str, ...]] = field(default_factory=dict)
    """{object id: sorted categories of its graph neighbours}."""
    vocabulary: tuple[str, ...] = ()
    """The detector's vocabulary now."""
    object_categories: dict[int, str] = field(default_factory=dict)
    """Verification: {object id: its category} of the objects boxed in the views (the labels of the
    detections shown, not which of them the agent went to)."""
    object_rooms: dict[int, str] = field(default_factory=dict)
    """Verification: {object id: its room} of the objects boxed in the views whose room the graph knows."""
    frontier_categories: dict[int, tuple[str, ...]] = field(default_factory=dict)
    """{image position: sorted categories of the objects seen in that frontier image}."""
    frontier_ids: dict[int, int] = field(default_factory=dict)
    """{image position: ``Frontier.index``}."""
    frontier_sizes: dict[int, int] = field(default_factory=dict)
    """{image position: frontier size in cells}."""
    ground_truth: OracleTruth | None = None
    """Only for a provider that declares ``sees_ground_truth``."""


def question_context_to_json(context: QuestionContext) -> dict[str, Any]:
    """``context`` as JSON values (``dataclasses.asdict``; mapping keys become text, tuples lists, and an
    infinite distance None)."""
    return _json_keys(dataclasses.asdict(context))


def _json_keys(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _json_keys(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_keys(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _int_keyed(mapping: dict[str, Any], convert=lambda v: v) -> dict[int, Any]:
    return {int(k): convert(v) for k, v in mapping.items()}


def question_context_from_json(data: dict[str, Any]) -> QuestionContext:
    """The :class:`QuestionContext` that :func:`question_context_to_json` wrote (equal to the original)."""
    truth = data.get("ground_truth")
    return QuestionContext(
        image_boxes=_int_keyed(data.get("image_boxes", {}), lambda boxes: _int_keyed(boxes, tuple)),
        image_frame_ids=_int_keyed(data.get("image_frame_ids", {})),
        object_neighbors=_int_keyed(data.get("object_neighbors", {}), tuple),
        vocabulary=tuple(data.get("vocabulary", ())),
        object_categories=_int_keyed(data.get("object_categories", {})),
        object_rooms=_int_keyed(data.get("object_rooms", {})),
        frontier_categories=_int_keyed(data.get("frontier_categories", {}), tuple),
        frontier_ids=_int_keyed(data.get("frontier_ids", {})),
        frontier_sizes=_int_keyed(data.get("frontier_sizes", {})),
        ground_truth=None
        if truth is None
        else OracleTruth(
            target_object_ids=tuple(truth["target_object_ids"]),
            target_category=truth["target_category"],
            frontier_goal_distances=_int_keyed(
                truth.get("frontier_goal_distances", {}), lambda d: math.inf if d is None else d
            ),
            target_frame_ids=tuple(truth.get("target_frame_ids", ())),
            beside_target_object_ids=tuple(truth.get("beside_target_object_ids", ())),
            target_viewpoint_distances=_int_keyed(
                truth.get("target_viewpoint_distances", {}), lambda d: math.inf if d is None else d
            ),
        ),
    )
