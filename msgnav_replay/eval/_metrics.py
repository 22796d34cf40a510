"""Navigation and VLM metrics over a run's records (DESIGN.md section 6; GOAT-Bench / Habitat definitions).

Each measure is a small pure function with its formula in the docstring.
:func:`summarize` assembles them into the ``summary.json`` dictionary. Every
navigation figure is recomputed from the records' distances and path lengths
at the success distance asked for, so the same run can be scored at any
threshold without a VLM (paper Table 5: SR at 0.25 ... 1.0 m from one run).
Figures that differ between identical re-runs (wall times, latencies) live
under the ``timing`` key only.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ..config import SUCCESS_RULES, SuccessRule
from ..dataset import GOAL_TYPES
from ._diagnostics import template_diagnostics
from ._failures import failure_counts, failure_kind, is_vlm_error
from ._records import DecisionRecord, SubtaskResult

SR_THRESHOLDS = (0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 1.0)
"""Success distances (m) of the threshold sweep, as the paper's Table 5."""

SUMMARY_FORMAT = 3
"""Version of the ``summary.json`` layout (2: ``vlm.images_per_query`` became ``vlm.images_per_prompt``,
and the ``kss`` figures came; 3: ``success_rule``, ``protocol``, each group's ``sr_stop`` /
``sr_any_stop``, the ``failures`` counts and the per-prompt ``templates`` figures)."""

_TOLERANCE = 1e-9
_LENGTH_TOLERANCE = 1e-6
"""Metres: rounding allowed in the length invariants."""


class MetricError(ValueError):
    """A metric invariant that does not hold (a bug in the records, never a user error to skip)."""


def is_success(distance_to_goal: float | None, success_distance: float) -> bool:
    """S = 1 if d < success_distance else 0, d the geodesic distance to the nearest goal viewpoint.

    An unmeasured distance (None) is a failure.
    """
    return distance_to_goal is not None and distance_to_goal < success_distance


def stop_distance(result: SubtaskResult, rule: SuccessRule = "stop") -> float | None:
    """The distance success is judged on, by the success rule:

    - ``stop`` (GOAT-Bench / Habitat): distance_to_goal if the agent stopped there itself (STOP), else None,
      a failure at any threshold (an agent that never stops does not succeed by passing the goal);
    - ``any-stop`` (MSGNav's public code): distance_to_goal where the subtask ended, STOP or not (a route
      or step budget that runs out near the goal counts).
    """
    if rule not in SUCCESS_RULES:
        raise MetricError(f"unknown success rule {rule!r} (one of {', '.join(SUCCESS_RULES)})")
    return result.distance_to_goal if result.stopped or rule == "any-stop" else None


def spl(success: bool, shortest_path_length: float, path_length: float) -> float:
    """SPL = S * L* / max(L*, L) (Anderson et al. 2018, as Habitat's ``SPL`` measure).

    Edge case L* = L = 0 (started on a goal viewpoint and never moved): max(L*, L) = 0, and SPL = S,
    the limit of L*/max(L*, L) as both shrink together. L* = 0 < L gives SPL = 0 by the formula.
    """
    if not success:
        return 0.0
    longest = max(shortest_path_length, path_length)
    return 1.0 if longest == 0 else shortest_path_length / longest


def mean(values: Sequence[float]) -> float | None:
    """Arithmetic mean sum(v) / n; None for no values."""
    return float(np.mean(np.asarray(values, dtype=np.float64))) if len(values) else None


def success_rate(distances: Sequence[float | None], success_distance: float) -> float | None:
    """SR = (1 / N) * sum_i S_i at the given success distance; None for N = 0."""
    return mean([float(is_success(d, success_distance)) for d in distances])


def sr_at_thresholds(
    distances: Sequence[float | None], thresholds: Sequence[float] = SR_THRESHOLDS
) -> dict[str, float | None]:
    """SR(d) = (1 / N) * sum_i [d_i < d] for each threshold d, all from the same distances d_i.

    Keys are :func:`threshold_key` strings ("0.25", ..., "1.0").
    """
    return {threshold_key(d): success_rate(distances, d) for d in thresholds}


def threshold_key(threshold: float) -> str:
    """A threshold as a summary key: ``repr`` of the float ("0.25", "1.0")."""
    return repr(float(threshold))


