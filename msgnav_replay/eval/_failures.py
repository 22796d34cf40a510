"""Why a subtask failed: one kind per failed subtask, the ``failure`` column of ``results.parquet`` and the
``failures`` counts of ``summary.json``.

The kinds are checked in the order of :data:`FAILURE_KINDS`, and the first that applies is the subtask's:
what went wrong with the model (its calls failed, its answers could not be read) comes before any
navigation kind, so a VLM failure is never counted as a navigation one; then the agent's own stop (at a
non-target, or at a target but too far); then why it never stopped at a target.
"""

from __future__ import annotations

from ._records import SubtaskResult

FAILURE_KINDS: dict[str, str] = {
    "vlm_error": "a VLM call failed after its retries, or found no reply in a read-only cache (the subtask "
    "ended on it)",
    "error": "the replay failed on something other than a VLM call (the dataset, a template, the program)",
    "invalid_answer": "a reply could not be parsed even after its repairs, and a fallback rule decided",
    "wrong_choice": "the agent stopped at an object that is not a target",
    "last_mile": "the agent stopped at a target, but its stop point was not within the success distance",
    "rejected_target": "verification said no to a candidate that was a target, and the agent never stopped",
    "not_detected": "no graph object ever matched a target (perception or exploration never found one)",
    "budget": "a target was in the graph, but the step budget ran out first (explore mode, or on the walk "
    "to a chosen target)",
    "not_chosen": "a target was in the graph but never chosen before the route ran out or nothing was left "
    "to explore",
}
"""Every failure kind, in the order :func:`failure_kind` checks them, with what it means."""


def failure_kind(result: SubtaskResult) -> str | None:
    """The failure kind of a scored result (None on success), the first of :data:`FAILURE_KINDS` whose
    rule holds:

    - ``vlm_error``: ``error`` set and ``error_source == "vlm"`` (runs recorded before ``error_source``:
      an error that is a ``DecisionError`` other than a template's ``PromptError``); ``error``: any other
      error;
    - ``invalid_answer``: ``fallbacks > 0``;
    - ``wrong_choice``: ``stopped`` and not ``target_chosen``; ``last_mile``: ``stopped`` and
      ``target_chosen`` (so the distance was not below the success distance);
    - ``rejected_target``: ``rejected_targets > 0``;
    - ``not_detected``: not ``target_seen``;
    - ``budget``: ``end_reason == "step-budget"``;
    - ``not_chosen``: otherwise (``route-exhausted``, ``explored-everything``, ``no-reachable-frontier``).
    """
    if result.success:
        return None
    if result.error is not None:
        return "vlm_error" if is_vlm_error(result) else "error"
    if result.fallbacks > 0:
        return "invalid_answer"
    if result.stopped:
        return "last_mile" if result.target_chosen else "wrong_choice"
    if (result.rejected_targets or 0) > 0:
        return "rejected_target"
    if not result.target_seen:
        return "not_detected"
    if result.end_reason == "step-budget":
        return "budget"
    return "not_chosen"


def is_vlm_error(result: SubtaskResult) -> bool:
    """The subtask ended on an error from a VLM call: its ``error_source``, else (older runs) its message's
    type."""
    if not result.error:
        return False
    if result.error_source is not None:
        return result.error_source == "vlm"
    message = result.error or ""
    return message.startswith("DecisionError:") and "PromptError" not in message


def failure_counts(results: list[SubtaskResult]) -> dict[str, int]:
    """{kind: failed subtasks of that kind} for every kind of :data:`FAILURE_KINDS` (0 included), from
    each result's ``failure``."""
    counts = dict.fromkeys(FAILURE_KINDS, 0)
    for result in results:
        if result.failure is not None:
            counts[result.failure] = counts.get(result.failure, 0) + 1
    return counts
