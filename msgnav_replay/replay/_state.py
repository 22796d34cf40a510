"""What one subtask accumulates while it is replayed."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..dataset import Subtask
from ..eval import DecisionRecord, ExploredSnapshot, TraceStep, VVDTrace
from ..navigation import DistanceField, GoalDistance


@dataclass
class SubtaskState:
    """The subtask's path, decisions, trace and counters, filled in as the replay goes."""

    subtask_index: int
    subtask: Subtask
    start_station: int
    start_position: np.ndarray
    """Where the subtask starts: its start station, or in explore mode where the previous subtask stopped."""
    goal_distance: GoalDistance
    """Exact geodesic distance to the nearest goal viewpoint (L*, distance to goal)."""
    goal_field: DistanceField
    """Grid distance to the nearest goal viewpoint, for every frontier at every step (the oracle's guidance
    and the frontier regret)."""
    path_stations: list[int]
    """Stations the agent stood at, in order (each move a nav-graph edge)."""
    steps: int = 0
    step_budget: int | None = None
    """Steps the subtask may take in explore mode (what the find_target prompt gives as "step c of at most
    max"); None in route mode, where it would be the recorded route's length, a hint of the target."""
    decisions: list[DecisionRecord] = field(default_factory=list)
    trace_steps: list[TraceStep] = field(default_factory=list)
    snapshots: list[ExploredSnapshot] = field(default_factory=list)
    regrets: list[float] = field(default_factory=list)
    target_seen: bool = False
    chosen_object_id: int | None = None
    chosen_category: str | None = None
    target_chosen: bool = False
    """Whether the chosen object matched a target instance when it was chosen (the graph grows on the walk
    to it afterwards, and may merge it away)."""
    vvd: VVDTrace | None = None
    final_leg: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    """The part walked of the geodesic leg from the last station to the final viewpoint ([0, 3] when none
    was walked); its end is where the agent stopped."""
    end_reason: str = "route-exhausted"
    error: str | None = None
    error_source: str | None = None
    """``vlm`` or ``replay`` (:attr:`msgnav_replay.eval.SubtaskResult.error_source`) when ``error`` is set."""
    rejected_targets: int = 0
    """Verification calls that said no to a candidate matched to a target."""
    invalid_answers: int = 0
    failed_requests: int = 0
    """Requests sent by a call that failed after its retries (no decision record holds them)."""
    repairs: int = 0
    fallbacks: int = 0
    revisits: int = 0
    unreachable_frontiers: int = 0
    key_images: int = 0
    """Scene-graph images of the subtask's find_target prompts (:attr:`CallRecord.key_images`)."""
    capped_queries: int = 0
    """find_target prompts whose key images the ``kss.max_images`` cap cut."""

    @property
    def station(self) -> int:
        """Where the agent stands now."""
        return self.path_stations[-1]
