"""``local/oracle``: answers MSGNav's four questions as a perfect VLM would, from ground truth.

For upper bounds and for testing everything downstream of the VLM. Only the replay loop passes ground truth,
and only to this provider, as ``provider_context["ground_truth"]``:

- ``target_object_ids``: graph object ids matched to the subtask's target instances;
- ``frontier_goal_distances``: {frontier index (``Frontier.index``): geodesic distance to the nearest goal
  viewpoint (m)};
- ``target_category``: the target's category;
- ``target_frame_ids`` (optional): frames whose instance image shows a target instance (for AVU answers).

Answers: ``kss_select`` lists the target objects first, then the others by closeness to a target in the
compressed graph (:func:`focus_order`), up to top-k; ``find_target`` names a shown target object (smallest
id), else, when AVU applies (a shown image shows the target but its category is not in the vocabulary),
``Image <i>, <category>``, else ``Continue Exploration``; ``explore_frontier`` picks the frontier nearest to
the goal; ``verify`` says ``Yes`` iff the candidate is a target object.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

from ._context import int_keys

LABEL = "local/oracle (ground-truth answers, upper bound)"


def hop_distances(objects: Sequence[dict], sources: set[int]) -> dict[int, int]:
    """Breadth-first hop count from ``sources`` over the compressed graph's neighbour lists."""
    neighbours = {o["id"]: o["neighbors"] for o in objects}
    distance = {source: 0 for source in sources if source in neighbours}
    queue = deque(sorted(distance))
    while queue:
        current = queue.popleft()
        for neighbour in neighbours.get(current, []):
            if neighbour in neighbours and neighbour not in distance:
                distance[neighbour] = distance[current] + 1
                queue.append(neighbour)
    return distance


def focus_order(objects: Sequence[dict], targets: set[int], target_category: str | None) -> list[int]:
    """Every listed id, most relevant to the target first: the sort key of object ``o`` is

    ``(hops(o), -|{n in N(o) : hops(n) = hops(o) - 1}|, room(o) not in target rooms, category(o) != target
    category, id)``

    with ``hops`` the breadth-first hop count from the targets (infinite when unreachable or no target is in
    the graph). Nearer objects first; within a hop, the ones linked to more objects one hop nearer (seen
    beside the target's surroundings more often), then those in a target's room, then the target's category
    (other instances, the only clue when no target is in the graph), then id.
    """
    hops = hop_distances(objects, targets)
    rooms = {o["room"] for o in objects if hops.get(o["id"]) == 0 and o.get("room")}

    def key(entry: dict) -> tuple:
        hop = hops.get(entry["id"], math.inf)
        nearer = sum(1 for n in entry["neighbors"] if hop != math.inf and hops.get(n) == hop - 1)
        return (
            hop,
            -nearer,
            entry.get("room") not in rooms,
            target_category is None or entry["category"] != target_category,
            entry["id"],
        )

    return [entry["id"] for entry in sorted(objects, key=key)]


class OracleProvider:
    """Perfect answers from ``context["ground_truth"]``; an error when it is missing."""

    label = LABEL
    version = "2"
    """Part of the reply cache key: bump when the answer rules change."""

    def complete(self, messages: Sequence[dict], context: dict[str, Any]) -> str:
        truth = context.get("ground_truth")
        if not isinstance(truth, dict):
            raise ValueError(
                f"{LABEL}: the provider context carries no ground_truth (only the replay loop passes it)"
            )
        template, variables = context["template"], context["variables"]
        targets = {int(i) for i in truth.get("target_object_ids", [])}
        if template == "kss_select":
            order = focus_order(variables["objects"], targets, truth.get("target_category"))
            return "\n".join(str(object_id) for object_id in order[: int(variables["top_k"])])
        if template == "find_target":
            return self._find_target(variables, targets, truth, context)
        if template == "explore_frontier":
            return self._explore_frontier(variables, truth, context)
        if template == "verify":
            return "Yes" if int(variables["candidate"]["id"]) in targets else "No"
        raise ValueError(f"{LABEL}: no answer rule for template '{template}'")

    @staticmethod
    def _find_target(variables: dict, targets: set[int], truth: dict, context: dict) -> str:
        shown = sorted({o["id"] for o in variables["objects"]} & targets)
        if shown:
            return f"Object {shown[0]}"
        category = truth.get("target_category")
        vocabulary = set(context.get("vocabulary", []))
        if variables.get("allow_new_category") and category and category not in vocabulary:
            target_frames = {int(f) for f in truth.get("target_frame_ids", [])}
            frames = int_keys(context.get("image_frame_ids"))
            showing = sorted(index for index, frame_id in frames.items() if int(frame_id) in target_frames)
            if showing:
                return f"Image {showing[0]}, {category}"
        return "Continue Exploration"

    @staticmethod
    def _explore_frontier(variables: dict, truth: dict, context: dict) -> str:
        indices = [f["index"] for f in variables["frontiers"]]
        frontier_ids = int_keys(context.get("frontier_ids"))
        distances = int_keys(truth.get("frontier_goal_distances"))

        def distance(index: int) -> float:
            value = distances.get(frontier_ids.get(index, index))
            return math.inf if value is None or not math.isfinite(float(value)) else float(value)

        best = min(indices, key=lambda index: (distance(index), index))
        return f"Frontier {best}"
