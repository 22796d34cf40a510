"""An episode read from a reference run where its answers agree, instead of replayed: epoch 0 for an epoch
k >= 1 of ``eval --epochs``, or the run given by ``eval --reference RUN`` (the same run made under other
templates, as a prompt engineer iterates on one).

The replay is deterministic: from the same state, the same decisions lead to the same calls in the same
order and to the same end. So this run's first call of an episode is the reference's first call; it is
rendered again from the reference's recorded variables and images (as ``prompts bench`` does), with this
run's templates, and asked under this run's cache key. When its answer parses to the reference's decision,
this run's next call is the reference's next one, and so on. When every call agrees, the episode is the
reference's record with this run's prompts and replies in place (their text, keys, tokens, cost, requests,
latency) and each subtask's totals moved by the per-call differences (:func:`with_answers`): no navigation
is replayed.

At the first call that answers otherwise (or is invalid, refused or not reproduced), the episode is
replayed from the start of that call's subtask where the reference kept its replay there (a subtask
boundary, :mod:`._boundaries`; the subtasks before it are the reference's records with this run's answers,
:func:`agreed_prefix`), else from its start. The calls already asked are in the reply cache, so the replay
reads them back and nothing is paid twice; their requests, tokens and cost are put back on the replay's
records, which would otherwise show them as cache hits. A call of a template the two runs share is
reproduced when its prompt has the reference's cache key (in the reference's epoch); a call of a changed
template is rendered from the recorded variables, which are the whole of what the replay renders a template
with (``RenderedPrompt.context``).

Applies to a run with a reply cache read as it is (``read-write`` or ``read-only``, no ``--retry``
re-asks) whose reference folder is readable by the worker, made by the same code on the same dataset under
the same configuration but for the templates folder and the epoch (:func:`reference_problem`); an episode
the reference recorded as failed is replayed.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from ..eval import DecisionRecord, EpisodeRecord, RunFolder, to_json
from ..reasoning import declared_parser, question_context_from_json
from ..vlm import VLMAnswer, VLMClient
from ._episode_memo import memo_config
from ._recording import ImageStore, recorded_prompt, reply_text

COUNTED_FIELDS = {
    "requests": "vlm_requests",
    "tokens_in": "tokens_in",
    "tokens_out": "tokens_out",
    "cache_hit": "cache_hits",
    "invalid_answers": "invalid_answers",
    "repairs": "repairs",
}
"""A call's count -> the subtask total it adds to (``SubtaskResult``); ``cost_usd`` is summed again."""


def replay_config(config: dict[str, Any]) -> dict[str, Any]:
    """What of a run's configuration (``MSGNavConfig.to_dict()``) its replay depends on besides its
    templates and replies: :func:`memo_config` without ``prompts.templates_dir`` and ``vlm.epoch``."""
    kept = memo_config(config)
    kept["prompts"] = {k: v for k, v in kept["prompts"].items() if k != "templates_dir"}
    kept["vlm"] = {k: v for k, v in kept["vlm"].items() if k != "epoch"}
    return kept


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """{dotted key: value} of nested dicts (``{"vlm": {"seed": 1}}`` -> ``{"vlm.seed": 1}``)."""
    if not isinstance(value, dict):
        return {prefix: value}
    return {
        k: v
        for key, item in value.items()
        for k, v in _flat(item, f"{prefix}.{key}" if prefix else key).items()
    }


def _differing(first: dict[str, Any], second: dict[str, Any]) -> list[str]:
    """The keys, sorted, whose values differ between two dicts (a key one lacks included)."""
    return sorted(key for key in first.keys() | second.keys() if first.get(key) != second.get(key))


