"""Key Subgraph Selection against the full graph, over every find-target query of a dataset's route replays.

The replay loop runs in route mode with ``local/oracle`` (the focus step answers as a perfect VLM would).
At each decision step, before the step runs, the find-target prompt over the full graph (every object and
every image of the M3DSG: what ``--no-kss`` sends, the paper's ablation) is rendered on the same graph
state, and for reference the one over a greedy cover of every edge (every object, each relation shown
once); the step's own find-target prompt is the key-subgraph one. Measured per query:

- key images (Algorithm 1's chosen images; the paper reports about 4 per query);
- tokens (litellm's token counter on the rendered text and images, as the client sends them) of the graph
  part of the prompt: the prompt rendered without the current views, which are the same in both;
  also the as-sent prompts (with the views) and the key side with the focus call added, for reference;
- whether a ground-truth target object is among the key objects when one is in the graph.

Last line: ``RESULT queries=<n> images_per_query=<f> max_images=<n> token_reduction=<fraction>
target_kept=<fraction>`` (token_reduction = 1 - key tokens / full tokens, summed over queries).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import sys
import time

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

from msgnav_replay.config import load_config  # noqa: E402
from msgnav_replay.dataset import Dataset, DatasetError  # noqa: E402
from msgnav_replay.eval._loop import EpisodeReplay  # noqa: E402
from msgnav_replay.reasoning import count_prompt_tokens, covered_graph, full_graph  # noqa: E402
from msgnav_replay.reasoning._client import _user_content  # noqa: E402

TOKEN_MODEL = "openai/gpt-4o-2024-08-06"
"""Tokenizer and image-token rule for the counts (images: 512 x 512 -> one tile)."""


def prompt_tokens(prompt) -> int:
    """Tokens of the user message the client sends: the text, then "Image i:" and each JPEG."""
    return count_prompt_tokens(
        TOKEN_MODEL, [{"role": "user", "content": _user_content(prompt, inline_images=True)}]
    )


@dataclasses.dataclass
class Query:
    """One find-target query: images and tokens of the key-subgraph, full-graph and edge-cover prompts."""

    episode: str
    step: int
    key_images: int
    full_images: int
    cover_images: int
    key_tokens: int
    full_tokens: int
    cover_tokens: int
    """Graph part: prompts rendered without the current views."""
    key_sent_tokens: int
    full_sent_tokens: int
    """As sent: with the current views."""
    focus_tokens: int
    """The kss_select call of the step."""
    target_in_graph: bool
    target_kept: bool


def instrument(replay: EpisodeReplay, queries: list[Query]) -> None:
    """Wrap the replay's decision step to measure each find-target query on the graph state it sees."""
    agent = replay.agent
    original_step = agent.step

    def measured_step(inputs):
        no_views = dataclasses.replace(inputs, current_frame_ids=[])
        everything, cover = full_graph(agent.graph), covered_graph(agent.graph)
        full_tokens = prompt_tokens(agent.find_target_prompt(no_views, everything)[0])
        full_sent_tokens = prompt_tokens(agent.find_target_prompt(inputs, everything)[0])
        cover_tokens = prompt_tokens(agent.find_target_prompt(no_views, cover)[0])
        outcome = original_step(inputs)
        find_calls = [c for c in outcome.calls if c.template == "find_target"]
        if not find_calls:
            return outcome
        targets = set((inputs.ground_truth or {}).get("target_object_ids", []))
        queries.append(
            Query(
                episode=replay.episode.episode_id,
                step=inputs.step_index,
                key_images=len(outcome.key_frame_ids),
                full_images=len(everything.images),
                cover_images=len(cover.images),
                key_tokens=prompt_tokens(agent.find_target_prompt(no_views, outcome.key_subgraph)[0]),
                full_tokens=full_tokens,
                cover_tokens=cover_tokens,
                key_sent_tokens=prompt_tokens(find_calls[0].prompt),
                full_sent_tokens=full_sent_tokens,
                focus_tokens=sum(
                    prompt_tokens(c.prompt) for c in outcome.calls if c.template == "kss_select"
                ),
                target_in_graph=bool(targets),
                target_kept=bool(targets & set(outcome.key_object_ids)),
            )
        )
        return outcome

    agent.step = measured_step


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default="datasets/sample")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    config = load_config(None, ["vlm.model=local/oracle", "vlm.cache_policy=off", *args.overrides])
    try:
        dataset = Dataset(args.dataset)
    except DatasetError as error:
        print(f"error: {error.describe()}", file=sys.stderr)
        return 2
    queries: list[Query] = []
    failed: list[str] = []
    started = time.perf_counter()
    for episode in dataset.episodes:
        replay = EpisodeReplay(dataset, episode, config, mode="route", cache=None)
        instrument(replay, queries)
        record = replay.run()
        failed += [f"{episode.episode_id}/{r.subtask_index}: {r.error}" for r in record.results if r.error]
    elapsed = time.perf_counter() - started
    for failure in failed:
        print(f"subtask failed in the replay (its queries before the failure are counted): {failure}")
    if not queries:
        print("RESULT queries=0 images_per_query=nan max_images=0 token_reduction=nan target_kept=nan")
        return 1

    def total(name: str) -> int:
        return sum(getattr(q, name) for q in queries)

    def mean(name: str) -> float:
        return total(name) / len(queries)

    n, images = len(queries), [q.key_images for q in queries]
    key, full, cover, focus = (
        total("key_tokens"),
        total("full_tokens"),
        total("cover_tokens"),
        total("focus_tokens"),
    )
    sent_key, sent_full = total("key_sent_tokens"), total("full_sent_tokens")
    with_target = [q for q in queries if q.target_in_graph]
    kept = sum(q.target_kept for q in with_target) / len(with_target) if with_target else float("nan")
    print(
        f"dataset {args.dataset}: {len(dataset.episodes)} episodes, {n} find-target queries, {elapsed:.1f} s "
        f"(kss.top_k={config.kss.top_k}, kss.max_images={config.kss.max_images}, token counter {TOKEN_MODEL})"
    )
    print(
        f"images per query: key mean {mean('key_images'):.2f} (max {max(images)}), full graph mean "
        f"{mean('full_images'):.1f}, edge cover mean {mean('cover_images'):.1f}"
    )
    print(
        f"graph part of find_target, tokens per query: key {key / n:.0f}, full {full / n:.0f}, edge cover "
        f"{cover / n:.0f} -> reduction {1 - key / full:.4f} vs full, {1 - key / cover:.4f} vs edge cover"
    )
    print(
        f"as sent (current views included), per query: key {sent_key / n:.0f}, full {sent_full / n:.0f} "
        f"-> reduction {1 - sent_key / sent_full:.4f}"
    )
    print(
        f"with the focus call added to the key side ({focus / n:.0f} tokens per query): reduction "
        f"{1 - (key + focus) / full:.4f} (graph part), {1 - (sent_key + focus) / sent_full:.4f} (as sent)"
    )
    print(
        f"target in the graph on {len(with_target)} queries, kept in the key subgraph on "
        f"{sum(q.target_kept for q in with_target)}"
    )
    print(
        f"RESULT queries={n} images_per_query={sum(images) / n:.3f} max_images={max(images)} "
        f"token_reduction={1 - key / full:.4f} target_kept={kept:.4f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
