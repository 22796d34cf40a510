"""Closed-Loop Reasoning (paper section 3.3.3): the decision memory ``M``.

``M_t = M_{t-1} ∪ R_t``, ``M_0 = ∅``: every response of the decision step (a target object or a frontier)
is remembered together with what came of it, and the memory goes into the later ``find_target`` and
``explore_frontier`` prompts, whose templates tell the model not to choose rejected choices again.
With CLR off the memory renders empty. The memory lives for one subtask.

Outcomes: ``pending`` (just chosen), ``explored`` (a frontier the agent went toward; the views taken there
did not end the subtask), ``chosen`` (a frontier chosen in route mode, where the agent keeps to its recorded
route and never goes toward it: the memory claims no outcome, as the public code's "Choosing a Frontier to
explore"), ``rejected`` (a target the verification step rejected), ``reached`` (the agent stopped at it),
``abandoned`` (the agent gave it up, e.g. the subtask ran out of steps). The templates
turn entries whose outcome starts with "rejected" into the "do not choose these again" list.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

Outcome = Literal["pending", "explored", "chosen", "rejected", "reached", "abandoned"]

OUTCOME_TEXT: dict[str, str] = {
    "pending": "pending",
    "explored": "explored, target not found there",
    "chosen": "chosen",
    "rejected": "rejected by verification",
    "reached": "reached",
    "abandoned": "abandoned",
}
"""How each outcome reads in a prompt."""

AVOID_OUTCOMES = frozenset({"rejected"})
"""Outcomes whose choices the templates tell the model not to choose again (their text starts "rejected")."""


@dataclass(frozen=True)
class MemoryEntry:
    """One earlier choice and what came of it."""

    step: int
    kind: Literal["target", "frontier"]
    decision: str
    """How the choice reads in a prompt, e.g. ``Object 12 (sofa)`` or ``Frontier at (1.5, -2.0)``."""
    outcome: Outcome = "pending"
    object_id: int | None = None
    position: tuple[float, float, float] | None = None
    """Frontier position (m), world frame: frontier indices change between steps, positions do not."""


class DecisionMemory:
    """The decision memory of one subtask; ``enabled=False`` (``--no-clr``) renders nothing."""

    def __init__(self, *, enabled: bool = True):
        self.enabled = enabled
        self._entries: list[MemoryEntry] = []

    @property
    def entries(self) -> tuple[MemoryEntry, ...]:
        return tuple(self._entries)

    def record_target(self, step: int, object_id: int, category: str, outcome: Outcome = "pending") -> None:
        decision = f"Object {object_id} ({category})"
        self._entries.append(MemoryEntry(step, "target", decision, outcome, object_id))

    def record_frontier(
        self, step: int, position: tuple[float, float, float], outcome: Outcome = "pending"
    ) -> None:
        x, _, z = position
        self._entries.append(
            MemoryEntry(step, "frontier", f"Frontier at (x={x:.1f}, z={z:.1f})", outcome, position=position)
        )

    def resolve_pending(self, outcome: Outcome, *, kind: Literal["target", "frontier"] | None = None) -> int:
        """Set ``outcome`` on every pending entry (of ``kind``, if given); returns how many changed."""
        changed = 0
        for index, entry in enumerate(self._entries):
            if entry.outcome == "pending" and (kind is None or entry.kind == kind):
                self._entries[index] = replace(entry, outcome=outcome)
                changed += 1
        return changed

    def avoided_object_ids(self) -> set[int]:
        """Objects the model was told not to choose again (targets rejected by verification)."""
        return {
            entry.object_id
            for entry in self._entries
            if entry.kind == "target" and entry.outcome in AVOID_OUTCOMES and entry.object_id is not None
        }

    def for_prompt(self) -> list[dict]:
        """The templates' ``memory``: ``[{"step", "decision", "outcome"}]`` in step order, steps counted from
        1 as the prompts count the current step; ``[]`` when off."""
        if not self.enabled:
            return []
        return [
            {"step": entry.step + 1, "decision": entry.decision, "outcome": OUTCOME_TEXT[entry.outcome]}
            for entry in self._entries
        ]

    def snapshot(self) -> list[MemoryEntry]:
        return list(self._entries)

    def restore(self, entries: list[MemoryEntry]) -> None:
        self._entries = list(entries)

    def clear(self) -> None:
        self._entries.clear()
