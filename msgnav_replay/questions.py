"""MSGNav's four question templates checked before the first request (``prompts check``, and ``eval`` before
it starts): every template the run will render is compiled and rendered against synthetic variables of the
shape the decision step passes (each goal type, AVU on and off, an empty and a filled memory, and the
``text`` variant's relations) or against variables a run recorded, and its output declaration is read.

Like :mod:`msgnav_replay.templates` it imports neither litellm nor the replay: the check costs a fraction
of a second. The variables' shapes are documented in each bundled template's opening comment;
``tests/test_prompt_check.py`` checks them against what a run records.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

from .config import QUESTION_TEMPLATES, PromptConfig
from .templates import TemplateProblem, check_template, load_template_source

DECISION_FIELDS: dict[str, tuple[str, ...]] = {
    "kss_select": ("ids",),
    "find_target": ("object_id",),
    "explore_frontier": ("frontier",),
    "verify": ("answer",),
}
"""The fields a json or regex answer must name for each question's decision (``find_target`` also reads
``image`` and ``category`` for an unlisted target, Adaptive Vocabulary Update)."""

_GOALS = (
    {"type": "object", "text": "potted plant"},
    {"type": "description", "text": "the green plant beside the sofa in the living room"},
    {"type": "image", "text": "the object shown in the goal image"},
)
_MEMORY = [
    {"step": 1, "decision": "Frontier at (1.00, 0.00, 2.00)", "outcome": "explored"},
    {"step": 2, "decision": "Object 3 (chair)", "outcome": "rejected by verification"},
]
_OBJECT = {"id": 3, "category": "chair"}
_OTHER = {"id": 7, "category": "sofa"}


def _variables(template: str, goal: dict, *, filled: bool) -> dict[str, Any]:
    """One synthetic variable set of ``template``; ``filled``: every list holds an entry, AVU on, a
    step budget and a named candidate; else every list empty, AVU off, no budget, no candidate."""
    images = [{"index": 2, "objects": [_OBJECT, _OTHER]}] if filled else []
    relations = [{"subject": _OBJECT, "relation": "near", "object": _OTHER}] if filled else []
    memory = copy.deepcopy(_MEMORY) if filled else []
    if template == "kss_select":
        objects = [
            {"id": 3, "category": "chair", "room": "living room", "neighbors": [7]},
            {"id": 7, "category": "sofa", "room": None, "neighbors": [3]},
        ]
        return {"goal": goal, "objects": objects if filled else [], "relations": relations, "top_k": 20}
    if template == "find_target":
        objects = [
            {"id": 3, "category": "chair", "room": "living room", "position": [1.0, 0.45, 2.0]},
            {"id": 7, "category": "sofa", "room": None, "position": [2.5, 0.4, 1.0]},
        ]
        return {
            "goal": goal,
            "objects": objects if filled else [],
            "images": images,
            "edges": [
                {"objects": [_OBJECT, _OTHER], "images": [2]},
                {"objects": [_OBJECT, _OTHER], "images": []},
            ]
            if filled
            else [],
            "relations": relations,
            "views": [{"index": 3, "objects": [_OTHER]}, {"index": 4, "objects": []}] if filled else [],
            "memory": memory,
            "allow_new_category": filled,
            "step": {"number": 2, "max": 40 if filled else None},
        }
    if template == "explore_frontier":
        frontiers = [{"index": 2}, {"index": 3}] if filled else [{"index": 2}]
        return {"goal": goal, "frontiers": frontiers, "memory": memory}
    if template == "verify":
        return {
            "goal": goal,
            "candidate": dict(_OBJECT) if filled else None,
            "views": [{"index": 2}, {"index": 3}] if filled else [{"index": 2}],
            "views_source": "candidate" if filled else "recent",
        }
    raise KeyError(template)


def synthetic_variables(template: str) -> list[dict[str, Any]]:
    """Variable sets of ``template`` covering its branches: each goal type, filled and empty."""
    return [_variables(template, goal, filled=filled) for goal in _GOALS for filled in (True, False)]


def check_question_templates(
    config: PromptConfig,
    recorded: Mapping[str, Sequence[Mapping[str, Any]]] | None = None,
    *,
    templates: Sequence[str] = QUESTION_TEMPLATES,
) -> list[TemplateProblem]:
    """Problems of the question templates ``config`` selects (the override folder's, else the bundled),
    rendered against :func:`synthetic_variables` and, when given, ``recorded`` variables per template.

    Raises:
        PromptError: the override folder does not exist, or a template is in neither folder.
    """
    problems: list[TemplateProblem] = []
    for name in templates:
        source = load_template_source(name, config)
        contexts = [*synthetic_variables(name), *((recorded or {}).get(name, ()))]
        problems += check_template(
            source,
            contexts,
            config,
            required_fields=DECISION_FIELDS[name],
            bundled_parsers=QUESTION_TEMPLATES,
        )
    return problems
