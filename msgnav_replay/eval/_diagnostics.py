"""Per-prompt diagnostics against ground truth: which of the four questions (paper Prompts 1-4) loses the
targets, the ``templates`` figures of ``summary.json``.

Every VLM call is recorded with what the replay knew of the ground truth when it was made
(:class:`CallTruth`, never shown to the model). The functions here are pure: a per-call rule over a
call's truth and its parsed decision, and an aggregate over calls. They score the answers a run recorded,
and equally answers asked again for the same prompts: copy each recorded call with the new answer
(``record.model_copy(update={"decision": answer, "valid": ok})``) and pass the copies.

- ``kss_select.target_kept``: over the focus calls whose graph held a target, the share whose key
  subgraph (Algorithm 1 over the answer) kept one.
- ``find_target.precision``: over the answers that named an object, the share that named a target;
  ``find_target.recall``: over the calls whose prompt showed a target (or whose answer found one through
  AVU), the share that named one.
- ``verify.confusion``: {tp, fp, tn, fn}, the candidate is (t) or is not (f) a target, crossed with the
  answer yes (p) or no (n).
- ``explore_frontier.regret_m``: mean over the answered frontier choices of the chosen frontier's geodesic
  distance to the goal minus the smallest offered (m); only the choices the model made (the summary's
  ``frontier_regret_m`` also counts the single frontiers taken without asking).
- for every template: ``calls``, ``invalid_answers`` and ``repairs`` (None when a call did not record
  them: runs written before they were kept).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

from ..config import QUESTION_TEMPLATES
from ._records import CallTruth, DecisionRecord


def kss_keeps_target(truth: CallTruth) -> bool | None:
    """A focus call's key subgraph holds a target: key_object_ids ∩ target_object_ids ≠ ∅; None when the
    graph held no target (nothing to keep) or the key subgraph was not recorded."""
    if not truth.target_object_ids or truth.key_object_ids is None:
        return None
    return bool(set(truth.key_object_ids) & set(truth.target_object_ids))


def find_target_candidate(truth: CallTruth, decision: Any) -> int | None:
    """The object a find_target answer names: ``Object N`` -> N; an image answer (AVU) -> the object AVU
    detected for the recorded answer (``truth.candidate_id``); Continue Exploration or an unreadable
    answer -> None."""
    if not isinstance(decision, dict):
        return None
    if decision.get("kind") == "object":
        return decision.get("object_id")
    if decision.get("kind") == "image":
        return truth.candidate_id
    return None


def find_target_shows_target(truth: CallTruth) -> bool:
    """The find_target prompt showed a target: shown_object_ids ∩ target_object_ids ≠ ∅."""
    return bool(set(truth.shown_object_ids or ()) & set(truth.target_object_ids))


def verify_cell(truth: CallTruth, decision: Any) -> str | None:
    """The confusion cell of a verification answer: ``tp`` (target, yes), ``fp`` (non-target, yes),
    ``tn`` (non-target, no), ``fn`` (target, no); None when the candidate was not recorded."""
    if truth.candidate_id is None:
        return None
    is_target = truth.candidate_id in truth.target_object_ids
    said_yes = decision is True
    return ("t" if said_yes == is_target else "f") + ("p" if said_yes else "n")


def frontier_choice_regret(truth: CallTruth, decision: Any) -> float | None:
    """Regret (m) of the frontier an explore_frontier answer chose (its image number N):
    ``truth.frontier_regret_m[N]``; None when the choice has no finite distance or no regrets were kept."""
    if truth.frontier_regret_m is None or isinstance(decision, bool) or not isinstance(decision, int):
        return None
    return truth.frontier_regret_m.get(str(decision))


def call_counts(calls: Sequence[DecisionRecord]) -> dict[str, int | None]:
    """``calls``, ``invalid_answers`` (replies that could not be parsed) and ``repairs`` (re-asks) of the
    calls; the last two None when a call did not record them."""
    recorded = all(c.invalid_answers is not None and c.repairs is not None for c in calls)
    return {
        "calls": len(calls),
        "invalid_answers": sum(c.invalid_answers or 0 for c in calls) if recorded else None,
        "repairs": sum(c.repairs or 0 for c in calls) if recorded else None,
    }


def share(flags: Iterable[bool]) -> float | None:
    """The fraction of true flags, sum(f) / n; None for no flags."""
    values = list(flags)
    return sum(values) / len(values) if values else None


def kss_diagnostics(calls: Sequence[DecisionRecord]) -> dict[str, Any]:
    """``target_kept`` (:func:`kss_keeps_target` averaged over the calls where it is defined) and
    ``calls_with_target`` (how many that is)."""
    kept = [k for c in calls if c.truth is not None and (k := kss_keeps_target(c.truth)) is not None]
    return {"target_kept": share(kept), "calls_with_target": len(kept)}


def find_target_diagnostics(calls: Sequence[DecisionRecord]) -> dict[str, Any]:
    """precision = answers naming a target / answers naming an object; recall = answers naming a target /
    calls that showed a target or whose answer found one (AVU); with both counts."""
    named, hits, shown = 0, 0, 0
    for call in calls:
        if call.truth is None:
            continue
        candidate = find_target_candidate(call.truth, call.decision)
        hit = candidate is not None and candidate in call.truth.target_object_ids
        named += candidate is not None
        hits += hit
        shown += hit or find_target_shows_target(call.truth)
    return {
        "precision": hits / named if named else None,
        "recall": hits / shown if shown else None,
        "named_object": named,
        "target_shown": shown,
    }


def verify_diagnostics(calls: Sequence[DecisionRecord]) -> dict[str, Any]:
    """``confusion`` {tp, fp, tn, fn} of the verification answers (:func:`verify_cell`)."""
    confusion = dict.fromkeys(("tp", "fp", "tn", "fn"), 0)
    for call in calls:
        if call.truth is not None and (cell := verify_cell(call.truth, call.decision)) is not None:
            confusion[cell] += 1
    return {"confusion": confusion}


def frontier_diagnostics(calls: Sequence[DecisionRecord]) -> dict[str, Any]:
    """``regret_m``: mean of :func:`frontier_choice_regret` over the answered choices; ``choices``: how
    many had one."""
    regrets = [
        r
        for c in calls
        if c.truth is not None and (r := frontier_choice_regret(c.truth, c.decision)) is not None
    ]
    return {"regret_m": sum(regrets) / len(regrets) if regrets else None, "choices": len(regrets)}


TEMPLATE_DIAGNOSTICS = {
    "kss_select": kss_diagnostics,
    "find_target": find_target_diagnostics,
    "verify": verify_diagnostics,
    "explore_frontier": frontier_diagnostics,
}
"""The ground-truth figures of each question template."""


def template_diagnostics(decisions: Iterable[DecisionRecord]) -> dict[str, dict[str, Any]]:
    """``summary.json``'s ``templates``: for each question template (and any other template called) its
    :func:`call_counts` and its ground-truth figures (:data:`TEMPLATE_DIAGNOSTICS`)."""
    by_template: dict[str, list[DecisionRecord]] = {name: [] for name in QUESTION_TEMPLATES}
    for decision in decisions:
        by_template.setdefault(decision.template, []).append(decision)
    figures = {}
    for name, calls in sorted(by_template.items()):
        scorer = TEMPLATE_DIAGNOSTICS.get(name)
        figures[name] = {**call_counts(calls), **(scorer(calls) if scorer else {})}
    return figures
