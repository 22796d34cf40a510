"""``prompts bench``: one template re-asked over the calls a reference run recorded, without replaying
navigation, and its answers scored against the ground truth the run recorded beside each call.

A run records, per call (``DecisionRecord``), the template variables, the images by hash (``images/``), the
typed context of local providers and the ground truth at the call (``CallTruth``). Each call is rendered
again with the template of ``--prompts`` (else the run's), sent with the same images through the reply
cache (an unchanged template is answered by the cache), and read as the template's output declaration
says. The reference run's own answers to the same calls are scored by the same rules, so the two columns
differ only by the template (or model).

Per-call correctness, the pairing unit (its mean is the template's accuracy):
- ``kss_select``: over calls whose graph held a target, the key objects (the answer's objects and their
  graph neighbours, as Algorithm 1 keeps them) hold one (``target_kept``);
- ``find_target``: a target among the shown objects is named, or, when none is shown, no listed object
  is named (``precision`` = named targets / objects named, ``recall`` = named targets / calls showing one);
- ``verify``: the answer is Yes exactly when the candidate is a target (``confusion`` tp, fp, tn, fn);
- ``explore_frontier``: the chosen frontier's regret is 0 (``regret_m``: metres still to go beyond the
  best frontier shown, over calls with known distances).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import QUESTION_TEMPLATES, MSGNavConfig
from ..eval import DecisionRecord, RunFolder, to_json
from ..reasoning import declared_parser, question_context_from_json
from ..vlm import PromptImage, RenderedPrompt, VLMClient, open_reply_cache, render_recorded_prompt
from ._run import EvalInputError

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class AnswerScore:
    """One answer to one recorded call, scored."""

    correct: float | None
    """1.0 / 0.0 by the template's rule (module docstring); None where the rule does not apply."""
    named_object: bool = False
    named_target: bool = False
    target_shown: bool = False
    verdict: str | None = None
    """verify: ``tp``, ``fp``, ``tn`` or ``fn``."""
    regret_m: float | None = None


@dataclass
class TemplateScores:
    """One column of the bench: the answers of one template (or the reference run) to the same calls."""

    calls: int = 0
    invalid_answers: int = 0
    """Calls whose answer stayed invalid after its repairs (the fallback decision was used)."""
    repairs: int = 0
    tokens_in: int = 0
    tokens_out: int = 0
    cost_usd: float = 0.0
    requests: int = 0
    cache_hits: int = 0
    scores: list[AnswerScore] = field(default_factory=list)

    def figures(self, template: str) -> dict[str, Any]:
        """The template's diagnostics (module docstring) and accounting, as JSON values."""
        rated = [s.correct for s in self.scores if s.correct is not None]
        figures: dict[str, Any] = {
            "calls": self.calls,
            "accuracy": _mean(rated),
            "scored_calls": len(rated),
            "invalid_answers": self.invalid_answers,
            "repairs": self.repairs,
            "tokens_in": self.tokens_in,
            "tokens_out": self.tokens_out,
            "cost_usd": self.cost_usd,
            "requests": self.requests,
            "cache_hits": self.cache_hits,
        }
        if template == "find_target":
            named = [s for s in self.scores if s.named_object]
            shown = [s for s in self.scores if s.target_shown]
            figures["precision"] = _mean([float(s.named_target) for s in named])
            figures["recall"] = _mean([float(s.named_target) for s in shown])
        if template == "kss_select":
            figures["target_kept"] = figures["accuracy"]
        if template == "verify":
            verdicts = [s.verdict for s in self.scores]
            figures["confusion"] = {k: verdicts.count(k) for k in ("tp", "fp", "tn", "fn")}
        if template == "explore_frontier":
            figures["regret_m"] = _mean([s.regret_m for s in self.scores if s.regret_m is not None])
        return figures


@dataclass(frozen=True)
class PairedDifference:
    """Mean per-call correctness, this template minus the reference, over the calls both scored."""

    delta: float | None
    ci95: tuple[float, float] | None
    """Percentile interval of a bootstrap that resamples episodes (calls of one episode share a graph and
    a memory, so they are not independent), seeded: the same runs give the same interval."""
    calls: int
    episodes: int
    better: int
    """Calls this template answered right and the reference wrong."""
    worse: int


