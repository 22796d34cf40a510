"""Copying a subtask's replay into the run log (:mod:`msgnav_replay.eval` records): its VLM calls as
decision records, each decision step as a trace step, and at the end its result row and trace. Success
and SPL are not decided here: :func:`msgnav_replay.eval.rescore` scores the measured distances."""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np

from ..config import PromptConfig, SuccessRule
from ..dataset import Scene
from ..eval import (
    CallTruth,
    DecisionRecord,
    RunFolder,
    SubtaskResult,
    SubtaskTrace,
    TraceObject,
    TraceStep,
    check_geodesic_bound,
    rescore,
    to_json,
)
from ..graph import SceneGraph, match_to_ground_truth
from ..navigation import Frontier, polyline_length
from ..reasoning import CallRecord, StepOutcome, question_context_to_json
from ..vlm import PromptImage, RenderedPrompt, VLMAnswer, render_recorded_prompt
from ._state import SubtaskState

ImageStore = Callable[[str, bytes], object]
"""Where prompt images go: ``(sha256, jpeg bytes) -> anything`` (the run folder's store)."""


def reply_text(answer: VLMAnswer) -> str | None:
    """A call's replies as a decision records them (``raw_reply``): the answer, then each repair's after a
    ``[repair]`` line; None when no reply came."""
    return "\n[repair]\n".join(answer.raw_replies) if answer.raw_replies else None


def recorded_prompt(call: DecisionRecord, folder: RunFolder, config: PromptConfig) -> RenderedPrompt:
    """The call's prompt made again by ``config``'s template from its recorded variables and the images
    the run stored (an image goal's goal image leading, as the replay shows it).

    Raises:
        FileNotFoundError: an image of the call is not in the run's ``images/``.
    """
    images = []
    for position, sha256 in enumerate(call.image_hashes, start=1):
        path = folder.image_path(sha256)
        if path is None:
            missing = folder.images_dir / f"{sha256}.jpg"
            raise FileNotFoundError(f"{missing}: image {position} of a '{call.template}' call is missing")
        images.append(PromptImage(sha256=sha256, jpeg=path.read_bytes(), label=f"image {position}"))
    goal = call.variables.get("goal") if isinstance(call.variables, dict) else None
    leading = 1 if isinstance(goal, dict) and goal.get("type") == "image" else 0
    return render_recorded_prompt(call.template, call.variables, images, config, leading_images=leading)


def record_calls(
    state: SubtaskState,
    episode_id: str,
    station: int,
    calls: Sequence[CallRecord],
    store_image: ImageStore | None,
    truths: Sequence[CallTruth | None] | None = None,
) -> tuple[list[str], list[str]]:
    """Append a step's VLM calls to ``state.decisions`` (their images into ``store_image``, their variables
    and provider context, each with its ground truth from ``truths`` when given) and count their key
    images, capped queries, invalid answers, repairs and fallbacks; return the step's distinct image hashes
    and its replies."""
    image_hashes: list[str] = []
    answers: list[str] = []
    for position, call in enumerate(calls):
        hashes = [image.sha256 for image in call.prompt.images]
        if store_image is not None:
            for image in call.prompt.images:
                store_image(image.sha256, image.jpeg)
        image_hashes.extend(h for h in hashes if h not in image_hashes)
        answer = call.answer
        raw = reply_text(answer)
        answers.append(raw or "")
        state.key_images += call.key_images or 0
        state.capped_queries += int(call.capped)
        state.invalid_answers += answer.invalid_count
        state.repairs += answer.repair_count
        state.fallbacks += int(answer.fallback_used)
        state.decisions.append(
            DecisionRecord(
                episode_id=episode_id,
                subtask_index=state.subtask_index,
                step=state.steps,
                station_id=station,
                template=call.prompt.template,
                text=call.prompt.text,
                image_hashes=hashes,
                raw_reply=raw,
                decision=to_json(answer.decision, "decision"),
                valid=bool(answer.valid),
                cache_hit=bool(answer.cache_hit),
                requests=int(answer.requests_made),
                tokens_in=int(answer.tokens_in),
                tokens_out=int(answer.tokens_out),
                latency_s=float(answer.latency_s),
                cost_usd=float(answer.cost_usd or 0.0),
                cache_keys=list(answer.cache_keys),
                invalid_answers=int(answer.invalid_count),
                repairs=int(answer.repair_count),
                truth=truths[position] if truths is not None else None,
                variables=call.prompt.context,
                provider_context=question_context_to_json(call.context),
            )
        )
    return image_hashes, answers


