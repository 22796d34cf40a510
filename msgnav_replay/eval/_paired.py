"""Paired statistics of two runs over their matched subtasks: did B's change help, or is it noise?

Subtasks are matched by (episode id, subtask index). For each metric (SR, SPL, SR at every threshold, and
both per goal type) the paired difference is mean_i(b_i) - mean_i(a_i) over the matched subtasks, with a
95 % interval from a bootstrap that resamples **episodes**, not subtasks: the subtasks of a lifelong
episode share one scene graph, explored map and vocabulary, so an early subtask's luck carries into the
later ones and they are not independent draws; resampling whole episodes keeps that dependence inside each
draw, and the interval is wider (honest) where subtasks are correlated. SR also gets the exact two-sided
McNemar p-value on its flips. The verdict follows the interval: ``better`` when it lies above 0,
``worse`` below, else ``not distinguishable at 95 %``; for a success rate the McNemar test must agree
(p < 0.05), since with few flips the percentile interval is too narrow to trust (a single flipped
subtask, alone in its group, gives the interval [1, 1]).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..dataset import GOAL_TYPES
from ._metrics import SR_THRESHOLDS, is_success, stop_distance, threshold_key
from ._records import SubtaskResult

BOOTSTRAP_RESAMPLES = 10_000
"""Episode resamples of the bootstrap."""
BOOTSTRAP_SEED = 0
"""Seed of the bootstrap's generator: the same two runs print the same interval."""
CONFIDENCE = 0.95
"""Coverage of the interval (two-sided percentile interval)."""
BETTER, WORSE, UNDECIDED = "better", "worse", "not distinguishable at 95 %"
"""The verdicts."""


@dataclass(frozen=True)
class PairedMetric:
    """One metric over the matched subtasks of two runs."""

    name: str
    """``sr``, ``spl``, ``sr_at_threshold.0.25``, ``by_goal_type.image.sr``, ..."""
    a: float
    """mean_i a_i over the matched subtasks (run A)."""
    b: float
    """mean_i b_i (run B)."""
    delta: float
    """b - a, the paired difference."""
    ci95: tuple[float, float]
    """The 95 % episode-bootstrap percentile interval of the difference."""
    verdict: str
    """:data:`BETTER`, :data:`WORSE` or :data:`UNDECIDED` (:func:`verdict`)."""
    n_subtasks: int
    """Matched subtasks the metric is over."""
    n_episodes: int
    """Episodes those subtasks belong to (the bootstrap's resampling units)."""
    p_mcnemar: float | None = None
    """Success metrics: exact two-sided McNemar p on the flips (:func:`mcnemar_p`); None for SPL."""
    flips: tuple[int, int] | None = None
    """Success metrics: (b, c) = (successes only in A, successes only in B)."""