def rescore(result: SubtaskResult, success_distance: float, rule: SuccessRule = "stop") -> SubtaskResult:
    """The result with S and SPL recomputed at ``success_distance`` under the success ``rule`` (from stop,
    distance, path lengths): S = [d < success_distance], d = :func:`stop_distance`. The one place a
    subtask's success is decided; its ``failure`` kind is decided with it (:func:`failure_kind`: a stop
    too far is ``last_mile`` at one distance and a success at a larger one)."""
    success = is_success(stop_distance(result, rule), success_distance)
    scored = result.model_copy(
        update={"success": success, "spl": spl(success, result.shortest_path_length, result.path_length)}
    )
    return scored.model_copy(update={"failure": failure_kind(scored)})


def check_recorded_scores(
    results: Iterable[SubtaskResult], success_distance: float, rule: SuccessRule = "stop"
) -> None:
    """Raise :class:`MetricError` if a recorded S or SPL differs from the formulas at ``success_distance``
    under ``rule``."""
    for result in results:
        expected = rescore(result, success_distance, rule)
        if expected.success != result.success or abs(expected.spl - result.spl) > _TOLERANCE:
            raise MetricError(
                f"{subtask_label(result)}: recorded success={result.success} "
                f"spl={result.spl} but distance {result.distance_to_goal} m, "
                f"L*={result.shortest_path_length} m, "
                f"L={result.path_length} m give success={expected.success} spl={expected.spl} at "
                f"{success_distance} m ({rule})"
            )


def check_spl_not_above_sr(sr: float | None, spl_mean: float | None, *, where: str = "overall") -> None:
    """Raise :class:`MetricError` unless SPL <= SR (each SPL_i <= S_i, so their means must order too)."""
    if sr is not None and spl_mean is not None and spl_mean > sr + _TOLERANCE:
        raise MetricError(f"{where}: SPL {spl_mean} exceeds SR {sr}")


def subtask_label(result: SubtaskResult) -> str:
    """How errors name a subtask: ``episode#index``."""
    return f"subtask {result.episode_id}#{result.subtask_index}"


def check_path_invariants(results: Iterable[SubtaskResult]) -> None:
    """Raise :class:`MetricError` naming the subtask unless no path is shorter than its shortest path, as
    R2R's evaluator checks on every run: L*_i <= L_i + d_i, since with one metric for both, d(start, G) <=
    d(start, end) + d(end, G) <= L + d (skipped when d was not measured). (SPL_i <= S_i is a rule of the
    records themselves.)"""
    for result in results:
        distance = result.distance_to_goal
        if (
            distance is not None
            and result.shortest_path_length > result.path_length + distance + _LENGTH_TOLERANCE
        ):
            raise MetricError(
                f"{subtask_label(result)}: shortest path L*={result.shortest_path_length} m is longer than "
                f"the path walked L={result.path_length} m plus the distance left {distance} m"
            )


def check_geodesic_bound(label: str, geodesic_m: float, straight_line_m: float) -> None:
    """Raise :class:`MetricError` unless a geodesic distance is at least the straight-line distance between
    the same points (so a distance to goal of 0 is measured only at a goal viewpoint)."""
    if geodesic_m < straight_line_m - _LENGTH_TOLERANCE:
        raise MetricError(
            f"{label}: geodesic distance {geodesic_m} m is shorter than the straight line {straight_line_m} m"
        )


def images_per_prompt(images_sent: int, vlm_calls: int) -> float | None:
    """Images per prompt = images sent / VLM calls, over every question (goal images, key images, views,
    frontier images); None without calls. Not the paper's figure: see :func:`key_images_per_query`."""
    return images_sent / vlm_calls if vlm_calls else None


def key_images_per_query(key_images: int | None, find_target_queries: int) -> float | None:
    """The paper's images per query (3.3.1, "about 4 images per query" with KSS) = scene-graph images in
    the find_target prompts / find_target prompts (goal image and current views left out); None without
    such a prompt or when the images were not counted."""
    return key_images / find_target_queries if find_target_queries and key_images is not None else None


def weighted_frontier_regret(results: Sequence[SubtaskResult]) -> float | None:
    """Mean regret over all frontier choices: sum_i r_i * n_i / sum_i n_i, r_i the subtask's mean regret (m)
    and n_i its number of choices; None when no frontier was chosen."""
    scored = [r for r in results if r.frontier_regret_m is not None]
    choices = sum(r.frontier_choices for r in scored)
    if not choices:
        return None
    return math.fsum(r.frontier_regret_m * r.frontier_choices for r in scored) / choices


