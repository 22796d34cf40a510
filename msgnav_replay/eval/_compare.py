"""Comparing two runs: what the comparison varies, paired statistics, metric deltas, subtasks whose outcome
changed, the first decision that differed.

The view a prompt engineer needs after changing a template or a model: the manifests are checked first
(:mod:`._protocol`: same data, and what else differs); each run's metrics are recomputed from its own
records (at its own success distance unless one is given); subtasks are matched by (episode id, subtask
index) for the paired differences and their intervals (:mod:`._paired`), and for each subtask whose
success flipped the two runs' VLM calls are walked in order to the first whose parsed decision or raw
reply differs. Several runs are each compared with the first (:func:`format_runs`).
"""

from __future__ import annotations

import difflib
import json
import urllib.parse
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..dataset import GOAL_TYPES, Goal, NavMap
from ._failures import FAILURE_KINDS
from ._metrics import rescore, summarize
from ._paired import PairedComparison, PairedMetric, paired_statistics
from ._protocol import ProtocolCheck, check_protocol
from ._records import DecisionRecord, SubtaskResult
from ._report import (
    REPORT_IMAGES_DIR,
    CallView,
    ImageFiles,
    PagePictures,
    Picture,
    SubtaskView,
    _dataset_goals,
    _load_navmaps,
    _open_dataset,
    _relative_href,
    calls_by_subtask,
    episode_page,
    html_environment,
    navmap_defs,
    report_files_dir,
    run_description,
    subtask_anchor,
    subtask_view,
)
from ._runfolder import REPORT_HTML, RunFolder, write_atomic

REPLY_CHARS_SHOWN = 240
"""Replies longer than this are cut in the text output."""


@dataclass(frozen=True)
class MetricDelta:
    """One metric in both runs."""

    name: str
    """Dotted summary path, e.g. ``overall.sr``, ``by_goal_type.image.spl``, ``sr_at_threshold.0.25``."""
    a: float | None
    """Value in run A (None when undefined, e.g. SR of an empty goal type)."""
    b: float | None
    """Value in run B."""

    @property
    def delta(self) -> float | None:
        """b - a; None if either is undefined."""
        return None if self.a is None or self.b is None else self.b - self.a

    @property
    def change(self) -> str | None:
        """``better`` or ``worse`` for B against A by the metric's direction (:func:`metric_direction`);
        None when it did not move, is undefined or has no better side."""
        direction = metric_direction(self.name)
        if not direction or not self.delta:
            return None
        return "better" if self.delta * direction > 0 else "worse"


LOWER_IS_BETTER = frozenset(
    [
        "frontier_regret_m.mean",
        "vlm.calls",
        "vlm.tokens_in",
        "vlm.tokens_out",
        "vlm.images_per_prompt",
        "kss.key_images_per_query",
        "vlm.invalid_answers",
        "vlm.fallbacks",
        "vlm.cost_usd",
        "templates.explore_frontier.regret_m",
        "templates.verify.confusion.fp",
        "templates.verify.confusion.fn",
    ]
)
"""Compared metrics where less is better: regret (m), what the VLM costs for the same decisions (not
``vlm.requests`` nor ``vlm.cache_hits``: what the cache held decides them, not the run), and
verification's errors."""

HIGHER_IS_BETTER = frozenset(
    [
        "templates.kss_select.target_kept",
        "templates.find_target.precision",
        "templates.find_target.recall",
        "templates.verify.confusion.tp",
        "templates.verify.confusion.tn",
    ]
)
"""Per-prompt diagnostics where more is better (besides SR and SPL)."""

TEMPLATE_FIGURES = (
    "templates.kss_select.target_kept",
    "templates.find_target.precision",
    "templates.find_target.recall",
    "templates.verify.confusion.tp",
    "templates.verify.confusion.fp",
    "templates.verify.confusion.tn",
    "templates.verify.confusion.fn",
    "templates.explore_frontier.regret_m",
)
"""The per-prompt diagnostics compared (``summary.json``'s ``templates``)."""