def call_truths(
    outcome: StepOutcome,
    targets_before: Sequence[int],
    targets_after: Sequence[int],
    frontier_distances: Sequence[float],
) -> list[CallTruth]:
    """The ground truth of each of a step's calls (:class:`msgnav_replay.eval.CallTruth`), from the graph
    objects matched to a target before the step (what the focus call saw) and after it (AVU may add the
    target before find_target's candidate is verified) and the frontiers' geodesic distances to the goal."""
    before, after = sorted(targets_before), sorted(targets_after)
    truths = []
    for call in outcome.calls:
        if call.template == "kss_select":
            truths.append(CallTruth(target_object_ids=before, key_object_ids=list(outcome.key_object_ids)))
        elif call.template == "find_target":
            truths.append(
                CallTruth(
                    target_object_ids=after,
                    shown_object_ids=sorted(set(outcome.key_object_ids) | prompt_object_ids(call)),
                    candidate_id=find_target_candidate(call, outcome),
                )
            )
        elif call.template == "verify":
            candidate = outcome.object_id if outcome.verified else (outcome.rejected_ids or [None])[-1]
            truths.append(CallTruth(target_object_ids=after, candidate_id=candidate))
        elif call.template == "explore_frontier":
            regrets = {
                str(image): frontier_regret(frontier_distances, frontier)
                for image, frontier in call.context.frontier_ids.items()
            }
            truths.append(
                CallTruth(
                    target_object_ids=before,
                    frontier_regret_m={k: v for k, v in regrets.items() if v is not None},
                )
            )
        else:
            truths.append(CallTruth(target_object_ids=after))
    return truths


def prompt_object_ids(call: CallRecord) -> set[int]:
    """Graph objects listed with the images of a find_target prompt (key images and current views)."""
    entries = [*call.prompt.context.get("images", []), *call.prompt.context.get("views", [])]
    return {int(o["id"]) for entry in entries for o in entry.get("objects", [])}


def find_target_candidate(call: CallRecord, outcome: StepOutcome) -> int | None:
    """The object a find_target answer named: its ``Object N``; for an image answer the object AVU
    detected; None for Continue Exploration."""
    decision = call.answer.decision
    if decision.kind == "object":
        return decision.object_id
    if decision.kind == "image" and outcome.vocabulary_update is not None:
        return outcome.vocabulary_update.candidate_id
    return None


def rejected_targets(truths: Sequence[CallTruth], calls: Sequence[CallRecord]) -> int:
    """Verification calls that answered no for a candidate matched to a target."""
    return sum(
        call.template == "verify"
        and truth.candidate_id in truth.target_object_ids
        and not call.answer.decision
        for truth, call in zip(truths, calls, strict=True)
    )


def frontier_regret(distances: Sequence[float], chosen: int) -> float | None:
    """d_chosen - min_i d_i over the frontiers' geodesic distances to the goal (m); None when the chosen
    frontier or every frontier has no finite distance."""
    finite = [d for d in distances if math.isfinite(d)]
    if not finite or not math.isfinite(distances[chosen]):
        return None
    return distances[chosen] - min(finite)


def trace_step(
    state: SubtaskState,
    station: int,
    position: np.ndarray,
    frontiers: Sequence[Frontier],
    chosen_frontier: int | None,
    image_hashes: list[str],
    answers: list[str],
    calls: Sequence[CallRecord],
) -> TraceStep:
    """What the agent was offered, shown and answered at the current step; each frontier with the number
    of the prompt image that showed it (the calls' ``frontier_ids``: image position -> ``Frontier.index``)."""
    shown = {frontier: image for call in calls for image, frontier in call.context.frontier_ids.items()}
    return TraceStep(
        step=state.steps,
        station_id=station,
        position=[float(v) for v in position],
        frontiers=[[float(v) for v in f.position] for f in frontiers],
        chosen_frontier=chosen_frontier,
        frontier_images=[shown.get(f.index) for f in frontiers],
        image_hashes=image_hashes,
        answers=answers,
    )


def walked_path(scene: Scene, state: SubtaskState) -> np.ndarray:
    """float64 [N, 3] the agent's path: where the subtask started (when that is not its first station: where
    the previous subtask stopped, in explore mode), every station it stood at, then the final leg."""
    stations = [scene.stations[s].position for s in state.path_stations]
    start = [] if np.allclose(state.start_position, stations[0]) else [state.start_position]
    return np.asarray([*start, *stations, *state.final_leg[1:]], dtype=np.float64).reshape(-1, 3)