@dataclass
class BenchResult:
    template: str
    run_dir: Path
    templates_dir: str | None
    model: str
    reference: TemplateScores
    candidate: TemplateScores
    paired: PairedDifference

    def to_json(self) -> dict[str, Any]:
        return {
            "template": self.template,
            "run": str(self.run_dir),
            "templates_dir": self.templates_dir,
            "model": self.model,
            "reference": self.reference.figures(self.template),
            "bench": self.candidate.figures(self.template),
            "paired": {
                "delta": self.paired.delta,
                "ci95": list(self.paired.ci95) if self.paired.ci95 else None,
                "calls": self.paired.calls,
                "episodes": self.paired.episodes,
                "better": self.paired.better,
                "worse": self.paired.worse,
            },
        }


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def recorded_calls(folder: RunFolder, template: str, limit: int | None) -> list[DecisionRecord]:
    """The run's calls of ``template`` in run order (the first ``limit``).

    Raises:
        EvalInputError: an unknown template, no such call, or calls recorded without their variables.
    """
    if template not in QUESTION_TEMPLATES:
        raise EvalInputError(f"--template: '{template}' is not one of {', '.join(QUESTION_TEMPLATES)}")
    calls = [d for e in folder.read_episodes() for d in e.decisions if d.template == template]
    if not calls:
        raise EvalInputError(f"{folder.path}: the run recorded no '{template}' call")
    if any(d.variables is None or d.truth is None for d in calls):
        raise EvalInputError(
            f"{folder.path}: the run recorded its '{template}' calls without their variables and ground "
            "truth (an older run): evaluate it again to bench its prompts"
        )
    return calls[:limit] if limit is not None else calls


def rerender(call: DecisionRecord, folder: RunFolder, config: MSGNavConfig) -> RenderedPrompt:
    """The call's prompt made by ``config``'s template from its recorded variables and images."""
    images = []
    for position, sha256 in enumerate(call.image_hashes, start=1):
        path = folder.images_dir / f"{sha256}.jpg"
        if not path.is_file():
            raise EvalInputError(f"{path}: image {position} of a '{call.template}' call is missing")
        images.append(PromptImage(sha256=sha256, jpeg=path.read_bytes(), label=f"image {position}"))
    goal = call.variables.get("goal") if isinstance(call.variables, dict) else None
    leading = 1 if isinstance(goal, dict) and goal.get("type") == "image" else 0
    return render_recorded_prompt(
        call.template, call.variables, images, config.prompts, leading_images=leading
    )


def score_answer(call: DecisionRecord, decision: Any) -> AnswerScore:
    """Score ``decision`` (JSON form, as ``DecisionRecord.decision``) against the call's ground truth."""
    variables, truth = call.variables, call.truth
    targets = set(truth.target_object_ids)
    if call.template == "kss_select":
        objects = variables.get("objects", [])
        if not targets & {o["id"] for o in objects}:
            return AnswerScore(None)
        neighbours = {o["id"]: set(o.get("neighbors", [])) for o in objects}
        related = set(decision or [])
        key = related.union(*(neighbours.get(i, set()) for i in related))
        return AnswerScore(float(bool(key & targets)), target_shown=True)
    if call.template == "find_target":
        shown = {o["id"] for o in variables.get("objects", [])}
        for key in ("images", "views"):
            shown |= {o["id"] for entry in variables.get(key, []) for o in entry["objects"]}
        target_shown = bool(shown & targets)
        names_object = isinstance(decision, dict) and decision["kind"] == "object"
        named = decision.get("object_id") if names_object else None
        hit = named is not None and named in targets
        correct = hit if target_shown else named is None
        return AnswerScore(float(correct), named is not None, hit, target_shown)
    if call.template == "verify":
        is_target, yes = truth.candidate_id in targets, bool(decision)
        verdict = ("t" if yes == is_target else "f") + ("p" if yes else "n")
        return AnswerScore(float(yes == is_target), verdict=verdict)
    distances = {int(k): d for k, d in truth.frontier_goal_distances.items()}
    frontier_of = {int(k): v for k, v in (call.provider_context or {}).get("frontier_ids", {}).items()}
    shown = [distances[f] for f in frontier_of.values() if f in distances]
    chosen = distances.get(frontier_of.get(decision)) if decision is not None else None
    if chosen is None or not shown:
        return AnswerScore(None)
    regret = chosen - min(shown)
    return AnswerScore(float(math.isclose(regret, 0.0, abs_tol=1e-9)), regret_m=regret)