def metric_direction(name: str) -> int:
    """+1 when a higher value is better (SR and SPL overall, per goal type and along the threshold
    sweep, :data:`HIGHER_IS_BETTER`), -1 when a lower one is (:data:`LOWER_IS_BETTER`), 0 for counts with
    no better side (subtasks, cache hits, failure kinds: one kind's fall can be another's rise)."""
    if name in LOWER_IS_BETTER:
        return -1
    if name in HIGHER_IS_BETTER:
        return 1
    if name.startswith("sr_at_threshold.") or name.rsplit(".", 1)[-1] in ("sr", "spl"):
        return 1
    return 0


@dataclass(frozen=True)
class DecisionDifference:
    """The first VLM call of a subtask that differs between the runs."""

    index: int
    """Position of the call among the subtask's calls (0-based)."""
    reason: str
    """``decision``, ``raw reply``, ``template``, ``only in A`` or ``only in B``."""
    a: DecisionRecord | None
    """The call in run A (None when run A made fewer calls)."""
    b: DecisionRecord | None
    """The call in run B."""

    def prompt_diff(self, max_lines: int = 60) -> list[str]:
        """Unified diff of the two rendered prompts (empty when equal or one call is missing)."""
        if self.a is None or self.b is None or self.a.text == self.b.text:
            return []
        lines = list(
            difflib.unified_diff(
                self.a.text.splitlines(), self.b.text.splitlines(), "A", "B", lineterm="", n=2
            )
        )
        return lines[:max_lines] + (
            [f"... {len(lines) - max_lines} more diff lines"] if len(lines) > max_lines else []
        )


@dataclass(frozen=True)
class SubtaskChange:
    """A subtask whose outcome differs between the runs (or that only one run has)."""

    episode_id: str
    """Episode of the subtask."""
    subtask_index: int
    """Subtask index."""
    a: SubtaskResult | None
    """Its result in run A, scored at A's success distance."""
    b: SubtaskResult | None
    """Its result in run B, scored at B's success distance."""
    first_difference: DecisionDifference | None
    """The first VLM call that differed; None if all calls agree (the change is outside the VLM)."""

    @property
    def kind(self) -> str:
        """``gained`` (failure -> success), ``lost`` (success -> failure), ``only in A`` or ``only in B``."""
        if self.a is None:
            return "only in B"
        if self.b is None:
            return "only in A"
        return "gained" if self.b.success else "lost"


@dataclass(frozen=True)
class RunComparison:
    """Run B measured against run A."""

    run_a: str
    """Path of run A."""
    run_b: str
    """Path of run B."""
    success_distance_a: float
    """Success distance (m) run A was scored at."""
    success_distance_b: float
    """Success distance (m) run B was scored at."""
    metrics: list[MetricDelta]
    """Metric deltas overall, per goal type, along the threshold sweep and of the VLM totals."""
    changes: list[SubtaskChange]
    """Subtasks whose outcome changed, in run A's order, then those only in B."""
    common_subtasks: int
    """Subtasks present in both runs."""
    identical_decisions: int
    """Common subtasks whose VLM calls all agree (same decisions and replies)."""
    paired: PairedComparison
    """Paired differences over the matched subtasks, with intervals and verdicts."""
    protocol: ProtocolCheck
    """What the manifests say: a data mismatch, what the comparison varies, fields a manifest lacks."""
    notes: list[str] = field(default_factory=list)
    """Caveats, e.g. different success distances."""
    description_a: str = ""
    description_b: str = ""
    """What each run's SR is (``run_description``: mode, perception, protocol, success rule)."""


def first_decision_difference(
    a: Sequence[DecisionRecord], b: Sequence[DecisionRecord]
) -> DecisionDifference | None:
    """The first position i where the calls' templates, parsed decisions or raw replies differ (or one run has
    no call i); None when the two call sequences agree."""
    for index in range(max(len(a), len(b))):
        if index >= len(a):
            return DecisionDifference(index, "only in B", None, b[index])
        if index >= len(b):
            return DecisionDifference(index, "only in A", a[index], None)
        call_a, call_b = a[index], b[index]
        if call_a.template != call_b.template:
            return DecisionDifference(index, "template", call_a, call_b)
        if _canonical(call_a.decision) != _canonical(call_b.decision):
            return DecisionDifference(index, "decision", call_a, call_b)
        if call_a.raw_reply != call_b.raw_reply:
            return DecisionDifference(index, "raw reply", call_a, call_b)
    return None


