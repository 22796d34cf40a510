"""What one prompt iteration costs with ``eval --reference``, in one run: a reference run, then the same run
under a changed template twice, replayed in full and with ``--reference`` the reference; in two cases.

Each variant run starts from a copy of its reference's cache folder (its replies, its replay cache of
per-frame work, subtask boundaries and embeddings), as a user's next run does.

- **Every answer agrees** (``--model``, default the embedded oracle): a sentence added to ``find_target``
  leaves the oracle's answers as they were, so with ``--reference`` every episode is read from the
  reference's record: only the changed template's calls are asked, and no navigation is replayed. The
  figure is what asking the changed calls and reading the records back costs.
- **Answers agree up to a subtask** (``partial_*``): against a model served here that answers from a hash
  of the prompt's text (``benchmarks/throughput.py``'s ``hash`` policy, no latency: an unpredictable model,
  whose answer to an unchanged prompt is the same), a sentence added to ``find_target`` for description
  goals only. An episode's answers then agree with the reference's up to its first description subtask
  (on the sample, 20 of the 64 subtasks lie before one); with
  ``--reference`` it is replayed from the reference's state at the start of that subtask (a subtask
  boundary kept in the replay cache), the subtasks before it read from the reference's record.

    ratio           = reference_s / replayed_s
    same            = 1 when both variant runs wrote the same episode records, wall-clock fields aside
    episodes_read   = episodes whose calls made the reference's decisions call for call
    subtasks_before = subtasks, over the episodes that differ, before the first one whose decisions differ
                      (those a run with --reference need not replay)

    python benchmarks/reference_agreement.py [--dataset datasets/sample] [--model local/oracle] [--limit N]

Last line: RESULT reference_cold_s=<f> replayed_s=<f> reference_s=<f> ratio=<f> episodes=<n>
episodes_read=<n> same=<0|1> partial_replayed_s=<f> partial_reference_s=<f> partial_ratio=<f>
partial_episodes_read=<n> subtasks_before=<n> subtasks=<n> partial_same=<0|1>
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from epochs import REPOSITORY, timed_eval
from throughput import MODEL, LatencyServer, hash_policy_answer

from msgnav_replay.eval import RunFolder

SENTENCE = "Look twice before you answer."
DESCRIPTION_SENTENCE = "Read the description twice before you answer."


def variant_prompts(folder: Path) -> Path:
    """The bundled templates with one more sentence at the end of find_target's."""
    shutil.copytree(REPOSITORY / "prompts", folder, ignore=shutil.ignore_patterns("variants", "__*"))
    template = folder / "find_target.j2"
    template.write_text(template.read_text() + f"\n{SENTENCE}\n")
    return folder


def description_variant(folder: Path) -> Path:
    """The bundled templates with one more sentence at the end of find_target's, for description goals
    only."""
    variant_prompts(folder)
    template = folder / "find_target.j2"
    original = template.read_text().removesuffix(f"\n{SENTENCE}\n")
    addition = f'{{% if goal.type == "description" %}}\n{DESCRIPTION_SENTENCE}\n{{% endif %}}\n'
    template.write_text(original + "\n" + addition)
    return folder


def records_without_clocks(run_dir: Path) -> dict[str, dict]:
    """Each episode record of a run as JSON, a call's latency and a subtask's wall time removed."""
    return {record.episode_id: record.without_clocks() for record in RunFolder(run_dir).read_episodes()}


def decisions(record: dict) -> list[tuple]:
    return [
        (d["template"], d["subtask_index"], d["step"], d["station_id"], json.dumps(d["decision"]))
        for d in record["decisions"]
    ]


def subtasks_before_difference(ours: list[tuple], theirs: list[tuple]) -> int:
    """The subtask (its index: how many lie before it) of the first call at which two runs' calls of an
    episode differ (:func:`decisions`), one that the other has not included."""
    pairs = zip(ours, theirs, strict=False)
    first = next((i for i, (a, b) in enumerate(pairs) if a != b), min(len(ours), len(theirs)))
    return (ours[first] if first < len(ours) else theirs[first])[1]


def iteration(common: list[str], prompts: Path, out: Path, name: str) -> dict:
    """A reference run, then the variant ``prompts`` replayed in full and with ``--reference``, each variant
    on a copy of the reference's cache folder: their wall times (s) and what their records show."""
    reference_cold_s = timed_eval([*common, "--out", str(out / f"{name}-reference")], out / f"{name}-cache")
    variant = ["--prompts", str(prompts)]
    for run in ("replayed", "agreed"):
        shutil.copytree(out / f"{name}-cache", out / f"{name}-cache-{run}")
    replayed_s = timed_eval(
        [*common, *variant, "--out", str(out / f"{name}-replayed")], out / f"{name}-cache-replayed"
    )
    against = ["--reference", str(out / f"{name}-reference")]
    reference_s = timed_eval(
        [*common, *variant, "--out", str(out / f"{name}-agreed"), *against], out / f"{name}-cache-agreed"
    )
    agreed = records_without_clocks(out / f"{name}-agreed")
    replayed = records_without_clocks(out / f"{name}-replayed")
    reference = records_without_clocks(out / f"{name}-reference")
    read = sum(decisions(record) == decisions(reference[e]) for e, record in agreed.items())
    before = sum(
        subtasks_before_difference(decisions(record), decisions(reference[e]))
        for e, record in agreed.items()
        if decisions(record) != decisions(reference[e])
    )
    subtasks = sum(len(record["results"]) for record in agreed.values())
    print(
        f"{name}: reference {reference_cold_s:.1f} s cold; the variant replayed {replayed_s:.1f} s, with "
        f"--reference {reference_s:.1f} s; {read} of {len(agreed)} episodes agree call for call; "
        f"{before} of {subtasks} subtasks lie before the first that differs"
    )
    return {
        "reference_cold_s": reference_cold_s,
        "replayed_s": replayed_s,
        "reference_s": reference_s,
        "episodes": len(agreed),
        "read": read,
        "before": before,
        "subtasks": subtasks,
        "same": int(agreed == replayed),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", default=str(REPOSITORY / "datasets" / "sample"))
    parser.add_argument("--model", default="local/oracle")
    parser.add_argument("--limit", type=int, default=None, help="Only the dataset's first N episodes.")
    parser.add_argument("--out", default="/tmp/reference-bench")
    args = parser.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    dataset = [args.dataset, *(["--limit", str(args.limit)] if args.limit else [])]
    sentence = variant_prompts(out / "variant-prompts")
    whole = iteration([*dataset, "--model", args.model], sentence, out, "whole")
    with LatencyServer(0.0, hash_policy_answer) as server:
        model = ["--model", MODEL, "--api-base", server.base_url]
        descriptions = description_variant(out / "description-prompts")
        partial = iteration([*dataset, *model], descriptions, out, "partial")
    print(
        f"RESULT reference_cold_s={whole['reference_cold_s']:.1f} replayed_s={whole['replayed_s']:.1f} "
        f"reference_s={whole['reference_s']:.1f} ratio={whole['reference_s'] / whole['replayed_s']:.3f} "
        f"episodes={whole['episodes']} episodes_read={whole['read']} same={whole['same']} "
        f"partial_replayed_s={partial['replayed_s']:.1f} partial_reference_s={partial['reference_s']:.1f} "
        f"partial_ratio={partial['reference_s'] / partial['replayed_s']:.3f} "
        f"partial_episodes_read={partial['read']} subtasks_before={partial['before']} "
        f"subtasks={partial['subtasks']} partial_same={partial['same']}"
    )


if __name__ == "__main__":
    main()
