"""The replay of one episode (DESIGN.md section 4), MSGNav deciding at every station.

Route mode (open-loop): the agent follows each subtask's recorded route (:mod:`._route`); at every station it
observes the station's views (:mod:`._world`: the graph and explored map are updated) and one MSGNav
decision step runs. A verified target ends the subtask at the VVD viewpoint (:mod:`._last_mile`). Each
subtask starts at its recorded route, wherever the previous one stopped: the recording, not the agent,
decides where it is.

Explore mode (closed-loop): the agent starts at the episode's start station and moves by its own decisions
(:mod:`._explore`): a chosen frontier moves it one nav-graph edge toward the station geodesically nearest the
frontier (about 1 m, as MSGNav steps), observing the station it reaches; a step budget max(50, 2 * sqrt(scene
area)) ends the subtask as a failure. A later subtask starts where the previous one stopped (at its
viewpoint, off the nav graph): the agent sees the views of the station nearest that point and walks there
first, each ``navigation.walk_step_length`` costing a step.

In both modes the final leg to the viewpoint is walked as GOAT-Bench's agent walks it: a step of
``walk_step_length`` at a time, each counted (in explore mode against the budget) and observing the views
recorded at the station nearest where it ends; its length is part of the path. L, L* and the distance to the
goal are exact geodesics on the nav map (:mod:`msgnav_replay.navigation`).

Lifelong: the scene graph, the explored map and the vocabulary persist across an episode's subtasks.
Every station move is checked to be a nav-graph edge. What happened is copied into the run log by
:mod:`._recording`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..config import MSGNavConfig, ReplayMode
from ..dataset import Dataset, Episode, Subtask
from ..eval import DecisionRecord, EpisodeRecord, ExploredSnapshot, SubtaskResult, SubtaskTrace
from ..graph import GroundTruthMatcher
from ..navigation import (
    DistanceField,
    Frontier,
    GoalDistance,
    shortest_path,
    station_path,
    with_camera_height,
)
from ..reasoning import DecisionError, MSGNavAgent, OracleTruth, StepInputs, StepOutcome
from ..vlm import CacheMissError, LedgerHandle, PromptError, ReplyCache, VLMClient
from ._explore import explore_step_budget, nearest_unobserved_station, station_nearest
from ._ground_truth import oracle_truth, target_object_ids
from ._last_mile import last_mile, leg_steps, leg_until, occluder_points
from ._logs import replaying
from ._recording import (
    ImageStore,
    call_truths,
    frontier_regret,
    record_calls,
    rejected_targets,
    subtask_outcome,
    trace_step,
)
from ._replay_cache import ReplayCache
from ._route import subtask_route
from ._state import SubtaskState
from ._world import ReplayWorld, views_of_last_stations

logger = logging.getLogger(__name__)


class NavGraphError(AssertionError):
    """A move that is not a nav-graph edge: a bug in the loop, never tolerated (as R2R's evaluator)."""


@dataclass(frozen=True)
class Boundary:
    """Between two subtasks of an episode: the index of the next and where the agent stands, its station
    and position (in explore mode off the nav graph, where the previous subtask stopped)."""

    index: int
    station: int
    stop: np.ndarray


OnBoundary = Callable[["EpisodeReplay", Boundary, list[DecisionRecord]], object]
"""Called between two subtasks with the replay, the boundary and the calls made so far."""


class EpisodeReplay:
    """Replays one episode: owns its world (graph, explored map), agent and VLM client."""

    def __init__(
        self,
        dataset: Dataset,
        episode: Episode,
        config: MSGNavConfig,
        *,
        mode: ReplayMode,
        cache: ReplyCache | None,
        store_image: ImageStore | None = None,
        ledger: LedgerHandle | None = None,
        replay_cache: ReplayCache | None = None,
        dataset_hash: str | None = None,
    ):
        """``replay_cache`` (with the dataset's content hash ``dataset_hash``): where the world reuses
        per-frame work from (``ReplayWorld``)."""
        self.dataset = dataset
        self.episode = episode
        self.config = config
        self.mode = mode
        self.scene = dataset.scene(episode.scene)
        self.client = VLMClient(config.vlm, cache=cache, ledger=ledger)
        self.world = ReplayWorld(
            self.scene,
            config,
            track_visibility=self.client.sees_ground_truth,
            replay_cache=replay_cache,
            dataset_hash=dataset_hash,
        )
        self.agent = MSGNavAgent(
            config,
            self.client,
            self.world.builder,
            load_frame=self.world.load_frame,
            follows_frontiers=mode == "explore",  # route mode keeps to the recorded route
        )
        self.ground_truth = GroundTruthMatcher(self.scene.objects)
        """The graph's objects matched to the scene's instances (analysis and the oracle only)."""
        self.store_image = store_image
        """Where prompt images go (the run folder's store); None keeps none."""

    # -- moving -------------------------------------------------------------------------------------------
    def move(self, state: SubtaskState, to_station: int) -> None:
        """One nav-graph move; raises NavGraphError if it is not an edge."""
        here = state.station
        if to_station == here:
            return
        if to_station not in self.scene.stations[here].neighbors:
            raise NavGraphError(
                f"{self.episode.episode_id}: move {here} -> {to_station} is not a nav-graph edge"
            )
        if to_station in state.path_stations:
            state.revisits += 1
        state.path_stations.append(to_station)

    # -- ground truth -----------------------------------------------------------------------------------
    def target_object_ids(self, subtask: Subtask) -> list[int]:
        """Graph objects matched to the subtask's ground-truth instances (analysis and oracle only)."""
        return target_object_ids(
            self.world.graph, self.scene.objects, subtask.target_ids, matcher=self.ground_truth
        )

    def oracle_truth(
        self, state: SubtaskState, frontiers: Sequence[Frontier], distances: Sequence[float]
    ) -> OracleTruth:
        subtask = state.subtask
        return oracle_truth(
            self.world.graph,
            self.scene.objects,
            subtask.target_ids,
            subtask.viewpoints,
            subtask.goal.category,
            frontiers,
            distances,
            self.world.frames_showing(set(subtask.target_ids)),
            matcher=self.ground_truth,
        )

    # -- one decision step ---------------------------------------------------------------------------------
    def decide(
        self, state: SubtaskState, current_frames: list[int], goal_image: np.ndarray | None
    ) -> StepOutcome:
        station = state.station
        position = self.scene.stations[station].position
        frontiers = self.world.explored.frontiers(position, self.world.frames_seen)
        targets_before = self.target_object_ids(state.subtask)
        state.target_seen = state.target_seen or bool(targets_before)
        distances = (
            [float(d) for d in state.goal_field.distance(np.stack([f.position for f in frontiers]))]
            if frontiers
            else []
        )
        truth = None
        if self.client.sees_ground_truth:

            def truth() -> OracleTruth:
                """Read afresh at every call: AVU may add the target to the graph within the step."""
                return self.oracle_truth(state, frontiers, distances)

        try:
            outcome = self.agent.step(
                StepInputs(
                    goal=state.subtask.goal,
                    goal_image=goal_image,
                    current_frame_ids=current_frames,
                    recent_frame_ids=views_of_last_stations(
                        self.scene, state.path_stations, self.config.reasoning.verify_steps
                    ),
                    frontiers=frontiers,
                    step_index=state.steps,
                    max_steps=state.step_budget,
                    ground_truth=truth,
                )
            )
        except DecisionError as error:
            # calls answered (and paid) before the failure, and the requests of the call that failed
            record_calls(state, self.episode.episode_id, station, error.calls, self.store_image)
            state.failed_requests += getattr(error.cause, "attempts", 0)
            raise
        if outcome.vocabulary_update is not None:  # AVU may have just brought the target into the graph
            state.target_seen = state.target_seen or bool(self.target_object_ids(state.subtask))
        self.record_step(state, position, frontiers, distances, outcome, targets_before)
        state.steps += 1
        return outcome

    def record_step(
        self,
        state: SubtaskState,
        position: np.ndarray,
        frontiers: Sequence[Frontier],
        distances: list[float],
        outcome: StepOutcome,
        targets_before: Sequence[int],
    ) -> None:
        station = state.station
        truths = call_truths(outcome, targets_before, self.target_object_ids(state.subtask), distances)
        state.rejected_targets += rejected_targets(truths, outcome.calls)
        image_hashes, answers = record_calls(
            state, self.episode.episode_id, station, outcome.calls, self.store_image, truths
        )
        chosen = None
        if outcome.kind == "frontier" and outcome.frontier_index is not None:
            chosen = int(outcome.frontier_index)
            regret = frontier_regret(distances, chosen)
            if regret is not None:
                state.regrets.append(regret)
        state.trace_steps.append(
            trace_step(state, station, position, frontiers, chosen, image_hashes, answers, outcome.calls)
        )
        explored = self.world.explored
        state.snapshots.append(
            ExploredSnapshot.from_grid(
                step=state.steps, grid=explored.states, origin=explored.origin, resolution=explored.resolution
            )
        )

    # -- the last mile ---------------------------------------------------------------------------------------
    def finish_at_target(self, state: SubtaskState, object_id: int, budget: int | None = None) -> None:
        """Stop at the verified target: VVD (or the nearest traversable point) picks the final viewpoint and
        the agent walks there (:meth:`walk_leg`)."""
        here = self.scene.stations[state.station].position
        vvd = with_camera_height(self.config.vvd, self.dataset.info.camera_height)
        explored, graph = self.world.explored, self.world.graph
        mile = last_mile(
            graph.objects.get(object_id),
            occluder_points(vvd, explored, graph),
            self.scene.navmap,
            here,
            vvd,
            explored=explored,
        )
        state.chosen_object_id = object_id
        chosen = graph.objects.get(object_id)
        state.chosen_category = chosen.category if chosen is not None else None
        state.target_chosen = object_id in self.target_object_ids(state.subtask)
        state.end_reason = "verified-target"
        state.vvd = mile.vvd
        self.walk_leg(state, mile.leg, budget)

    def walk_leg(self, state: SubtaskState, leg: np.ndarray, budget: int | None) -> None:
        """Walk the final leg a step of ``navigation.walk_step_length`` at a time, as GOAT-Bench's agent
        does: each step costs one step and observes the views recorded at the station nearest where it ends
        (the replay has no views off the stations); a step budget that runs out on the way ends the subtask
        there, without stopping at the target."""
        step_length = self.config.navigation.walk_step_length
        ends = leg_steps(leg, step_length)
        walked = len(ends) if budget is None else min(len(ends), max(budget - state.steps, 0))
        for end in ends[:walked]:
            self.world.observe(station_nearest(self.scene, end))
        state.steps += walked
        if walked < len(ends):
            state.final_leg = leg_until(leg, walked * step_length)
            state.end_reason = "step-budget"
        else:
            state.final_leg = np.asarray(leg, dtype=np.float64).reshape(-1, 3)

    # -- subtasks -------------------------------------------------------------------------------------------
    def new_state(
        self, index: int, subtask: Subtask, start_station: int, start_position: np.ndarray
    ) -> SubtaskState:
        navmap = self.scene.navmap
        return SubtaskState(
            subtask_index=index,
            subtask=subtask,
            start_station=start_station,
            start_position=np.asarray(start_position, dtype=np.float64),
            goal_distance=GoalDistance(navmap, subtask.viewpoints),
            goal_field=DistanceField(navmap, subtask.viewpoints),
            path_stations=[start_station],
        )

    def subtask_start(
        self, subtask: Subtask, previous_station: int, stop: np.ndarray
    ) -> tuple[int, np.ndarray]:
        """Where a subtask starts (station, position): in route mode the first station of its route
        (:func:`subtask_route`; open-loop, the recording decides where the agent is); in explore mode where
        the previous subtask stopped, with the station nearest that point as the one whose views it sees."""
        if self.mode == "route":
            station = subtask_route(subtask, previous_station)[0]
            return station, self.scene.stations[station].position
        return station_nearest(self.scene, stop), np.asarray(stop, dtype=np.float64)

    def rejoin(self, state: SubtaskState) -> None:
        """Explore mode, a subtask that starts off the nav graph (where the previous one stopped, at a
        viewpoint): the agent first walks to its start station, a step of ``walk_step_length`` at a time."""
        station = self.scene.stations[state.start_station].position
        if np.allclose(station, state.start_position):
            return
        way = shortest_path(self.scene.navmap, state.start_position, station)
        state.steps += len(leg_steps(way.positions, self.config.navigation.walk_step_length))

    def run_subtask(self, state: SubtaskState) -> None:
        self.agent.reset_subtask()
        goal = state.subtask.goal
        goal_image = self.dataset.load_goal_image(goal) if goal.type == "image" else None
        if self.mode == "route":
            self.run_route(state, goal_image)
        else:
            self.rejoin(state)
            self.run_explore(state, goal_image)

    def run_route(self, state: SubtaskState, goal_image: np.ndarray | None) -> None:
        route = subtask_route(state.subtask, state.start_station)  # no step budget: its length would tell
        for position_in_route, station in enumerate(route):
            if position_in_route > 0:
                self.move(state, station)
            frames = self.world.observe(station)
            outcome = self.decide(state, frames, goal_image)
            if outcome.kind == "target" and outcome.object_id is not None:
                self.finish_at_target(state, outcome.object_id)
                return
        state.end_reason = "route-exhausted"

    def run_explore(self, state: SubtaskState, goal_image: np.ndarray | None) -> None:
        navmap = self.scene.navmap
        area = float(navmap.navigable.sum()) * navmap.resolution**2
        budget = explore_step_budget(area, self.config.navigation.explore_step_budget)
        state.step_budget = budget
        observed = self.world.observed_stations
        goal_station: int | None = None
        while state.steps < budget:
            station = state.station
            frames = self.world.observe(station)
            outcome = self.decide(state, frames, goal_image)
            if outcome.kind == "target" and outcome.object_id is not None:
                self.finish_at_target(state, outcome.object_id, budget)
                return
            chosen = state.trace_steps[-1].chosen_frontier
            if outcome.kind == "frontier" and chosen is not None:
                frontier = np.asarray(state.trace_steps[-1].frontiers[chosen])
                goal_station = station_nearest(self.scene, frontier)
            if goal_station is None or goal_station == station:
                goal_station = nearest_unobserved_station(self.scene, station, observed)
                if goal_station is None:
                    state.end_reason = "explored-everything"
                    return
            path = station_path(self.scene, station, goal_station)
            if path is None or len(path) < 2:
                state.unreachable_frontiers += 1
                goal_station = nearest_unobserved_station(self.scene, station, observed)
                path = station_path(self.scene, station, goal_station) if goal_station is not None else None
                if path is None or len(path) < 2:
                    state.end_reason = "no-reachable-frontier"
                    return
            self.move(state, path[1])
        state.end_reason = "step-budget"

    def outcome_of(self, state: SubtaskState, wall_time_s: float) -> tuple[SubtaskResult, SubtaskTrace]:
        return subtask_outcome(
            state,
            episode_id=self.episode.episode_id,
            scene=self.scene,
            graph=self.world.graph,
            success_distance=self.dataset.info.success_distance,
            wall_time_s=wall_time_s,
            success_rule=self.config.scoring.success_rule,
        )

    def run(
        self,
        *,
        fail_fast: bool = False,
        on_subtask: Callable[[SubtaskResult], object] | None = None,
        start: Boundary | None = None,
        on_boundary: OnBoundary | None = None,
    ) -> EpisodeRecord:
        """The subtasks in order, from ``start`` (default the first, at the episode's start station; the
        record holds those run), each result passed to ``on_subtask`` as it is known (a progress bar); a
        failing subtask is recorded with its reason and the episode goes on from where the agent stands
        (``fail_fast`` re-raises instead). ``on_boundary`` is called after each subtask but the last and
        one that failed. Log records made during a subtask name it (``replaying``). A read-only cache's miss
        is not a failure of the episode: its ``CacheMissError`` stops the run, naming the episode and
        station."""
        results, decisions, traces = [], [], []
        if start is None:
            first = self.episode.start_station
            start = Boundary(0, first, self.scene.stations[first].position)
        station, stop = start.station, start.stop
        for index in range(start.index, len(self.episode.subtasks)):
            subtask = self.episode.subtasks[index]
            started = time.perf_counter()
            state = self.new_state(index, subtask, *self.subtask_start(subtask, station, stop))
            try:
                with replaying(self.episode.episode_id, index):
                    self.run_subtask(state)
            except Exception as error:
                if isinstance(getattr(error, "cause", None), CacheMissError):  # read-only: the run stops
                    raise error.cause.at(self.episode.episode_id, state.station) from None
                if fail_fast:
                    raise
                state.end_reason = "error"
                state.error = f"{type(error).__name__}: {error}"
                failed_call = isinstance(error, DecisionError) and not isinstance(error.cause, PromptError)
                state.error_source = "vlm" if failed_call else "replay"
                logger.error("episode %s subtask %d failed: %s", self.episode.episode_id, index, state.error)
                logger.debug("episode %s subtask %d failed", self.episode.episode_id, index, exc_info=True)
            result, trace = self.outcome_of(state, time.perf_counter() - started)
            results.append(result)
            if on_subtask is not None:
                on_subtask(result)
            decisions.extend(state.decisions)
            traces.append(trace)
            station = state.station
            stop = state.final_leg[-1] if len(state.final_leg) else self.scene.stations[station].position
            last = index + 1 == len(self.episode.subtasks)
            if on_boundary is not None and not last and state.end_reason != "error":
                on_boundary(self, Boundary(index + 1, station, stop), decisions)
        return EpisodeRecord(
            episode_id=self.episode.episode_id,
            scene=self.episode.scene,
            results=results,
            decisions=decisions,
            traces=traces,
        )