def compare_runs(
    run_a: str | Path,
    run_b: str | Path,
    *,
    success_distance: float | None = None,
    matched_only: bool = False,
) -> RunComparison:
    """Compare run B with run A from their own records (no VLM).

    Args:
        run_a: the reference run folder.
        run_b: the run measured against it.
        success_distance: score both at this distance (m); default each run's own.
        matched_only: compare only the subtasks both runs hold (``--allow-mismatch``); the paired
            statistics always do.
    """
    folder_a, folder_b = RunFolder(run_a), RunFolder(run_b)
    protocol = check_protocol(folder_a.read_manifest(), folder_b.read_manifest())
    distance_a = success_distance or folder_a.success_distance()
    distance_b = success_distance or folder_b.success_distance()
    (recorded_a, decisions_a, _), (recorded_b, decisions_b, _) = folder_a.records(), folder_b.records()
    rule_a, rule_b = folder_a.success_rule(), folder_b.success_rule()
    results_a = [rescore(r, distance_a, rule_a) for r in recorded_a]
    results_b = [rescore(r, distance_b, rule_b) for r in recorded_b]
    notes = []
    if matched_only:
        common = {r.key for r in results_a} & {r.key for r in results_b}
        notes.append(
            f"compared on the {len(common)} subtasks of {len({k[0] for k in common})} episodes both runs "
            f"hold (of {len(results_a)} in A, {len(results_b)} in B)"
        )
        results_a, results_b = (
            [r for r in results_a if r.key in common],
            [r for r in results_b if r.key in common],
        )
        decisions_a = [d for d in decisions_a if (d.episode_id, d.subtask_index) in common]
        decisions_b = [d for d in decisions_b if (d.episode_id, d.subtask_index) in common]
    summary_a = summarize(results_a, distance_a, decisions=decisions_a, rule=rule_a)
    summary_b = summarize(results_b, distance_b, decisions=decisions_b, rule=rule_b)
    calls_a, calls_b = _calls_by_subtask(decisions_a), _calls_by_subtask(decisions_b)

    by_key_b = {r.key: r for r in results_b}
    keys_a = {r.key for r in results_a}
    changes, identical = [], 0
    for result_a in results_a:
        result_b = by_key_b.get(result_a.key)
        difference = first_decision_difference(calls_a.get(result_a.key, []), calls_b.get(result_a.key, []))
        if result_b is not None and difference is None:
            identical += 1
        if result_b is None or result_b.success != result_a.success:
            changes.append(SubtaskChange(*result_a.key, result_a, result_b, difference))
    changes += [SubtaskChange(*r.key, None, r, None) for r in results_b if r.key not in keys_a]

    only_a, only_b = len(keys_a - set(by_key_b)), len(set(by_key_b) - keys_a)
    if only_a or only_b:
        notes.append(
            f"the runs cover different subtasks ({only_a} only in A, {only_b} only in B): "
            "the metric deltas compare different sets"
        )
    if distance_a != distance_b:
        notes.append(
            f"the runs are scored at different success distances ({distance_a} m and {distance_b} m)"
        )
    if rule_a != rule_b:
        notes.append(f"the runs are scored under different success rules ({rule_a} and {rule_b})")
    return RunComparison(
        description_a=run_description(folder_a.read_manifest()),
        description_b=run_description(folder_b.read_manifest()),
        run_a=str(run_a),
        run_b=str(run_b),
        success_distance_a=distance_a,
        success_distance_b=distance_b,
        metrics=metric_deltas(summary_a, summary_b),
        changes=changes,
        common_subtasks=len(keys_a & set(by_key_b)),
        identical_decisions=identical,
        paired=paired_statistics(results_a, results_b),
        protocol=protocol,
        notes=notes + protocol.notes,
    )


