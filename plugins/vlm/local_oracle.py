"""``local/oracle``: answers MSGNav's four questions as a perfect VLM would, from ground truth.

For upper bounds and for testing everything downstream of the VLM. It declares ``sees_ground_truth``, so it
is the one provider the decision step hands ground truth to, as ``QuestionContext.ground_truth``
(:class:`msgnav_replay.reasoning.OracleTruth`: the target objects in the graph, the target's category, each
frontier's geodesic distance to the goal, the frames that show a target, the objects seen beside it).

Answers: ``kss_select`` names the fewest informative objects, as Prompt 1 asks (:func:`focus_answer`: the
targets when they are in the graph), at most top-k; ``find_target`` names a shown target object, the one
nearest a goal viewpoint (ties: smallest id; an instance of the category no viewpoint reaches is never
preferred to one that is reachable), else, when AVU applies (a shown image shows the target but its category
is not in the vocabulary), ``Image <i>, <category>``, else ``Continue Exploration``; ``explore_frontier``
picks the frontier nearest to the goal; ``verify`` says ``Yes`` iff the candidate is a target object when the
prompt names it, else (Prompt 4 as the paper has it: no identity, the views alone) iff a view shows a target
object (its box is in the view).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from msgnav_replay.reasoning import OracleTruth, QuestionContext
from msgnav_replay.vlm import ProviderRequest

LABEL = "local/oracle (ground-truth answers, upper bound)"


def focus_answer(
    objects: Sequence[dict], targets: set[int], beside_target: Sequence[int], target_category: str | None
) -> list[int]:
    """``O_rel`` as a perfect reader of Prompt 1 chooses it: the fewest objects that hold what finding the
    target needs (Algorithm 1 brings in their neighbours and the images that show them together).

    1. The target objects in the graph (all of them, by id), when there are any.
    2. Else one object: the one seen beside the target most often (``beside_target``, ordered by the
       number of frames that show it with the target: its images are where an unlisted target shows, for
       AVU); when the target has not been seen, the first object of the target's category; else the first
       listed object (nothing in the graph tells where the target is; one id keeps the answer valid).
    """
    listed = [int(o["id"]) for o in objects]
    in_graph = set(listed)
    found = sorted(targets & in_graph)
    if found:
        return found
    seen_beside = [i for i in beside_target if i in in_graph]
    same_category = [int(o["id"]) for o in objects if target_category and o["category"] == target_category]
    return (seen_beside or same_category or listed)[:1]


class OracleProvider:
    """Perfect answers from ``QuestionContext.ground_truth``; an error when it is missing."""

    label = LABEL
    version = "5"
    """Part of the reply cache key: bump when the answer rules change."""
    sees_ground_truth = True
    """The decision step gives this provider the subtask's ground truth."""
    token_encoding = "cl100k_base"
    """How litellm counts this model's tokens: its replies are counted so without importing litellm."""

    def complete(self, messages: Sequence[dict], request: ProviderRequest) -> str:
        context = request.context
        truth = context.ground_truth if isinstance(context, QuestionContext) else None
        if truth is None:
            raise ValueError(
                f"{LABEL}: the request carries no ground truth (only the decision step passes it)"
            )
        template, variables = request.template, request.variables
        targets = set(truth.target_object_ids)
        if template == "kss_select":
            answer = focus_answer(
                variables["objects"], targets, truth.beside_target_object_ids, truth.target_category
            )
            return "\n".join(str(object_id) for object_id in answer[: int(variables["top_k"])])
        if template == "find_target":
            return self._find_target(variables, targets, truth, context)
        if template == "explore_frontier":
            return self._explore_frontier(variables, truth, context)
        if template == "verify":
            return "Yes" if self._verified(variables, targets, context) else "No"
        raise ValueError(f"{LABEL}: no answer rule for template '{template}'")

    @staticmethod
    def _verified(variables: dict, targets: set[int], context: QuestionContext) -> bool:
        """The named candidate is a target; unnamed: a target object is boxed in one of the views."""
        candidate = variables.get("candidate")
        if candidate:
            return int(candidate["id"]) in targets
        return any(targets & set(boxes) for boxes in context.image_boxes.values())

    @staticmethod
    def _find_target(variables: dict, targets: set[int], truth: OracleTruth, context: QuestionContext) -> str:
        distances = truth.target_viewpoint_distances
        shown = sorted(
            {o["id"] for o in variables.get("objects", [])} & targets,
            key=lambda i: (distances.get(i, math.inf), i),
        )
        if shown:
            return f"Object {shown[0]}"
        category = truth.target_category
        if variables.get("allow_new_category") and category and category not in set(context.vocabulary):
            target_frames = set(truth.target_frame_ids)
            showing = sorted(
                i for i, frame_id in context.image_frame_ids.items() if frame_id in target_frames
            )
            if showing:
                return f"Image {showing[0]}, {category}"
        return "Continue Exploration"

    @staticmethod
    def _explore_frontier(variables: dict, truth: OracleTruth, context: QuestionContext) -> str:
        indices = [f["index"] for f in variables["frontiers"]]
        distances = truth.frontier_goal_distances

        def distance(index: int) -> float:
            value = distances.get(context.frontier_ids.get(index, index))
            return math.inf if value is None or not math.isfinite(float(value)) else float(value)

        best = min(indices, key=lambda index: (distance(index), index))
        return f"Frontier {best}"