def reference_problem(reference: dict[str, Any], run: dict[str, Any]) -> str | None:
    """Why a run (its manifest) cannot read episodes from a reference run (its manifest): made on another
    dataset, in another mode, by other code or libraries, or under another :func:`replay_config` (the
    differing keys named; compared as JSON holds them, a tuple a list); None when it can."""
    if not reference.get("code_digest"):
        return "it records no code digest (made by an older msgnav-replay)"
    if reference.get("dataset_hash") != run.get("dataset_hash"):
        return "it was made on another dataset (its content hash differs)"
    if reference.get("mode", "route") != run.get("mode", "route"):
        return f"it was made in {reference.get('mode')} mode"
    if reference["code_digest"] != run.get("code_digest"):
        return "it was made by other code"
    libraries = _differing(reference.get("packages") or {}, run.get("packages") or {})
    if libraries:
        return f"it was made with other versions of {', '.join(libraries)}"
    configs = [_flat(json.loads(json.dumps(replay_config(m["config"])))) for m in (reference, run)]
    keys = _differing(*configs)
    if keys:
        return f"it was made under another configuration ({', '.join(keys)})"
    return None


def changed_templates(reference: dict[str, Any], run: dict[str, Any]) -> frozenset[str]:
    """The templates whose sha256 differs between a reference run's manifest and this run's."""
    return frozenset(_differing(reference.get("template_hashes") or {}, run.get("template_hashes") or {}))


@dataclasses.dataclass
class AgreementAnswers:
    """What this run answered to the reference's calls of one episode, in call order, up to the first that
    does not agree (``agrees`` False): each answer, the text of its prompt and the time it took."""

    answers: list[VLMAnswer]
    texts: list[str]
    asked_s: list[float]
    agrees: bool


def answered_as(call: DecisionRecord, answer: VLMAnswer, text: str | None = None) -> DecisionRecord:
    """``call`` with ``answer``'s reply and accounting in place of its own, and ``text`` its prompt's when
    given (its decision, truth, variables and images unchanged: the answer agreed)."""
    return call.model_copy(
        update={
            "text": call.text if text is None else text,
            "raw_reply": reply_text(answer),
            "cache_hit": bool(answer.cache_hit),
            "requests": int(answer.requests_made),
            "tokens_in": int(answer.tokens_in),
            "tokens_out": int(answer.tokens_out),
            "latency_s": float(answer.latency_s),
            "cost_usd": float(answer.cost_usd or 0.0),
            "cache_keys": list(answer.cache_keys),
            "invalid_answers": int(answer.invalid_count),
            "repairs": int(answer.repair_count),
        }
    )


def agrees(call: DecisionRecord, answer: VLMAnswer) -> bool:
    """The answer parsed, validly, to the decision the reference recorded for the call."""
    return (
        call.valid
        and answer.valid
        and not answer.refused
        and to_json(answer.decision, "decision") == call.decision
    )


def with_answers(record: EpisodeRecord, answered: dict[int, DecisionRecord]) -> EpisodeRecord:
    """``record`` with its decisions at the positions of ``answered`` replaced; each subtask's count F moved
    by sum(new f) - sum(old f) over its calls (:data:`COUNTED_FIELDS`), its ``cost_usd`` the sum of its
    calls' costs in call order (as the replay sums it); each trace step's answers the new calls' replies."""
    decisions = [answered.get(position, d) for position, d in enumerate(record.decisions)]
    changed = {d.subtask_index for d in answered.values()}
    results = []
    for result in record.results:
        if result.subtask_index not in changed:
            results.append(result)
            continue
        old = [d for d in record.decisions if d.subtask_index == result.subtask_index]
        new = [d for d in decisions if d.subtask_index == result.subtask_index]
        update: dict[str, float] = {
            total: getattr(result, total)
            + sum(int(getattr(d, f) or 0) for d in new)
            - sum(int(getattr(d, f) or 0) for d in old)
            for f, total in COUNTED_FIELDS.items()
        }
        update["cost_usd"] = sum(d.cost_usd for d in new)
        results.append(result.model_copy(update=update))
    traces = record.traces
    if traces_follow_calls(record):
        traces = []
        for trace in record.traces:
            replies = iter([d.raw_reply or "" for d in decisions if d.subtask_index == trace.subtask_index])
            steps = [
                s.model_copy(update={"answers": [next(replies) for _ in s.answers]}) for s in trace.steps
            ]
            traces.append(trace.model_copy(update={"steps": steps}))
    return record.model_copy(update={"decisions": decisions, "results": results, "traces": traces})