def metric_deltas(summary_a: dict[str, Any], summary_b: dict[str, Any]) -> list[MetricDelta]:
    """The compared figures of two summaries, in a fixed order."""
    names = ["overall.sr", "overall.sr_any_stop", "overall.spl", "overall.subtasks"]
    goal_types = list(GOAL_TYPES) + sorted(
        (set(summary_a["by_goal_type"]) | set(summary_b["by_goal_type"])) - set(GOAL_TYPES)
    )
    names += [f"by_goal_type.{g}.{m}" for g in goal_types for m in ("sr", "spl", "subtasks")]
    names += [f"sr_at_threshold.{k}" for k in summary_a["sr_at_threshold"]]
    names += [
        f"vlm.{k}"
        for k in (
            "calls",
            "requests",
            "cache_hits",
            "tokens_in",
            "tokens_out",
            "images_per_prompt",
            "invalid_answers",
            "fallbacks",
            "cost_usd",
        )
    ]
    names += ["kss.key_images_per_query", "kss.capped_queries"]
    names += ["frontier_regret_m.mean"]
    names += [*TEMPLATE_FIGURES, *(f"failures.{kind}" for kind in FAILURE_KINDS)]
    return [MetricDelta(name, _lookup(summary_a, name), _lookup(summary_b, name)) for name in names]


def format_comparison(comparison: RunComparison, *, max_changes: int = 50) -> str:
    """The comparison as plain text for a terminal: what it varies, the paired table, the metric deltas
    and the changed subtasks."""
    lines = [
        f"A: {comparison.run_a}" + (f" ({comparison.description_a})" if comparison.description_a else ""),
        f"B: {comparison.run_b}" + (f" ({comparison.description_b})" if comparison.description_b else ""),
        *(f"note: {n}" for n in comparison.notes),
        *varies_lines([comparison]),
        "",
        *paired_lines([comparison]),
        "",
        f"{'metric':<34}{'A':>12}{'B':>12}{'B - A':>12}",
    ]
    for metric in comparison.metrics:
        lines.append(
            f"{metric.name:<34}{_number(metric.a):>12}{_number(metric.b):>12}"
            f"{_number(metric.delta, signed=True):>12}"
        )
    kinds = [c.kind for c in comparison.changes]
    lines += [
        "",
        f"{comparison.common_subtasks} subtasks in both runs, {comparison.identical_decisions} with "
        f"identical VLM decisions; outcome changed in {kinds.count('gained') + kinds.count('lost')} "
        f"({kinds.count('gained')} gained, {kinds.count('lost')} lost)"
        + (f"; {kinds.count('only in A')} only in A" if "only in A" in kinds else "")
        + (f"; {kinds.count('only in B')} only in B" if "only in B" in kinds else ""),
    ]
    for change in comparison.changes[:max_changes]:
        lines.append(f"  {change.episode_id}#{change.subtask_index} [{change.kind}] {_outcome(change)}")
        difference = change.first_difference
        if difference is None:
            if change.a is not None and change.b is not None:
                lines.append("    every VLM call agrees: the change is in perception, navigation or scoring")
            continue
        call = difference.a or difference.b
        lines.append(
            f"    first differing call #{difference.index} (step {call.step}, {call.template}): "
            f"{difference.reason}"
        )
        for label, record in (("A", difference.a), ("B", difference.b)):
            if record is None:
                lines.append(f"      {label}: (no such call)")
            else:
                lines.append(
                    f"      {label}: reply {_cut(record.raw_reply)} -> {_canonical(record.decision)}"
                )
        if difference.prompt_diff():
            lines.append("      the prompts differ too (see compare --html for the diff)")
    if len(comparison.changes) > max_changes:
        lines.append(f"  ... {len(comparison.changes) - max_changes} more")
    return "\n".join(lines)


