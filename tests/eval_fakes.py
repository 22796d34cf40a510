"""Small hand-made run records for the eval tests (no dataset, no VLM)."""

from __future__ import annotations

import hashlib

import cv2
import numpy as np

from msgnav_replay.eval import (
    DecisionRecord,
    EpisodeRecord,
    ExploredSnapshot,
    RunFolder,
    SubtaskResult,
    SubtaskTrace,
    TraceObject,
    TraceStep,
    VVDTrace,
    failure_kind,
    is_success,
    spl,
)

SUCCESS_DISTANCE = 0.25


def make_result(
    episode_id: str,
    subtask_index: int,
    goal_type: str,
    distance: float | None,
    shortest: float,
    length: float,
    **fields,
) -> SubtaskResult:
    """A result whose S, SPL and failure kind follow the rules at SUCCESS_DISTANCE (the formula tests use
    literals), as a run records it; the agent stopped unless ``stopped=False`` is given."""
    stopped = fields.pop("stopped", True)
    success = stopped and is_success(distance, SUCCESS_DISTANCE)
    result = SubtaskResult(
        episode_id=episode_id,
        subtask_index=subtask_index,
        goal_type=goal_type,
        goal_category=fields.pop("goal_category", "chair"),
        success=success,
        spl=spl(success, shortest, length),
        distance_to_goal=distance,
        stopped=stopped,
        path_length=length,
        shortest_path_length=shortest,
        **fields,
    )
    return result.model_copy(update={"failure": failure_kind(result)})


def make_decision(
    episode_id: str,
    subtask_index: int,
    step: int,
    raw_reply: str,
    decision,
    template: str = "find_target",
    **fields,
) -> DecisionRecord:
    return DecisionRecord(
        episode_id=episode_id,
        subtask_index=subtask_index,
        step=step,
        station_id=step,
        template=template,
        text=fields.pop("text", f"Find the goal. Step {step}."),
        raw_reply=raw_reply,
        decision=decision,
        valid=decision is not None,
        **fields,
    )


def fake_jpeg(seed: int) -> tuple[str, bytes]:
    """A small deterministic JPEG and its SHA-256."""
    pixels = np.random.default_rng(seed).integers(0, 255, size=(48, 64, 3), dtype=np.uint8)
    ok, encoded = cv2.imencode(".jpg", pixels)
    assert ok
    data = encoded.tobytes()
    return hashlib.sha256(data).hexdigest(), data


def make_trace(
    episode_id: str, subtask_index: int, image_hashes: list[str], answers: list[str]
) -> SubtaskTrace:
    grid = np.zeros((20, 30), dtype=np.uint8)
    grid[2:18, 2:28] = 1
    grid[10, 5:25] = 2
    return SubtaskTrace(
        episode_id=episode_id,
        subtask_index=subtask_index,
        scene="s0",
        start_position=[0.5, 0.0, 0.5],
        final_position=[2.4, 0.0, 1.6],
        path=[[0.5, 0.0, 0.5], [1.5, 0.0, 0.5], [2.4, 0.0, 1.6]],
        explored=[
            ExploredSnapshot.from_grid(step=0, grid=grid[:, :15], origin=[0.0, 0.0], resolution=0.1),
            ExploredSnapshot.from_grid(step=1, grid=grid, origin=[0.0, 0.0], resolution=0.1),
        ],
        objects=[
            TraceObject(object_id=1, category="chair", position=[2.5, 0.4, 2.0], matched_instance_id=5),
            TraceObject(object_id=2, category="table", position=[1.0, 0.4, 1.5]),
            TraceObject(object_id=3, category="sofa", position=[0.5, 0.4, 2.5], matched_instance_id=9),
        ],
        steps=[
            TraceStep(
                step=0,
                station_id=0,
                position=[0.5, 0.0, 0.5],
                frontiers=[[1.5, 0.0, 0.5], [0.5, 0.0, 1.8]],
                chosen_frontier=0,
                frontier_images=[3, 2],  # as after a goal image (Image 1): the prompt listed them 2, 3
                image_hashes=image_hashes,
                answers=answers[:1],
            ),
            TraceStep(
                step=1,
                station_id=1,
                position=[1.5, 0.0, 0.5],
                image_hashes=image_hashes[:1],
                answers=answers[1:],
            ),
        ],
        chosen_object_id=1,
        viewpoints=[[2.5, 0.0, 1.5]],
        target_ids=[5],
        vvd=VVDTrace(
            candidates=[[2.4, 0.0, 1.6], [3.0, 0.0, 2.0], [2.0, 0.0, 2.5]],
            scores=[0.97, 0.83, 0.05],
            chosen=0,
            target_position=[2.5, 0.4, 2.0],
        ),
    )


def make_run(
    path,
    *,
    episodes: dict[str, list[SubtaskResult]],
    replies: dict | None = None,
    success_distance: float = SUCCESS_DISTANCE,
    dataset_path: str | None = None,
    with_traces: bool = True,
) -> RunFolder:
    """A run folder with a manifest and one episode file per entry of ``episodes`` (order kept).

    ``replies`` maps (episode_id, subtask_index) to a list of (raw_reply, decision) for its VLM calls.
    """
    run = RunFolder(path)
    manifest = {
        "success_distance": success_distance,
        "episode_ids": list(episodes),
        "status": "done",
        "model": "local/semantic",
    }
    if dataset_path is not None:
        manifest["dataset_path"] = dataset_path
    run.write_manifest(manifest)
    hashes = []
    for seed in range(2):
        sha, data = fake_jpeg(seed)
        run.store_image(sha, data)
        hashes.append(sha)
    for episode_id, results in episodes.items():
        decisions, traces = [], []
        for result in results:
            calls = (replies or {}).get(result.key, [("Object 1", {"object": 1})])
            decisions += [
                make_decision(
                    episode_id,
                    result.subtask_index,
                    step,
                    reply,
                    decision,
                    image_hashes=hashes,
                    tokens_in=100,
                    tokens_out=5,
                    latency_s=0.1 * step,
                )
                for step, (reply, decision) in enumerate(calls)
            ]
            if with_traces:
                traces.append(make_trace(episode_id, result.subtask_index, hashes, [c[0] for c in calls]))
        run.write_episode(
            EpisodeRecord(
                episode_id=episode_id, scene="s0", results=results, decisions=decisions, traces=traces
            )
        )
    return run