def navigation_metrics(
    results: Sequence[SubtaskResult],
    success_distance: float,
    thresholds: Sequence[float] = SR_THRESHOLDS,
    *,
    rule: SuccessRule = "stop",
    where: str = "overall",
) -> dict[str, Any]:
    """SR, SPL (mean of S_i * L*_i / max(L*_i, L_i)), the threshold sweep and target rates of a group,
    all under the success ``rule``; ``sr_stop`` and ``sr_any_stop`` give SR under each rule side by side
    (one of them equals ``sr``).

    ``target_seen`` / ``target_chosen`` are the fractions of subtasks whose target was ever in the graph and
    was chosen: SR below target_chosen points at the last mile, target_chosen below target_seen at reasoning,
    target_seen below 1 at perception or exploration.
    """
    rescored = [rescore(r, success_distance, rule) for r in results]
    check_path_invariants(rescored)
    sr = mean([float(r.success) for r in rescored])
    spl_mean = mean([r.spl for r in rescored])
    check_spl_not_above_sr(sr, spl_mean, where=where)
    distances = [stop_distance(r, rule) for r in results]
    measured = [r.distance_to_goal for r in results if r.distance_to_goal is not None]
    by_rule = {
        f"sr_{name.replace('-', '_')}": success_rate(
            [stop_distance(r, name) for r in results], success_distance
        )
        for name in SUCCESS_RULES
    }
    return {
        "subtasks": len(results),
        "sr": sr,
        **by_rule,
        "spl": spl_mean,
        "sr_at_threshold": sr_at_thresholds(distances, thresholds),
        "distance_to_goal_mean": mean(measured),
        "path_length_mean": mean([r.path_length for r in results]),
        "target_seen": mean([float(r.target_seen) for r in results]),
        "target_chosen": mean([float(r.target_chosen) for r in results]),
    }


def vlm_totals(results: Sequence[SubtaskResult]) -> dict[str, Any]:
    """Sums of the VLM counters over the subtasks, calls per template, and images per prompt."""
    by_template: Counter[str] = Counter()
    for result in results:
        by_template.update(result.vlm_calls_by_template)
    calls = sum(r.vlm_calls for r in results)
    images = sum(r.images_sent for r in results)
    return {
        "calls": calls,
        "requests": sum(r.vlm_requests for r in results),
        "cache_hits": sum(r.cache_hits for r in results),
        "tokens_in": sum(r.tokens_in for r in results),
        "tokens_out": sum(r.tokens_out for r in results),
        "images_sent": images,
        "images_per_prompt": images_per_prompt(images, calls),
        "invalid_answers": sum(r.invalid_answers for r in results),
        "repairs": sum(r.repairs for r in results),
        "fallbacks": sum(r.fallbacks for r in results),
        "cost_usd": math.fsum(r.cost_usd for r in results),
        "calls_by_template": dict(sorted(by_template.items())),
    }


def kss_totals(results: Sequence[SubtaskResult]) -> dict[str, Any]:
    """The key-subgraph figures of the find_target prompts: their number, the key images they carried and
    :func:`key_images_per_query`, and how many the ``kss.max_images`` cap cut; the counts are None when a
    subtask did not record them (a run written before they were counted)."""
    queries = sum(r.vlm_calls_by_template.get("find_target", 0) for r in results)
    counted = all(r.key_images is not None and r.capped_queries is not None for r in results)
    key_images = sum(r.key_images or 0 for r in results) if counted else None
    return {
        "find_target_queries": queries,
        "key_images": key_images,
        "key_images_per_query": key_images_per_query(key_images, queries),
        "capped_queries": sum(r.capped_queries or 0 for r in results) if counted else None,
    }


def vvd_totals(results: Sequence[SubtaskResult]) -> dict[str, int]:
    """The last miles' viewpoint decisions: how many subtasks reached one, in how many its rings had to
    widen (``vvd.widen_step``) and in how many it fell back to the nearest traversable point."""
    decided = [r for r in results if r.vvd_fallback is not None]
    return {
        "decisions": len(decided),
        "widened": sum(bool(r.vvd_widened) for r in decided),
        "fallbacks": sum(bool(r.vvd_fallback) for r in decided),
    }


def timing(results: Sequence[SubtaskResult], decisions: Sequence[DecisionRecord] | None) -> dict[str, Any]:
    """Nondeterministic figures: total and mean subtask wall time, VLM latency mean / p50 / p95 (s)."""
    latencies = np.asarray([d.latency_s for d in decisions or () if not d.cache_hit], dtype=np.float64)
    return {
        "wall_time_s": math.fsum(r.wall_time_s for r in results),
        "wall_time_per_subtask_s": mean([r.wall_time_s for r in results]),
        "vlm_latency_mean_s": float(latencies.mean()) if latencies.size else None,
        "vlm_latency_p50_s": float(np.percentile(latencies, 50)) if latencies.size else None,
        "vlm_latency_p95_s": float(np.percentile(latencies, 95)) if latencies.size else None,
    }