def varies_lines(comparisons: Sequence[RunComparison]) -> list[str]:
    """What the comparison varies, per run: each manifest value that differs from the first run's."""
    several = len(comparisons) > 1
    lines = ["what this comparison varies:"]
    for number, comparison in enumerate(comparisons, start=1):
        varies = comparison.protocol.varies or ["nothing the manifests record"]
        lines += [f"  {f'R{number}: ' if several else ''}{line}" for line in varies]
    return lines


def paired_cell(metric: PairedMetric | None) -> str:
    """``+0.0312 [-0.0156, +0.0781] not distinguishable at 95 %`` (``-`` when not compared)."""
    if metric is None:
        return "-"
    low, high = metric.ci95
    return f"{metric.delta:+.4f} [{low:+.4f}, {high:+.4f}] {metric.verdict}"


def paired_lines(comparisons: Sequence[RunComparison]) -> list[str]:
    """The paired table: one row per metric, one column per run (B - A, its 95 % interval, the verdict),
    McNemar p under each success row."""
    first = comparisons[0].paired
    several = len(comparisons) > 1
    names = list(dict.fromkeys(m.name for c in comparisons for m in c.paired.metrics))
    counts = ", ".join(
        f"{f'R{i}: ' if several else ''}{c.paired.n_subtasks} subtasks / {c.paired.n_episodes} episodes"
        for i, c in enumerate(comparisons, start=1)
    )
    rows: list[tuple[str, list[str]]] = []
    for name in names:
        metrics = [c.paired.metric(name) for c in comparisons]
        rows.append((name, [paired_cell(m) for m in metrics]))
        if name == "sr":
            rows.append(("  McNemar", [mcnemar_cell(m) for m in metrics]))
    headers = (
        [f"R{i}" for i in range(1, len(comparisons) + 1)] if several else ["B - A [95 % interval] verdict"]
    )
    width = max(len(cell) for _, cells in rows + [("", headers)] for cell in cells) + 2
    lines = [
        f"paired over the matched subtasks ({counts}); 95 % interval from an episode bootstrap "
        f"({first.resamples} resamples, seed {first.seed})",
        f"{'metric':<30}" + "".join(f"{h:<{width}}" for h in headers).rstrip(),
    ]
    lines += [f"{name:<30}" + "".join(f"{c:<{width}}" for c in cells).rstrip() for name, cells in rows]
    return lines


def mcnemar_cell(metric: PairedMetric | None) -> str:
    """``p = 0.125 (flips 6 A only, 1 B only)`` (``-`` when not compared)."""
    if metric is None or metric.flips is None:
        return "-"
    return f"p = {metric.p_mcnemar:.4g} (flips {metric.flips[0]} A only, {metric.flips[1]} B only)"


def format_runs(comparisons: Sequence[RunComparison], *, max_changes: int = 20) -> str:
    """Several runs, each against the first (BASE): what each varies, the paired table with one column
    per run, every run's SR, SPL, per-prompt figures and failure kinds, and each run's changed subtasks."""
    runs = [comparisons[0].run_a, *(c.run_b for c in comparisons)]
    lines = [f"BASE: {runs[0]}", *(f"R{i}: {run}" for i, run in enumerate(runs[1:], start=1))]
    for number, comparison in enumerate(comparisons, start=1):
        lines += [f"note (R{number}): {n}" for n in comparison.notes]
    lines += varies_lines(comparisons) + [""] + paired_lines(comparisons) + [""]
    headers = ["BASE", *(f"R{i}" for i in range(1, len(comparisons) + 1))]
    lines.append(f"{'figure':<40}" + "".join(f"{h:>12}" for h in headers))
    for name in [
        "overall.sr",
        "overall.spl",
        *TEMPLATE_FIGURES,
        *(f"failures.{kind}" for kind in FAILURE_KINDS),
    ]:
        values = [_metric(comparisons[0], name).a, *(_metric(c, name).b for c in comparisons)]
        lines.append(f"{name:<40}" + "".join(f"{_number(v):>12}" for v in values))
    for number, comparison in enumerate(comparisons, start=1):
        kinds = [c.kind for c in comparison.changes]
        lines += [
            "",
            f"R{number}: outcome changed in {kinds.count('gained') + kinds.count('lost')} subtasks "
            f"({kinds.count('gained')} gained, {kinds.count('lost')} lost)",
        ]
        for change in comparison.changes[:max_changes]:
            lines.append(f"  {change.episode_id}#{change.subtask_index} [{change.kind}] {_outcome(change)}")
        if len(comparison.changes) > max_changes:
            lines.append(f"  ... {len(comparison.changes) - max_changes} more")
    return "\n".join(lines)


