"""Key Subgraph Selection against the full graph, over every find-target query of a dataset's route replays.

The replay loop runs in route mode with ``local/oracle`` (the focus step answers as a perfect VLM would).
At each decision step, before the step runs, the find-target prompt over the full graph (every object, a
greedy cover of every edge: what ``--no-kss`` sends) is rendered on the same graph state; the step's own
find-target prompt is the key-subgraph one. Measured per query:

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
from pathlib import Path

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

from msgnav_replay.config import load_config  # noqa: E402
from msgnav_replay.dataset import Dataset  # noqa: E402
from msgnav_replay.eval._loop import EpisodeReplay  # noqa: E402
from msgnav_replay.reasoning import count_prompt_tokens, full_graph  # noqa: E402
from msgnav_replay.reasoning._client import _user_content  # noqa: E402

TOKEN_MODEL = "openai/gpt-4o-2024-08-06"
"""Tokenizer and image-token rule for the counts (images: 512 x 512 -> one tile)."""


def prompt_tokens(prompt) -> int:
    """Tokens of the user message the client sends: the text, then "Image i:" and each JPEG."""
    return count_prompt_tokens(TOKEN_MODEL, [{"role": "user", "content": _user_content(prompt, inline_images=True)}])


@dataclasses.dataclass
class Query:
    episode: str
    step: int
    key_images: int
    key_tokens: int
    full_tokens: int
    key_sent_tokens: int
    full_sent_tokens: int
    focus_tokens: int
    full_images: int
    target_in_graph: bool
    target_kept: bool


def instrument(replay: EpisodeReplay, queries: list[Query]) -> None:
    """Wrap the replay's decision step to measure each find-target query on the graph state it sees."""
    agent = replay.agent
    original_step = agent.step

    def measured_step(inputs):
        no_views = dataclasses.replace(inputs, current_frame_ids=[])
        everything = full_graph(agent.graph)
        full_prompt = agent.find_target_prompt(no_views, everything)[0]
        full_sent = agent.find_target_prompt(inputs, everything)[0]
        outcome = original_step(inputs)
        find_calls = [c for c in outcome.calls if c.template == "find_target"]
        if not find_calls:
            return outcome
        key_prompt = agent.find_target_prompt(no_views, outcome.key_subgraph)[0]
        targets = set((inputs.ground_truth or {}).get("target_object_ids", []))
        queries.append(Query(
            episode=replay.episode.episode_id, step=inputs.step_index, key_images=len(outcome.key_frame_ids),
            key_tokens=prompt_tokens(key_prompt), full_tokens=prompt_tokens(full_prompt),
            key_sent_tokens=prompt_tokens(find_calls[0].prompt), full_sent_tokens=prompt_tokens(full_sent),
            focus_tokens=sum(prompt_tokens(c.prompt) for c in outcome.calls if c.template == "kss_select"),
            full_images=len(everything.images), target_in_graph=bool(targets),
            target_kept=bool(targets & set(outcome.key_object_ids)),
        ))
        return outcome

    agent.step = measured_step


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset", nargs="?", default="datasets/sample")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    logging.basicConfig(level=logging.ERROR)
    config = load_config(None, ["vlm.model=local/oracle", "vlm.cache_policy=off", *args.overrides])
    dataset = Dataset(args.dataset)
    queries: list[Query] = []
    started = time.perf_counter()
    for episode in dataset.episodes:
        replay = EpisodeReplay(dataset, episode, config, mode="route", cache=None)
        instrument(replay, queries)
        replay.run(fail_fast=True)
    elapsed = time.perf_counter() - started
    if not queries:
        print("RESULT queries=0 images_per_query=nan max_images=0 token_reduction=nan target_kept=nan")
        return 1
    n = len(queries)
    images = [q.key_images for q in queries]
    key, full = sum(q.key_tokens for q in queries), sum(q.full_tokens for q in queries)
    sent_key, sent_full = sum(q.key_sent_tokens for q in queries), sum(q.full_sent_tokens for q in queries)
    focus = sum(q.focus_tokens for q in queries)
    with_target = [q for q in queries if q.target_in_graph]
    kept = sum(q.target_kept for q in with_target) / len(with_target) if with_target else float("nan")
    print(f"dataset {args.dataset}: {len(dataset.episodes)} episodes, {n} find-target queries, {elapsed:.1f} s "
          f"(kss.top_k={config.kss.top_k}, kss.max_images={config.kss.max_images})")
    print(f"key images per query: mean {sum(images) / n:.2f}, max {max(images)}; "
          f"full-graph cover images: mean {sum(q.full_images for q in queries) / n:.2f}")
    print(f"graph part of find_target: key {key / n:.0f} vs full {full / n:.0f} tokens per query "
          f"-> reduction {1 - key / full:.4f}")
    print(f"as sent (with current views): key {sent_key / n:.0f} vs full {sent_full / n:.0f} tokens per query "
          f"-> reduction {1 - sent_key / sent_full:.4f}")
    print(f"key side with the focus call (kss_select, {focus / n:.0f} tokens per query): "
          f"reduction {1 - (key + focus) / full:.4f} (graph part), {1 - (sent_key + focus) / sent_full:.4f} (as sent)")
    print(f"target in graph on {len(with_target)} queries, kept in the key subgraph on "
          f"{sum(q.target_kept for q in with_target)}")
    print(f"RESULT queries={n} images_per_query={sum(images) / n:.3f} max_images={max(images)} "
          f"token_reduction={1 - key / full:.4f} target_kept={kept:.4f}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