def traces_follow_calls(record: EpisodeRecord) -> bool:
    """Each subtask's trace steps hold its calls' replies in call order (what :func:`with_answers` relies
    on to put new replies in the trace)."""
    for trace in record.traces:
        shown = [a for step in trace.steps for a in step.answers]
        replies = [d.raw_reply or "" for d in record.decisions if d.subtask_index == trace.subtask_index]
        if shown != replies:
            return False
    return True


@dataclasses.dataclass
class ReferenceRun:
    """The reference's run folder, read by the workers: which of its templates this run changed, and the
    epoch its replies were asked in."""

    run_dir: Path
    changed_templates: frozenset[str] = frozenset()
    epoch: int = 0

    def record(self, episode_id: str) -> EpisodeRecord | None:
        """The reference's record of the episode; None when it has none, or one that failed or cannot be
        answered again (a call without its variables, traces that do not follow the calls)."""
        folder = RunFolder(self.run_dir)
        path = folder.episode_path(episode_id)
        if not path.is_file():
            return None
        record = folder.read_episode_file(path)
        record = record.model_copy(update={"decisions": [folder.with_context(d) for d in record.decisions]})
        usable = all(d.variables is not None and d.cache_keys for d in record.decisions)
        if record.failed or not usable or not traces_follow_calls(record):
            return None
        return record

    def ask_again(self, record: EpisodeRecord, client: VLMClient, prompts) -> AgreementAnswers:
        """Ask ``record``'s calls in order with ``client`` (this run's), each rendered again with
        ``prompts`` from its recorded variables and images, until one does not agree (:func:`agrees`) or
        is not reproduced (a template the runs share whose prompt has not the call's first cache key in the
        reference's epoch)."""
        folder = RunFolder(self.run_dir)
        asked = AgreementAnswers([], [], [], agrees=False)
        for call in record.decisions:
            started = time.perf_counter()
            try:
                prompt = recorded_prompt(call, folder, prompts)
            except FileNotFoundError:
                return asked
            context = question_context_from_json(call.provider_context) if call.provider_context else None
            if call.template not in self.changed_templates and call.cache_keys[0] != client.cache_key(
                prompt, provider_context=context, epoch=self.epoch
            ):
                return asked  # a template the runs share that does not rebuild the reference's prompt
            answer = client.ask(
                prompt, declared_parser(call.template, prompt.output), provider_context=context
            )
            asked.answers.append(answer)
            asked.texts.append(prompt.text)
            asked.asked_s.append(time.perf_counter() - started)
            if not agrees(call, answer):
                return asked
        asked.agrees = True
        return asked

    def copy_images(self, record: EpisodeRecord, store_image: ImageStore) -> None:
        """Store the images of ``record``'s calls, read from the reference's ``images/``."""
        folder = RunFolder(self.run_dir)
        for sha256 in dict.fromkeys(h for d in record.decisions for h in d.image_hashes):
            path = folder.image_path(sha256)
            if path is not None:
                store_image(sha256, path.read_bytes())


def agreed_record(reference: EpisodeRecord, asked: AgreementAnswers) -> EpisodeRecord:
    """This run's record of an episode whose every answer agreed: the reference's with this run's prompts
    and replies, each subtask's wall time the time its calls took."""
    calls = zip(reference.decisions, asked.answers, asked.texts, strict=True)
    answered = {p: answered_as(c, a, text) for p, (c, a, text) in enumerate(calls)}
    record = with_answers(reference, answered)
    spent: dict[int, float] = {}
    for call, seconds in zip(reference.decisions, asked.asked_s, strict=True):
        spent[call.subtask_index] = spent.get(call.subtask_index, 0.0) + seconds
    results = [r.model_copy(update={"wall_time_s": spent.get(r.subtask_index, 0.0)}) for r in record.results]
    return record.model_copy(update={"results": results})