def _metric(comparison: RunComparison, name: str) -> MetricDelta:
    return next(m for m in comparison.metrics if m.name == name)


def default_html_path(run_a: str | Path, run_b: str | Path) -> Path:
    """Where ``compare --html`` writes without a path: ``RUN_A/compare-RUN_B.html`` (RUN_B's folder name)."""
    return Path(run_a) / f"compare-{Path(run_b).resolve().name}.html"


@dataclass(frozen=True)
class ChangeSide:
    """One run's side of a changed subtask on the compare page."""

    view: SubtaskView | None
    """The subtask as its run's report tells it (None when the run lacks it)."""
    first_call: CallView | None
    """The first differing call in this run (None when this run has no such call)."""
    first_call_images: list[Picture | None]
    """Its images, "Image N" first to last (None where not stored)."""
    link: str | None
    """The subtask in this run's report (its episode page, else the index), relative to the page; None
    without a report."""


@dataclass(frozen=True)
class ChangeView:
    """A changed subtask on the compare page: both runs side by side."""

    change: SubtaskChange
    a: ChangeSide
    b: ChangeSide


def write_comparison_html(comparison: RunComparison | Sequence[RunComparison], path: str | Path) -> Path:
    """Write the comparison (or several runs' comparisons with the first) as one HTML page (everything from
    the runs escaped), its images in the folder of the page's name beside it: the paired table with one
    column per run, then each comparison's metrics and changed subtasks, for each both runs' maps side by
    side, each linked to its place in its run's report (when the run has one), and the first differing
    call with its images."""
    target = Path(path)
    comparisons = [comparison] if isinstance(comparison, RunComparison) else list(comparison)
    files = ImageFiles(
        report_files_dir(target) / REPORT_IMAGES_DIR,
        f"{urllib.parse.quote(target.stem)}/{REPORT_IMAGES_DIR}/",
    )
    runs = {run: _RunPages(run, files, target.parent) for c in comparisons for run in (c.run_a, c.run_b)}
    scenes = sorted({t.scene for pages in runs.values() for t in pages.traces.values()})
    dataset_path = next(
        (p.manifest["dataset_path"] for p in runs.values() if p.manifest.get("dataset_path")), None
    )
    dataset, problem = _open_dataset(dataset_path)
    navmaps, navmap_note = _load_navmaps(dataset, problem, scenes)
    scene_ids = {scene: f"navmap-{number}" for number, scene in enumerate(sorted(navmaps))}
    goals = _dataset_goals(dataset)

    def change_view(c: RunComparison, change: SubtaskChange) -> ChangeView:
        difference = change.first_difference
        call_a, call_b = (difference.a, difference.b) if difference else (None, None)
        return ChangeView(
            change,
            runs[c.run_a].side(change.a, call_a, goals, navmaps, scene_ids, problem),
            runs[c.run_b].side(change.b, call_b, goals, navmaps, scene_ids, problem),
        )

    html = (
        html_environment()
        .get_template("compare.html.j2")
        .render(
            title="msgnav-replay compare",
            comparisons=comparisons,
            changes=[[change_view(c, change) for change in c.changes] for c in comparisons],
            names=list(dict.fromkeys(m.name for c in comparisons for m in c.paired.metrics)),
            number=_number,
            canonical=_canonical,
            outcome=_outcome,
            navmap_defs=navmap_defs(navmaps, scene_ids, files),
            navmap_note=navmap_note,
        )
    )
    write_atomic(target, html)
    return target


