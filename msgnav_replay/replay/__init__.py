"""Stage 7, replay (DESIGN.md section 4): drives the agent over a dataset. One episode at a time
(:class:`EpisodeReplay`: route or explore mode, lifelong graph and explored map, the last mile), a whole
run (:func:`run_evaluation`: episodes in flight on threads, processes or a Ray cluster, resume) into the
run folder that :mod:`msgnav_replay.eval` defines.
"""

from ._bench import BenchResult, bench_template
from ._episode import EpisodeReplay, NavGraphError
from ._ground_truth import target_object_ids
from ._logs import logs_above_progress_bar
from ._replay_cache import ReplayCache, open_replay_cache, replay_cache_folder
from ._route import episode_routes, route_stations, subtask_route
from ._run import EvalInputError, EvalOptions, RunOutcome, TooManyInvalidAnswers, run_epochs, run_evaluation
from ._workers import EpisodeFailure
from ._world import ReplayWorld, graph_builder, resolve_admission, resolve_rooms, views_of_last_stations

__all__ = [
    "BenchResult",
    "EpisodeFailure",
    "EpisodeReplay",
    "EvalInputError",
    "EvalOptions",
    "NavGraphError",
    "ReplayCache",
    "ReplayWorld",
    "RunOutcome",
    "TooManyInvalidAnswers",
    "bench_template",
    "episode_routes",
    "graph_builder",
    "logs_above_progress_bar",
    "open_replay_cache",
    "replay_cache_folder",
    "resolve_admission",
    "resolve_rooms",
    "route_stations",
    "run_epochs",
    "run_evaluation",
    "subtask_route",
    "target_object_ids",
    "views_of_last_stations",
]