@dataclass(frozen=True)
class PairedComparison:
    """Run B against run A, subtask by subtask."""

    n_subtasks: int
    """Subtasks in both runs."""
    n_episodes: int
    """Episodes those subtasks belong to."""
    metrics: list[PairedMetric]
    """Overall SR and SPL, the threshold sweep, then per goal type SR and SPL (goal types with matched
    subtasks only)."""
    resamples: int = BOOTSTRAP_RESAMPLES
    seed: int = BOOTSTRAP_SEED

    def metric(self, name: str) -> PairedMetric | None:
        """The metric of that name, if compared."""
        return next((m for m in self.metrics if m.name == name), None)


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p-value: p = min(1, 2 * BinomCDF(min(b, c); b + c, 1/2)), b the subtasks
    that succeed only in A and c only in B; 1.0 when nothing flipped (b + c = 0)."""
    if b + c == 0:
        return 1.0
    from scipy.stats import binom  # only here: scipy's import is slow, and the protocol check runs first

    return float(min(1.0, 2.0 * binom.cdf(min(b, c), b + c, 0.5)))


def episode_bootstrap_ci(
    episode_ids: Sequence[str],
    differences: Sequence[float],
    *,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
    confidence: float = CONFIDENCE,
) -> tuple[float, float]:
    """Percentile interval of the mean paired difference, resampling episodes with replacement.

    With E episodes, episode e holding n_e subtasks whose differences sum to s_e, one resample draws E
    episodes e_1..e_E uniformly with replacement and takes sum_k s_{e_k} / sum_k n_{e_k} (the mean over the
    subtasks of the episodes drawn, each as often as drawn); the interval is the (1 - confidence) / 2 and
    (1 + confidence) / 2 percentiles (numpy's linear interpolation) of ``resamples`` such means.
    Why episodes: see the module docstring.
    """
    if len(episode_ids) != len(differences) or not len(differences):
        raise ValueError("one difference per subtask, at least one subtask")
    names, index = np.unique(np.asarray(episode_ids, dtype=object), return_inverse=True)
    sums = np.bincount(index, weights=np.asarray(differences, dtype=np.float64), minlength=len(names))
    counts = np.bincount(index, minlength=len(names)).astype(np.float64)
    draws = np.random.default_rng(seed).integers(0, len(names), size=(resamples, len(names)))
    means = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    tail = (1.0 - confidence) / 2.0 * 100.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return float(low), float(high)


def verdict(ci95: tuple[float, float], p_mcnemar: float | None = None) -> str:
    """``better`` when the interval lies above 0 (low > 0), ``worse`` below (high < 0), else
    ``not distinguishable at 95 %`` (the interval holds 0); a success rate's McNemar p, when given, must
    also be below 1 - 0.95."""
    low, high = ci95
    if p_mcnemar is not None and p_mcnemar >= 1.0 - CONFIDENCE:
        return UNDECIDED
    if low > 0:
        return BETTER
    if high < 0:
        return WORSE
    return UNDECIDED


def matched_pairs(
    results_a: Sequence[SubtaskResult], results_b: Sequence[SubtaskResult]
) -> list[tuple[SubtaskResult, SubtaskResult]]:
    """(a, b) per subtask in both runs, matched by (episode id, subtask index), in run A's order."""
    by_key = {r.key: r for r in results_b}
    return [(a, by_key[a.key]) for a in results_a if a.key in by_key]


def paired_metric(
    name: str,
    pairs: Sequence[tuple[SubtaskResult, SubtaskResult]],
    value: Callable[[SubtaskResult], float],
    *,
    success: bool,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> PairedMetric:
    """The paired figures of one per-subtask ``value`` (a 0/1 success when ``success``, which adds the
    McNemar p) over ``pairs`` (at least one)."""
    a = np.asarray([value(x) for x, _ in pairs], dtype=np.float64)
    b = np.asarray([value(y) for _, y in pairs], dtype=np.float64)
    episodes = [x.episode_id for x, _ in pairs]
    ci95 = episode_bootstrap_ci(episodes, b - a, resamples=resamples, seed=seed)
    flips = (int(np.sum((a > 0) & (b == 0))), int(np.sum((a == 0) & (b > 0)))) if success else None
    p_value = mcnemar_p(*flips) if flips is not None else None
    return PairedMetric(
        name=name,
        a=float(a.mean()),
        b=float(b.mean()),
        delta=float(b.mean()) - float(a.mean()),
        ci95=ci95,
        verdict=verdict(ci95, p_value),
        n_subtasks=len(pairs),
        n_episodes=len(set(episodes)),
        p_mcnemar=p_value,
        flips=flips,
    )


def paired_statistics(
    results_a: Sequence[SubtaskResult],
    results_b: Sequence[SubtaskResult],
    *,
    thresholds: Sequence[float] = SR_THRESHOLDS,
    resamples: int = BOOTSTRAP_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> PairedComparison:
    """Paired SR, SPL, SR at each threshold and per goal type SR and SPL of B against A over their matched
    subtasks (each run's results already scored at its success distance; the threshold sweep rescores
    both at each threshold). No matched subtask: no metric."""
    pairs = matched_pairs(results_a, results_b)
    options = {"resamples": resamples, "seed": seed}

    def success(r: SubtaskResult) -> float:
        return float(r.success)

    def success_within(threshold: float) -> Callable[[SubtaskResult], float]:
        return lambda r: float(is_success(stop_distance(r), threshold))

    def spl(r: SubtaskResult) -> float:
        return r.spl

    metrics: list[PairedMetric] = []
    if pairs:
        metrics += [
            paired_metric("sr", pairs, success, success=True, **options),
            paired_metric("spl", pairs, spl, success=False, **options),
        ]
        metrics += [
            paired_metric(
                f"sr_at_threshold.{threshold_key(t)}", pairs, success_within(t), success=True, **options
            )
            for t in thresholds
        ]
    goal_types = list(GOAL_TYPES) + sorted({a.goal_type for a, _ in pairs} - set(GOAL_TYPES))
    for goal_type in goal_types:
        group = [(a, b) for a, b in pairs if a.goal_type == goal_type]
        if group:
            metrics += [
                paired_metric(f"by_goal_type.{goal_type}.sr", group, success, success=True, **options),
                paired_metric(f"by_goal_type.{goal_type}.spl", group, spl, success=False, **options),
            ]
    return PairedComparison(
        n_subtasks=len(pairs),
        n_episodes=len({a.episode_id for a, _ in pairs}),
        metrics=metrics,
        resamples=resamples,
        seed=seed,
    )


def paired_json(paired: PairedComparison) -> dict:
    """The ``paired`` block of ``compare --json``: ``n_subtasks``, ``n_episodes``, ``resamples``, ``seed``
    and per metric {``a``, ``b``, ``delta``, ``ci95``: [low, high], ``verdict``, ``n_subtasks``,
    ``n_episodes``} (+ ``p_mcnemar`` and ``flips`` {``a_only``, ``b_only``} for success metrics), nested
    by the metric's dotted name: ``paired.sr``, ``paired.sr_at_threshold["0.25"]``,
    ``paired.by_goal_type.image.spl``."""
    block: dict = {
        "n_subtasks": paired.n_subtasks,
        "n_episodes": paired.n_episodes,
        "resamples": paired.resamples,
        "seed": paired.seed,
    }
    for metric in paired.metrics:
        figures = {
            "a": metric.a,
            "b": metric.b,
            "delta": metric.delta,
            "ci95": list(metric.ci95),
            "verdict": metric.verdict,
            "n_subtasks": metric.n_subtasks,
            "n_episodes": metric.n_episodes,
        }
        if metric.flips is not None:
            figures["p_mcnemar"] = metric.p_mcnemar
            figures["flips"] = {"a_only": metric.flips[0], "b_only": metric.flips[1]}
        head, _, rest = metric.name.partition(".")
        if head == "sr_at_threshold":
            block.setdefault(head, {})[rest] = figures
        elif head == "by_goal_type":
            goal_type, _, name = rest.rpartition(".")
            block.setdefault(head, {}).setdefault(goal_type, {})[name] = figures
        else:
            block[metric.name] = figures
    return block