class _RunPages:
    """One run as the compare page draws it: its traces and calls, its pictures, its report's pages."""

    def __init__(self, run: str | Path, files: ImageFiles, page_dir: Path):
        folder = RunFolder(run)
        self.manifest = folder.read_manifest() if folder.manifest_path.is_file() else {}
        _, decisions, traces = folder.records()
        self.traces = {t.key: t for t in traces}
        self.calls = calls_by_subtask(decisions)
        self.pictures = PagePictures(folder, files, page_dir, None)
        self.report = folder.path / REPORT_HTML
        self.page_dir = page_dir

    def side(
        self,
        result: SubtaskResult | None,
        call: DecisionRecord | None,
        goals: dict[tuple[str, int], Goal],
        navmaps: dict[str, NavMap],
        scene_ids: dict[str, str],
        dataset_problem: str | None,
    ) -> ChangeSide:
        """The run's side of a changed subtask (``result`` scored as compared; None when it lacks it)."""
        if result is None:
            return ChangeSide(None, None, [], None)
        trace = self.traces.get(result.key)
        scene = trace.scene if trace else None
        view = subtask_view(
            result,
            trace,
            self.calls.get(result.key, []),
            goals.get(result.key),
            self.pictures,
            navmaps.get(scene) if scene else None,
            scene_ids.get(scene) if scene else None,
            dataset_problem,
        )
        first_call = next((c for c in view.calls if call is not None and c.record == call), None)
        images = [self.pictures.run_image(h) for h in first_call.record.image_hashes] if first_call else []
        return ChangeSide(view, first_call, images, self._link(*result.key))

    def _link(self, episode_id: str, subtask_index: int) -> str | None:
        """The subtask's section on its episode page, else its row in the index; None without a report."""
        anchor = "#" + subtask_anchor(episode_id, subtask_index)
        page = episode_page(self.report, episode_id)
        if page.is_file():
            return _relative_href(page, self.page_dir) + anchor
        return _relative_href(self.report, self.page_dir) + anchor if self.report.is_file() else None


# ---------------------------------------------------------------- helpers


def _calls_by_subtask(decisions: Sequence[DecisionRecord]) -> dict[tuple[str, int], list[DecisionRecord]]:
    calls: dict[tuple[str, int], list[DecisionRecord]] = {}
    for decision in decisions:
        calls.setdefault((decision.episode_id, decision.subtask_index), []).append(decision)
    return calls


def _canonical(decision: Any) -> str:
    return json.dumps(decision, sort_keys=True, ensure_ascii=False)


def _lookup(summary: dict[str, Any], dotted: str) -> float | None:
    """summary["a"]["b"]... for "a.b..."; threshold keys keep their dot ("sr_at_threshold.0.25")."""
    head, _, rest = dotted.partition(".")
    value = summary.get(head)
    if head == "sr_at_threshold":
        return (value or {}).get(rest)
    for part in rest.split(".") if rest else []:
        value = value.get(part) if isinstance(value, dict) else None
    return value if isinstance(value, int | float) and not isinstance(value, bool) else None


def _number(value: float | None, *, signed: bool = False) -> str:
    if value is None:
        return "-"
    if isinstance(value, int):
        return f"{value:+d}" if signed else str(value)
    return f"{value:+.4f}" if signed else f"{value:.4f}"


def _cut(text: str | None) -> str:
    if text is None:
        return "(no reply)"
    shown = text if len(text) <= REPLY_CHARS_SHOWN else text[:REPLY_CHARS_SHOWN] + "..."
    return repr(shown)


def _outcome(change: SubtaskChange) -> str:
    def side(result: SubtaskResult | None) -> str:
        if result is None:
            return "absent"
        distance = "?" if result.distance_to_goal is None else f"{result.distance_to_goal:.2f} m"
        return f"{'success' if result.success else 'failure'} ({distance}, {result.end_reason})"

    result = change.a or change.b
    return f'{result.goal_type} "{result.goal_category}": {side(change.a)} -> {side(change.b)}'
