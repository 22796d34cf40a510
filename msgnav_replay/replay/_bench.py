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
from ..eval import (
    DecisionRecord,
    RunFolder,
    find_target_candidate,
    find_target_shows_target,
    frontier_choice_regret,
    kss_keeps_target,
    template_diagnostics,
    to_json,
    verify_cell,
)
from ..reasoning import declared_parser, question_context_from_json
from ..vlm import RenderedPrompt, VLMAnswer, VLMClient, open_reply_cache
from ._recording import recorded_prompt
from ._run import EvalInputError

BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


@dataclass
class TemplateScores:
    """One column of the bench: the answers of one template (or the reference run) to the same calls,
    each a copy of the recorded call with that answer (``DecisionRecord``), scored by
    :func:`msgnav_replay.eval.template_diagnostics`."""

    calls: list[DecisionRecord] = field(default_factory=list)
    tokens_in: int = 0
    tokens_out: int = 0
    cost_usd: float = 0.0
    requests: int = 0
    cache_hits: int = 0

    def figures(self, template: str) -> dict[str, Any]:
        """The template's ground-truth diagnostics, its accuracy (module docstring) and accounting."""
        rated = [c for c in (call_correct(call) for call in self.calls) if c is not None]
        return {
            **template_diagnostics(self.calls)[template],
            "accuracy": float(np.mean(rated)) if rated else None,
            "scored_calls": len(rated),
            "fallbacks": sum(not c.valid for c in self.calls),
            "tokens_in": self.tokens_in,
            "tokens_out": self.tokens_out,
            "cost_usd": self.cost_usd,
            "requests": self.requests,
            "cache_hits": self.cache_hits,
        }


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
    """The run's calls of ``template`` that recorded their variables and ground truth (not those of a
    step that failed), in run order (the first ``limit``).

    Raises:
        EvalInputError: an unknown template, no such call, or calls recorded without their variables.
    """
    if template not in QUESTION_TEMPLATES:
        raise EvalInputError(f"--template: '{template}' is not one of {', '.join(QUESTION_TEMPLATES)}")
    calls = [
        folder.with_context(d) for e in folder.read_episodes() for d in e.decisions if d.template == template
    ]
    if not calls:
        raise EvalInputError(f"{folder.path}: the run recorded no '{template}' call")
    usable = [d for d in calls if d.variables is not None and d.truth is not None]
    if not usable:
        raise EvalInputError(
            f"{folder.path}: the run recorded its '{template}' calls without their variables and ground "
            "truth (an older run): evaluate it again to bench its prompts"
        )
    return usable[:limit] if limit is not None else usable


def rerender(call: DecisionRecord, folder: RunFolder, config: MSGNavConfig) -> RenderedPrompt:
    """The call's prompt made by ``config``'s template from its recorded variables and images
    (:func:`._recording.recorded_prompt`).

    Raises:
        EvalInputError: an image of the call is missing.
    """
    try:
        return recorded_prompt(call, folder, config.prompts)
    except FileNotFoundError as missing:
        raise EvalInputError(str(missing)) from None


def call_correct(call: DecisionRecord) -> float | None:
    """1.0 / 0.0: the call's answer is right by its template's rule (module docstring); None where the
    rule does not apply (no target in a focus call's graph, no known frontier distance)."""
    truth = call.truth
    if truth is None:
        return None
    if call.template == "kss_select":
        kept = kss_keeps_target(truth)
        return None if kept is None else float(kept)
    if call.template == "find_target":
        named = find_target_candidate(truth, call.decision)
        if find_target_shows_target(truth):
            return float(named is not None and named in truth.target_object_ids)
        return float(named is None)
    if call.template == "verify":
        cell = verify_cell(truth, call.decision)
        return None if cell is None else float(cell in ("tp", "tn"))
    regret = frontier_choice_regret(truth, call.decision)
    return None if regret is None else float(math.isclose(regret, 0.0, abs_tol=1e-9))


def answered_copy(call: DecisionRecord, answer: VLMAnswer) -> DecisionRecord:
    """The recorded call with ``answer`` in place of its own, and the ground truth that depends on the
    answer recomputed from the recorded variables: a focus answer's key objects (its objects and their
    neighbours in the compressed graph, the objects Algorithm 1 keeps) and a find_target answer's
    candidate (the object it names; an image answer's AVU detection cannot be re-run: None)."""
    decision = to_json(answer.decision, "decision")
    truth = call.truth
    if call.template == "kss_select":
        objects = call.variables.get("objects", [])
        neighbours = {o["id"]: set(o.get("neighbors", [])) for o in objects}
        related = set(decision or [])
        key = related.union(*(neighbours.get(i, set()) for i in related))
        truth = truth.model_copy(update={"key_object_ids": sorted(key)})
    if call.template == "find_target":
        named = decision.get("object_id") if decision.get("kind") == "object" else None
        truth = truth.model_copy(update={"candidate_id": named})
    return call.model_copy(
        update={
            "decision": decision,
            "valid": answer.valid,
            "invalid_answers": answer.invalid_count,
            "repairs": answer.repair_count,
            "truth": truth,
        }
    )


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
        reference.calls.append(call)
        reference.tokens_in += call.tokens_in
        reference.tokens_out += call.tokens_out
        reference.cost_usd += call.cost_usd
        reference.requests += call.requests
        reference.cache_hits += int(call.cache_hit)
        candidate.calls.append(answered_copy(call, answer))
        candidate.tokens_in += answer.tokens_in
        candidate.tokens_out += answer.tokens_out
        candidate.cost_usd += answer.cost_usd or 0.0
        candidate.requests += answer.requests_made
        candidate.cache_hits += int(answer.cache_hit)
    paired = paired_difference(
        [c.episode_id for c in calls],
        [call_correct(c) for c in candidate.calls],
        [call_correct(c) for c in reference.calls],
    )
    return BenchResult(
        template, folder.path, config.prompts.templates_dir, config.vlm.model, reference, candidate, paired
    )