def summarize(
    results: Sequence[SubtaskResult],
    success_distance: float,
    *,
    failed_episodes: Sequence[str] = (),
    decisions: Sequence[DecisionRecord] | None = None,
    thresholds: Sequence[float] = SR_THRESHOLDS,
    rule: SuccessRule = "stop",
    protocol: str | None = None,
) -> dict[str, Any]:
    """The ``summary.json`` dictionary of a run.

    Args:
        results: every subtask of the run, in run order.
        success_distance: S_i = [d_i < success_distance] (m), d_i by :func:`stop_distance` under ``rule``.
        failed_episodes: ids of episodes that failed (listed as given).
        decisions: the run's VLM calls, for the per-prompt ``templates`` figures
            (:func:`template_diagnostics`) and the latency figures under ``timing``.
        thresholds: success distances of the ``sr_at_threshold`` sweep.
        rule: the success rule (``stop``: the agent must have stopped there; ``any-stop``: where it ended).
        protocol: the name of the protocol profile the run was made under (the summary records it).

    Raises:
        MetricError: SPL > SR overall or in a goal type, or a subtask breaks :func:`check_path_invariants`.
    """
    if success_distance <= 0:
        raise MetricError(f"success distance must be positive, got {success_distance}")
    goal_types = list(GOAL_TYPES) + sorted({r.goal_type for r in results} - set(GOAL_TYPES))
    by_goal_type = {
        goal_type: navigation_metrics(
            [r for r in results if r.goal_type == goal_type],
            success_distance,
            thresholds,
            rule=rule,
            where=f"goal type '{goal_type}'",
        )
        for goal_type in goal_types
    }
    overall = navigation_metrics(results, success_distance, thresholds, rule=rule)
    overall["episodes"] = len({r.episode_id for r in results})
    answered = [r for r in results if not is_vlm_error(r)]
    overall["vlm_error_subtasks"] = len(results) - len(answered)
    overall["sr_without_vlm_errors"] = sum(r.success for r in answered) / len(answered) if answered else None
    regret = weighted_frontier_regret(results)
    return {
        "format": SUMMARY_FORMAT,
        "success_distance": float(success_distance),
        "success_rule": rule,
        "protocol": protocol,
        "overall": overall,
        "by_goal_type": by_goal_type,
        "sr_at_threshold": overall["sr_at_threshold"],
        "end_reasons": dict(sorted(Counter(r.end_reason for r in results).items())),
        "failures": failure_counts([rescore(r, success_distance) for r in results]),
        "frontier_regret_m": {
            "mean": regret,
            "choices": sum(r.frontier_choices for r in results),
        },
        "vlm": vlm_totals(results),
        "kss": kss_totals(results),
        "templates": template_diagnostics(decisions or ()),
        "vvd": vvd_totals(results),
        "failed_episodes": list(failed_episodes),
        "errors": sum(r.error is not None for r in results),
        "timing": timing(results, decisions),
    }


def deterministic_summary(summary: dict[str, Any]) -> dict[str, Any]:
    """The summary without its nondeterministic ``timing`` figures: equal across identical re-runs."""
    return {key: value for key, value in summary.items() if key != "timing"}


EPOCH_FIGURES = ("sr", "spl")
"""The overall figures ``eval --epochs`` reports across epochs."""


def across_epochs(values: Sequence[float], confidence: float = 0.95) -> dict[str, Any]:
    """Mean, sample standard deviation s (ddof 1) and the Student-t interval mean -/+ t_{(1+c)/2, n-1} *
    s / sqrt(n) of one figure over n epochs (s and the interval None for one epoch)."""
    from scipy import stats

    n = len(values)
    mean_value = float(np.mean(values)) if n else None
    if n < 2:
        return {"epochs": n, "mean": mean_value, "std": None, "interval": None, "confidence": confidence}
    std = float(np.std(values, ddof=1))
    half = float(stats.t.ppf((1 + confidence) / 2, n - 1)) * std / math.sqrt(n)
    return {
        "epochs": n,
        "mean": mean_value,
        "std": std,
        "interval": [mean_value - half, mean_value + half],
        "confidence": confidence,
    }