def subtask_outcome(
    state: SubtaskState,
    *,
    episode_id: str,
    scene: Scene,
    graph: SceneGraph,
    success_distance: float,
    wall_time_s: float,
    success_rule: SuccessRule = "stop",
) -> tuple[SubtaskResult, SubtaskTrace]:
    """The subtask's result row (scored by :func:`msgnav_replay.eval.rescore` at ``success_distance`` under
    ``success_rule``) and its trace for the report."""
    subtask = state.subtask
    label = f"subtask {episode_id}#{state.subtask_index}"
    walked = walked_path(scene, state)
    final = walked[-1]
    length = polyline_length(scene.navmap, walked)  # L and L* in one metric: exact geodesics
    ends = np.stack([final, state.start_position])
    distance, shortest = (float(d) for d in state.goal_distance.distance(ends))
    straight = state.goal_distance.straight_line(ends)
    for where, geodesic, line in zip(("distance to goal", "L*"), (distance, shortest), straight, strict=True):
        if math.isfinite(geodesic):
            check_geodesic_bound(f"{label} {where}", geodesic, float(line))
    calls = state.decisions
    matched = match_to_ground_truth(graph, scene.objects)
    chosen = state.chosen_object_id
    unscored = SubtaskResult(
        episode_id=episode_id,
        subtask_index=state.subtask_index,
        goal_type=subtask.goal.type,
        goal_category=subtask.goal.category,
        success=False,
        spl=0.0,
        distance_to_goal=distance if math.isfinite(distance) else None,
        stopped=state.end_reason == "verified-target",
        path_length=length,
        shortest_path_length=shortest if math.isfinite(shortest) else 0.0,
        chosen_object_id=chosen,
        chosen_category=state.chosen_category,
        target_ids=list(subtask.target_ids),
        target_seen=state.target_seen,
        target_chosen=state.target_chosen,
        steps=state.steps,
        vlm_calls_by_template=dict(sorted(Counter(d.template for d in calls).items())),
        vlm_calls=len(calls),
        vlm_requests=sum(d.requests for d in calls) + state.failed_requests,
        tokens_in=sum(d.tokens_in for d in calls),
        tokens_out=sum(d.tokens_out for d in calls),
        images_sent=sum(len(d.image_hashes) for d in calls),
        key_images=state.key_images,
        capped_queries=state.capped_queries,
        cache_hits=sum(d.cache_hit for d in calls),
        invalid_answers=state.invalid_answers,
        repairs=state.repairs,
        fallbacks=state.fallbacks,
        cost_usd=sum(d.cost_usd for d in calls),
        frontier_regret_m=float(np.mean(state.regrets)) if state.regrets else None,
        frontier_choices=len(state.regrets),
        revisits=state.revisits,
        unreachable_frontiers=state.unreachable_frontiers,
        vvd_widened=None if state.vvd is None else state.vvd.widened,
        vvd_fallback=None if state.vvd is None else state.vvd.fallback is not None,
        end_reason=state.end_reason,
        error=state.error,
        error_source=state.error_source,
        rejected_targets=state.rejected_targets,
        wall_time_s=wall_time_s,
    )
    result = rescore(unscored, success_distance, success_rule)
    path = [[float(v) for v in p] for p in walked]
    trace = SubtaskTrace(
        episode_id=episode_id,
        subtask_index=state.subtask_index,
        scene=scene.scene_id,
        start_position=[float(v) for v in state.start_position],
        final_position=[float(v) for v in final],
        path=path,
        explored=evenly_spaced(state.snapshots, 4),
        objects=[
            TraceObject(
                object_id=o.object_id,
                category=o.category,
                position=[float(v) for v in o.center],
                matched_instance_id=matched.get(o.object_id),
            )
            for o in sorted(graph.objects.values(), key=lambda o: o.object_id)
        ],
        steps=state.trace_steps,
        chosen_object_id=chosen,
        viewpoints=[[float(v) for v in p] for p in subtask.viewpoints],
        target_ids=list(subtask.target_ids),
        vvd=state.vvd,
    )
    return result, trace


def evenly_spaced(items: list, count: int) -> list:
    """At most ``count`` items, evenly spaced, always keeping the last."""
    if len(items) <= count:
        return list(items)
    picks = np.linspace(0, len(items) - 1, count).round().astype(int)
    return [items[i] for i in sorted(set(picks.tolist()))]
