"""Key Subgraph Selection against the full graph, over every find-target query of a dataset's route replays.

With no dataset given, the benchmark measures at GOAT-Bench's scale (``BENCHMARK_DATASET``): it generates
synthetic homes of 8-12 rooms with episodes of 5-10 subtasks (``datasets synth --rooms 8-12 --subtasks 5-10``)
into ``--data-dir`` (a folder named by a hash of the settings and of the generator's source, reused when
already there), validated once when it is written. KSS's saving grows with the graph a query sees: the
sample's queries see about 50 frames, GOAT-Bench's well over 100, so only such a dataset can show the paper's
figures (about 4 key images per query, over 95% fewer tokens than the full graph: paper 3.3.1).

The replay loop runs in route mode with ``local/oracle`` (the focus step answers as a perfect VLM would: the
fewest informative objects that Prompt 1 asks for, i.e. the targets when they are in the graph, else the one
object seen beside the target most often; see ``msgnav_plugins.vlm.local_oracle.focus_answer``);
``--set vlm.model=...`` measures another focus model (e.g. ``local/semantic``, or a VLM through its cache).
At each decision step, before the step runs, the find-target prompt over the full graph (every object and
every image of the M3DSG: what ``--no-kss`` sends, the paper's ablation) is rendered on the same graph
state, and for reference the one over a greedy cover of every edge (every object, each relation shown
once); the step's own find-target prompt is the key-subgraph one. Measured per query:

- key images (Algorithm 1's chosen images; the paper reports about 4 per query);
- tokens (litellm's token counter on the rendered text and images, as the client sends them) of the graph
  part of the prompt: the prompt rendered without the current views, which are the same in both;
  also the as-sent prompts (with the views) and the key side with the focus call added, for reference.
  Prompt images are resized to ``prompt.image_size`` (512 px, one tile of the token rule) whatever the
  views' size, so the views' resolution changes only what perception makes of them;
- whether a ground-truth target object is among the key objects when one is in the graph;
- what explains the figures: the graph the query sees (objects, edges, frames in ``H``, mean pairs per
  frame), ``|O_rel|``, ``|U|`` (edges touching ``O_rel``), ``|I_total|`` and the images an uncapped greedy
  cover of ``U`` needs; printed per query, then bucketed by frames in ``H`` with the fraction of queries where
  the image cap bound (the uncapped cover needs more images than ``kss.max_images``).

Last line: ``RESULT queries=<n> images_per_query=<f> max_images=<n> token_reduction=<fraction>
target_kept=<fraction> frames_per_query=<f>`` (token_reduction = 1 - key tokens / full tokens, summed over
queries; frames_per_query = mean frames in ``H`` per query), after a line that compares the first,
third and fourth with the paper's setting: at most 4 key images per query, token_reduction >= 0.95,
target kept in at least 95% of the queries whose target is in the graph.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import hashlib
import json
import logging
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("LITELLM_LOCAL_MODEL_COST_MAP", "True")

import msgnav_replay.dataset  # noqa: E402
from msgnav_replay.config import load_config  # noqa: E402
from msgnav_replay.dataset import Dataset, DatasetError, validate_dataset  # noqa: E402
from msgnav_replay.dataset.sources.synth import SynthConfig, synthesize  # noqa: E402
from msgnav_replay.reasoning import covered_graph, full_graph  # noqa: E402
from msgnav_replay.reasoning.kss import greedy_image_cover  # noqa: E402
from msgnav_replay.replay import EpisodeReplay  # noqa: E402
from msgnav_replay.vlm import count_prompt_tokens  # noqa: E402
from msgnav_replay.vlm._client import _user_content  # noqa: E402

FRAME_BUCKETS = ((0, 25), (25, 50), (50, 100), (100, None))
"""Buckets of the breakdown by frames in H: [low, high) (None = no upper bound)."""

TOKEN_MODEL = "openai/gpt-4o-2024-08-06"
"""Tokenizer and image-token rule for the counts (images: 512 x 512 -> one tile)."""

BENCHMARK_DATASET = SynthConfig(
    name="msgnav-kss-benchmark",
    scenes=4,
    episodes_per_scene=1,
    rooms_min=8,
    rooms_max=12,
    subtasks_min=5,
    subtasks_max=10,
    width=256,
    height=256,
)
"""The dataset generated when none is given: GOAT-Bench's episode length (5-10 subtasks, 2669 in its 360
episodes) in four homes of 8-12 rooms with HM3D's navigable floor per room, one lifelong episode each;
the sample's 256x256 views (perception's thresholds in pixels are set for them; the views' size changes no
token count, since prompt images are resized to 512 px)."""

PAPER_IMAGES, PAPER_REDUCTION, PAPER_KEPT = 4.0, 0.95, 0.95
"""The paper's setting: about 4 key images per query (taken as at most 4 on average), over 95% fewer tokens
than the full graph, the important objects retained (taken as the target in at least 95% of the queries)."""


def view_size(text: str) -> tuple[int, int]:
    """'WIDTHxHEIGHT' -> (width, height)."""
    width, x, height = text.lower().partition("x")
    if not (x and width.isdigit() and height.isdigit()):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT such as 256x256, got '{text}'")
    return int(width), int(height)


def dataset_folder(config: SynthConfig, data_dir: Path) -> Path:
    """Where ``config``'s dataset lives under ``data_dir``: a folder named by the sha256 of the settings and
    of every source file of ``msgnav_replay.dataset`` (the generator and the pipeline), so that a change of
    either generates a new dataset instead of reusing a stale one."""
    digest = hashlib.sha256(json.dumps(dataclasses.asdict(config), sort_keys=True).encode())
    package = Path(msgnav_replay.dataset.__file__).parent
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return data_dir / f"kss-{digest.hexdigest()[:16]}"


def generated_dataset(config: SynthConfig, data_dir: Path) -> Path | None:
    """``config``'s dataset, reused when already in its folder, else generated beside it, validated, then
    moved into place (so the folder only ever holds a complete, valid dataset); None, with the problems
    printed, when the generated dataset does not validate (it is left beside the folder, never reused)."""
    folder = dataset_folder(config, data_dir)
    if (folder / "dataset.json").is_file():
        print(f"dataset: reusing {folder}")
        return folder
    started = time.perf_counter()
    unchecked = folder.with_name(f"{folder.name}-unchecked")
    synthesize(unchecked, config, overwrite=True)
    report = validate_dataset(unchecked)
    if not report.ok:
        print("\n".join(report.problem_lines()), file=sys.stderr)
        print(f"error: the generated dataset {unchecked} is not valid", file=sys.stderr)
        return None
    unchecked.rename(folder)
    print(f"dataset: generated {folder} in {time.perf_counter() - started:.1f} s")
    return folder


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
    key_text_tokens: int
    """Graph part of the key prompt without its images: the floor of ``key_tokens`` at zero images."""
    key_sent_tokens: int
    full_sent_tokens: int
    """As sent: with the current views."""
    focus_tokens: int
    """The kss_select call of the step."""
    target_in_graph: bool
    target_kept: bool
    graph_objects: int
    graph_edges: int
    graph_frames: int
    """Frames in H (frames showing at least one pair), as the query saw the graph."""
    pairs_per_frame: float
    """Mean |H[I]| over those frames."""
    related: int
    """|O_rel| after the focus step."""
    key_objects: int
    """|O^k|."""
    relevant_edges: int
    """|U| at the start of Algorithm 1: edges with an endpoint in O_rel."""
    candidate_images: int
    """|I_total|."""
    uncapped_images: int
    """Images a greedy cover of U needs without the cap."""


def graph_snapshot(graph) -> tuple[int, dict, dict]:
    """Objects, E and H of ``graph`` as copies (the step may grow the graph through AVU)."""
    edges = {pair: set(frames) for pair, frames in graph.edges.items()}
    frame_pairs = {frame_id: set(pairs) for frame_id, pairs in graph.frame_pairs.items()}
    return len(graph.objects), edges, frame_pairs


def uncapped_cover(edges: dict, frame_pairs: dict, related: set[int]) -> tuple[int, int, int]:
    """(|U|, |I_total|, images of the greedy cover of U with no cap) for O_rel = ``related``; fails loudly
    when an edge of U is in no H entry (E and H out of step), which would leave U uncoverable."""
    uncovered = {pair for pair in edges if pair[0] in related or pair[1] in related}
    candidates = sorted({frame_id for pair in uncovered for frame_id in edges[pair]})
    chosen, left = greedy_image_cover(frame_pairs, uncovered, candidates, None)
    if left:
        raise AssertionError(f"edges {sorted(left)[:5]} of U are shown by no image of H")
    return len(uncovered), len(candidates), len(chosen)


def instrument(replay: EpisodeReplay, queries: list[Query]) -> None:
    """Wrap the replay's decision step to measure each find-target query on the graph state it sees."""
    agent = replay.agent
    # The full-graph prompts rendered for comparison cycle through every frame of the graph, more than the
    # agent's own small frame cache keeps: every frame read is kept for the episode (the same frames, so the
    # same prompts, read once).
    agent.frame = functools.lru_cache(maxsize=None)(agent.frame)
    original_step, original_decide = agent.step, replay.decide
    deciding = []
    """The subtask state of the decision in progress (the targets are read from it, not from the provider's
    ground truth, so that any focus model can be measured)."""

    def tracked_decide(state, *args, **kwargs):
        deciding[:] = [state]
        return original_decide(state, *args, **kwargs)

    def measured_step(inputs):
        no_views = dataclasses.replace(inputs, current_frame_ids=[])
        object_count, edges, frame_pairs = graph_snapshot(agent.graph)
        memory_before = agent.memory.snapshot()
        everything, cover = full_graph(agent.graph), covered_graph(agent.graph)
        full_tokens = prompt_tokens(agent.find_target_prompt(no_views, everything)[0])
        full_sent_tokens = prompt_tokens(agent.find_target_prompt(inputs, everything)[0])
        cover_tokens = prompt_tokens(agent.find_target_prompt(no_views, cover)[0])
        # Targets in the graph as KSS sees it: one that AVU adds later in the step was not there to keep.
        targets = set(replay.target_object_ids(deciding[0].subtask))
        outcome = original_step(inputs)
        find_calls = [c for c in outcome.calls if c.template == "find_target"]
        if not find_calls:
            return outcome
        subgraph = outcome.key_subgraph
        frame_ids = subgraph.frame_ids
        if len(set(frame_ids)) != len(frame_ids):
            raise AssertionError(
                f"{replay.episode.episode_id} step {inputs.step_index}: an image chosen twice"
            )
        relevant, candidates, uncapped = uncapped_cover(edges, frame_pairs, set(subgraph.related_ids))
        # The key prompt is rendered with the memory the full one saw, not with the step's own decision.
        memory_after = agent.memory.snapshot()
        agent.memory.restore(memory_before)
        try:
            key_tokens = prompt_tokens(agent.find_target_prompt(no_views, subgraph)[0])
            key_text_tokens = prompt_tokens(
                agent.find_target_prompt(no_views, dataclasses.replace(subgraph, images=()))[0]
            )
        finally:
            agent.memory.restore(memory_after)
        queries.append(
            Query(
                episode=replay.episode.episode_id,
                step=inputs.step_index,
                key_images=len(outcome.key_frame_ids),
                full_images=len(everything.images),
                cover_images=len(cover.images),
                key_tokens=key_tokens,
                key_text_tokens=key_text_tokens,
                full_tokens=full_tokens,
                cover_tokens=cover_tokens,
                key_sent_tokens=prompt_tokens(find_calls[0].prompt),
                full_sent_tokens=full_sent_tokens,
                focus_tokens=sum(
                    prompt_tokens(c.prompt) for c in outcome.calls if c.template == "kss_select"
                ),
                target_in_graph=bool(targets),
                target_kept=bool(targets & set(outcome.key_object_ids)),
                graph_objects=object_count,
                graph_edges=len(edges),
                graph_frames=len(frame_pairs),
                pairs_per_frame=(
                    sum(len(pairs) for pairs in frame_pairs.values()) / len(frame_pairs)
                    if frame_pairs
                    else 0.0
                ),
                related=len(subgraph.related_ids),
                key_objects=len(subgraph.object_ids),
                relevant_edges=relevant,
                candidate_images=candidates,
                uncapped_images=uncapped,
            )
        )
        return outcome

    agent.step, replay.decide = measured_step, tracked_decide