def agreed_subtasks(reference: EpisodeRecord, asked: AgreementAnswers) -> int:
    """How many of the episode's first subtasks had every call answered as the reference's was: the
    subtask of the first call that did not agree (or was not asked); all of them when every call agreed."""
    agreed = 0
    for call, answer in zip(reference.decisions, asked.answers, strict=False):
        if not agrees(call, answer):
            break
        agreed += 1
    if agreed == len(reference.decisions):
        return len(reference.results)
    return reference.decisions[agreed].subtask_index


def agreed_prefix(reference: EpisodeRecord, asked: AgreementAnswers, subtasks: int) -> EpisodeRecord:
    """This run's record of the episode's first ``subtasks`` subtasks, whose every answer agreed: the
    reference's (:func:`agreed_record`) cut there."""
    calls = [d for d in reference.decisions if d.subtask_index < subtasks]
    cut = reference.model_copy(
        update={
            "results": [r for r in reference.results if r.subtask_index < subtasks],
            "decisions": calls,
            "traces": [t for t in reference.traces if t.subtask_index < subtasks],
        }
    )
    n = len(calls)
    return agreed_record(cut, AgreementAnswers(asked.answers[:n], asked.texts[:n], asked.asked_s[:n], True))


def joined(prefix: EpisodeRecord, rest: EpisodeRecord) -> EpisodeRecord:
    """One episode's record from the records of its first subtasks and of the others."""
    return rest.model_copy(
        update={
            "results": [*prefix.results, *rest.results],
            "decisions": [*prefix.decisions, *rest.decisions],
            "traces": [*prefix.traces, *rest.traces],
        }
    )


def asked_after(asked: AgreementAnswers, calls: int) -> AgreementAnswers:
    """The answers of the agreement pass past its first ``calls``."""
    return AgreementAnswers(asked.answers[calls:], asked.texts[calls:], asked.asked_s[calls:], asked.agrees)


def with_paid_calls(replayed: EpisodeRecord, asked: AgreementAnswers) -> EpisodeRecord:
    """The replay of an episode that did not agree, the calls the agreement pass asked (read back by the
    replay from the cache) given back the requests, tokens and cost that pass paid for them."""
    paid = {tuple(a.cache_keys): a for a in asked.answers if not a.cache_hit}
    answered = {}
    for position, call in enumerate(replayed.decisions):
        answer = paid.pop(tuple(call.cache_keys), None) if call.cache_hit else None
        if answer is not None:
            answered[position] = answered_as(call, answer)
    return with_answers(replayed, answered) if answered else replayed


def call_signatures(folder: RunFolder) -> dict[str, list[tuple]]:
    """Per episode of a run, its calls as (template, subtask, step, station, prompt text, decision), read
    from the episode files as plain JSON (a run's records are large; only these fields are needed)."""
    signatures = {}
    for path in folder.episode_files():
        document = json.loads(path.read_bytes())
        signatures[document["episode_id"]] = [
            (d["template"], d["subtask_index"], d["step"], d["station_id"], d["text"], d.get("decision"))
            for d in document.get("decisions", [])
        ]
    return signatures


def agreeing_episodes(reference: dict[str, list[tuple]], epoch: RunFolder) -> int:
    """Episodes of ``epoch`` that made the calls and decisions of ``reference`` (epoch 0's
    :func:`call_signatures`), call for call: read from it by the agreement, or replayed to the same
    decisions."""
    return sum(reference.get(e) == calls for e, calls in call_signatures(epoch).items())