def reference_decision(call: DecisionRecord) -> Any:
    """The reference run's decision: the recorded one, or for an answer that stayed invalid the bundled
    fallback the run acted on."""
    if call.valid and call.decision is not None:
        return call.decision
    return to_json(declared_parser(call.template, None)("", call.variables).decision, "decision")


def paired_difference(
    episode_ids: Sequence[str], candidate: Sequence[float | None], reference: Sequence[float | None]
) -> PairedDifference:
    """delta = mean(candidate_i - reference_i) over the calls both scored; 95 % percentile interval of
    BOOTSTRAP_RESAMPLES resamples of the episodes (with replacement, each drawing all its calls)."""
    zipped = zip(episode_ids, candidate, reference, strict=True)
    pairs = [(e, c, r) for e, c, r in zipped if c is not None and r is not None]
    if not pairs:
        return PairedDifference(None, None, 0, 0, 0, 0)
    episodes = sorted({e for e, _, _ in pairs})
    index = {e: i for i, e in enumerate(episodes)}
    sums, counts = np.zeros(len(episodes)), np.zeros(len(episodes))
    for e, c, r in pairs:
        sums[index[e]] += c - r
        counts[index[e]] += 1
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws = rng.integers(0, len(episodes), size=(BOOTSTRAP_RESAMPLES, len(episodes)))
    means = sums[draws].sum(axis=1) / counts[draws].sum(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return PairedDifference(
        delta=float(sums.sum() / counts.sum()),
        ci95=(float(low), float(high)),
        calls=len(pairs),
        episodes=len(episodes),
        better=sum(c > r for _, c, r in pairs),
        worse=sum(c < r for _, c, r in pairs),
    )


def bench_template(
    run_dir: str | Path,
    template: str,
    config: MSGNavConfig,
    *,
    limit: int | None = None,
    concurrency: int = 4,
) -> BenchResult:
    """Re-ask ``template`` (``config``'s folder and model) over ``run_dir``'s recorded calls and score the
    answers and the reference run's (module docstring).

    Raises:
        EvalInputError: the run recorded no usable call of the template, or an image is missing.
        VLMError: a request failed after its retries.
    """
    folder = RunFolder(run_dir)
    calls = recorded_calls(folder, template, limit)
    prompts = [rerender(call, folder, config) for call in calls]
    client = VLMClient(config.vlm, cache=open_reply_cache(config.vlm))

    def ask(position: int):
        call, prompt = calls[position], prompts[position]
        context = question_context_from_json(call.provider_context) if call.provider_context else None
        return client.ask(prompt, declared_parser(template, prompt.output), provider_context=context)

    with ThreadPoolExecutor(max_workers=max(1, concurrency)) as pool:
        answers = list(pool.map(ask, range(len(calls))))
    reference, candidate = TemplateScores(), TemplateScores()
    for call, answer in zip(calls, answers, strict=True):
        reference.calls += 1
        reference.invalid_answers += int(not call.valid)
        reference.repairs += max(len(call.cache_keys) - 1, 0)
        reference.tokens_in += call.tokens_in
        reference.tokens_out += call.tokens_out
        reference.cost_usd += call.cost_usd
        reference.requests += call.requests
        reference.cache_hits += int(call.cache_hit)
        reference.scores.append(score_answer(call, reference_decision(call)))
        candidate.calls += 1
        candidate.invalid_answers += int(answer.fallback_used)
        candidate.repairs += answer.repair_count
        candidate.tokens_in += answer.tokens_in
        candidate.tokens_out += answer.tokens_out
        candidate.cost_usd += answer.cost_usd or 0.0
        candidate.requests += answer.requests_made
        candidate.cache_hits += int(answer.cache_hit)
        candidate.scores.append(score_answer(call, to_json(answer.decision, "decision")))
    paired = paired_difference(
        [c.episode_id for c in calls],
        [s.correct for s in candidate.scores],
        [s.correct for s in reference.scores],
    )
    return BenchResult(
        template, folder.path, config.prompts.templates_dir, config.vlm.model, reference, candidate, paired
    )