def print_breakdown(queries: list[Query], max_images: int | None) -> None:
    """Per query, then per bucket of frames in H: graph size, |O_rel|, |U|, the uncapped cover, images and
    token reduction (graph part, summed over the bucket's queries), and how often the cap bound."""
    print(
        "per query: episode step | objects edges frames_H pairs/frame | O_rel O_k |U| I_total uncapped key "
        "| key_tokens key_text full_tokens reduction"
    )
    for q in queries:
        print(
            f"  {q.episode} {q.step:3d} | {q.graph_objects:3d} {q.graph_edges:4d} {q.graph_frames:3d} "
            f"{q.pairs_per_frame:5.1f} | {q.related:2d} {q.key_objects:3d} {q.relevant_edges:4d} "
            f"{q.candidate_images:3d} {q.uncapped_images:3d} {q.key_images:2d} | {q.key_tokens:6d} "
            f"{q.key_text_tokens:6d} {q.full_tokens:6d} {1 - q.key_tokens / q.full_tokens:.3f}"
        )
    print(
        "by frames in H: bucket queries | mean objects edges frames_H pairs/frame O_rel |U| uncapped key "
        "| token_reduction reduction_at_0_images cap_bound"
    )
    for low, high in FRAME_BUCKETS:
        inside = [q for q in queries if q.graph_frames >= low and (high is None or q.graph_frames < high)]
        label = f"{low}-{high}" if high is not None else f">={low}"
        if not inside:
            print(f"  {label:>7} {0:4d}")
            continue

        def mean(name: str, group=inside) -> float:
            return sum(getattr(q, name) for q in group) / len(group)

        full = sum(q.full_tokens for q in inside)
        reduction = 1 - sum(q.key_tokens for q in inside) / full
        floor = 1 - sum(q.key_text_tokens for q in inside) / full
        bound = sum(max_images is not None and q.uncapped_images > max_images for q in inside) / len(inside)
        print(
            f"  {label:>7} {len(inside):4d} | {mean('graph_objects'):6.1f} {mean('graph_edges'):6.1f} "
            f"{mean('graph_frames'):5.1f} {mean('pairs_per_frame'):5.2f} {mean('related'):5.1f} "
            f"{mean('relevant_edges'):6.1f} {mean('uncapped_images'):5.2f} {mean('key_images'):5.2f} "
            f"| {reduction:.4f} {floor:.4f} {bound:.3f}"
        )
    bound_all = sum(max_images is not None and q.uncapped_images > max_images for q in queries) / len(queries)
    n = len(queries)
    print(
        f"all queries: mean frames in H {sum(q.graph_frames for q in queries) / n:.1f}, mean |U| "
        f"{sum(q.relevant_edges for q in queries) / n:.1f} of {sum(q.graph_edges for q in queries) / n:.1f} "
        f"edges, uncapped cover {sum(q.uncapped_images for q in queries) / n:.2f} images, cap "
        f"{'none' if max_images is None else max_images} bound on {bound_all:.3f} of queries"
    )
    key_images = sum(q.key_images for q in queries)
    image_tokens = sum(q.key_tokens - q.key_text_tokens for q in queries)
    print(
        f"key prompt: {sum(q.key_text_tokens for q in queries) / n:.0f} text tokens per query (for "
        f"{sum(q.key_objects for q in queries) / n:.1f} key objects), "
        f"{image_tokens / key_images if key_images else float('nan'):.0f} tokens per key image (the image "
        "and its line of objects)"
    )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "dataset", nargs="?", default=None, help="a format-v1 dataset (default: generate BENCHMARK_DATASET)"
    )
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument(
        "--size",
        type=view_size,
        default=(BENCHMARK_DATASET.width, BENCHMARK_DATASET.height),
        help=f"view size WIDTHxHEIGHT of the generated dataset (default: {BENCHMARK_DATASET.width}x"
        f"{BENCHMARK_DATASET.height})",
    )
    parser.add_argument(
        "--seed", type=int, default=BENCHMARK_DATASET.seed, help="seed of the generated dataset"
    )
    parser.add_argument(
        "--data-dir",
        type=Path,
        default=Path(tempfile.gettempdir()) / "msgnav-replay-benchmarks",
        help="where the generated dataset is written and found again",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.CRITICAL)
    config = load_config(None, ["vlm.model=local/oracle", "vlm.cache_policy=off", *args.overrides])
    path = args.dataset
    if path is None:
        width, height = args.size
        generate = dataclasses.replace(BENCHMARK_DATASET, width=width, height=height, seed=args.seed)
        path = generated_dataset(generate, args.data_dir)
        if path is None:
            return 2
    try:
        dataset = Dataset(path)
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
        print(
            "RESULT queries=0 images_per_query=nan max_images=0 token_reduction=nan target_kept=nan "
            "frames_per_query=nan"
        )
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
        f"dataset {path}: {len(dataset.episodes)} episodes, {n} find-target queries, {elapsed:.1f} s "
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
    print_breakdown(queries, config.kss.max_images)
    images_per_query, reduction = sum(images) / n, 1 - key / full

    def verdict(met: bool) -> str:
        return "met" if met else "NOT met"

    print(
        f"paper's setting at {mean('graph_frames'):.1f} frames in H per query: key images per query "
        f"{images_per_query:.2f} <= {PAPER_IMAGES:g} {verdict(images_per_query <= PAPER_IMAGES)}, "
        f"token reduction {reduction:.4f} >= {PAPER_REDUCTION} {verdict(reduction >= PAPER_REDUCTION)}, "
        f"target kept {kept:.4f} >= {PAPER_KEPT} {verdict(kept >= PAPER_KEPT)}"
    )
    print(
        f"RESULT queries={n} images_per_query={images_per_query:.3f} max_images={max(images)} "
        f"token_reduction={reduction:.4f} target_kept={kept:.4f} frames_per_query={mean('graph_frames'):.1f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
