"""What one prompt iteration costs with ``eval --reference``, in one run: a reference run, then the same run
under a changed ``find_target`` template twice, replayed in full and with ``--reference`` the reference.

Both variant runs start from a copy of the reference's cache folder (its replies, its replay cache of
per-frame work, its embeddings), as a user's next run does. With ``--reference``, an episode whose calls,
rendered with the new template from the reference's recorded variables, all answer as they did there is
read from the reference's record: only the changed template's calls are asked, and no navigation is
replayed. The variant's sentence leaves the embedded oracle's answers as they were, so there every episode
agrees: the figure is what asking the changed calls and reading the records back costs.

    ratio       = reference_s / replayed_s
    same        = 1 when both variant runs wrote the same episode records, wall-clock fields aside
    episodes_read = episodes whose calls made the reference's decisions call for call

    python benchmarks/reference_agreement.py [--dataset datasets/sample] [--model local/oracle] [--limit N]

Last line: RESULT reference_cold_s=<f> replayed_s=<f> reference_s=<f> ratio=<f> episodes=<n>
episodes_read=<n> same=<0|1>
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from epochs import REPOSITORY, timed_eval

from msgnav_replay.eval import RunFolder

SENTENCE = "Look twice before you answer."


def variant_prompts(folder: Path) -> Path:
    """The bundled templates with one more sentence at the end of find_target's."""
    shutil.copytree(REPOSITORY / "prompts", folder, ignore=shutil.ignore_patterns("variants", "__*"))
    template = folder / "find_target.j2"
    template.write_text(template.read_text() + f"\n{SENTENCE}\n")
    return folder


def records_without_clocks(run_dir: Path) -> dict[str, dict]:
    """Each episode record of a run as JSON, a call's latency and a subtask's wall time removed."""
    records = {}
    for record in RunFolder(run_dir).read_episodes():
        document = json.loads(record.model_dump_json())
        for call in document["decisions"]:
            call.pop("latency_s")
        for result in document["results"]:
            result.pop("wall_time_s")
        records[record.episode_id] = document
    return records


def decisions(record: dict) -> list[tuple]:
    return [
        (d["template"], d["subtask_index"], d["step"], d["station_id"], json.dumps(d["decision"]))
        for d in record["decisions"]
    ]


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
    common = [args.dataset, "--model", args.model, *(["--limit", str(args.limit)] if args.limit else [])]
    reference_cold_s = timed_eval([*common, "--out", str(out / "reference")], out / "cache")
    variant = ["--prompts", str(variant_prompts(out / "variant-prompts"))]
    for name in ("replayed", "agreed"):
        shutil.copytree(out / "cache", out / f"cache-{name}")
    replayed_s = timed_eval([*common, *variant, "--out", str(out / "replayed")], out / "cache-replayed")
    reference_s = timed_eval(
        [*common, *variant, "--out", str(out / "agreed"), "--reference", str(out / "reference")],
        out / "cache-agreed",
    )
    agreed, replayed = records_without_clocks(out / "agreed"), records_without_clocks(out / "replayed")
    reference = records_without_clocks(out / "reference")
    read = sum(decisions(record) == decisions(reference[e]) for e, record in agreed.items())
    same = int(agreed == replayed)
    print(
        f"reference {reference_cold_s:.1f} s cold; the variant replayed {replayed_s:.1f} s, "
        f"with --reference {reference_s:.1f} s; {read} of {len(agreed)} episodes agree"
    )
    print(
        f"RESULT reference_cold_s={reference_cold_s:.1f} replayed_s={replayed_s:.1f} "
        f"reference_s={reference_s:.1f} ratio={reference_s / replayed_s:.3f} episodes={len(agreed)} "
        f"episodes_read={read} same={same}"
    )


if __name__ == "__main__":
    main()
